import subprocess
import sys


def test_pure_layers_import_no_io_or_opencv():
    code = (
        "import sys, dynmarker.protocol, dynmarker.geometry, dynmarker.control\n"
        "import dynmarker.protocol.station_session, dynmarker.protocol.display_session\n"
        "import dynmarker.protocol.clock, dynmarker.protocol.schema\n"
        "bad = [m for m in ('asyncio', 'websockets', 'aiohttp', 'cv2') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

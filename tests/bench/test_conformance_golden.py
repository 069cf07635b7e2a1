"""The golden framebuffers in protocol/golden/ (PROTOCOL.md section 6)."""

import json

import cv2
import numpy as np
import pytest

from dynmarker.bench import conformance_golden as golden
from dynmarker.markers.render import SpecDoesNotFitError, aruco_bits, check_fits, render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.messages import Show, encode_message, parse_message

MANIFEST = golden.load_manifest()
CASES = MANIFEST["cases"]
DRAWN = [c for c in CASES if c["fits"]]


def case_spec(case):
    show = parse_message(
        json.dumps({"version": 1, "type": "show", "seq": 0, "config_id": 1,
                    "t_sent_station_s": 0.0, "spec": case["spec"]})
    )  # fmt: skip
    return show.spec, ScreenGeometry(**case["screen"])


def test_the_committed_golden_files_are_current():
    assert golden.main(["--check"]) == 0


def test_a_stale_golden_directory_is_reported(tmp_path):
    assert golden.main(["--dir", str(tmp_path)]) == 0
    (tmp_path / "blank.png").write_bytes(b"x")
    assert golden.main(["--check", "--dir", str(tmp_path)]) == 1


def test_the_set_covers_every_kind_rotation_offsets_dictionaries_and_the_fit_rule():
    kinds = {c["spec"]["kind"] for c in DRAWN}
    assert kinds == {"blank", "whycon", "aruco_board"}
    boards = [c["spec"] for c in DRAWN if c["spec"]["kind"] == "aruco_board"]
    assert {b["rotation_deg"] % 360 for b in boards} >= {0, 90, 180, 270, 30, 347.5}
    assert len({b["dictionary"] for b in boards}) >= 5
    assert any(c["spec"]["center_offset_mm"] != [0.0, 0.0] for c in DRAWN)
    assert len([c for c in CASES if not c["fits"]]) >= 3


@pytest.mark.parametrize("case", DRAWN, ids=lambda c: c["name"])
def test_python_renderer_reproduces_each_golden_exactly(case):
    spec, screen = case_spec(case)
    want = render(spec, screen)
    png = (golden.GOLDEN_DIR / case["png"]).read_bytes()
    # An independent PNG decoder (OpenCV's libpng), not only our own.
    got = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert got.dtype == np.uint8 and got.shape == (screen.height_px, screen.width_px)
    assert np.array_equal(got, want)
    assert np.array_equal(golden.decode_png(png), want)
    assert golden.pixels_sha256(want) == case["sha256"]
    assert int(np.count_nonzero(want == 0)) == case["black_pixels"]
    assert set(np.unique(want)) <= {0, 255}


def test_the_whycon_edge_case_pins_inclusive_inner_and_exclusive_outer_edges():
    (case,) = [c for c in DRAWN if c["name"] == "whycon_edges_on_pixel_centres"]
    img = golden.decode_png((golden.GOLDEN_DIR / case["png"]).read_bytes())
    cy, cx = 13, 16  # centre (16.5, 13.5) is the centre of pixel (16, 13)
    assert img[cy, cx + 4] == 0 and img[cy, cx - 4] == 0  # r = ri exactly: black
    assert img[cy, cx + 3] == 255  # inside the inner disk
    assert img[cy, cx + 10] == 255 and img[cy + 6, cx + 8] == 255  # r = ro exactly: white
    assert img[cy, cx + 9] == 0


def test_a_board_is_drawn_with_cells_bits_plus_two_and_its_border_black():
    (case,) = [c for c in DRAWN if c["name"] == "aruco_4x4_50_single"]
    img = golden.decode_png((golden.GOLDEN_DIR / case["png"]).read_bytes())
    # 9 mm at 2 px/mm = 18 px = 6 cells of 3 px, from x = 11 to 28 (centre 20).
    cells = img[7:25, 11:29].reshape(6, 3, 6, 3)[:, 0, :, 0]
    assert np.array_equal(cells, aruco_bits("DICT_4X4_50", 7) * 255)
    assert np.all(img[:, :11] == 255) and np.all(img[:, 29:] == 255)


def test_rotation_is_clockwise_on_screen():
    """+90 degrees takes the board's first marker (top-left) to the top-right of the screen."""
    (case,) = [c for c in DRAWN if c["name"] == "aruco_5x5_100_rot90"]
    spec, screen = case_spec(case)
    img = golden.decode_png((golden.GOLDEN_DIR / case["png"]).read_bytes())
    turned = ScreenGeometry(
        width_px=screen.height_px, height_px=screen.width_px, px_per_mm=screen.px_per_mm
    )
    unrotated = render(spec.model_copy(update={"rotation_deg": 0.0}), turned)
    assert np.array_equal(img, np.rot90(unrotated, k=-1))  # numpy k=-1: clockwise


@pytest.mark.parametrize("case", CASES, ids=lambda c: c["name"])
def test_the_fit_rule_of_each_case_and_a_display_session_agrees(case):
    spec, screen = case_spec(case)
    if case["fits"]:
        check_fits(spec, screen)
    else:
        with pytest.raises(SpecDoesNotFitError):
            check_fits(spec, screen)
    dp = DisplaySession("d", screen, 0.0)
    dp.texts_to_send()
    dp.receive_text(encode_message(Show(seq=0, config_id=1, spec=spec, t_sent_station_s=0)), 0)
    (reply,) = [parse_message(t) for t in dp.texts_to_send()]
    if case["fits"]:
        assert reply.type == "ack" and reply.stage == "received"
    else:
        assert reply.type == "error" and reply.code == "spec_does_not_fit" and reply.seq == 0


def test_dictionary_tables_are_opencvs_bits_with_the_border():
    for path in sorted((golden.GOLDEN_DIR / "dictionaries").glob("*.json")):
        table = json.loads(path.read_text())
        name = table["dictionary"]
        assert path.stem == name and table["cells"] == table["bits"] + 2
        for marker_id in (0, len(table["markers"]) - 1):
            bits = np.array([int(ch) for ch in table["markers"][marker_id]], dtype=np.uint8)
            assert np.array_equal(bits.reshape(table["cells"], -1), aruco_bits(name, marker_id))

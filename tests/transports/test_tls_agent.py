"""wss:// between the station and the headless agent (self-signed certificate via openssl)."""

import asyncio
import shutil
import ssl

import pytest
from transport_helpers import spec_for

from dynmarker.transports.display_agent import AgentFatalError
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server
from dynmarker.transports.tls import make_ssl_context, self_signed_certificate

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


@pytest.fixture
async def tls_station(tmp_path):
    cert, key = self_signed_certificate(["127.0.0.1"], tmp_path)
    hub = DisplayHub()
    app = make_app(hub, token="tok", web_routes=False)
    runner, port = await start_server(
        app, "127.0.0.1", 0, ssl_context=make_ssl_context(cert=cert, key=key)
    )
    yield hub, display_ws_url("127.0.0.1", port, "tok", tls=True), cert
    await runner.cleanup()


async def test_agent_over_wss_with_the_station_certificate(tls_station, run_agent):
    hub, url, cert = tls_station
    assert url.startswith("wss://")
    await run_agent(url, refresh_hz=0, ssl_context=ssl.create_default_context(cafile=str(cert)))
    await hub.wait_for_display(5.0)
    rec = await hub.wait_displayed(hub.show(spec_for(1)), 5.0)
    assert rec.d_mu_s > 0


async def test_untrusted_certificate_is_a_clear_fatal_error(tls_station, run_agent):
    hub, url, _ = tls_station
    _, task = await run_agent(url, refresh_hz=0)
    with pytest.raises(AgentFatalError, match="not trusted.*--ca-file"):
        await asyncio.wait_for(task, 10.0)

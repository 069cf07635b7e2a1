"""--tls auto and --cert/--key: a real HTTPS server on 127.0.0.1 that a verifying client trusts."""

from __future__ import annotations

import argparse
import shutil
import ssl

import aiohttp
import pytest
from aiohttp import web

from dynmarker.transports.tls import (
    add_tls_arguments,
    display_urls,
    make_ssl_context,
    self_signed_certificate,
    ssl_context_from_args,
    station_addresses,
)
from dynmarker.transports.web_routes import add_web_routes

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl tool")


@needs_openssl
async def test_auto_certificate_serves_https_for_the_stations_address(tmp_path) -> None:
    ctx = make_ssl_context("auto", hosts=["127.0.0.1"], cache_dir=tmp_path)
    assert isinstance(ctx, ssl.SSLContext)
    app = web.Application()
    add_web_routes(app)
    runner = web.AppRunner(app, shutdown_timeout=1.0)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0, ssl_context=ctx)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]
    try:
        # A client that verifies the chain and the host name (an IP SAN) against our cert.
        client_ctx = ssl.create_default_context(cafile=str(tmp_path / "station.crt"))
        async with aiohttp.ClientSession() as http:
            async with http.get(f"https://127.0.0.1:{port}/display", ssl=client_ctx) as resp:
                assert resp.status == 200
            with pytest.raises(aiohttp.ClientConnectorCertificateError):
                # Without trusting it, the self-signed certificate is refused, as a browser would.
                await http.get(
                    f"https://127.0.0.1:{port}/display", ssl=ssl.create_default_context()
                )
    finally:
        await runner.cleanup()


@needs_openssl
def test_certificate_is_reused_until_the_addresses_change(tmp_path) -> None:
    cert, key = self_signed_certificate(["127.0.0.1"], tmp_path)
    first = cert.read_bytes()
    assert key.stat().st_mode & 0o077 == 0  # the private key is not world-readable
    assert self_signed_certificate(["127.0.0.1"], tmp_path)[0].read_bytes() == first
    assert self_signed_certificate(["10.1.2.3"], tmp_path)[0].read_bytes() != first


@needs_openssl
def test_cert_and_key_files_are_loaded(tmp_path) -> None:
    cert, key = self_signed_certificate(["127.0.0.1"], tmp_path / "real")
    assert isinstance(make_ssl_context("off", cert, key), ssl.SSLContext)
    parser = argparse.ArgumentParser()
    add_tls_arguments(parser)
    args = parser.parse_args(["--cert", str(cert), "--key", str(key)])
    assert isinstance(ssl_context_from_args(args), ssl.SSLContext)
    assert ssl_context_from_args(parser.parse_args([])) is None


def test_bad_tls_settings_say_what_is_wrong(tmp_path) -> None:
    assert make_ssl_context("off") is None
    with pytest.raises(ValueError, match="'off' or 'auto'"):
        make_ssl_context("yes")
    with pytest.raises(ValueError, match="--cert and --key go together"):
        make_ssl_context("off", cert=tmp_path / "a.pem")
    (tmp_path / "bad.pem").write_text("not a certificate")
    with pytest.raises(ValueError, match="cannot load certificate"):
        make_ssl_context("off", tmp_path / "bad.pem", tmp_path / "bad.pem")


def test_addresses_and_urls() -> None:
    assert station_addresses("192.168.7.7") == ["192.168.7.7"]  # bound to one: only it
    every = station_addresses("0.0.0.0")
    assert every[-1] == "127.0.0.1" and len(set(every)) == len(every)
    assert display_urls("192.168.7.7", 8443, tls=True) == ["https://192.168.7.7:8443/display"]
    assert display_urls("::1", 80, tls=False) == ["http://[::1]:80/display"]
    assert all(u.startswith("http://") for u in display_urls(None, 8080, tls=False))

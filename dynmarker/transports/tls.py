"""HTTPS for the station, so the display page gets a secure context (Screen Wake Lock).

``--tls auto`` makes a self-signed certificate for the station's own
addresses (kept in a cache directory, so a tablet that accepted it once
keeps accepting it); ``--cert/--key`` load real ones. The certificate is made
with the ``openssl`` command-line tool (the ``cryptography`` package is not a
dependency); the result is an ``ssl.SSLContext`` for aiohttp's ``web.TCPSite``.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import shutil
import socket
import ssl
import subprocess
from collections.abc import Sequence
from pathlib import Path

#: Where --tls auto keeps its certificate unless told otherwise.
DEFAULT_CACHE_DIR = (
    Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dynmarker" / "tls"
)
_VALID_DAYS = 825  # Apple's limit for a server certificate's lifetime


def station_addresses(bind_host: str | None = None) -> list[str]:
    """Addresses a tablet may use to reach this machine, best first, loopback last.

    ``bind_host``: the address the server listens on; a specific one is the
    only reachable address, ``0.0.0.0``/``::``/None mean every interface. No
    packet is sent: the primary address is read from a UDP socket's routing
    decision.
    """
    if bind_host and bind_host not in ("0.0.0.0", "::", ""):
        return [bind_host]
    found: list[str] = []

    def add(addr: str) -> None:
        if addr and addr not in found:
            found.append(addr)

    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("10.255.255.255", 1))  # connect() on UDP only picks a route
            add(s.getsockname()[0])
    except OSError:
        pass
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            add(str(info[4][0]))
    except OSError:
        pass
    non_loopback = [a for a in found if not _is_loopback(a)]
    return (
        non_loopback
        + [a for a in found if _is_loopback(a)]
        + ([] if "127.0.0.1" in found else ["127.0.0.1"])
    )


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def display_urls(bind_host: str | None, port: int, tls: bool) -> list[str]:
    """The display page's URL on every station address, best first."""
    scheme = "https" if tls else "http"
    urls = []
    for host in station_addresses(bind_host):
        h = f"[{host}]" if ":" in host else host
        urls.append(f"{scheme}://{h}:{port}/display")
    return urls


def _subject_alt_names(hosts: Sequence[str]) -> list[str]:
    names = []
    for host in [*hosts, "localhost", "127.0.0.1", socket.gethostname()]:
        try:
            entry = f"IP:{ipaddress.ip_address(host)}"
        except ValueError:
            entry = f"DNS:{host}"
        if entry not in names:
            names.append(entry)
    return names


def self_signed_certificate(
    hosts: Sequence[str], directory: Path | None = None
) -> tuple[Path, Path]:
    """A self-signed certificate valid for ``hosts`` (+ localhost): (cert_path, key_path).

    Reused while it covers the same names; remade when they change. Raises
    RuntimeError, saying how to fix it, when the openssl tool is missing or fails.
    """
    directory = Path(directory) if directory is not None else DEFAULT_CACHE_DIR
    directory.mkdir(parents=True, exist_ok=True)
    cert, key, names_file = (
        directory / "station.crt",
        directory / "station.key",
        directory / "names.json",
    )
    sans = _subject_alt_names(hosts)
    if cert.is_file() and key.is_file() and names_file.is_file():
        try:
            if json.loads(names_file.read_text()) == sans:
                return cert, key
        except ValueError:
            pass  # a damaged cache: make a new certificate
    openssl = shutil.which("openssl")
    if openssl is None:
        raise RuntimeError(
            "--tls auto needs the openssl tool to make a certificate (apt-get install openssl), "
            "or give a certificate with --cert FILE --key FILE"
        )
    cmd = [
        openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
        "-nodes", "-days", str(_VALID_DAYS), "-subj", "/CN=dynmarker station",
        "-addext", "subjectAltName=" + ",".join(sans),
        "-addext", "extendedKeyUsage=serverAuth",
        "-keyout", str(key), "-out", str(cert),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        raise RuntimeError(f"openssl could not make a certificate: {proc.stderr.strip()}")
    key.chmod(0o600)
    names_file.write_text(json.dumps(sans))
    return cert, key


def make_ssl_context(
    tls: str = "off",
    cert: str | os.PathLike[str] | None = None,
    key: str | os.PathLike[str] | None = None,
    hosts: Sequence[str] = (),
    cache_dir: Path | None = None,
) -> ssl.SSLContext | None:
    """The server's SSLContext, or None for plain HTTP.

    ``tls``: "off" (plain HTTP unless cert/key are given) or "auto" (a
    self-signed certificate for ``hosts``). ``cert``/``key``: PEM files of a
    real certificate; they win over "auto". Raises ValueError for bad
    combinations or unreadable files.
    """
    if tls not in ("off", "auto"):
        raise ValueError(f"--tls must be 'off' or 'auto', got {tls!r}")
    if (cert is None) != (key is None):
        raise ValueError("--cert and --key go together: give both or neither")
    if cert is None:
        if tls == "off":
            return None
        try:
            cert, key = self_signed_certificate(hosts or station_addresses(), cache_dir)
        except RuntimeError as exc:
            raise ValueError(str(exc)) from None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except (OSError, ssl.SSLError) as exc:
        raise ValueError(f"cannot load certificate {cert} with key {key}: {exc}") from None
    return ctx


def add_tls_arguments(parser: argparse.ArgumentParser) -> None:
    """--tls, --cert, --key for a subcommand that serves the pages."""
    parser.add_argument(
        "--tls",
        choices=("off", "auto"),
        default="off",
        help="serve HTTPS: 'auto' makes a self-signed certificate for this machine's addresses "
        "(the page needs a secure context to keep the screen awake)",
    )
    parser.add_argument("--cert", help="PEM certificate file for HTTPS (with --key)")
    parser.add_argument("--key", help="PEM private key file for HTTPS (with --cert)")


def ssl_context_from_args(
    args: argparse.Namespace, bind_host: str | None = None
) -> ssl.SSLContext | None:
    """make_ssl_context from the arguments add_tls_arguments defined."""
    return make_ssl_context(
        getattr(args, "tls", "off"),
        getattr(args, "cert", None),
        getattr(args, "key", None),
        station_addresses(bind_host),
    )

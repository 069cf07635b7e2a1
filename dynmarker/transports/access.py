"""Who may talk to the station: tokens, Host allow-list, Origin, bind address. Pure checks.

The display channel steers the vehicle (a changed marker with an unchanged
model moves the pose estimate), so it is guarded like a control channel:

* every HTTP and WebSocket request must name an allowed host in its Host
  header (the addresses the server is bound to, ``localhost`` and any
  ``--public-host``): a page from ``evil.example`` that DNS-rebinds to the
  station sends ``Host: evil.example`` and is refused;
* a browser's Origin must be an allowed host on the request's own port
  (or one of the explicitly listed origins);
* the display socket needs the display token; the operator routes (camera,
  detections, the QR code of the display URL) need the operator token, which
  is the display token unless the station was given its own.

No I/O here: the server hands in the addresses it is bound to.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from collections.abc import Iterable
from dataclasses import dataclass, field
from urllib.parse import urlsplit

#: Always allowed in the Host header: names that only ever mean this machine.
LOOPBACK_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})


def make_token() -> str:
    """A fresh random access token (128 bits, URL-safe, never starting with '-').

    People paste tokens into command lines: one that starts with '-' reads as
    an option there ("--token -x..." fails with "expected one argument").
    Re-drawing costs a few bits of the 128 and keeps the alphabet URL-safe.
    """
    while True:
        token = secrets.token_urlsafe(16)
        if not token.startswith("-"):
            return token


def token_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison, so the token cannot be guessed byte by byte from timing."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8"))


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def check_bind(host: str, token: str | None, allow_insecure: bool) -> str | None:
    """Refuse listening beyond loopback without a token; returns a warning when forced.

    Raises ValueError naming the way out.
    """
    if token is not None or is_loopback(host):
        return None
    if not allow_insecure:
        raise ValueError(
            f"refusing to listen on {host!r} without an access token: anyone on the network "
            "could then steer the marker. Drop --no-token, or bind to 127.0.0.1, or force it "
            "with --allow-insecure-bind"
        )
    return (
        f"WARNING: listening on {host!r} with no access token; anyone who can reach this "
        "port can change the marker and so steer the vehicle"
    )


def normalize_host(host: str) -> str:
    """A host name or address as compared: lower case, no brackets, no trailing dot."""
    h = host.strip().lower().rstrip(".")
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    try:
        return str(ipaddress.ip_address(h))  # one spelling per address (::0001 -> ::1)
    except ValueError:
        return h


def split_host_header(value: str | None) -> tuple[str, int | None] | None:
    """``Host`` header -> (host, port or None); None when it is missing or malformed."""
    if not value or len(value) > 300 or any(c.isspace() or c in "/?#@\\" for c in value):
        return None
    try:
        parts = urlsplit("//" + value)
        host, port = parts.hostname, parts.port
    except ValueError:  # a bad port, unbalanced brackets
        return None
    if not host:
        return None
    return normalize_host(host), port


def origin_parts(origin: str) -> tuple[str, str, int | None] | None:
    """``Origin`` header -> (scheme, host, port or None), None when malformed or "null"."""
    try:
        parts = urlsplit(origin)
        host, port = parts.hostname, parts.port
    except ValueError:
        return None
    if parts.scheme not in ("http", "https") or not host or parts.path not in ("", "/"):
        return None
    return parts.scheme, normalize_host(host), port


@dataclass
class AccessPolicy:
    """The station's access rules. ``allowed_hosts`` grows as the server binds addresses.

    ``display_token`` None: displays need no token (only sensible on loopback).
    ``operator_token`` None: the operator routes take the display token.
    ``allowed_origins``: browser origins accepted besides the allowed hosts'
    own (e.g. an operator dashboard served elsewhere).
    """

    display_token: str | None = None
    operator_token: str | None = None
    allowed_hosts: set[str] = field(default_factory=lambda: set(LOOPBACK_HOSTS))
    allowed_origins: frozenset[str] = frozenset()

    def allow_hosts(self, hosts: Iterable[str]) -> None:
        """Add host names / addresses the station may be reached by (``--public-host``)."""
        for h in hosts:
            if h and h not in ("0.0.0.0", "::"):  # wildcards are not names a client uses
                self.allowed_hosts.add(normalize_host(h))

    @property
    def operator_secret(self) -> str | None:
        """The token the operator routes need (None: open, loopback without a token)."""
        return self.operator_token if self.operator_token is not None else self.display_token

    def host_refusal(self, host_header: str | None) -> str | None:
        """Why a request with this Host header is refused, or None when it is allowed."""
        parsed = split_host_header(host_header)
        if parsed is None:
            return f"missing or malformed Host header {host_header!r}"
        if parsed[0] not in self.allowed_hosts:
            return (
                f"host {parsed[0]!r} is not one of this station's names "
                f"({', '.join(sorted(self.allowed_hosts))}); start the station with "
                "--public-host NAME to add one"
            )
        return None

    def origin_refusal(self, origin: str | None, host_header: str | None) -> str | None:
        """Why a browser Origin is refused, or None. Non-browsers send no Origin.

        Allowed: an explicitly listed origin, or an allowed host on the port the
        request was sent to (the page's own origin, however the user named the
        station). A page from another host, or another port of this one, is refused.
        """
        if origin is None:
            return None
        if origin in self.allowed_origins or "*" in self.allowed_origins:
            return None
        parts = origin_parts(origin)
        host = split_host_header(host_header)
        if parts is None or host is None:
            return f"forbidden origin {origin!r}"
        scheme, o_host, o_port = parts
        o_port = o_port if o_port is not None else (443 if scheme == "https" else 80)
        h_port = host[1]
        if h_port is None:
            h_port = o_port  # a Host without a port: the default port of the page's scheme
        if o_host not in self.allowed_hosts or o_port != h_port:
            return f"forbidden origin {origin!r}: not this station's own page"
        return None

    def display_token_ok(self, given: str | None) -> bool:
        return self.display_token is None or token_matches(given, self.display_token)

    def operator_token_ok(self, given: str | None) -> bool:
        secret = self.operator_secret
        return secret is None or token_matches(given, secret)

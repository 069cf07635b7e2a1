"""Who may connect as a display: token, Origin, bind address. Pure checks, no I/O.

The display channel steers the vehicle (a changed marker with an unchanged
model moves the pose estimate), so it is guarded like a control channel.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets


def make_token() -> str:
    """A fresh random access token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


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


def origin_allowed(origin: str | None, own_origin: str, allowed: frozenset[str] | None) -> bool:
    """A browser's Origin must be the station's own (or listed); non-browsers send none.

    ``own_origin`` is scheme://host[:port] of the request; ``allowed`` replaces
    it when given. Without the check any web page a user visits could open
    a socket to the station from their browser.
    """
    if origin is None:
        return True
    if allowed is not None:
        return origin in allowed or "*" in allowed
    return origin.lower() == own_origin.lower()

"""WebSocket close codes the station uses (4000-4999 is the application range).

Browsers show only the close code and reason to page scripts (never an HTTP
status), so every refusal is an upgrade followed by a close with one of these.
"""

from __future__ import annotations

UNAUTHORIZED = 4401  # missing or wrong token
FORBIDDEN_ORIGIN = 4403  # Origin header not allowed
HELLO_TIMEOUT = 4408  # no hello within the hello timeout
DUPLICATE_DISPLAY = 4409  # another controlling display already uses this display id
UNSUPPORTED_VERSION = 4426  # hello with a protocol version we do not speak
RATE_LIMITED = 4429  # far over the per-connection message rate
GOING_AWAY = 1001  # station shutting down

#: Codes after which reconnecting cannot help: the agent stops and says why.
FATAL_CLOSE_CODES = frozenset({UNAUTHORIZED, FORBIDDEN_ORIGIN, UNSUPPORTED_VERSION})

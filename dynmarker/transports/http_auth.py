"""Applying the access policy to aiohttp requests: Host check, operator token, Origin.

The policy itself (pure) is ``transports.access.AccessPolicy``; it lives in
the app under ``ACCESS_KEY``. A token reaches the operator routes as
``?token=`` (what a browser page can pass) or ``Authorization: Bearer``.
"""

from __future__ import annotations

from aiohttp import web

from dynmarker.transports.access import AccessPolicy

ACCESS_KEY = web.AppKey("dynmarker_access_policy", AccessPolicy)


def request_token(request: web.Request) -> str | None:
    """The token a request carries: ``?token=``, else an ``Authorization: Bearer`` header."""
    given = request.query.get("token")
    if given is not None:
        return given
    auth = request.headers.get("Authorization", "")
    if auth[:7].lower() == "bearer ":
        return auth[7:].strip() or None
    return None


@web.middleware
async def host_check_middleware(request: web.Request, handler) -> web.StreamResponse:
    """Every request must name this station in its Host header (DNS rebinding): 421 else."""
    policy = request.app.get(ACCESS_KEY)
    if policy is None:
        raise web.HTTPForbidden(text="refused: this app has no access policy")
    why = policy.host_refusal(request.headers.get("Host"))
    if why is not None:
        raise web.HTTPMisdirectedRequest(text=f"refused: {why}")
    return await handler(request)


def operator_refusal(request: web.Request) -> tuple[int, str] | None:
    """(HTTP status, reason) when an operator route must refuse the request, else None.

    Origin first (a foreign page learns nothing, not even whether its token
    guess was right), then the operator token.
    """
    policy = request.app.get(ACCESS_KEY)
    if policy is None:
        return 403, "this app has no access policy"
    why = policy.origin_refusal(request.headers.get("Origin"), request.headers.get("Host"))
    if why is not None:
        return 403, why
    given = request_token(request)
    if not policy.operator_token_ok(given):
        what = "missing" if given is None else "wrong"
        return 401, (
            f"operator token {what}: open the operator URL the station printed (it carries ?token=)"
        )
    return None


def require_operator(request: web.Request) -> None:
    """Raise the HTTP error for a refused operator request (plain HTTP routes)."""
    refusal = operator_refusal(request)
    if refusal is None:
        return
    status, reason = refusal
    if status == 401:
        raise web.HTTPUnauthorized(text=reason, headers={"WWW-Authenticate": "Bearer"})
    raise web.HTTPForbidden(text=reason)

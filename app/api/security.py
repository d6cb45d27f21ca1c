"""What every response says to the browser about itself, and who may open the telemetry stream.

* :class:`SecurityHeadersMiddleware` adds a ``Content-Security-Policy`` (the dashboard's own scripts only, no
  inline script; the viewer's origin, the same host on ``REHAB_VIEWER_PORT``, as the only frame and the only
  other address fetched; the pages framed by themselves only), ``X-Content-Type-Options: nosniff``,
  ``Referrer-Policy: same-origin`` and ``X-Frame-Options: SAMEORIGIN`` to every static page and API answer.
* :func:`origin_allowed`: a browser's WebSocket carries the page's ``Origin`` and the dashboard's cookie; only
  the dashboard's own origin (``scheme://host:port`` of the request) and those of ``REHAB_ALLOWED_ORIGINS``
  may use it. A request without ``Origin`` (not a browser) must bring its own bearer token.
"""

from __future__ import annotations

import re
from typing import Any

#: What a Host header may hold once it is put into a header value (anything else: the pages' own origin).
_HOST = re.compile(r"^[A-Za-z0-9.\-]+$|^\[[0-9A-Fa-f:.]+\]$")


def _hostname(headers: list[tuple[bytes, bytes]]) -> str | None:
    for k, v in headers:
        if k == b"host":
            host = v.decode("latin-1").strip()
            name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
            return name if _HOST.match(name) else None
    return None


def content_security_policy(hostname: str | None, https: bool, viewer_ports: list[int]) -> str:
    """The policy of a page served to ``hostname`` (the request's Host), the viewer on ``viewer_ports``."""
    viewer = ""
    if hostname:
        viewer = " ".join(f"{'https' if https else 'http'}://{hostname}:{p}" for p in viewer_ports)
    return "; ".join(
        [
            "default-src 'self'",
            "script-src 'self'",
            "style-src 'self' 'unsafe-inline'",  # style attributes only; no script runs inline
            "img-src 'self' data: blob:",
            "font-src 'self' data:",
            f"connect-src 'self' {viewer}".rstrip(),  # the dashboard checks that the viewer answers
            f"frame-src {viewer}" if viewer else "frame-src 'none'",
            "frame-ancestors 'self'",
            "object-src 'none'",
            "base-uri 'self'",
            "form-action 'self'",
        ]
    )


class SecurityHeadersMiddleware:
    """Add the headers of the module docstring to every HTTP response (ASGI middleware)."""

    def __init__(self, app: Any, viewer_ports: Any) -> None:
        """``viewer_ports``: a callable giving the viewer's ports now (none when no viewer runs)."""
        self.app, self.viewer_ports = app, viewer_ports

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        csp = content_security_policy(
            _hostname(scope.get("headers", [])), scope.get("scheme") == "https", self.viewer_ports()
        ).encode()

        async def snd(msg: dict) -> None:
            if msg["type"] == "http.response.start":
                have = {k.lower() for k, _ in msg.get("headers", [])}
                extra = [
                    (b"content-security-policy", csp),
                    (b"x-content-type-options", b"nosniff"),
                    (b"referrer-policy", b"same-origin"),
                    (b"x-frame-options", b"SAMEORIGIN"),
                ]
                msg = {**msg, "headers": list(msg.get("headers", [])) + [(k, v) for k, v in extra if k not in have]}
            await send(msg)

        await self.app(scope, receive, snd)


def origin_allowed(origin: str | None, scope: dict, allowed: list[str], bearer: bool) -> tuple[bool, str]:
    """May a WebSocket with this ``Origin`` header open? (allowed, the reason when not)."""
    if origin is None:
        return (True, "") if bearer else (False, "a client without Origin must send a bearer token")
    origin = origin.rstrip("/")
    host = next((v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"host"), "")
    own = f"{'https' if scope.get('scheme') in ('wss', 'https') else 'http'}://{host}"
    if origin == own or origin in allowed:
        return True, ""
    return False, f"origin {origin[:100]} is not allowed (REHAB_ALLOWED_ORIGINS)"

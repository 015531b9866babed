"""Security headers on every response, and a Content-Security-Policy that lets an HTML page
run only its own assets.

An HTML page (``/docs``, ``/redoc``, the web page at ``/``, whatever a router adds) may load
scripts, styles, images, fonts and workers from this origin only, may connect back to it
only, and runs no inline script but those it was served with: the middleware hashes each
inline ``<script>`` of the page it is sending (SHA-256, CSP level 2) and allows exactly
those. Inline styles stay allowed (Swagger UI and ReDoc set them at run time; a style cannot
run code). Every other response (JSON, problem+json, GLB, DXF, SVG, PNG) gets
``default-src 'none'`` and ``sandbox``: an SVG opened from the API runs nothing.
"""

from __future__ import annotations

import base64
import hashlib
import re

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["SecurityHeadersMiddleware", "page_policy", "API_POLICY", "COMMON_HEADERS"]

#: Headers of every response.
COMMON_HEADERS: dict[str, str] = {
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Resource-Policy": "same-origin",
}

#: The policy of a response that is not a page: nothing in it may run or load.
API_POLICY = "default-src 'none'; frame-ancestors 'none'; sandbox"

# An inline script: <script ...> without a src attribute, up to its closing tag.
_INLINE_SCRIPT = re.compile(
    rb"<script(?![^>]*\ssrc\s*=)[^>]*>(.*?)</script\s*>", re.IGNORECASE | re.DOTALL)


def page_policy(html: bytes) -> str:
    """The Content-Security-Policy of an HTML page: own assets, and its inline scripts by
    their SHA-256 (``html`` is the page as sent, in its own encoding)."""
    hashes = sorted({"'sha256-" + base64.b64encode(hashlib.sha256(body).digest()).decode()
                     + "'" for body in _INLINE_SCRIPT.findall(html) if body.strip()})
    scripts = " ".join(["'self'", *hashes])
    return ("default-src 'self'; "
            f"script-src {scripts}; "
            "style-src 'self' 'unsafe-inline'; "
            "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'; "
            "worker-src 'self' blob:; object-src 'none'; base-uri 'none'; "
            "form-action 'self'; frame-ancestors 'none'")


class SecurityHeadersMiddleware:
    """Adds :data:`COMMON_HEADERS` and a Content-Security-Policy to every HTTP response:
    :func:`page_policy` for ``text/html`` (the page is held until its last chunk, to hash
    its scripts; pages are small), :data:`API_POLICY` for everything else."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start: Message | None = None
        chunks: list[bytes] = []

        async def secured_send(message: Message) -> None:
            nonlocal start
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in COMMON_HEADERS.items():
                    headers.setdefault(name, value)
                if headers.get("content-type", "").startswith("text/html"):
                    start = message  # sent with the page's policy once the body is whole
                    return
                headers.setdefault("Content-Security-Policy", API_POLICY)
                await send(message)
                return
            if start is None or message["type"] != "http.response.body":
                await send(message)
                return
            chunks.append(message.get("body", b""))
            if message.get("more_body", False):
                return
            html = b"".join(chunks)
            headers = MutableHeaders(scope=start)
            headers.setdefault("Content-Security-Policy", page_policy(html))
            headers.setdefault("X-Frame-Options", "DENY")
            headers.setdefault("Cross-Origin-Opener-Policy", "same-origin")
            await send(start)
            await send({"type": "http.response.body", "body": html, "more_body": False})

        await self.app(scope, receive, secured_send)

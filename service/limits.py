"""The request body size limit, enforced while the body streams in (413 problem+json)."""

from __future__ import annotations

import orjson
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import PROBLEM_MEDIA_TYPE, BodyTooLarge, problem_body

__all__ = ["BodyLimitMiddleware"]


class BodyLimitMiddleware:
    """Refuses bodies over ``max_bytes``: by ``Content-Length`` before reading, else as
    the chunks arrive (raising :class:`BodyTooLarge`, answered by the error handler)."""

    def __init__(self, app: ASGIApp, max_bytes: int, type_base: str) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.type_base = type_base

    def _message(self, size: int | None) -> str:
        got = f" ({size} bytes)" if size is not None else ""
        return (f"The request body{got} is larger than the {self.max_bytes}-byte limit "
                "(FLATTEN_MAX_BODY_BYTES); send a smaller or compressed mesh.")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers", [])).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            body = problem_body("body_too_large", self._message(int(length)),
                                scope.get("path", ""), self.type_base)
            await send({"type": "http.response.start", "status": 413,
                        "headers": [(b"content-type", PROBLEM_MEDIA_TYPE.encode()),
                                    (b"connection", b"close")]})
            await send({"type": "http.response.body", "body": orjson.dumps(body)})
            return
        seen = 0

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(self._message(None), limit=self.max_bytes)
            return message

        await self.app(scope, limited_receive, send)

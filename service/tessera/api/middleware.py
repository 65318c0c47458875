"""Pure ASGI middleware (cheaper than BaseHTTPMiddleware on the hot path).

* :class:`BodyLimit` answers 413 for a body past ``limits.max_body_bytes``:
  at once when ``Content-Length`` says so, or as soon as a chunked body
  crosses the limit (the route then sees :class:`~tessera.api.errors.BodyTooLarge`).
* :class:`RequestMetrics` counts requests by method, route template and status.
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import BodyTooLarge, RequestTimeout, error_body
from .metrics import Metrics

UPLOADS = "/v1/assets/"  # the one prefix whose bodies may be larger (upload_max_bytes)


class BodyLimit:
    """Reject request bodies larger than ``max_bytes`` with 413 ``limit_exceeded``, and
    bodies that do not arrive within ``timeout_s`` with 408 (a slow-loris body)."""

    def __init__(
        self,
        app: ASGIApp,
        max_bytes: int,
        timeout_s: float | None = None,
        max_header_bytes: int | None = None,
        upload_max_bytes: int | None = None,
    ):
        self.app = app
        self.max_bytes = max_bytes
        self.upload_max_bytes = upload_max_bytes  # PUT /v1/assets/...: streamed to disk
        self.timeout_s = timeout_s
        self.max_header_bytes = max_header_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = scope.get("headers", ())
        if self.max_header_bytes is not None:
            # h11 bounds headers that arrive in pieces; a large read can bring them whole
            size = sum(len(k) + len(v) + 4 for k, v in headers)
            if size > self.max_header_bytes:
                await _send_error(
                    send,
                    431,
                    "limit_exceeded",
                    f"request headers of {size} bytes are above this server's limit of "
                    f"{self.max_header_bytes}",
                )
                return
        limit = self.max_bytes
        if self.upload_max_bytes is not None and scope.get("path", "").startswith(UPLOADS):
            limit = self.upload_max_bytes
        for name, value in headers:
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    length = -1
                if length > limit:
                    await _send_413(send, limit)
                    return
                break
        seen = 0
        complete = False
        deadline = None if self.timeout_s is None else time.monotonic() + self.timeout_s

        async def counted() -> Message:
            nonlocal seen, complete
            if complete or deadline is None:
                # the body is in: later receives wait for a disconnect (SSE), unbounded
                message = await receive()
            else:
                try:
                    message = await asyncio.wait_for(
                        receive(), max(0.001, deadline - time.monotonic())
                    )
                except TimeoutError:
                    raise RequestTimeout(self.timeout_s or 0.0) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
                if not message.get("more_body", False):
                    complete = True
            return message

        await self.app(scope, counted, send)


async def _send_413(send: Send, limit: int) -> None:
    exc = BodyTooLarge(limit)
    await _send_error(send, 413, "limit_exceeded", str(exc), exc.errors)


async def _send_error(send: Send, status: int, code: str, message: str, errors=None) -> None:
    body = json.dumps(error_body(code, message, errors)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class RequestMetrics:
    """Count every HTTP request and time it, labelled by the matched route template."""

    def __init__(self, app: ASGIApp, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        t0 = time.perf_counter()

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route: Any = scope.get("route")
            template = getattr(route, "path", None)
            if template is None or template == "":
                template = "static" if route is not None else "unmatched"
            self.metrics.observe_request(
                scope.get("method", "GET"), template, status, time.perf_counter() - t0
            )

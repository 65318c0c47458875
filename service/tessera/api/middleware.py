"""Pure ASGI middleware (cheaper than BaseHTTPMiddleware on the hot path).

* :class:`BodyLimit` answers 413 for a body past ``limits.max_body_bytes``:
  at once when ``Content-Length`` says so, or as soon as a chunked body
  crosses the limit (the route then sees :class:`~tessera.api.errors.BodyTooLarge`).
* :class:`RequestMetrics` counts requests by method, route template and status.
* :class:`DescriptionAuth` puts the API description behind a token when keys are set.
* :class:`ConnectionLimits` bounds requests in progress and event streams per client
  address and per tenant (429), and requests in progress over the server (503).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import json
import re
import time
from collections import Counter
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..errors import FieldError
from ..settings import Connections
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


async def _send_error(
    send: Send, status: int, code: str, message: str, errors=None, retry_after: int | None = None
) -> None:
    body = json.dumps(error_body(code, message, errors)).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    if retry_after is not None:
        headers.append((b"retry-after", str(retry_after).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def key_hashes(api_keys: list[str] | tuple[str, ...]) -> frozenset[str]:
    """The owner ids (sha256) of the configured keys."""
    return frozenset(hashlib.sha256(k.encode()).hexdigest() for k in api_keys)


def tenant_of(scope: Scope, known: frozenset[str]) -> str | None:
    """The owner id of the request's bearer token when it is a configured key (its hash
    is looked up; authentication itself is ``deps.owner``'s), else None."""
    if not known:
        return None
    for name, value in scope.get("headers", ()):
        if name == b"authorization":
            scheme, _, token = value.decode("latin-1").partition(" ")
            if scheme.lower() == "bearer":
                digest = hashlib.sha256(token.strip().encode()).hexdigest()
                return digest if digest in known else None
    return None


class RequestMetrics:
    """Count every HTTP request and time it, labelled by the matched route template (and
    in its tenant's own series when it carries a configured key)."""

    def __init__(self, app: ASGIApp, metrics: Metrics, api_keys: list[str] | tuple[str, ...] = ()):
        self.app = app
        self.metrics = metrics
        self.known = key_hashes(api_keys)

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
                scope.get("method", "GET"),
                template,
                status,
                time.perf_counter() - t0,
                tenant_of(scope, self.known),
            )


class DescriptionAuth:
    """The API description (``/openapi.json``, the ``/docs`` and ``/redoc`` pages)
    behind a bearer token when API keys are set, like every endpoint but health,
    readiness and the page (``auth.public_docs`` opens it)."""

    def __init__(self, app: ASGIApp, api_keys: list[str], paths: tuple[str, ...]):
        self.app = app
        self.keys = [k.encode() for k in api_keys]
        self.paths = tuple(p for p in paths if p)

    def _guarded(self, path: str) -> bool:
        return path in self.paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not self.keys or not self._guarded(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        token = b""
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                scheme, _, rest = value.partition(b" ")
                token = rest.strip() if scheme.lower() == b"bearer" else b""
        ok = False
        for key in self.keys:  # every key compared: no early exit, no timing hint
            ok |= hmac.compare_digest(token, key)
        if ok:
            await self.app(scope, receive, send)
            return
        body = json.dumps(error_body("unauthorized", "a valid bearer token is required")).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 401,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"www-authenticate", b"Bearer"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


HEALTH_PATHS = frozenset({"/healthz", "/readyz"})
"""Answered whatever the limits: an orchestrator must see the process alive under a flood."""

_EVENTS = re.compile(r"^/v1/jobs/[^/]+/events/?$")


class ConnectionLimits:
    """Requests in progress and event streams per client address and per tenant (API
    key), and requests in progress over the whole server: past a limit a request is
    answered at once with JSON 429 ``too_many_requests`` (503 ``unavailable`` for the
    server-wide one) and Retry-After, naming the setting. ``/healthz`` and ``/readyz``
    are never counted nor refused. A stream counts from its request until it closes (its
    job is done or the client went away)."""

    def __init__(
        self,
        app: ASGIApp,
        limits: Connections,
        *,
        max_requests: int,
        api_keys: list[str] | tuple[str, ...] = (),
    ):
        self.app = app
        self.limits = limits
        self.max_requests = max_requests
        self.known = key_hashes(api_keys)
        self.total = 0
        self.requests: Counter[tuple[str, str]] = Counter()
        self.streams: Counter[tuple[str, str]] = Counter()

    def _refusal(
        self, client: str, tenant: str | None, stream: bool
    ) -> tuple[int, str, str] | None:
        """(status, message, setting) when the request is refused, else None."""
        lim = self.limits
        if self.total >= self.max_requests:
            return (
                503,
                f"the server has {self.total} requests in progress, its limit "
                f"(http.max_connections, TESSERA_HTTP__MAX_CONNECTIONS)",
                "http.max_connections",
            )
        checks = [
            (
                self.requests,
                ("client", client),
                lim.max_requests_per_client,
                "requests in progress from this client address",
                "max_requests_per_client",
            ),
            (
                self.requests,
                ("tenant", tenant),
                lim.max_requests_per_tenant,
                "requests in progress with this API key",
                "max_requests_per_tenant",
            ),
        ]
        if stream:
            checks += [
                (
                    self.streams,
                    ("client", client),
                    lim.max_streams_per_client,
                    "event streams open from this client address",
                    "max_streams_per_client",
                ),
                (
                    self.streams,
                    ("tenant", tenant),
                    lim.max_streams_per_tenant,
                    "event streams open with this API key",
                    "max_streams_per_tenant",
                ),
            ]
        for counter, key, cap, what, setting in checks:
            if key[1] is not None and counter[key] >= cap:
                return (
                    429,
                    f"{counter[key]} {what}, this server's limit (connections.{setting}, "
                    f"TESSERA_CONNECTIONS__{setting.upper()}); close some or try again later",
                    f"connections.{setting}",
                )
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path") in HEALTH_PATHS:
            await self.app(scope, receive, send)
            return
        client = (scope.get("client") or ("unknown", 0))[0]
        tenant = tenant_of(scope, self.known)
        stream = scope.get("method") == "GET" and bool(_EVENTS.match(scope.get("path", "")))
        refused = self._refusal(client, tenant, stream)
        if refused is not None:
            status, message, setting = refused
            code = "too_many_requests" if status == 429 else "unavailable"
            errors = [FieldError(setting, message)]
            await _send_error(
                send, status, code, message, errors, retry_after=self.limits.retry_after_s
            )
            return
        keys = [("client", client)] + ([("tenant", tenant)] if tenant is not None else [])
        self.total += 1
        for k in keys:
            self.requests[k] += 1
            if stream:
                self.streams[k] += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.total -= 1
            for k in keys:
                _drop_one(self.requests, k)
                if stream:
                    _drop_one(self.streams, k)


def _drop_one(counter: Counter, key: tuple[str, str]) -> None:
    counter[key] -= 1
    if counter[key] <= 0:
        del counter[key]  # no entry per client address ever seen

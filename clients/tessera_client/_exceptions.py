"""The exception tree of the client.

::

    TesseraClientError
    ├── TransportError            the server could not be reached or stopped answering
    │   └── RequestTimeout        connect/read/write/pool timeout
    ├── APIError                  the server answered 4xx/5xx (``{"error": {...}}``)
    │   ├── SceneRejected         the scene broke a rule (422 scene_invalid, 400 malformed_json)
    │   │   └── LimitExceeded     a valid scene over a server limit (413/422 limit_exceeded)
    │   ├── BadFormat             unknown or unsupported image format (406/400 bad_format)
    │   ├── Unauthorized          missing or wrong bearer token (401)
    │   ├── NotFound              no such job/example (404; also another token's job)
    │   ├── Conflict              the job is in the wrong state (409)
    │   ├── QueueFull             the job queue is full (429, after the retries ran out)
    │   └── ServerError           5xx: render_timeout, unavailable, internal
    ├── JobError                  a job ended, but not ``done``
    │   ├── JobFailed
    │   └── JobCanceled
    └── WaitTimeout               ``Job.wait(timeout=...)`` ran out (also a ``TimeoutError``)

Every :class:`APIError` carries the server's ``code``, ``message`` and the list of
:class:`FieldError` (``path`` like ``objects[3].radius`` plus ``message``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._models import Job


@dataclass(frozen=True)
class FieldError:
    """One problem the server found in the input: where (a JSON path) and which rule."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class TesseraClientError(Exception):
    """Base of every exception the client raises on purpose."""


class TransportError(TesseraClientError):
    """The request did not get an HTTP answer (connection refused, reset, DNS, ...)."""


class RequestTimeout(TransportError):
    """The request ran past one of the client's timeouts."""


class APIError(TesseraClientError):
    """The server answered with an error status and the contract's error body.

    ``status_code`` is ``None`` for errors the client detects before sending (a scene
    file that is not JSON), which are reported the way the server would.
    """

    def __init__(
        self,
        message: str,
        *,
        status_code: int | None = None,
        code: str = "",
        errors: list[FieldError] | None = None,
        headers: Mapping[str, str] | None = None,
        body: Any = None,
    ) -> None:
        self.message = message
        self.status_code = status_code
        self.code = code
        self.errors: list[FieldError] = list(errors or [])
        self.headers: dict[str, str] = dict(headers or {})
        self.body = body
        super().__init__(message)

    @property
    def retry_after(self) -> float | None:
        """The server's ``Retry-After`` in seconds, when it sent one."""
        from ._retry import parse_retry_after

        return parse_retry_after(self.headers.get("retry-after"))

    def __str__(self) -> str:
        head = " ".join(str(p) for p in (self.status_code, self.code) if p)
        text = f"{head}: {self.message}" if head else self.message
        if not all(str(e) in self.message for e in self.errors):  # else the message lists them
            text += "".join(f"\n  {e}" for e in self.errors)
        return text


class SceneRejected(APIError):
    """The scene is not valid; :attr:`errors` names each offending field path."""


class LimitExceeded(SceneRejected):
    """The scene is valid but exceeds a limit of this server (pixels, objects, ...)."""


class BadFormat(APIError):
    """The requested image format is unknown or not available."""


class Unauthorized(APIError):
    """The server wants a (different) bearer token."""


class NotFound(APIError):
    """No such resource (a job of another token is reported as not found too)."""


class Conflict(APIError):
    """The request does not fit the job's state (image of an unfinished job, cancel of a done one)."""


class QueueFull(APIError):
    """The server's queue stayed full through every retry (429)."""


class ServerError(APIError):
    """The server failed (5xx): a render time-out, an unavailable device, an internal error."""


_BY_CODE: dict[str, type[APIError]] = {
    "scene_invalid": SceneRejected,
    "malformed_json": SceneRejected,
    "limit_exceeded": LimitExceeded,
    "bad_format": BadFormat,
    "unauthorized": Unauthorized,
    "not_found": NotFound,
    "conflict": Conflict,
    "queue_full": QueueFull,
    "render_timeout": ServerError,
    "unavailable": ServerError,
    "internal": ServerError,
    # Request errors that are not about the scene (a bad query parameter, a wrong method).
    "invalid_request": APIError,
    "method_not_allowed": APIError,
    "http_error": APIError,
}

_BY_STATUS: dict[int, type[APIError]] = {
    400: SceneRejected,
    401: Unauthorized,
    403: Unauthorized,
    404: NotFound,
    406: BadFormat,
    409: Conflict,
    413: LimitExceeded,
    422: SceneRejected,
    429: QueueFull,
}


def error_class(status_code: int | None, code: str) -> type[APIError]:
    """The exception class for an error answer: by the contract's ``code``, else by status."""
    if code in _BY_CODE:
        return _BY_CODE[code]
    if status_code is not None:
        if status_code in _BY_STATUS:
            return _BY_STATUS[status_code]
        if status_code >= 500:
            return ServerError
    return APIError


class JobError(TesseraClientError):
    """A job finished without an image; :attr:`job` is its final state."""

    def __init__(self, job: Job) -> None:
        self.job = job
        reason = f": {job.error}" if job.error else ""
        super().__init__(f"job {job.id} {job.status}{reason}")


class JobFailed(JobError):
    """The job failed (its ``error`` says why)."""


class JobCanceled(JobError):
    """The job was canceled."""


class WaitTimeout(TesseraClientError, TimeoutError):
    """A wait ran out before the job finished; :attr:`job` is the last state seen."""

    def __init__(self, job: Job, timeout: float) -> None:
        self.job = job
        self.timeout = timeout
        super().__init__(
            f"job {job.id} still {job.status} after {timeout:g} s "
            f"({job.progress.tiles_done}/{job.progress.tiles_total} tiles)"
        )

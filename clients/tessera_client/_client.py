"""``Client`` and ``AsyncClient``: the HTTP contract of ``docs/api-contract.md`` on httpx.

Both share :class:`_BaseClient` (configuration, request bodies, response and error
parsing); each does its own I/O loop (retries, SSE streams, waits), the only place where
sync and async code must differ.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import time
import uuid
from collections.abc import AsyncIterator, Iterator, Mapping, Sequence
from contextlib import closing
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload
from urllib.parse import quote

import httpx

from ._assets import PREFIX, file_digest, with_assets
from ._exceptions import (
    APIError,
    FieldError,
    RequestTimeout,
    TesseraClientError,
    TransportError,
    WaitTimeout,
    error_class,
)
from ._models import (
    AsyncJob,
    Device,
    DoneEvent,
    Job,
    JobEvent,
    JobInfo,
    JobPage,
    PassEvent,
    RenderResult,
    StatusEvent,
    TileEvent,
)
from ._quality import BudgetLike, QualityLike, with_quality
from ._retry import Retry
from ._scenes import SceneLike, is_single_scene, scene_json, scenes_json
from ._sse import ServerSentEvent, SSEDecoder

if TYPE_CHECKING:
    import numpy as np

__version__ = "0.1.0"

log = logging.getLogger("tessera_client")

DEFAULT_SERVER = "http://127.0.0.1:8000"
SERVER_ENV = "TESSERA_SERVER"
TOKEN_ENV = "TESSERA_TOKEN"

# Most calls answer at once; a connect that takes 5 s is a dead server.
DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
# A synchronous render may take the server's whole limit (120 s by default) plus a queue.
RENDER_TIMEOUT = httpx.Timeout(300.0, connect=5.0)
# Longest silence accepted on an event stream before it is reopened (a tile may be slow,
# and a proxy may hold data back; reopening costs one request and repeats the status).
EVENTS_READ_TIMEOUT = 60.0
# Stream reopen attempts in a row without receiving an event before giving up.
MAX_RECONNECTS = 5

_UNSET: Any = object()
# Image routes negotiate the format from Accept when ?format= is absent: take the default.
_IMAGE_ACCEPT = {"Accept": "*/*"}


class _Deadline(Exception):
    """Internal: the caller's wait deadline passed while a stream was open."""


class _BaseClient:
    """What the sync and async clients share: configuration and (de)serialisation."""

    def __init__(
        self,
        base_url: str | None,
        *,
        token: str | None,
        timeout: float | httpx.Timeout | None,
        retry: Retry | int | None,
        headers: Mapping[str, str] | None,
    ) -> None:
        self.base_url = (base_url or os.environ.get(SERVER_ENV) or DEFAULT_SERVER).rstrip("/")
        self.token = token if token is not None else (os.environ.get(TOKEN_ENV) or None)
        if isinstance(retry, int):
            retry = Retry(total=retry)
        self.retry = retry if retry is not None else Retry(total=0)
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)
        self._headers = {
            "User-Agent": f"tessera-client/{__version__}",
            "Accept": "application/json",
        }
        if self.token:
            self._headers["Authorization"] = f"Bearer {self.token}"
        self._headers.update(headers or {})

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.base_url}>"

    # ---------------------------------------------------------------- requests

    @staticmethod
    def _job_path(job_id: str, suffix: str = "") -> str:
        if not job_id:
            raise ValueError("a job id is required")
        return f"/v1/jobs/{quote(str(job_id), safe='')}{suffix}"

    @staticmethod
    def _format_params(format: str | None) -> dict[str, str]:
        return {"format": format} if format else {}

    @staticmethod
    def _submit_body(
        scenes: SceneLike | Sequence[SceneLike],
        *,
        priority: int,
        name: str | None,
        format: str | None,
        client_token: str | None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
        frames: str | None = None,
        chunk: int | None = None,
    ) -> tuple[dict[str, Any], bool]:
        docs, single = scenes_json(scenes)
        if (frames is not None or chunk is not None) and not single:
            raise ValueError("frames (a sequence job) go with one animated scene, not a batch")
        if chunk is not None and frames is None:
            raise ValueError("chunk (frames per task) goes with frames")
        docs = [with_quality(d, quality, budget_ms) for d in docs]
        body: dict[str, Any] = {"scene": docs[0]} if single else {"scenes": docs}
        body["priority"] = int(priority)
        if format:
            body["format"] = format
        if name is not None:
            body["name"] = name
        if after is not None:  # dependencies (docs/api-contract.md, Jobs)
            body["after"] = (
                {str(k): list(v) for k, v in after.items()}
                if isinstance(after, Mapping)
                else list(after)
            )
            if after_any_outcome:
                body["after_any_outcome"] = True
        if notify is not None:  # a webhook (docs/api-contract.md, Webhooks)
            body["notify"] = dict(notify)
        if frames is not None:  # a sequence job (docs/api-contract.md, Sequence jobs)
            body["frames"] = str(frames)
            if chunk is not None:
                body["chunk"] = chunk
        # Always idempotent: a retried or repeated submit with this token is one job.
        body["client_token"] = client_token or uuid.uuid4().hex
        return body, single

    @staticmethod
    def _list_params(status: str | None, limit: int, offset: int) -> dict[str, Any]:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if status:
            params["status"] = status
        return params

    # ---------------------------------------------------------------- responses

    @staticmethod
    def _error(response: httpx.Response) -> APIError:
        """The exception for an error response (its body must have been read)."""
        body: Any = None
        code, message, errors = "", "", []
        try:
            body = response.json()
        except (ValueError, UnicodeDecodeError):
            message = response.text.strip()[:500]
        if isinstance(body, Mapping):
            err = body.get("error")
            if isinstance(err, Mapping):
                code = str(err.get("code") or "")
                message = str(err.get("message") or "")
                for item in err.get("errors") or []:
                    if isinstance(item, Mapping):
                        errors.append(
                            FieldError(str(item.get("path") or ""), str(item.get("message") or ""))
                        )
            elif "detail" in body:  # a bare FastAPI error: keep what it says
                message = (
                    json.dumps(body["detail"])
                    if not isinstance(body["detail"], str)
                    else body["detail"]
                )
        if not message:
            message = response.reason_phrase or f"HTTP {response.status_code}"
        cls = error_class(response.status_code, code)
        return cls(
            message,
            status_code=response.status_code,
            code=code,
            errors=errors,
            headers=dict(response.headers),
            body=body,
        )

    @staticmethod
    def _json(response: httpx.Response) -> Any:
        try:
            return response.json()
        except ValueError as e:
            raise TesseraClientError(
                f"{response.request.method} {response.request.url.path}: the server did not answer JSON"
            ) from e

    @staticmethod
    def _render_body(
        scene: SceneLike, quality: QualityLike | None, budget_ms: BudgetLike | None
    ) -> dict[str, Any]:
        return with_quality(scene_json(scene), quality, budget_ms)

    def _parse_event(self, sse: ServerSentEvent, bind: Any) -> JobEvent | None:
        if sse.event not in ("status", "tile", "pass", "done"):
            return None  # a newer server's event (or a keep-alive "message"): not ours
        try:
            data = json.loads(sse.data)
        except ValueError as e:
            raise TesseraClientError(
                f"bad {sse.event} event from the server: {sse.data[:200]!r}"
            ) from e
        if sse.event == "tile":
            return TileEvent.from_json(data)
        if sse.event == "pass":
            return PassEvent.from_json(data)
        job = bind(data)
        return StatusEvent(job) if sse.event == "status" else DoneEvent(job)

    @staticmethod
    def _remaining(deadline: float | None) -> float | None:
        return None if deadline is None else deadline - time.monotonic()

    def _stream_timeout(self, deadline: float | None) -> httpx.Timeout:
        read = EVENTS_READ_TIMEOUT
        remaining = self._remaining(deadline)
        if remaining is not None:
            if remaining <= 0:
                raise _Deadline
            read = min(read, remaining)
        return httpx.Timeout(self.timeout.connect, connect=self.timeout.connect, read=read)


def _transport_error(e: httpx.HTTPError, what: str) -> TransportError:
    if isinstance(e, httpx.TimeoutException):
        return RequestTimeout(f"{what}: timed out ({type(e).__name__})")
    return TransportError(f"{what}: {e or type(e).__name__}")


def _can_retry_transport(e: httpx.HTTPError, method: str) -> bool:
    """Nothing reached the server (connect failed), or the request was a safe GET."""
    if isinstance(e, httpx.ConnectError | httpx.ConnectTimeout | httpx.PoolTimeout):
        return True
    return method == "GET" and isinstance(e, httpx.TransportError)


class Client(_BaseClient):
    """A synchronous client of one Tessera server.

    ``base_url`` defaults to ``$TESSERA_SERVER`` (else ``http://127.0.0.1:8000``) and
    ``token`` to ``$TESSERA_TOKEN``. ``retry`` (a :class:`Retry` or a count; 0 turns it off)
    governs 429/503 and connection failures; ``timeout`` applies to each request (renders use
    ``render_timeout``); ``transport`` replaces httpx's (an ``httpx.MockTransport`` in tests).
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
        render_timeout: float | httpx.Timeout | None = RENDER_TIMEOUT,
        retry: Retry | int | None = Retry(),  # noqa: B008 - frozen, shared safely
        headers: Mapping[str, str] | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, token=token, timeout=timeout, retry=retry, headers=headers)
        self.render_timeout = render_timeout
        self._http = httpx.Client(
            base_url=self.base_url, headers=self._headers, timeout=self.timeout, transport=transport
        )

    # ---------------------------------------------------------------- lifecycle

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- transport

    def _send(
        self,
        method: str,
        path: str,
        *,
        stream: bool = False,
        timeout: Any = _UNSET,
        retry_transport: bool = True,
        **kwargs: Any,
    ) -> httpx.Response:
        """One request with retries; raises :class:`APIError` for 4xx/5xx."""
        request = self._http.build_request(
            method, path, timeout=self.timeout if timeout is _UNSET else timeout, **kwargs
        )
        attempt = 0
        while True:
            try:
                response = self._http.send(request, stream=stream)
            except httpx.HTTPError as e:
                retryable = retry_transport and _can_retry_transport(e, method)
                delay = self.retry.delay(attempt, connect=True) if retryable else None
                if delay is None:
                    raise _transport_error(e, f"{method} {self.base_url}{path}") from e
                log.info("%s %s failed (%s); retrying in %.1f s", method, path, e, delay)
                time.sleep(delay)
                attempt += 1
                continue
            if response.status_code < 400:
                return response
            if stream:
                response.read()
                response.close()
            if response.status_code in self.retry.statuses:
                delay = self.retry.delay(attempt, response.headers.get("retry-after"))
                if delay is not None:
                    log.info(
                        "%s %s answered %d; retrying in %.1f s",
                        method,
                        path,
                        response.status_code,
                        delay,
                    )
                    time.sleep(delay)
                    attempt += 1
                    continue
            raise self._error(response)

    # ---------------------------------------------------------------- render

    def render(
        self,
        scene: SceneLike,
        *,
        format: str = "png",
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> bytes:
        """Render synchronously; the encoded image (``POST /v1/render``).

        ``quality`` (``"flip=0.01"``, ``("psnr", 40)``, ``{"metric": .., "target": ..}``)
        and ``budget_ms`` (milliseconds, or ``"200ms"`` / ``"1.5s"``) set the scene's
        ``image.quality`` / ``image.budget_ms``: the server refines progressively until
        the estimated error meets the target or the budget is spent.
        """
        return self.render_result(
            scene, format=format, quality=quality, budget_ms=budget_ms, timeout=timeout
        ).data

    def render_result(
        self,
        scene: SceneLike,
        *,
        format: str = "png",
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> RenderResult:
        """Render synchronously; the image with the statistics of the response headers
        (with ``quality``/``budget_ms``: passes, samples used, the estimate, why it stopped)."""
        response = self._send(
            "POST",
            "/v1/render",
            json=self._render_body(scene, quality, budget_ms),
            params=self._format_params(format),
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout if timeout is _UNSET else timeout,
        )
        return RenderResult.from_response(response.content, format, response.headers)

    def render_array(
        self,
        scene: SceneLike,
        *,
        format: str = "exr",
        dtype: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> np.ndarray:
        """Render and decode with OpenImageIO: (height, width, channels).

        The default EXR keeps linear float radiance; ``format="png"`` gives uint8 sRGB.
        """
        from ._image import decode_image

        data = self.render(
            scene, format=format, quality=quality, budget_ms=budget_ms, timeout=timeout
        )
        return decode_image(data, format, dtype=dtype)

    def render_passes(
        self, scene: SceneLike, *, format: str = "exr32", timeout: Any = _UNSET
    ) -> dict[str, np.ndarray]:
        """Render a scene with ``image.passes`` and decode every pass by name (float32):
        ``{"color": (h, w, 3), "depth": (h, w), "normal": (h, w, 3), ...}``."""
        from ._image import decode_passes

        return decode_passes(self.render(scene, format=format, timeout=timeout), format)

    # ---------------------------------------------------------------- jobs

    @overload
    def submit(
        self,
        scenes: SceneLike,
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
        frames: str | None = None,
        chunk: int | None = None,
    ) -> Job: ...

    @overload
    def submit(
        self,
        scenes: Sequence[SceneLike],
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
    ) -> list[Job]: ...

    def submit(
        self,
        scenes: SceneLike | Sequence[SceneLike],
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        upload_assets: bool = False,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
        frames: str | None = None,
        chunk: int | None = None,
    ) -> Job | list[Job]:
        """Queue one scene (-> :class:`Job`) or a list of scenes as a batch (-> ``list[Job]``).

        Higher ``priority`` runs first. ``client_token`` makes the submit idempotent (one is
        generated when not given, so the client's own retries never duplicate a job).
        ``quality`` / ``budget_ms`` (as for :meth:`render`) apply to every scene: the job
        renders progressively, one ``pass`` event per pass (:class:`PassEvent`).
        ``upload_assets``: the .glb/.obj/.ply mesh files a scene names, relative to its
        file's folder (the current folder for a scene given as data), are uploaded first
        where the server lacks them and the scene names them as assets
        (:meth:`upload_asset`). ``after``: job ids every job waits for (or, for a batch,
        ``{"2": [0, "j_..."]}``: one scene's own list, integers naming other scenes of the
        batch), ``after_any_outcome`` to start even when they failed; ``notify``:
        ``{"url": ..., "events": [...]}``, a signed webhook (docs/api-contract.md).
        ``frames`` (one animated scene only): ``"1-240"``, ``"1-240x2"``, ``"1,5,10-20"``:
        ONE sequence job rendering those frames, ``chunk`` frames per task (the server's
        default when None); each frame's image by :meth:`frame_image` / ``Job.frame_image``.
        """
        if upload_assets:
            scenes = self._with_assets(scenes)
        body, single = self._submit_body(
            scenes,
            priority=priority,
            name=name,
            format=format,
            client_token=client_token,
            quality=quality,
            budget_ms=budget_ms,
            after=after,
            after_any_outcome=after_any_outcome,
            notify=notify,
            frames=frames,
            chunk=chunk,
        )
        data = self._json(self._send("POST", "/v1/jobs", json=body))
        jobs = [Job._bind(j, self) for j in data.get("jobs", [])]
        return jobs[0] if single else jobs

    # ---------------------------------------------------------------- assets

    def has_asset(self, sha256: str) -> bool:
        """Whether the server holds this asset for this token (``HEAD /v1/assets/{sha256}``)."""
        r = self._http.head(f"/v1/assets/{quote(sha256)}", timeout=self.timeout)
        if r.status_code == 404:
            return False
        if r.status_code >= 400:
            raise self._error(r)
        return True

    def upload_asset(self, path: str | os.PathLike) -> str:
        """Upload a mesh file (.glb, .obj, .ply) unless the server has it already; its
        asset name ``asset:sha256:<hex>``, for a scene's ``file``."""
        digest = file_digest(path)
        if not self.has_asset(digest):
            with open(path, "rb") as f:
                data = f.read()
            self._json(self._send("PUT", f"/v1/assets/{digest}", content=data))
        return PREFIX + digest

    def _with_assets(self, scenes: SceneLike | Sequence[SceneLike]) -> Any:
        """The scenes as dicts, their local mesh files uploaded and named as assets."""
        single = is_single_scene(scenes)
        items = [scenes] if single else list(scenes)  # type: ignore[arg-type]
        out = []
        for item in items:
            is_path = isinstance(item, str | os.PathLike) and not (
                isinstance(item, str) and item.lstrip().startswith("{")
            )
            base = Path(item).resolve().parent if is_path else Path.cwd()  # type: ignore[arg-type]
            out.append(with_assets(scene_json(item), base, self.upload_asset))
        return out[0] if single else out

    def get_job(self, job_id: str) -> Job:
        """The job's current state (``GET /v1/jobs/{id}``)."""
        return Job._bind(self._json(self._send("GET", self._job_path(job_id))), self)

    def list_jobs(self, *, status: str | None = None, limit: int = 50, offset: int = 0) -> JobPage:
        """One page of jobs, newest first, optionally of one status."""
        data = self._json(
            self._send("GET", "/v1/jobs", params=self._list_params(status, limit, offset))
        )
        return JobPage(
            jobs=[Job._bind(j, self) for j in data.get("jobs", [])],
            total=int(data.get("total", 0)),
            limit=int(data.get("limit", limit)),
            offset=int(data.get("offset", offset)),
        )

    def iter_jobs(self, *, status: str | None = None, page_size: int = 100) -> Iterator[Job]:
        """Every job (of one status), page by page."""
        offset = 0
        while True:
            page = self.list_jobs(status=status, limit=page_size, offset=offset)
            yield from page.jobs
            offset += len(page.jobs)
            if not page.jobs or offset >= page.total:
                return

    def cancel_job(self, job_id: str) -> Job:
        """Cancel a queued or running job (``DELETE``); :class:`Conflict` if it finished."""
        return Job._bind(self._json(self._send("DELETE", self._job_path(job_id))), self)

    def job_image(self, job_id: str, *, partial: bool = False, format: str | None = None) -> bytes:
        """The job's image; ``partial=True`` returns the tiles finished so far."""
        params = self._format_params(format)
        if partial:
            params["partial"] = "1"
        response = self._send(
            "GET",
            self._job_path(job_id, "/image"),
            params=params,
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout,
        )
        return response.content

    def frame_image(self, job_id: str, frame: int, *, format: str | None = None) -> bytes:
        """One frame's image of a sequence job (``GET /v1/jobs/{id}/frames/{n}/image``):
        :class:`Conflict` while the frame is not rendered yet, :class:`NotFound` for a frame
        not in the job's frame list."""
        response = self._send(
            "GET",
            self._job_path(job_id, f"/frames/{int(frame)}/image"),
            params=self._format_params(format),
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout,
        )
        return response.content

    def job_events(self, job_id: str, *, timeout: float | None = None) -> Iterator[JobEvent]:
        """The job's events (``status``, ``tile``..., ``done``) as they happen.

        The iterator ends after the ``done`` event. A dropped or silent stream is reopened
        (the server then repeats the status); if the job finished meanwhile, a ``done``
        event is made from its state. ``timeout`` (seconds, for the whole iteration)
        raises :class:`WaitTimeout`.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        last: JobInfo | None = None
        with closing(self._events(job_id, deadline=deadline)) as events:
            try:
                for event in events:
                    if isinstance(event, StatusEvent | DoneEvent):
                        last = event.job
                    yield event
            except _Deadline:
                raise WaitTimeout(last or self.get_job(job_id), timeout or 0.0) from None

    def _events(self, job_id: str, *, deadline: float | None) -> Iterator[JobEvent]:
        path = self._job_path(job_id, "/events")
        what = f"GET {self.base_url}{path}"
        failures = 0
        last_id: str | None = None
        while True:
            headers = {"Accept": "text/event-stream", "Cache-Control": "no-cache"}
            if last_id:
                headers["Last-Event-ID"] = last_id
            try:
                response = self._send(
                    "GET",
                    path,
                    stream=True,
                    headers=headers,
                    timeout=self._stream_timeout(deadline),
                    retry_transport=False,  # this loop reopens the stream itself
                )
                try:
                    decoder = SSEDecoder()
                    for chunk in response.iter_bytes():
                        for sse in decoder.feed(chunk):
                            last_id = sse.id or last_id
                            event = self._parse_event(sse, lambda d: Job._bind(d, self))
                            if event is None:
                                continue
                            failures = 0
                            yield event
                            if isinstance(event, DoneEvent):
                                return
                        if deadline is not None and time.monotonic() >= deadline:
                            raise _Deadline
                finally:
                    response.close()
            except (httpx.HTTPError, TransportError) as e:
                if deadline is not None and time.monotonic() >= deadline:
                    raise _Deadline from None
                failures += 1
                if failures > MAX_RECONNECTS:
                    if isinstance(e, TransportError):
                        raise
                    raise _transport_error(e, what) from e
            # The stream ended (or broke) before "done": has the job finished meanwhile?
            job = self.get_job(job_id)
            if job.finished:
                yield DoneEvent(job)
                return
            if deadline is not None and time.monotonic() >= deadline:
                raise _Deadline
            time.sleep(min(2.0, 0.1 * 2**failures))

    def wait_job(self, job_id: str, *, timeout: float | None = None) -> Job:
        """Block until the job finishes; its final state. ``timeout``: :class:`WaitTimeout`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last: JobInfo | None = None
        try:
            with closing(self._events(job_id, deadline=deadline)) as events:
                for event in events:
                    if isinstance(event, StatusEvent | DoneEvent):
                        last = event.job
                    if isinstance(event, DoneEvent):
                        return event.job  # type: ignore[return-value]
        except _Deadline:
            pass
        if last is None or not last.finished:
            last = self.get_job(job_id)
        if last.finished:
            return last  # type: ignore[return-value]
        raise WaitTimeout(last, timeout or 0.0)  # type: ignore[arg-type]

    # ---------------------------------------------------------------- other

    def devices(self) -> list[Device]:
        """The server's OpenCL devices and their counters."""
        data = self._json(self._send("GET", "/v1/devices"))
        return [Device.from_json(d) for d in data.get("devices", [])]

    def examples(self) -> list[str]:
        """Names of the example scenes shipped with the server."""
        return list(self._json(self._send("GET", "/v1/examples")).get("examples", []))

    def example(self, name: str) -> dict[str, Any]:
        """One example scene as a dict (ready to edit and submit)."""
        return self._json(self._send("GET", f"/v1/examples/{quote(name, safe='')}"))

    def health(self) -> bool:
        """True when ``/healthz`` answers 200 (no retries, no token needed)."""
        try:
            return self._http.get("/healthz", timeout=self.timeout).status_code == 200
        except httpx.HTTPError:
            return False


class AsyncClient(_BaseClient):
    """The asynchronous twin of :class:`Client` (same arguments, awaitable methods)."""

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
        render_timeout: float | httpx.Timeout | None = RENDER_TIMEOUT,
        retry: Retry | int | None = Retry(),  # noqa: B008 - frozen, shared safely
        headers: Mapping[str, str] | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        super().__init__(base_url, token=token, timeout=timeout, retry=retry, headers=headers)
        self.render_timeout = render_timeout
        self._http = httpx.AsyncClient(
            base_url=self.base_url, headers=self._headers, timeout=self.timeout, transport=transport
        )

    async def aclose(self) -> None:
        """Close the connection pool."""
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def _send(
        self,
        method: str,
        path: str,
        *,
        stream: bool = False,
        timeout: Any = _UNSET,
        retry_transport: bool = True,
        **kwargs: Any,
    ) -> httpx.Response:
        request = self._http.build_request(
            method, path, timeout=self.timeout if timeout is _UNSET else timeout, **kwargs
        )
        attempt = 0
        while True:
            try:
                response = await self._http.send(request, stream=stream)
            except httpx.HTTPError as e:
                retryable = retry_transport and _can_retry_transport(e, method)
                delay = self.retry.delay(attempt, connect=True) if retryable else None
                if delay is None:
                    raise _transport_error(e, f"{method} {self.base_url}{path}") from e
                log.info("%s %s failed (%s); retrying in %.1f s", method, path, e, delay)
                await asyncio.sleep(delay)
                attempt += 1
                continue
            if response.status_code < 400:
                return response
            if stream:
                await response.aread()
                await response.aclose()
            if response.status_code in self.retry.statuses:
                delay = self.retry.delay(attempt, response.headers.get("retry-after"))
                if delay is not None:
                    log.info(
                        "%s %s answered %d; retrying in %.1f s",
                        method,
                        path,
                        response.status_code,
                        delay,
                    )
                    await asyncio.sleep(delay)
                    attempt += 1
                    continue
            raise self._error(response)

    async def render(
        self,
        scene: SceneLike,
        *,
        format: str = "png",
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> bytes:
        """Render synchronously; the encoded image (see :meth:`Client.render`)."""
        result = await self.render_result(
            scene, format=format, quality=quality, budget_ms=budget_ms, timeout=timeout
        )
        return result.data

    async def render_result(
        self,
        scene: SceneLike,
        *,
        format: str = "png",
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> RenderResult:
        """Render synchronously; the image with the statistics of the response headers."""
        response = await self._send(
            "POST",
            "/v1/render",
            json=self._render_body(scene, quality, budget_ms),
            params=self._format_params(format),
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout if timeout is _UNSET else timeout,
        )
        return RenderResult.from_response(response.content, format, response.headers)

    async def render_array(
        self,
        scene: SceneLike,
        *,
        format: str = "exr",
        dtype: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        timeout: Any = _UNSET,
    ) -> np.ndarray:
        """Render and decode with OpenImageIO: (height, width, channels)."""
        from ._image import decode_image

        data = await self.render(
            scene, format=format, quality=quality, budget_ms=budget_ms, timeout=timeout
        )
        return decode_image(data, format, dtype=dtype)

    async def render_passes(
        self, scene: SceneLike, *, format: str = "exr32", timeout: Any = _UNSET
    ) -> dict[str, np.ndarray]:
        """Render a scene with ``image.passes`` and decode every pass by name (float32)."""
        from ._image import decode_passes

        return decode_passes(await self.render(scene, format=format, timeout=timeout), format)

    @overload
    async def submit(
        self,
        scenes: SceneLike,
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
        frames: str | None = None,
        chunk: int | None = None,
    ) -> AsyncJob: ...

    @overload
    async def submit(
        self,
        scenes: Sequence[SceneLike],
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
    ) -> list[AsyncJob]: ...

    async def submit(
        self,
        scenes: SceneLike | Sequence[SceneLike],
        *,
        priority: int = 0,
        name: str | None = None,
        format: str | None = None,
        client_token: str | None = None,
        quality: QualityLike | None = None,
        budget_ms: BudgetLike | None = None,
        after: Sequence[str] | Mapping[str, Sequence[str | int]] | None = None,
        after_any_outcome: bool = False,
        notify: Mapping[str, Any] | None = None,
        frames: str | None = None,
        chunk: int | None = None,
    ) -> AsyncJob | list[AsyncJob]:
        """Queue one scene or a batch; see :meth:`Client.submit`."""
        body, single = self._submit_body(
            scenes,
            priority=priority,
            name=name,
            format=format,
            client_token=client_token,
            quality=quality,
            budget_ms=budget_ms,
            after=after,
            after_any_outcome=after_any_outcome,
            notify=notify,
            frames=frames,
            chunk=chunk,
        )
        data = self._json(await self._send("POST", "/v1/jobs", json=body))
        jobs = [AsyncJob._bind(j, self) for j in data.get("jobs", [])]
        return jobs[0] if single else jobs

    async def get_job(self, job_id: str) -> AsyncJob:
        """The job's current state."""
        return AsyncJob._bind(self._json(await self._send("GET", self._job_path(job_id))), self)

    async def list_jobs(
        self, *, status: str | None = None, limit: int = 50, offset: int = 0
    ) -> JobPage:
        """One page of jobs, optionally of one status."""
        data = self._json(
            await self._send("GET", "/v1/jobs", params=self._list_params(status, limit, offset))
        )
        return JobPage(
            jobs=[AsyncJob._bind(j, self) for j in data.get("jobs", [])],
            total=int(data.get("total", 0)),
            limit=int(data.get("limit", limit)),
            offset=int(data.get("offset", offset)),
        )

    async def iter_jobs(
        self, *, status: str | None = None, page_size: int = 100
    ) -> AsyncIterator[AsyncJob]:
        """Every job (of one status), page by page."""
        offset = 0
        while True:
            page = await self.list_jobs(status=status, limit=page_size, offset=offset)
            for job in page.jobs:
                yield job
            offset += len(page.jobs)
            if not page.jobs or offset >= page.total:
                return

    async def cancel_job(self, job_id: str) -> AsyncJob:
        """Cancel a queued or running job; :class:`Conflict` if it finished."""
        return AsyncJob._bind(self._json(await self._send("DELETE", self._job_path(job_id))), self)

    async def job_image(
        self, job_id: str, *, partial: bool = False, format: str | None = None
    ) -> bytes:
        """The job's image; ``partial=True`` returns the tiles finished so far."""
        params = self._format_params(format)
        if partial:
            params["partial"] = "1"
        response = await self._send(
            "GET",
            self._job_path(job_id, "/image"),
            params=params,
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout,
        )
        return response.content

    async def frame_image(self, job_id: str, frame: int, *, format: str | None = None) -> bytes:
        """One frame's image of a sequence job; see :meth:`Client.frame_image`."""
        response = await self._send(
            "GET",
            self._job_path(job_id, f"/frames/{int(frame)}/image"),
            params=self._format_params(format),
            headers=_IMAGE_ACCEPT,
            timeout=self.render_timeout,
        )
        return response.content

    async def job_events(
        self, job_id: str, *, timeout: float | None = None
    ) -> AsyncIterator[JobEvent]:
        """The job's events as they happen; see :meth:`Client.job_events`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last: JobInfo | None = None
        events = self._events(job_id, deadline=deadline)
        try:
            async for event in events:
                if isinstance(event, StatusEvent | DoneEvent):
                    last = event.job
                yield event
        except _Deadline:
            raise WaitTimeout(last or await self.get_job(job_id), timeout or 0.0) from None
        finally:
            await events.aclose()  # type: ignore[attr-defined]

    async def _events(self, job_id: str, *, deadline: float | None) -> AsyncIterator[JobEvent]:
        path = self._job_path(job_id, "/events")
        what = f"GET {self.base_url}{path}"
        failures = 0
        last_id: str | None = None
        while True:
            headers = {"Accept": "text/event-stream", "Cache-Control": "no-cache"}
            if last_id:
                headers["Last-Event-ID"] = last_id
            try:
                response = await self._send(
                    "GET",
                    path,
                    stream=True,
                    headers=headers,
                    timeout=self._stream_timeout(deadline),
                    retry_transport=False,  # this loop reopens the stream itself
                )
                try:
                    decoder = SSEDecoder()
                    async for chunk in response.aiter_bytes():
                        for sse in decoder.feed(chunk):
                            last_id = sse.id or last_id
                            event = self._parse_event(sse, lambda d: AsyncJob._bind(d, self))
                            if event is None:
                                continue
                            failures = 0
                            yield event
                            if isinstance(event, DoneEvent):
                                return
                        if deadline is not None and time.monotonic() >= deadline:
                            raise _Deadline
                finally:
                    await response.aclose()
            except (httpx.HTTPError, TransportError) as e:
                if deadline is not None and time.monotonic() >= deadline:
                    raise _Deadline from None
                failures += 1
                if failures > MAX_RECONNECTS:
                    if isinstance(e, TransportError):
                        raise
                    raise _transport_error(e, what) from e
            job = await self.get_job(job_id)
            if job.finished:
                yield DoneEvent(job)
                return
            if deadline is not None and time.monotonic() >= deadline:
                raise _Deadline
            await asyncio.sleep(min(2.0, 0.1 * 2**failures))

    async def wait_job(self, job_id: str, *, timeout: float | None = None) -> AsyncJob:
        """Wait until the job finishes; its final state. ``timeout``: :class:`WaitTimeout`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last: JobInfo | None = None
        events = self._events(job_id, deadline=deadline)
        try:
            async for event in events:
                if isinstance(event, StatusEvent | DoneEvent):
                    last = event.job
                if isinstance(event, DoneEvent):
                    return event.job  # type: ignore[return-value]
        except _Deadline:
            pass
        finally:
            await events.aclose()  # type: ignore[attr-defined]
        if last is None or not last.finished:
            last = await self.get_job(job_id)
        if last.finished:
            return last  # type: ignore[return-value]
        raise WaitTimeout(last, timeout or 0.0)  # type: ignore[arg-type]

    async def devices(self) -> list[Device]:
        """The server's OpenCL devices and their counters."""
        data = self._json(await self._send("GET", "/v1/devices"))
        return [Device.from_json(d) for d in data.get("devices", [])]

    async def examples(self) -> list[str]:
        """Names of the example scenes shipped with the server."""
        return list(self._json(await self._send("GET", "/v1/examples")).get("examples", []))

    async def example(self, name: str) -> dict[str, Any]:
        """One example scene as a dict."""
        return self._json(await self._send("GET", f"/v1/examples/{quote(name, safe='')}"))

    async def health(self) -> bool:
        """True when ``/healthz`` answers 200."""
        try:
            return (await self._http.get("/healthz", timeout=self.timeout)).status_code == 200
        except httpx.HTTPError:
            return False

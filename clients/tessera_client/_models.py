"""Typed results: jobs, progress, render statistics, devices and progress events.

Each is a dataclass built from the contract's JSON (``docs/api-contract.md``). Unknown
fields are kept in ``raw`` (the contract may add fields, never rename them), and a
missing optional field takes its documented default, so an older or newer server parses.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator, Mapping
from dataclasses import dataclass, field, fields
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import numpy as np

    from ._client import AsyncClient, Client

JobStatus = Literal["waiting", "queued", "running", "done", "failed", "canceled"]
TERMINAL_STATUSES: frozenset[str] = frozenset({"done", "failed", "canceled"})


def _parse_time(value: Any) -> datetime | None:
    """ISO-8601 (with ``Z`` or an offset) -> aware datetime; None stays None."""
    if not value:
        return None
    text = str(value)
    if text.endswith(("Z", "z")):
        text = text[:-1] + "+00:00"  # fromisoformat() before 3.11 does not take "Z"
    try:
        return datetime.fromisoformat(text)
    except ValueError:
        return None


def _known(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    names = {f.name for f in fields(cls)}
    return {k: v for k, v in data.items() if k in names}


@dataclass(frozen=True)
class Progress:
    """Tiles finished out of the tiles of the image (0/0 before the job starts)."""

    tiles_done: int = 0
    tiles_total: int = 0

    @property
    def fraction(self) -> float:
        """0.0 .. 1.0 (0.0 while the total is unknown)."""
        return self.tiles_done / self.tiles_total if self.tiles_total else 0.0


@dataclass(frozen=True)
class RenderStats:
    """What a render cost and what it compiled in (the service's ``RenderStats.as_dict()``)."""

    width: int = 0
    height: int = 0
    samples: int = 0
    render_seconds: float = 0.0
    compile_seconds: float = 0.0
    total_seconds: float = 0.0
    rays: int = 0
    rays_per_second: float = 0.0
    tiles: int = 0
    compile_cache: str = ""
    features: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    devices: list[str] = field(default_factory=list)
    tiles_per_device: dict[str, int] = field(default_factory=dict)
    refined_pixels: int = 0
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RenderStats:
        """Build from the JSON object."""
        return cls(**_known(cls, data), raw=dict(data))


@dataclass(eq=False)
class JobInfo:
    """The state of a job as the server last reported it (``GET /v1/jobs/{id}``)."""

    id: str
    status: JobStatus
    name: str | None = None
    batch: str | None = None
    index: int = 0
    priority: int = 0
    format: str = "png"
    created_at: datetime | None = None
    started_at: datetime | None = None
    finished_at: datetime | None = None
    progress: Progress = field(default_factory=Progress)
    error: str | None = None
    stats: RenderStats | None = None
    width: int = 0
    height: int = 0
    links: dict[str, str] = field(default_factory=dict)
    frames: list[int] | None = None  # a sequence job: its frames, in render order
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @staticmethod
    def _fields_from_json(data: Mapping[str, Any]) -> dict[str, Any]:
        progress = data.get("progress") or {}
        stats = data.get("stats")
        error = data.get("error")
        if isinstance(error, Mapping):  # tolerate {"code": .., "message": ..}
            error = error.get("message") or error.get("code") or str(error)
        return {
            "id": str(data["id"]),
            "status": data.get("status", "queued"),
            "name": data.get("name"),
            "batch": data.get("batch"),
            "index": int(data.get("index") or 0),
            "priority": int(data.get("priority") or 0),
            "format": data.get("format") or "png",
            "created_at": _parse_time(data.get("created_at")),
            "started_at": _parse_time(data.get("started_at")),
            "finished_at": _parse_time(data.get("finished_at")),
            "progress": Progress(
                int(progress.get("tiles_done") or 0), int(progress.get("tiles_total") or 0)
            ),
            "error": None if error is None else str(error),
            "stats": RenderStats.from_json(stats) if isinstance(stats, Mapping) else None,
            "width": int(data.get("width") or 0),
            "height": int(data.get("height") or 0),
            "links": dict(data.get("links") or {}),
            "frames": (
                [int(f) for f in data["frames"].get("list") or []]
                if isinstance(data.get("frames"), Mapping)
                else None
            ),
            "raw": dict(data),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> JobInfo:
        """Build from the contract's Job object."""
        return cls(**cls._fields_from_json(data))

    @property
    def finished(self) -> bool:
        """True once the job is done, failed or canceled."""
        return self.status in TERMINAL_STATUSES

    @property
    def ok(self) -> bool:
        """True when the job is done and has an image."""
        return self.status == "done"

    def raise_for_status(self) -> None:
        """Raise :class:`JobFailed` / :class:`JobCanceled` for a job that ended without an image."""
        from ._exceptions import JobCanceled, JobFailed

        if self.status == "failed":
            raise JobFailed(self)  # type: ignore[arg-type]
        if self.status == "canceled":
            raise JobCanceled(self)  # type: ignore[arg-type]

    def _update(self, other: JobInfo) -> None:
        for f in fields(JobInfo):
            setattr(self, f.name, getattr(other, f.name))

    def __repr__(self) -> str:
        p = self.progress
        return f"<{type(self).__name__} {self.id} {self.status} {p.tiles_done}/{p.tiles_total}>"


@dataclass(eq=False, repr=False)
class Job(JobInfo):
    """A job bound to a :class:`Client`: ``wait()``, ``events()``, ``image()``, ``cancel()``.

    The methods that learn a newer state (``refresh``, ``wait``, ``cancel``) update this
    object in place and return it.
    """

    _client: Client | None = field(default=None, repr=False, compare=False)

    @classmethod
    def _bind(cls, data: Mapping[str, Any], client: Client) -> Job:
        return cls(**cls._fields_from_json(data), _client=client)

    def _c(self) -> Client:
        if self._client is None:
            raise RuntimeError("this Job is not bound to a Client")
        return self._client

    def refresh(self) -> Job:
        """Fetch the current state."""
        self._update(self._c().get_job(self.id))
        return self

    def wait(self, timeout: float | None = None, *, raise_on_failure: bool = False) -> Job:
        """Block until the job finishes (following its event stream); return it.

        ``timeout`` (seconds) raises :class:`WaitTimeout`; ``raise_on_failure`` raises
        :class:`JobFailed`/:class:`JobCanceled` for a job that ended without an image.
        """
        self._update(self._c().wait_job(self.id, timeout=timeout))
        if raise_on_failure:
            self.raise_for_status()
        return self

    def events(self, *, timeout: float | None = None) -> Iterator[JobEvent]:
        """Iterate the job's progress events until its ``done`` event (SSE).

        This job follows the ``status``/``done`` events; ``timeout`` raises
        :class:`WaitTimeout`.
        """
        for event in self._c().job_events(self.id, timeout=timeout):
            if isinstance(event, DoneEvent | StatusEvent):
                self._update(event.job)
            yield event

    def image(self, *, partial: bool = False, format: str | None = None) -> bytes:
        """The encoded image (``partial=True``: the tiles finished so far)."""
        return self._c().job_image(self.id, partial=partial, format=format)

    def image_array(self, *, partial: bool = False, format: str = "exr") -> np.ndarray:
        """The image decoded with OpenImageIO: (height, width, channels)."""
        from ._image import decode_image

        return decode_image(self.image(partial=partial, format=format), format)

    def save(self, path: str | Path, *, format: str | None = None) -> Path:
        """Write the finished image to ``path``; the format defaults to the job's."""
        out = Path(path)
        out.write_bytes(self.image(format=format))
        return out

    def frame_image(self, frame: int, *, format: str | None = None) -> bytes:
        """A sequence job's frame, encoded (:class:`Conflict` while not rendered yet)."""
        return self._c().frame_image(self.id, frame, format=format)

    def save_frame(self, frame: int, path: str | Path, *, format: str | None = None) -> Path:
        """Write a rendered frame of a sequence job to ``path``."""
        out = Path(path)
        out.write_bytes(self.frame_image(frame, format=format))
        return out

    def cancel(self) -> Job:
        """Cancel the job (409 :class:`Conflict` if it already finished)."""
        self._update(self._c().cancel_job(self.id))
        return self


@dataclass(eq=False, repr=False)
class AsyncJob(JobInfo):
    """A job bound to an :class:`AsyncClient`; the same methods as :class:`Job`, awaitable."""

    _client: AsyncClient | None = field(default=None, repr=False, compare=False)

    @classmethod
    def _bind(cls, data: Mapping[str, Any], client: AsyncClient) -> AsyncJob:
        return cls(**cls._fields_from_json(data), _client=client)

    def _c(self) -> AsyncClient:
        if self._client is None:
            raise RuntimeError("this AsyncJob is not bound to an AsyncClient")
        return self._client

    async def refresh(self) -> AsyncJob:
        """Fetch the current state."""
        self._update(await self._c().get_job(self.id))
        return self

    async def wait(
        self, timeout: float | None = None, *, raise_on_failure: bool = False
    ) -> AsyncJob:
        """Wait until the job finishes; see :meth:`Job.wait`."""
        self._update(await self._c().wait_job(self.id, timeout=timeout))
        if raise_on_failure:
            self.raise_for_status()
        return self

    async def events(self, *, timeout: float | None = None) -> AsyncIterator[JobEvent]:
        """Iterate the job's progress events until its ``done`` event (SSE)."""
        async for event in self._c().job_events(self.id, timeout=timeout):
            if isinstance(event, DoneEvent | StatusEvent):
                self._update(event.job)
            yield event

    async def image(self, *, partial: bool = False, format: str | None = None) -> bytes:
        """The encoded image (``partial=True``: the tiles finished so far)."""
        return await self._c().job_image(self.id, partial=partial, format=format)

    async def image_array(self, *, partial: bool = False, format: str = "exr") -> np.ndarray:
        """The image decoded with OpenImageIO: (height, width, channels)."""
        from ._image import decode_image

        return decode_image(await self.image(partial=partial, format=format), format)

    async def save(self, path: str | Path, *, format: str | None = None) -> Path:
        """Write the finished image to ``path``; the format defaults to the job's."""
        out = Path(path)
        out.write_bytes(await self.image(format=format))
        return out

    async def frame_image(self, frame: int, *, format: str | None = None) -> bytes:
        """A sequence job's frame, encoded; see :meth:`Job.frame_image`."""
        return await self._c().frame_image(self.id, frame, format=format)

    async def save_frame(self, frame: int, path: str | Path, *, format: str | None = None) -> Path:
        """Write a rendered frame of a sequence job to ``path``."""
        out = Path(path)
        out.write_bytes(await self.frame_image(frame, format=format))
        return out

    async def cancel(self) -> AsyncJob:
        """Cancel the job (409 :class:`Conflict` if it already finished)."""
        self._update(await self._c().cancel_job(self.id))
        return self


@dataclass(frozen=True)
class JobPage:
    """One page of ``GET /v1/jobs``."""

    jobs: list[Any]  # list[Job] from Client, list[AsyncJob] from AsyncClient
    total: int
    limit: int
    offset: int


@dataclass(frozen=True)
class Device:
    """An OpenCL device of the server and what it has done so far."""

    id: int
    name: str
    type: str = ""
    platform: str = ""
    healthy: bool = True
    error: str | None = None
    tiles: int = 0
    busy_seconds: float = 0.0
    rays: int = 0
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Device:
        """Build from one entry of ``GET /v1/devices``."""
        return cls(**_known(cls, data), raw=dict(data))


@dataclass(frozen=True)
class RenderResult:
    """A synchronous render: the encoded image and what the response headers said."""

    data: bytes
    format: str
    content_type: str
    render_seconds: float | None = None
    rays_per_second: float | None = None
    rays: int | None = None
    samples: int | None = None
    features: list[str] = field(default_factory=list)
    features_skipped: list[str] = field(default_factory=list)
    compile_cache: str | None = None
    cache_hit: bool | None = None
    scene_hash: str | None = None
    total_seconds: float | None = None
    devices: list[str] = field(default_factory=list)
    # a progressive render (quality / budget_ms): None otherwise
    passes: int | None = None
    samples_used: float | None = None  # mean samples per pixel
    stop_reason: str | None = None  # target, budget, max_samples or converged
    quality_metric: str | None = None
    quality_estimate: float | None = None  # None: one pass, no estimate yet
    quality_target: float | None = None
    budget_ms: float | None = None
    first_pass_over_budget: bool | None = None
    headers: dict[str, str] = field(default_factory=dict, repr=False)

    @classmethod
    def from_response(cls, data: bytes, fmt: str, headers: Mapping[str, str]) -> RenderResult:
        """Build from the body and headers of ``POST /v1/render``."""
        h = {k.lower(): v for k, v in headers.items()}

        def num(name: str, kind: type) -> Any:
            try:
                return kind(float(h[name])) if kind is int else kind(h[name])
            except (KeyError, ValueError):
                return None

        def csv(name: str) -> list[str]:
            return [p.strip() for p in h.get(name, "").split(",") if p.strip()]

        cache = h.get("x-cache")
        over = h.get("x-first-pass-over-budget")
        return cls(
            data=data,
            format=fmt,
            content_type=h.get("content-type", ""),
            render_seconds=num("x-render-seconds", float),
            rays_per_second=num("x-rays-per-second", float),
            rays=num("x-rays", int),
            samples=num("x-samples", int),
            features=csv("x-features"),
            features_skipped=csv("x-features-skipped"),
            compile_cache=h.get("x-compile-cache"),
            cache_hit=None if cache is None else cache.lower() == "hit",
            scene_hash=h.get("x-scene-hash"),
            total_seconds=num("x-total-seconds", float),
            devices=csv("x-devices"),
            passes=num("x-passes", int),
            samples_used=num("x-samples-used", float),
            stop_reason=h.get("x-stop-reason"),
            quality_metric=h.get("x-quality-metric") or None,
            quality_estimate=num("x-quality-estimate", float),
            quality_target=num("x-quality-target", float),
            budget_ms=num("x-budget-ms", float),
            first_pass_over_budget=None if over is None else over == "1",
            headers=h,
        )


@dataclass(frozen=True)
class StatusEvent:
    """``event: status``: the job's state (sent first, and when the status changes)."""

    job: JobInfo
    type: Literal["status"] = "status"


@dataclass(frozen=True)
class TileEvent:
    """``event: tile``: one tile finished (where, on which device, how many so far)."""

    x: int
    y: int
    w: int
    h: int
    tiles_done: int
    tiles_total: int
    device: str = ""
    rays: int | None = None  # not in contract v1; used when a server sends it
    seconds: float | None = None  # likewise
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    type: Literal["tile"] = "tile"

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TileEvent:
        """Build from the event's data object."""
        known = _known(cls, data)
        known.pop("type", None)
        known.pop("raw", None)
        return cls(**known, raw=dict(data))


@dataclass(frozen=True)
class PassEvent:
    """``event: pass``: a progressive job (quality / budget_ms) finished a pass; the
    job's ``?partial=1`` image is now this pass's image."""

    passes: int
    samples: int  # samples of the pixels refined the most
    samples_mean: float
    estimate: float | None  # None after the first pass (no estimate yet)
    seconds: float  # since the job's render started
    metric: str = ""
    target: float | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    type: Literal["pass"] = "pass"

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PassEvent:
        """Build from the event's data object."""
        known = _known(cls, data)
        known.pop("type", None)
        known.pop("raw", None)
        return cls(**known, raw=dict(data))


@dataclass(frozen=True)
class DoneEvent:
    """``event: done``: the final state (done, failed or canceled); the stream ends."""

    job: JobInfo
    type: Literal["done"] = "done"


JobEvent = StatusEvent | TileEvent | PassEvent | DoneEvent

"""Request and response models of the API (docs/api-contract.md), for validation and /docs.

Scenes inside request bodies are validated by ``tessera.scene.parse_scene``
(paths like ``scenes[2].objects[0].radius``), not here; these models give the
envelope and the OpenAPI page.
"""

from __future__ import annotations

import builtins
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..imageio import FORMATS
from ..scene.model import Scene

JobStatus = Literal["waiting", "queued", "running", "done", "failed", "canceled"]


class Notify(BaseModel):
    """``notify``: where the job's events are POSTed (signed; docs/api-contract.md)."""

    model_config = ConfigDict(extra="forbid")

    url: str = Field(min_length=1, max_length=2000, description="an http(s) URL")
    events: list[Literal["done", "failed", "canceled", "progress"]] = Field(
        default_factory=lambda: ["done", "failed", "canceled"],
        min_length=1,
        description="which events to send (progress: at most every "
        "webhooks.progress_interval_s while it renders)",
    )


class JobRequest(BaseModel):
    """``POST /v1/jobs``: one scene or a batch, with options shared by every job."""

    model_config = ConfigDict(extra="forbid")

    scene: dict[str, Any] | None = Field(None, description="one scene (see the Scene schema)")
    scenes: list[dict[str, Any]] | None = Field(
        None, min_length=1, description="a batch (e.g. the frames of an animation): one job each"
    )
    priority: int = Field(0, ge=-1000, le=1000, description="higher runs first; ties by age")
    format: str = Field("png", description="one of " + ", ".join(FORMATS) + " (GET /v1/formats)")
    name: str | None = Field(None, max_length=200, description="a label for people")
    client_token: str | None = Field(
        None,
        min_length=1,
        max_length=200,
        description="idempotent submit: the same token and body return the same jobs",
    )

    after: list[str] | dict[str, list[str | int]] | None = Field(
        None,
        description="jobs (ids, this caller's) that must be done before these start; in a "
        "batch, an object maps a scene's index ('0', '1', ...) to its own list, whose "
        "integers are indexes of other scenes of the batch",
    )
    after_any_outcome: bool = Field(
        False, description="start once the jobs in after finished, even failed or canceled"
    )

    notify: Notify | None = Field(
        None, description="a webhook for every job of the request (a batch: each of its jobs)"
    )

    frames: str | None = Field(
        None,
        description="with scene (animated: an animation block): render these frames as ONE "
        "sequence job ('1-240', '1-240x2', '1,5,10-20'); each frame's image at "
        "/v1/jobs/{id}/frames/{n}/image",
    )
    chunk: int | None = Field(
        None,
        ge=1,
        le=10_000,  # scene/animation.MAX_FRAMES: more than one chunk's worth is one chunk
        description="with frames: frames per task (default 8); a task reads the scene's "
        "assets once, and is retried on its own after a device error",
    )

    @model_validator(mode="after")
    def _one_of(self) -> JobRequest:
        if (self.scene is None) == (self.scenes is None):
            raise ValueError("give exactly one of scene or scenes")
        return self


class JobRequestDoc(JobRequest):
    """Only for /docs: the same envelope with the scene schema spelt out."""

    scene: Scene | None = None  # type: ignore[assignment]
    scenes: list[Scene] | None = None  # type: ignore[assignment]


class Progress(BaseModel):
    tiles_done: int
    tiles_total: int
    frames_done: int | None = Field(
        None, description="sequence jobs: frames rendered (tiles_* count frames too)"
    )
    frames_total: int | None = None


class JobFrames(BaseModel):
    """A sequence job's frames."""

    spec: str = Field(description="the frame list as submitted")
    list: builtins.list[int] = Field(description="the frames, in render order")
    chunk: int = Field(description="frames per task")
    count: int
    states: builtins.list[dict[str, Any]] | None = Field(
        None,
        description="GET /v1/jobs/{id} only: per frame {frame, status, attempts}, status "
        "one of queued, running, done, failed, canceled",
    )


class JobLinks(BaseModel):
    self: str
    image: str
    events: str


class Job(BaseModel):
    """A job as every endpoint returns it."""

    id: str
    name: str | None
    batch: str | None
    index: int
    status: JobStatus
    priority: int
    format: str
    created_at: str
    started_at: str | None
    finished_at: str | None
    progress: Progress
    error: str | None
    stats: dict[str, Any] | None
    width: int
    height: int
    attempts: int = Field(description="times the job was started (retries after a crash count)")
    cache_hit: bool = Field(description="served from the result cache without rendering")
    scene_hash: str
    after: list[str] = Field(
        default_factory=list, description="the jobs this one waits for (status waiting)"
    )
    after_any_outcome: bool = False
    notify: dict[str, Any] | None = None
    frames: JobFrames | None = Field(None, description="sequence jobs (submitted with frames)")
    links: JobLinks


class Submitted(BaseModel):
    """``POST /v1/jobs`` answer (202)."""

    jobs: list[Job]
    ids: list[str]


class JobPage(BaseModel):
    """``GET /v1/jobs``: a page, newest first."""

    jobs: list[Job]
    total: int
    limit: int
    offset: int


class Device(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: int
    name: str
    type: str
    platform: str
    healthy: bool
    error: str | None = None
    tiles: int = 0
    busy_seconds: float = 0.0
    rays: int = 0
    backend: str = Field("local", description="'local' or 'ray' (the scheduler that drives it)")
    node: str | None = Field(None, description="the machine it is on (a Ray node's address)")
    blocked: bool = Field(
        False, description="taken out for a cooldown after too many failures (device_health.*)"
    )
    blocked_until: str | None = Field(None, description="when it gets work again (UTC)")
    block_reason: str | None = Field(None, description="why it was blocked")
    recent_failures: int = Field(
        0, description="failed tasks within device_health.window_s (a success clears them)"
    )
    probation: bool = Field(
        False, description="back after a cooldown: its next failure blocks it again"
    )


class Devices(BaseModel):
    devices: list[Device]


class FieldErrorOut(BaseModel):
    path: str
    message: str


class ErrorDetail(BaseModel):
    code: str
    message: str
    errors: list[FieldErrorOut] = []


class ErrorBody(BaseModel):
    """Every 4xx/5xx."""

    error: ErrorDetail


class FileFormatInfo(BaseModel):
    """One file format of ``GET /v1/formats`` (tessera.formats.table.FileFormat)."""

    name: str = Field(description="the format's short name")
    extensions: list[str] = Field(description="file extensions, with the dot; first canonical")
    media_type: str | None = Field(description="Content-Type, where there is one")
    reads: bool = Field(description="Tessera accepts it as input")
    writes: bool = Field(description="Tessera produces it")
    description: str


class ImageFormatInfo(FileFormatInfo):
    """One output image format (tessera.imageio.ImageFormat): ``name`` is the ``?format=``
    and job ``format`` value."""

    pixel_type: str = Field(description="stored channels: uint8, half or float")
    eight_bit: bool = Field(description="8-bit display codes (clamped), not linear radiance")


class FormatList(BaseModel):
    """``GET /v1/formats``: the file formats Tessera reads and writes, by kind, each kind in
    the order to offer its formats."""

    scenes: list[FileFormatInfo] = Field(description="scene documents")
    meshes: list[FileFormatInfo] = Field(description="a mesh object's file")
    textures: list[FileFormatInfo] = Field(description="a texture's data or path")
    images: list[ImageFormatInfo] = Field(description="rendered images: ?format=, job format")

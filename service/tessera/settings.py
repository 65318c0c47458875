"""The one settings root of the service (pydantic-settings, environment prefix ``TESSERA_``).

Every setting has an environment variable: top-level ones are ``TESSERA_<NAME>``
(``TESSERA_DATA_DIR``, ``TESSERA_PORT``, ...), nested ones use a double underscore
(``TESSERA_LIMITS__MAX_PIXELS``, ``TESSERA_JOBS__MAX_RUNNING``). Two shortcuts read
better in a shell and are what the README shows:

* ``TESSERA_API_KEYS=key1,key2`` sets ``auth.api_keys`` (a comma list; JSON works too);
* ``TESSERA_MAX_RUNNING=2`` sets ``jobs.max_running``;
* ``TESSERA_DATABASE_URL=postgresql://...`` sets ``database.url``.

The CLI (``tessera serve``) maps its flags onto the same names and passes them as
init arguments, which win over the environment.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

ENV_PREFIX = "TESSERA_"


class _Plain(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Limits(_Plain):
    """What the server accepts; a scene beyond these is rejected before it is started."""

    max_pixels: int = Field(16_777_216, ge=1, description="width x height (default 4096 x 4096)")
    max_objects: int = Field(
        1_000_000,
        ge=1,
        description="objects, groups and their children counted (a million primitives: the "
        "scale the README promises; limits.max_scene_bytes bounds the compiled size)",
    )
    max_scene_bytes: int = Field(
        4 * 2**30,
        ge=1,
        description="memory budget of one compiled scene (kernel arrays, estimated before "
        "compiling: 132 bytes per object, 80 per mesh triangle); larger scenes are 413",
    )
    max_depth_x_samples: int = Field(
        1024,
        ge=1,
        description="max(1, image.max_depth) x samples per pixel (adaptive.max_samples when set)",
    )
    max_body_bytes: int = Field(
        128 * 1024 * 1024,
        ge=1024,
        description="largest request body (a million spheres with centres are 75 MB, with "
        "their own transforms 113 MB; textures travel as base64)",
    )
    max_batch: int = Field(1000, ge=1, description="scenes in one POST /v1/jobs")
    max_after: int = Field(
        100, ge=1, description="jobs one job may wait for (after, in POST /v1/jobs)"
    )
    max_asset_bytes: int = Field(
        512 * 2**20, ge=1024, description="largest uploaded asset (PUT /v1/assets/{sha256})"
    )
    asset_quota_bytes: int = Field(
        2 * 2**30, ge=1024, description="bytes of uploaded assets one tenant may keep"
    )
    sync_timeout_s: float = Field(
        120.0, gt=0, description="time limit of a synchronous POST /v1/render (504 past it)"
    )
    max_sync_renders: int = Field(
        2, ge=1, description="synchronous renders run at once; more wait (inside their time limit)"
    )
    max_lights: int = Field(1000, ge=0, description="lights of one scene")
    max_materials: int = Field(10_000, ge=0, description="named materials of one scene")
    max_textures: int = Field(64, ge=0, description="textures of one scene")
    max_string_chars: int = Field(
        1024, ge=16, description="longest string or key in a body (texture data excepted)"
    )
    max_json_depth: int = Field(
        128, ge=8, le=400, description="deepest nesting of arrays and objects in a body"
    )
    max_texture_bytes: int = Field(
        48 * 1024 * 1024,
        ge=1,
        description="decoded size (float32 texels) of one texture (2048 x 2048 RGB); its "
        "header is read first",
    )
    max_scene_texture_bytes: int = Field(
        48 * 1024 * 1024,
        ge=1,
        description="decoded size of every used texture of one scene together (the engine "
        "holds about 5x this while it compiles the scene)",
    )
    workers: int = Field(
        2, ge=1, le=64, description="worker processes for big bodies and texture decoding"
    )
    worker_memory_bytes: int = Field(
        4 * 1024**3,
        ge=256 * 1024**2,
        description="address-space limit of each worker process (parsing, validating and "
        "hashing a million-primitive body takes about 2.2 GB)",
    )
    render_worker_memory_bytes: int = Field(
        12 * 1024**3,
        ge=1024**3,
        description="address-space limit of the render worker process (isolate_renders)",
    )
    offload_bytes: int = Field(
        64 * 1024,
        ge=0,
        description="bodies at least this large are parsed and validated in a worker process",
    )


class Jobs(_Plain):
    """The durable job queue."""

    max_running: int = Field(1, ge=1, description="jobs rendering at once")
    max_queued: int = Field(1000, ge=1, description="queued jobs before POST /v1/jobs answers 429")
    max_attempts: int = Field(
        3,
        ge=1,
        description="times a job is started (interrupted by a crash or a device error) before it fails",
    )
    retry_after_s: int = Field(5, ge=1, description="Retry-After of a 429 when the queue is full")
    progress_interval_s: float = Field(
        0.5, ge=0, description="least time between two progress writes of one job to SQLite"
    )
    time_limit_s: float = Field(
        3600.0, gt=0, description="longest a job may render (compile included); it fails past it"
    )
    storage_retry_s: float = Field(
        2.0, gt=0, description="wait between tries to store a finished result the disk refused"
    )


class Quotas(_Plain):
    """Per-tenant quotas (a tenant: one API key; without keys the whole server is one),
    counted in the job store, so servers sharing it agree (issue 23). None: unlimited,
    the default for each."""

    max_running: int | None = Field(
        None,
        ge=1,
        description="a tenant's jobs rendering at once over every server; its further "
        "jobs wait queued while other tenants' run (a submit is not refused for it)",
    )
    max_queued: int | None = Field(
        None,
        ge=1,
        description="a tenant's jobs queued or waiting; a POST /v1/jobs past it is 429 "
        "(the whole batch)",
    )
    pixels_per_day: int | None = Field(
        None,
        ge=1,
        description="width x height (x frames) of a tenant's accepted jobs and synchronous "
        "renders per UTC day; past it POST /v1/jobs and POST /v1/render are 429 with "
        "Retry-After until the day ends",
    )
    retry_after_s: int = Field(10, ge=1, description="Retry-After of a max_queued 429")


class DeviceHealth(_Plain):
    """A device that fails too many tasks is blocked for a while (issue 23)."""

    max_failures: int = Field(
        3, ge=1, description="failed tasks (tiles) within window_s that block a device"
    )
    window_s: float = Field(60.0, gt=0, description="the window those failures are counted in")
    cooldown_s: float = Field(
        300.0,
        gt=0,
        description="how long a blocked device gets no work; then it gets work again on "
        "probation (a success clears its count, a failure blocks it again)",
    )


class Database(_Plain):
    """The job store: SQLite in the data folder (one server), or a PostgreSQL database
    that several servers share (docs/cluster.md)."""

    url: str | None = Field(
        None,
        description="postgresql://user:password@host:port/dbname (needs the 'postgres' "
        "extra), sqlite:///PATH, or none: SQLite in the data folder (TESSERA_DATABASE_URL)",
    )
    lease_s: float = Field(
        30.0,
        ge=1.0,
        le=3600.0,
        description="a server renews its running jobs' leases every lease_s/3; a job whose "
        "server stopped renewing (killed) is queued again this long after its last renewal",
    )
    pool_max: int = Field(8, ge=2, le=256, description="PostgreSQL connections per server")
    connect_timeout_s: float = Field(
        10.0, gt=0, description="longest wait for a PostgreSQL connection"
    )

    @field_validator("url")
    @classmethod
    def _scheme(cls, v: str | None) -> str | None:
        if not v:
            return None
        if not v.startswith(("postgresql://", "postgres://", "sqlite:///")):
            raise ValueError("expected postgresql://..., postgres://... or sqlite:///PATH")
        return v


class Http(_Plain):
    """Connection hygiene of the HTTP server (uvicorn, h11)."""

    header_timeout_s: float = Field(
        10.0, gt=0, description="a connection must send a request's complete headers within this"
    )
    body_timeout_s: float = Field(
        60.0, gt=0, description="a request's whole body must arrive within this (408 past it)"
    )
    max_header_bytes: int = Field(
        16 * 1024, ge=1024, description="largest request line + headers (431/400 past it)"
    )
    keep_alive_s: int = Field(5, ge=1, description="idle keep-alive connections close after this")
    max_connections: int = Field(
        2048,
        ge=1,
        description="requests in progress before new ones get a JSON 503 (health and "
        "readiness are still answered)",
    )


class Auth(_Plain):
    """Optional bearer-token authentication."""

    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="accepted bearer tokens; empty turns authentication off (TESSERA_API_KEYS=a,b)",
    )

    public_docs: bool = Field(
        False,
        description="with API keys: serve /docs, /redoc and /openapi.json without a token "
        "(false: they need one, like every endpoint but health, readiness and the page)",
    )
    admin_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="bearer tokens that also see server-wide /metrics (every tenant's); "
        "other keys see their own counts (TESSERA_AUTH__ADMIN_KEYS=a,b)",
    )

    @field_validator("api_keys", "admin_keys", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        return _split_list(v)

    @model_validator(mode="after")
    def _admins_are_keys(self) -> Auth:
        """An admin key is an API key that sees more: it is accepted wherever keys are."""
        self.api_keys += [k for k in self.admin_keys if k not in self.api_keys]
        return self


class Webhooks(_Plain):
    """Job events POSTed to a URL the submit names (``notify``), signed per tenant."""

    allow_networks: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="CIDR ranges webhook URLs may resolve into although they are private, "
        "loopback, link-local or otherwise not public (comma-separated; none by default)",
    )
    secret: str | None = Field(
        None,
        description="the server's webhook key, from which each tenant's signing secret is "
        "derived; none: a random key kept in the data folder (webhooks.key). Several "
        "servers sharing a database need the same one",
    )
    retry_for_s: float = Field(
        3600.0, gt=0, description="how long an event is retried before it is given up"
    )
    timeout_s: float = Field(10.0, gt=0, description="one delivery attempt's time limit")
    backoff_s: float = Field(
        1.0, gt=0, description="wait before the first retry; doubled each time"
    )
    backoff_max_s: float = Field(300.0, gt=0, description="longest wait between two attempts")
    progress_interval_s: float = Field(
        5.0, ge=0, description="least time between two progress events of one job"
    )
    concurrency: int = Field(8, ge=1, le=256, description="deliveries in flight at once")
    retention_s: float = Field(
        7 * 86400.0,
        gt=0,
        description="delivered and given-up events (with their attempts) are deleted from "
        "the outbox this long after their last attempt (GET /v1/jobs/{id}/deliveries "
        "no longer lists them); pending ones are kept",
    )
    prune_interval_s: float = Field(
        3600.0, gt=0, description="how often each server prunes the outbox (also at start)"
    )

    @field_validator("allow_networks", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        return _split_list(v)

    @field_validator("allow_networks")
    @classmethod
    def _cidrs(cls, v: list[str]) -> list[str]:
        import ipaddress

        out = []
        for item in v:
            try:
                out.append(str(ipaddress.ip_network(item, strict=False)))
            except ValueError as e:
                raise ValueError(f"not a CIDR range: {item!r} ({e})") from None
        return out


class Cache(_Plain):
    """The content-addressed result cache (scene hash + format)."""

    enabled: bool = Field(True, description="serve identical requests from stored results")
    max_bytes: int = Field(
        1024**3,
        ge=0,
        description="size of the synchronous-render cache folder before the least "
        "recently used entries go",
    )
    max_entries: int = Field(
        10_000, ge=1, description="entries of that cache before the least recently used go"
    )


class Memory(_Plain):
    """Memory admission: what renders in progress may hold together (issue 27)."""

    budget_bytes: int | None = Field(
        None,
        ge=0,
        description="memory every render in progress may hold together (image, progressive "
        "and adaptive buffers, encoding, compiled scene; estimated before it starts); a "
        "render larger than it is 413, one that finds no room within wait_s is 429. "
        "Default: half the memory of the process's cgroup or machine; 0: no budget",
    )
    wait_s: float = Field(
        10.0,
        ge=0,
        description="longest a synchronous render waits for room in the budget (within its "
        "time limit) before 429; jobs wait within jobs.time_limit_s",
    )
    retry_after_s: int = Field(5, ge=1, description="Retry-After of a 429 from the budget")


class Connections(_Plain):
    """Requests and event streams one client or tenant may hold open (429 past them)."""

    max_streams_per_client: int = Field(
        64, ge=1, description="open /v1/jobs/{id}/events streams from one client address"
    )
    max_streams_per_tenant: int = Field(
        256, ge=1, description="open event streams of one API key (all addresses)"
    )
    max_requests_per_client: int = Field(
        128,
        ge=1,
        description="requests in progress from one client address (streams included)",
    )
    max_requests_per_tenant: int = Field(
        512, ge=1, description="requests in progress of one API key (streams included)"
    )
    retry_after_s: int = Field(2, ge=1, description="Retry-After of a connection-limit 429")


def _split_list(v: Any) -> Any:
    """``"a, b"`` or ``'["a","b"]'`` -> ``["a", "b"]``; lists pass through."""
    if isinstance(v, str):
        text = v.strip()
        if text.startswith("["):
            return json.loads(text)
        return [p.strip() for p in text.split(",") if p.strip()]
    return v


class _ShortcutEnv(PydanticBaseSettingsSource):
    """The flat shortcuts ``TESSERA_API_KEYS``, ``TESSERA_MAX_RUNNING`` and
    ``TESSERA_DATABASE_URL`` (see module doc)."""

    _MAP = {
        "API_KEYS": ("auth", "api_keys"),
        "MAX_RUNNING": ("jobs", "max_running"),
        "DATABASE_URL": ("database", "url"),
    }

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False  # unused: __call__ builds the whole dict

    def __call__(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for env, (section, key) in self._MAP.items():
            value = os.environ.get(ENV_PREFIX + env)
            if value is not None:
                out.setdefault(section, {})[key] = value
        return out


class Settings(BaseSettings):
    """Everything the service reads at start-up; ``create_app(settings)`` takes one."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_nested_delimiter="__", extra="ignore", validate_default=True
    )

    host: str = Field("127.0.0.1", description="address uvicorn binds")
    port: int = Field(8000, ge=0, le=65535, description="port uvicorn binds (0: any free port)")
    data_dir: Path = Field(
        Path("data"), description="SQLite job store (jobs.sqlite3) and results/ live here"
    )
    devices: str | None = Field(
        None, description="OpenCL device selection passed to the engine (e.g. 'cpu', 'all', '0,1')"
    )
    tile_size: int | None = Field(
        None,
        ge=1,
        le=4096,
        description="CPU tile edge in pixels, the base of the per-device tile policy (a GPU "
        "takes a power-of-two multiple); engine default 128",
    )
    isolate_renders: bool = Field(
        True,
        description="backend 'local': the devices run in a render worker process, so a render "
        "that crashes or runs out of memory fails its job (with the cause) instead of the "
        "service; false: in the API process",
    )
    backend: Literal["local", "ray"] = Field(
        "local",
        description="where tiles render: 'local' (this machine's OpenCL devices) or 'ray' "
        "(every node of a Ray cluster; needs the 'cluster' extra)",
    )
    ray_address: str | None = Field(
        None,
        description="the Ray cluster of backend 'ray': 'auto' (one running on this machine, "
        "the default), host:port of a head started with 'ray start --head', or 'local' (a "
        "one-node cluster inside the service)",
    )
    shared_dir: Path | None = Field(
        None,
        description="results/ and cache/ live here instead of the data folder: with several "
        "servers, a folder they all mount (rename atomic within it, fsync durable, files "
        "visible to every server once renamed: a local disk, NFS, CephFS; not an object "
        "store mount)",
    )
    texture_dir: Path | None = Field(
        None,
        description="folder that scene textures with a 'path' are read from; none: such scenes are rejected",
    )
    log_level: str = Field("info", description="uvicorn log level")
    kernel_cache_dir: Path | None = Field(
        None,
        validation_alias=AliasChoices("kernel_cache_dir", "TESSERA_CACHE_DIR"),
        description="built kernel programs and PoCL's kernel cache (TESSERA_CACHE_DIR; "
        "default $XDG_CACHE_HOME/tessera or ~/.cache/tessera)",
    )
    kernel_cache_max_bytes: int = Field(
        1024**3,
        ge=0,
        description="size of the kernel cache folder (program binaries and PoCL's cache) past "
        "which the entries used longest ago are removed; temporary files are removed too",
    )
    cl_options: str = Field(
        "-cl-fp32-correctly-rounded-divide-sqrt -cl-std=CL1.2",
        description="OpenCL build options every kernel variant is built with",
    )
    packet: int | None = Field(
        None,
        description="rays per work-item (8 or 16); default from the device's preferred float vector width",
    )

    @field_validator("packet")
    @classmethod
    def _packet(cls, v: int | None) -> int | None:
        if v is not None and v not in (8, 16):
            raise ValueError("packet must be 8 or 16")
        return v

    limits: Limits = Field(default_factory=Limits)
    jobs: Jobs = Field(default_factory=Jobs)
    auth: Auth = Field(default_factory=Auth)
    cache: Cache = Field(default_factory=Cache)
    http: Http = Field(default_factory=Http)
    database: Database = Field(default_factory=Database)
    memory: Memory = Field(default_factory=Memory)
    connections: Connections = Field(default_factory=Connections)
    webhooks: Webhooks = Field(default_factory=Webhooks)
    quotas: Quotas = Field(default_factory=Quotas)
    device_health: DeviceHealth = Field(default_factory=DeviceHealth)
    min_free_bytes: int = Field(
        16 * 1024 * 1024,
        ge=0,
        description="free space the data folder needs: below it submits are 507, /readyz 503",
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Earlier sources win: flags (init) > TESSERA_* > shortcuts > .env > secrets.
        return (
            init_settings,
            env_settings,
            _ShortcutEnv(settings_cls),
            dotenv_settings,
            file_secret_settings,
        )

    @property
    def db_path(self) -> Path:
        """The SQLite job store (when ``database.url`` names none)."""
        return self.data_dir / "jobs.sqlite3"

    @property
    def results_dir(self) -> Path:
        """Finished job results (content-addressed files)."""
        return (self.shared_dir or self.data_dir) / "results"

    @property
    def cache_dir(self) -> Path:
        """Results of synchronous renders, kept for the result cache (size-bounded)."""
        return (self.shared_dir or self.data_dir) / "cache"

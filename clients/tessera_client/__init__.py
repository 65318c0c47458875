"""Tessera's Python client: render scenes, queue jobs and follow them on a Tessera server.

::

    import tessera_client

    with tessera_client.Client("http://127.0.0.1:8000", token="...") as tc:
        png = tc.render("scene.json")                      # synchronous render -> bytes
        png = tc.render("scene.json", quality="flip=0.01", budget_ms="200ms")  # progressive
        job = tc.submit({"camera": {...}}, priority=5)     # queued job -> Job
        for event in job.events():                         # SSE progress
            print(event)
        job.wait(timeout=60).save("out.png")

Everything public is listed in ``__all__``; the modules behind it are private.
"""

from ._client import (
    DEFAULT_SERVER,
    AsyncClient,
    Client,
    __version__,
)
from ._exceptions import (
    APIError,
    BadFormat,
    Conflict,
    FieldError,
    JobCanceled,
    JobError,
    JobFailed,
    LimitExceeded,
    NotFound,
    QueueFull,
    RequestTimeout,
    SceneRejected,
    ServerError,
    TesseraClientError,
    TransportError,
    Unauthorized,
    WaitTimeout,
)
from ._formats import IMAGE_FORMATS
from ._models import (
    AsyncJob,
    Device,
    DoneEvent,
    Job,
    JobEvent,
    JobInfo,
    JobPage,
    PassEvent,
    Progress,
    RenderResult,
    RenderStats,
    StatusEvent,
    TileEvent,
)
from ._quality import parse_budget, parse_quality
from ._retry import Retry
from ._scenes import SceneLike
from ._sse import ServerSentEvent, SSEDecoder

__all__ = [
    "APIError",
    "AsyncClient",
    "AsyncJob",
    "BadFormat",
    "Client",
    "Conflict",
    "DEFAULT_SERVER",
    "Device",
    "DoneEvent",
    "FieldError",
    "IMAGE_FORMATS",
    "Job",
    "JobCanceled",
    "JobError",
    "JobEvent",
    "JobFailed",
    "JobInfo",
    "JobPage",
    "LimitExceeded",
    "NotFound",
    "PassEvent",
    "Progress",
    "QueueFull",
    "RenderResult",
    "RenderStats",
    "RequestTimeout",
    "Retry",
    "SSEDecoder",
    "SceneLike",
    "SceneRejected",
    "ServerError",
    "ServerSentEvent",
    "StatusEvent",
    "TesseraClientError",
    "TileEvent",
    "TransportError",
    "Unauthorized",
    "WaitTimeout",
    "__version__",
    "parse_budget",
    "parse_quality",
]

# Present the public names as members of this package (as httpx does), not of the
# private modules they are defined in: reprs, docs and pickles then show the stable path.
for _name in __all__:
    _obj = globals()[_name]
    if getattr(_obj, "__module__", "").startswith("tessera_client._"):
        try:
            _obj.__module__ = "tessera_client"
        except (AttributeError, TypeError):  # pragma: no cover - e.g. typing aliases
            pass
del _name, _obj

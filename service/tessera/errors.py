"""Domain exceptions, one tree; the API maps them to HTTP in one place (api/errors.py)."""

from __future__ import annotations

from dataclasses import dataclass


class TesseraError(Exception):
    """Base of every error Tessera raises on purpose."""


@dataclass(frozen=True)
class FieldError:
    """One problem with an input: where (JSON path like ``objects[3].radius``) and which rule."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message

    def as_dict(self) -> dict[str, str]:
        return {"path": self.path, "message": self.message}


class SceneError(TesseraError):
    """A scene broke one or more rules of the scene format."""

    def __init__(self, errors: list[FieldError]):
        self.errors = list(errors)
        super().__init__("invalid scene: " + "; ".join(str(e) for e in self.errors))


class LimitError(TesseraError):
    """A valid scene exceeds a configured limit (pixels, objects, depth x samples, ...)."""

    def __init__(self, errors: list[FieldError]):
        self.errors = list(errors)
        super().__init__("scene exceeds server limits: " + "; ".join(str(e) for e in self.errors))


class SceneTooLarge(LimitError):
    """The compiled scene would exceed the memory budget (HTTP 413)."""


class MemoryTooLarge(SceneTooLarge):
    """A render's estimated footprint is larger than the server's whole memory budget
    (``memory.budget_bytes``): it can never be admitted (HTTP 413)."""


class MemoryBusy(TesseraError):
    """The memory budget has no room for this render now and its wait ran out (HTTP 429
    with Retry-After)."""

    def __init__(self, message: str, *, retry_after_s: int = 5):
        super().__init__(message)
        self.retry_after_s = retry_after_s


class DeviceError(TesseraError):
    """An OpenCL device failed to build or run a kernel."""


class NoDeviceError(DeviceError):
    """No usable OpenCL device is left."""


class WorkerCrashed(TesseraError):
    """A request's worker process (``api/workers.py``: parsing, decoding) died, out of
    memory or in native code, on this task."""


class RenderWorkerCrashed(DeviceError):
    """The render worker process died while a tile of this frame was in flight (memory, a
    driver crash, a kill). ``fatal_to_frame`` (set when this frame's scene was the only one
    in flight): the frame fails at once, a scene that kills its worker is not retried into
    the next one; otherwise the tile is retried like any device fault. ``too_large``: the
    worker ran out of memory with this scene alone in flight (its size is the cause)."""

    fatal_to_frame = True
    too_large = False


class RenderCanceled(TesseraError):
    """The render was canceled before it finished."""


class RenderTimeout(TesseraError):
    """The render ran past its time limit."""

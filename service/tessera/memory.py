"""Memory admission: what a render will hold, estimated before it starts, counted against
one server-wide budget (``memory.budget_bytes``).

A render's footprint is its image buffers (per pixel, by kind: a classic render's image
and its tiles, adaptive refinement's mask and second pass, progressive refinement's half
sums, counts and error estimate), the encoded output and the compiled scene (guessed from
the scene's JSON and decoded assets before compiling, then set to the compiled arrays'
size). :class:`MemoryBudget` admits a footprint when it fits beside what is held, makes
it wait (a bounded time) while it does not, and refuses it:

* :class:`~tessera.errors.MemoryTooLarge` (413) when it is larger than the whole budget;
* :class:`~tessera.errors.MemoryBusy` (429 with Retry-After) when the wait ran out.

A :class:`Reservation` is released when the render's work really ends (completion, an
error, a timeout or a cancel noticed by the render), not when its HTTP answer is sent: a
504'd render keeps its share until its buffers are gone. The API reserves a synchronous
render before it takes a thread of the sync pool and marks the thread as holding it
(:func:`holding`); the job runner reserves each job around its render and the encoding
of its result; the engine reserves any other render itself (:func:`admit`).

The per-pixel figures are peaks measured with ``tracemalloc`` (numpy's buffers) plus a
margin; ``tests/unit/test_memory_budget.py`` checks them against real renders.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from .errors import FieldError, MemoryBusy, MemoryTooLarge, RenderCanceled

SETTING = "memory.budget_bytes"
ENV = "TESSERA_MEMORY__BUDGET_BYTES"

# Peak bytes per pixel held while rendering, by kind (measured: classic 28, adaptive 54,
# progressive 241 at 512^2 with an unreachable rmse target).
RENDER_BYTES_PER_PIXEL = {"classic": 32, "adaptive": 64, "progressive": 256}
# Encoding: numpy's 8/16-bit or half copy, OpenImageIO's own buffer, the output file.
ENCODE_BYTES_PER_PIXEL = 40
# Before compiling: compiled bytes per character of canonical scene JSON (an object's
# record, BVH node and order entry against its ~60 characters, compile temporaries
# included); set to the compiled arrays' size once they exist.
SCENE_BYTES_PER_JSON_CHAR = 8
CANCEL_POLL_S = 0.1  # how often a waiting render looks at its cancel event
TRIM_BYTES = 64 << 20  # releases at least this large hand freed heap back to the system


def _size(n: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:,.1f} {unit}"
    return f"{n} bytes"


@dataclass
class Footprint:
    """Estimated bytes of one render, by part (``total`` is what is reserved)."""

    parts: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(self.parts.values())

    def describe(self) -> str:
        return ", ".join(f"{k} {_size(v)}" for k, v in self.parts.items() if v)


def render_kind(scene) -> str:
    """``progressive``, ``adaptive`` or ``classic`` for a scene model."""
    img = scene.image
    if img.quality is not None or img.budget_ms is not None:
        return "progressive"
    return "adaptive" if img.adaptive is not None else "classic"


def footprint(scene, *, encode: bool = True, scene_bytes: int | None = None) -> Footprint:
    """The footprint of rendering ``scene`` (a :class:`~tessera.scene.model.Scene` or a
    :class:`~tessera.scene.prepared.PreparedScene`). ``scene_bytes``: the compiled scene's
    size when known, else guessed from the JSON and the decoded assets held."""
    from .scene.prepared import PreparedScene

    model = scene.model() if isinstance(scene, PreparedScene) else scene
    pixels = model.image.width * model.image.height
    kind = render_kind(model)
    parts = {f"{kind} buffers": pixels * RENDER_BYTES_PER_PIXEL[kind]}
    if any(p != "color" for p in (model.image.passes or ())):
        from .passes import RAW_FIELDS

        # the kernels' passes buffer and the assembled float32 image of the same size
        parts["passes"] = pixels * RAW_FIELDS * 4 * 2
    if encode:
        parts["encoding"] = pixels * ENCODE_BYTES_PER_PIXEL
    if scene_bytes is None:
        if isinstance(scene, PreparedScene):
            scene_bytes = len(scene.canonical) * SCENE_BYTES_PER_JSON_CHAR + scene.asset_bytes()
        else:
            scene_bytes = len(model.model_dump_json()) * SCENE_BYTES_PER_JSON_CHAR
    parts["scene"] = int(scene_bytes)
    return Footprint(parts)


def available_memory() -> int:
    """Memory this process may use: its cgroup's limit where there is one, else the
    machine's physical memory."""
    phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(path).read().strip()  # noqa: SIM115 - one short read
        except OSError:
            continue
        if text.isdigit():
            return min(phys, int(text))
    return phys


def _trim() -> None:
    """Give freed heap pages back to the system (glibc; elsewhere a no-op)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class Reservation:
    """Bytes held in a :class:`MemoryBudget` until :meth:`release` (idempotent)."""

    def __init__(self, budget: MemoryBudget, nbytes: int, what: str):
        self.budget = budget
        self.nbytes = nbytes
        self.what = what
        self.released = False

    def resize(self, nbytes: int) -> None:
        """Count ``nbytes`` from now on (the compiled scene's real size is known): never
        waits, may briefly hold more than the budget (the memory is already spent)."""
        self.budget._resize(self, max(0, int(nbytes)))

    def release(self) -> None:
        self.budget._release(self)

    def __enter__(self) -> Reservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class MemoryBudget:
    """The server-wide budget (``total`` bytes; 0: no budget, everything is admitted)."""

    def __init__(self, total: int, *, retry_after_s: int = 5):
        self.total = int(total)
        self.retry_after_s = retry_after_s
        self.used = 0
        self.peak = 0
        self.held: set[Reservation] = set()
        self._cv = threading.Condition()

    # ------------------------------------------------------------ admitting
    def check(self, need: Footprint, what: str = "this render") -> None:
        """413 (:class:`MemoryTooLarge`) when ``need`` is larger than the whole budget."""
        if self.total and need.total > self.total:
            raise MemoryTooLarge(
                [
                    FieldError(
                        "image",
                        f"{what} needs about {_size(need.total)} ({need.describe()}), more "
                        f"than this server's whole memory budget of {_size(self.total)} "
                        f"({SETTING}, {ENV})",
                    )
                ]
            )

    def _busy(self, need: Footprint, what: str) -> MemoryBusy:
        return MemoryBusy(
            f"{what} needs about {_size(need.total)} and the server's memory budget of "
            f"{_size(self.total)} ({SETTING}, {ENV}) has {_size(max(0, self.total - self.used))} "
            "free now; try again later",
            retry_after_s=self.retry_after_s,
        )

    def _try(self, need: Footprint, what: str) -> Reservation | None:
        """Under the lock: a reservation when it fits now."""
        n = need.total
        if self.total and self.used + n > self.total:
            return None
        res = Reservation(self, n, what)
        self.used += n
        self.peak = max(self.peak, self.used)
        self.held.add(res)
        return res

    def reserve(
        self,
        need: Footprint,
        *,
        wait_s: float,
        what: str = "this render",
        cancel: threading.Event | None = None,
    ) -> Reservation:
        """Hold ``need`` (blocking up to ``wait_s`` for room); 413/429 as the module says.
        A set ``cancel`` ends the wait with :class:`~tessera.errors.RenderCanceled` (a job
        canceled while it waits for room gives its runner slot back at once)."""
        self.check(need, what)
        deadline = time.monotonic() + max(0.0, wait_s)
        with self._cv:
            while True:
                if cancel is not None and cancel.is_set():
                    raise RenderCanceled("render canceled while waiting for memory")
                res = self._try(need, what)
                if res is not None:
                    return res
                left = deadline - time.monotonic()
                if left <= 0:
                    raise self._busy(need, what)
                self._cv.wait(left if cancel is None else min(left, CANCEL_POLL_S))

    async def reserve_async(
        self, need: Footprint, *, wait_s: float, what: str = "this render"
    ) -> Reservation:
        """:meth:`reserve` for the event loop: waits without holding a thread."""
        import asyncio  # here: a local render (tessera render) has no event loop

        self.check(need, what)
        deadline = time.monotonic() + max(0.0, wait_s)
        delay = 0.01
        while True:
            with self._cv:
                res = self._try(need, what)
            if res is not None:
                return res
            left = deadline - time.monotonic()
            if left <= 0:
                raise self._busy(need, what)
            await asyncio.sleep(min(delay, left))
            delay = min(delay * 2, 0.25)

    # ------------------------------------------------------------ holding
    def _resize(self, res: Reservation, nbytes: int) -> None:
        with self._cv:
            if res.released:
                return
            self.used += nbytes - res.nbytes
            res.nbytes = nbytes
            self.peak = max(self.peak, self.used)
            self._cv.notify_all()

    def _release(self, res: Reservation) -> None:
        with self._cv:
            if res.released:
                return
            res.released = True
            self.used -= res.nbytes
            self.held.discard(res)
            self._cv.notify_all()
        if res.nbytes >= TRIM_BYTES:
            _trim()

    def snapshot(self) -> dict:
        """For /metrics and tests: budget, bytes held, renders holding, peak."""
        with self._cv:
            return {
                "budget_bytes": self.total,
                "used_bytes": self.used,
                "renders": len(self.held),
                "peak_bytes": self.peak,
            }


# ---------------------------------------------------------------- the engine's side
_local = threading.local()


@contextlib.contextmanager
def holding(res: Reservation | None) -> Iterator[None]:
    """Mark this thread as running under ``res`` (admitted by the caller): renders it
    starts do not reserve again."""
    before = getattr(_local, "res", None)
    _local.res = res
    try:
        yield
    finally:
        _local.res = before


def held() -> Reservation | None:
    """The reservation this thread runs under (see :func:`holding`), if any."""
    return getattr(_local, "res", None)


@contextlib.contextmanager
def admit(
    budget: MemoryBudget | None,
    scene,
    *,
    wait_s: float | None,
    encode: bool = True,
    cancel: threading.Event | None = None,
) -> Iterator[Reservation | None]:
    """Around one render by the engine: the caller's reservation where this thread holds
    one, else a new one for ``scene`` (waiting up to ``wait_s``, None: an hour, or until
    ``cancel`` is set), released at the end. Without a budget: nothing."""
    outer = held()
    if outer is not None or budget is None:
        yield outer
        return
    res = budget.reserve(
        footprint(scene, encode=encode),
        wait_s=3600.0 if wait_s is None else wait_s,
        cancel=cancel,
    )
    try:
        with holding(res):
            yield res
    finally:
        res.release()


def scene_compiled(res: Reservation | None, scene, compiled_bytes: int) -> None:
    """After compiling: count the compiled arrays in place of the guess."""
    if res is not None:
        res.resize(footprint(scene, scene_bytes=compiled_bytes).total)

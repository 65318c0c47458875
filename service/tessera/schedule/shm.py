"""Tile results through shared memory: the process that asks for a tile owns a buffer per
calling thread, the process that renders it writes the pixels there, so the pixels do not
travel through a pipe or an RPC reply. Used by the render worker (``isolated.py``) and by a
Ray actor on the driver's own node (``cluster.py``)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from multiprocessing import shared_memory

import numpy as np

ATTACHED_KEPT = 16  # buffers a renderer keeps attached (the owner's come and go)


class ResultBuffers:
    """The owner's side: one growing buffer per calling thread, freed by ``release``."""

    def __init__(self) -> None:
        self._local = threading.local()
        self._all: list[shared_memory.SharedMemory] = []
        self._lock = threading.Lock()

    def get(self, nbytes: int) -> shared_memory.SharedMemory:
        """This thread's buffer, at least ``nbytes`` (replaced by a larger one as needed)."""
        shm = getattr(self._local, "shm", None)
        if shm is None or shm.size < nbytes:
            new = shared_memory.SharedMemory(create=True, size=max(nbytes, 1 << 16))
            with self._lock:
                if shm is not None:
                    self._all.remove(shm)
                    shm.close()
                    shm.unlink()
                self._all.append(new)
            shm = self._local.shm = new
        return shm

    @staticmethod
    def read(shm: shared_memory.SharedMemory, shape) -> np.ndarray:
        """A copy of the float32 pixels of ``shape`` the renderer wrote."""
        return np.ndarray(shape, dtype=np.float32, buffer=shm.buf).copy()

    def release(self) -> None:
        """Free every buffer (the scheduler is closing)."""
        with self._lock:
            for shm in self._all:
                shm.close()
                try:
                    shm.unlink()
                except FileNotFoundError:
                    pass
            self._all.clear()


class AttachedBuffers:
    """The renderer's side: buffers attached by name (the last few kept open)."""

    def __init__(self, untrack: bool) -> None:
        # untrack: this process has its own resource tracker (a Ray worker), which would
        # unlink the owner's buffer when this process ends; a ``spawn`` child shares its
        # parent's tracker and must not.
        self.untrack = untrack
        self._open: OrderedDict[str, shared_memory.SharedMemory] = OrderedDict()
        self._lock = threading.Lock()

    def write(self, name: str, pixels: np.ndarray) -> tuple:
        """Copy ``pixels`` into the owner's buffer ``name``; returns their shape."""
        dst = np.ndarray(pixels.shape, dtype=np.float32, buffer=self._attach(name).buf)
        dst[...] = pixels
        return pixels.shape

    def _attach(self, name: str) -> shared_memory.SharedMemory:
        with self._lock:
            shm = self._open.get(name)
            if shm is None:
                shm = self._open[name] = shared_memory.SharedMemory(name=name)
                if self.untrack:
                    from multiprocessing import resource_tracker

                    try:
                        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
                    except Exception:  # noqa: BLE001 - no tracker in this process
                        pass
                while len(self._open) > ATTACHED_KEPT:
                    self._open.popitem(last=False)[1].close()
            return shm


def pixel_bytes(cs) -> int:
    """Bytes a rendered pixel takes: float32 RGB, plus the passes of a variant with them
    (tessera/passes.py: RAW_FIELDS floats, kernels/entry/passes.cl's layout)."""
    from ..passes import RAW_FIELDS

    return 4 * (3 + (RAW_FIELDS if cs.features.passes else 0))

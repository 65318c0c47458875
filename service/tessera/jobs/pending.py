"""Scenes prepared when their jobs were accepted, kept until the runner renders them.

A job's scene is validated, its textures decoded and its meshes loaded once, at submit
(:class:`~tessera.scene.prepared.PreparedScene`); the job store keeps its canonical JSON.
:class:`PendingScenes` holds the prepared objects in memory, so the runner renders what
was accepted instead of validating and decoding it a second time. It is bounded (bytes
of canonical JSON, times a factor for the model, plus the decoded assets): past the
bound the oldest are dropped, and a job whose prepared scene is gone (dropped, or the
server restarted) is prepared again from its stored canonical JSON.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from ..scene.prepared import PreparedScene

MODEL_BYTES_PER_JSON_BYTE = 4
"""What a validated model costs in memory per byte of its canonical JSON (an estimate:
pydantic objects of a few fields each take some hundreds of bytes)."""

DEFAULT_MAX_BYTES = 256 << 20


def weight(prepared: PreparedScene) -> int:
    """Bytes keeping ``prepared`` in memory costs (estimated)."""
    model = MODEL_BYTES_PER_JSON_BYTE * len(prepared.canonical) if prepared.scene else 0
    return len(prepared.canonical) + model + prepared.asset_bytes()


class PendingScenes:
    """Job id -> its prepared scene, oldest dropped first past ``max_bytes``."""

    def __init__(self, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, tuple[PreparedScene, int]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def put(self, job_id: str, prepared: PreparedScene) -> bool:
        """Keep ``prepared`` for ``job_id``; False when it alone is above the bound."""
        w = weight(prepared)
        if w > self.max_bytes:
            return False
        with self._lock:
            old = self._items.pop(job_id, None)
            if old is not None:
                self._bytes -= old[1]
            self._items[job_id] = (prepared, w)
            self._bytes += w
            while self._bytes > self.max_bytes:
                _, (_, dropped) = self._items.popitem(last=False)
                self._bytes -= dropped
        return True

    def take(self, job_id: str) -> PreparedScene | None:
        """The prepared scene of ``job_id`` (removed), or None."""
        with self._lock:
            item = self._items.pop(job_id, None)
            if item is None:
                return None
            self._bytes -= item[1]
            return item[0]

    def discard(self, job_id: str) -> None:
        """Forget ``job_id`` (canceled before it ran)."""
        self.take(job_id)

    @property
    def nbytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._items)

"""Building a big document's objects without the cyclic garbage collector (the JSON
parser of ``scene/parse.py``, the typed decoder of ``scene/fastjson.py``)."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """No cyclic garbage collection while a document's objects are built: a million small
    containers trigger hundreds of full collections that find nothing (json.loads of a
    1M-object scene: 2.0 s with the collector, 0.9 s without). On the way out the objects
    alive are frozen (``gc.freeze``: never scanned again; they are JSON values, which hold
    no cycles, and are still freed when released), else the collector's first pass after
    re-enabling would scan them all once more (0.4 s per million)."""
    was = gc.isenabled()
    before = gc.get_count()[0]
    gc.disable()
    try:
        yield
    finally:
        if was:
            if gc.get_count()[0] - before > FREEZE_AFTER:
                _freeze()
            gc.enable()


FREEZE_AFTER = 100_000  # container objects built while paused: freeze only for big documents
_unfreeze_registered = False


def _freeze() -> None:
    """gc.freeze, undone at exit (frozen objects would be skipped by the final collection,
    which extension modules report as leaks)."""
    global _unfreeze_registered
    gc.freeze()
    if not _unfreeze_registered:
        import atexit

        atexit.register(gc.unfreeze)
        _unfreeze_registered = True

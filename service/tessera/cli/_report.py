"""Messages shared by the command modules."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from ..errors import FieldError
from . import EXIT_USAGE


def scene_errors(
    command: str, problem: str, source: str, errors: Sequence[FieldError], *, count: bool = False
) -> int:
    """Print ``tessera COMMAND: PROBLEM SOURCE:`` (``(N errors)`` before the colon with
    ``count``), then each error on a line of its own, on stderr; returns EXIT_USAGE."""
    n = len(errors)
    counted = f" ({n} error{'s' if n != 1 else ''})" if count else ""
    print(f"tessera {command}: {problem} {source}{counted}:", file=sys.stderr)
    for e in errors:
        print(str(e), file=sys.stderr)
    return EXIT_USAGE

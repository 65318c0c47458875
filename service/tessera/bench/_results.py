"""The command line and the output files shared by the ``python -m tessera.bench.NAME``
modules that measure one thing and write OUT/NAME.json and OUT/NAME.md."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def bench_parser(doc: str, *, out: str, repeats: int) -> argparse.ArgumentParser:
    """A parser described by ``doc``'s first line, with ``--out DIR`` (default ``out``)
    and ``--repeats N`` (default ``repeats``); the module adds its own flags."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--out", default=out)
    p.add_argument("--repeats", type=int, default=repeats)
    return p


def write_results(
    out: str | Path, name: str, result: dict[str, Any], markdown: Callable[[dict[str, Any]], str]
) -> str:
    """Write ``result`` to OUT/NAME.json, then its table ``markdown(result)`` to OUT/NAME.md
    (ending in one newline), making OUT; returns the table as ``markdown`` made it."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(result, indent=2))
    md = markdown(result)
    (folder / f"{name}.md").write_text(md if md.endswith("\n") else md + "\n")
    return md

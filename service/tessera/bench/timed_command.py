"""Runs a command and prints, as one JSON object, its wall time, its peak resident memory
(``ru_maxrss`` of this process's only child, in MB), its exit status and its output: a process
of its own per measurement, so one never sees another's peak (:mod:`tessera.bench.scale`).

    python -m tessera.bench.timed_command COMMAND [ARG ...]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time


def main(argv: list[str] | None = None) -> int:
    cmd = sys.argv[1:] if argv is None else argv
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True)
    wall = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    sys.stdout.write(
        json.dumps(
            {
                "wall": wall,
                "rss_mb": rss_mb,
                "rc": p.returncode,
                "out": p.stdout.decode(errors="replace"),
                "err": p.stderr.decode(errors="replace"),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A reference worker process of :meth:`tessera.bench.refcache.ReferenceCache.render_missing`:
reads a JSON list of :class:`~tessera.bench.refcache.RefJob` fields on stdin, renders each
into its cache file and prints ``[path, seconds]`` for it, one JSON line per job as it ends.

    python -m tessera.bench.ref_worker < jobs.json
"""

from __future__ import annotations

import json
import sys

from .refcache import RefJob, render_ref_job


def main() -> int:
    for job in json.loads(sys.stdin.read()):
        print(json.dumps(render_ref_job(RefJob(**job))), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

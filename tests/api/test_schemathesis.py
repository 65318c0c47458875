"""Schemathesis against /openapi.json of a real server (issue 11): every operation,
its coverage, fuzzing and stateful phases, every check but two, bounded to a few
minutes; 0 failures means 0 server errors and every status, header and body as
documented.

Left out, with reasons:

* ``positive_data_acceptance``: a schema-valid scene may still break a rule JSON
  Schema cannot state (``look_at`` must differ from ``eye``, a group's transform
  must be invertible), which is a correct 422;
* ``use_after_free``: ``DELETE /v1/jobs/{id}`` cancels a job, it does not delete it
  (the contract: the job stays readable, status ``canceled``).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from conftest import start_server

ST_TIMEOUT_S = 480
EXCLUDED = "positive_data_acceptance,use_after_free"


def _st() -> list[str]:
    exe = Path(sys.executable).with_name("st")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("st")
    if found is None:
        pytest.fail("schemathesis is not installed (it is in the test extra of pyproject.toml)")
    return [found]


def test_schemathesis_finds_nothing(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "data", env={"TESSERA_JOBS__MAX_QUEUED": "100000"})
    try:
        t0 = time.monotonic()
        r = subprocess.run(
            [
                *_st(),
                "run",
                srv.url + "/openapi.json",
                "--checks",
                "all",
                "--exclude-checks",
                EXCLUDED,
                "--max-examples",
                "40",
                "--seed",
                "11",
                "--request-timeout",
                "60",
                "--no-color",
            ],
            capture_output=True,
            text=True,
            timeout=ST_TIMEOUT_S,
            cwd=tmp_path,
        )
        took = time.monotonic() - t0
        out = r.stdout + r.stderr
        m = re.search(r"(\d+) generated, (\d+) passed", out)
        print(f"\nschemathesis: {m.group(0) if m else '?'} in {took:.0f} s")
        assert r.returncode == 0, out[-6000:]
        assert m is not None and m.group(1) == m.group(2), out[-3000:]
        metrics = httpx.get(srv.url + "/metrics", timeout=10).text
        five = [
            line
            for line in metrics.splitlines()
            if line.startswith("tessera_http_requests_total")
            and 'status="5' in line
            and 'route="/readyz"' not in line  # 503 until the engine is open
            and 'status="503"' not in line  # documented: engine starting / over capacity
        ]
        assert five == [], five
        assert "Traceback" not in srv.log(), srv.log()[-4000:]
    finally:
        srv.stop()

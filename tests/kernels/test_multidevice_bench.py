"""``tessera bench-devices`` runs end to end (tiny image, one repeat) and prints its table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_bench_devices_cli(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "tessera.cli",
            "bench-devices",
            "--configs",
            "one,two,fission",
            "--tiles",
            "32,128",
            "--repeats",
            "1",
            "--width",
            "200",
            "--height",
            "120",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert "2 PoCL devices (pthread x2, one pool)" in p.stdout
    assert "2 sub-devices of the CPU (fission)" in p.stdout
    assert "scheduler overhead, 1 PoCL CPU device, tile 128" in p.stdout
    results = json.loads(out.read_text())
    assert [r["config"] for r in results] == ["one", "two", "fission"]
    assert len(results[1]["devices"]) == 2 and len(results[2]["devices"]) == 2
    for r in results:
        assert set(r["tiles"]) == {"32", "128"}
        assert r["tiles"]["32"]["tiles"] == 7 * 4
    assert "gap_pct" in results[0]["overhead"]

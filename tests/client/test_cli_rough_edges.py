"""The command line as a newcomer meets it (issue 26), against a real server where a
server is part of the story: a ``--server`` without a scheme, a download to a suffix no
format has, a canceled job's hint, cached jobs' progress, device counters."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import tessera_client
from live_servers import slow_scene, small_scene
from test_client_cli import TIMEOUT_S, tessera


def test_server_without_a_scheme(live_server: Any) -> None:
    bare = live_server.url.removeprefix("http://")  # 127.0.0.1:PORT, as serve's flags read
    out = tessera("devices", "--server", bare)
    assert out.returncode == 0, out.stderr
    assert "cpu" in out.stdout
    env = tessera("status", env={"TESSERA_SERVER": bare})
    assert env.returncode == 0, env.stderr


def test_get_refuses_a_suffix_no_format_has(
    live_server: Any, tc: tessera_client.Client, tmp_path: Path
) -> None:
    job = tc.submit(small_scene(16, 12)).wait(timeout=TIMEOUT_S)
    gif = tmp_path / "x.gif"
    out = tessera("get", job.id, "-o", str(gif), server=live_server)
    assert out.returncode == 2, out.stderr
    assert "no .gif images" in out.stderr and "--format" in out.stderr
    assert not gif.exists()  # nothing written, least of all PNG bytes under .gif
    forced = tessera("get", job.id, "-o", str(gif), "--format", "png", server=live_server)
    assert forced.returncode == 0, forced.stderr  # said explicitly: the user's choice
    assert gif.read_bytes().startswith(b"\x89PNG")


def test_a_canceled_job_points_at_the_flag(
    live_server: Any, tc: tessera_client.Client, tmp_path: Path
) -> None:
    job = tc.submit(slow_scene())
    tc.cancel_job(job.id)
    out = tessera("get", job.id, "-o", str(tmp_path / "c.png"), server=live_server)
    assert out.returncode == 1 and "409 conflict" in out.stderr
    assert "--partial" in out.stderr and "?partial=1" not in out.stderr
    partial = tessera("get", job.id, "-o", str(tmp_path / "c.png"), "--partial", server=live_server)
    assert partial.returncode == 0, partial.stderr


def test_a_cached_job_says_so(live_server: Any, tc: tessera_client.Client, tmp_path: Path) -> None:
    scene = small_scene(24, 16)
    tc.submit(scene).wait(timeout=TIMEOUT_S)
    again = tc.submit(scene).wait(timeout=TIMEOUT_S)  # the same scene: from the cache
    assert again.raw.get("cache_hit") is True
    status = tessera("status", again.id, server=live_server)
    assert status.returncode == 0, status.stderr
    assert "from the result cache" in status.stdout and "0/0 tiles" not in status.stdout
    table = tessera("status", server=live_server)
    row = next(line for line in table.stdout.splitlines() if line.startswith(again.id))
    assert "cached" in row and "0/0" not in row


def test_device_counters_have_kernel_time_beside_tiles(
    live_server: Any, tc: tessera_client.Client
) -> None:
    tc.submit(small_scene(64, 48)).wait(timeout=TIMEOUT_S)
    data = json.loads(tessera("devices", "--json", server=live_server).stdout)
    worked = [d for d in data["devices"] if d["tiles"] > 0]
    assert worked, data
    for d in worked:  # the render worker's device time reaches the server's counters
        assert d["kernel_seconds"] > 0, d
        assert d["launches"] > 0, d

"""The client commands (``tessera submit/status/wait/get/cancel/devices``) in child
processes against a real server: exit statuses, what goes to stdout and stderr, files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import tessera_client
from live_servers import invalid_scene, slow_scene, small_scene

TIMEOUT_S = 240


def tessera(
    *args: str, server: Any = None, env: dict[str, str] | None = None, timeout: float = TIMEOUT_S
) -> subprocess.CompletedProcess[str]:
    """Run ``tessera ARGS`` (``--server`` from ``server`` when given); never raises on exit."""
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("TESSERA_")}
    full_env.update(env or {})
    cmd = [sys.executable, "-m", "tessera.cli", *args]
    if server is not None:
        cmd += ["--server", server.url]
    return subprocess.run(cmd, capture_output=True, text=True, env=full_env, timeout=timeout)


def write(tmp_path: Path, name: str, scene: dict[str, Any]) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(scene))
    return path


def test_submit_prints_ids_and_status_shows_the_job(
    live_server: Any, tc: tessera_client.Client, tmp_path: Path
) -> None:
    scene = write(tmp_path, "one.json", small_scene())
    out = tessera("submit", str(scene), "--priority", "3", "--name", "cli", server=live_server)
    assert out.returncode == 0, out.stderr
    (job_id,) = out.stdout.split()
    assert job_id.startswith("j_")
    tc.wait_job(job_id, timeout=TIMEOUT_S)
    status = tessera("status", job_id, server=live_server)
    assert status.returncode == 0, status.stderr
    assert "status    done" in status.stdout and "(cli)" in status.stdout
    assert "priority  3" in status.stdout and "rays" in status.stdout
    listing = tessera("status", "--status", "done", "--limit", "500", server=live_server)
    assert listing.returncode == 0 and job_id in listing.stdout
    as_json = json.loads(tessera("status", job_id, "--json", server=live_server).stdout)
    assert as_json["id"] == job_id and as_json["status"] == "done"


def test_submit_wait_writes_every_image(live_server: Any, tmp_path: Path) -> None:
    a = write(tmp_path, "a.json", small_scene(40, 30))
    b = write(tmp_path, "b.json", small_scene(30, 20))
    out_dir = tmp_path / "out"
    out = tessera(
        "submit",
        str(a),
        str(b),
        "--format",
        "jpeg",
        "--wait",
        "-o",
        str(out_dir),
        server=live_server,
    )
    assert out.returncode == 0, out.stderr
    assert len(out.stdout.split()) == 2
    assert sorted(p.name for p in out_dir.iterdir()) == ["a.jpg", "b.jpg"]
    assert (out_dir / "a.jpg").read_bytes().startswith(b"\xff\xd8\xff")
    # Progress went to stderr, one bar per scene, ending "done".
    assert "a.json [" in out.stderr and "b.json [" in out.stderr
    assert "tiles" in out.stderr and "done in" in out.stderr


def test_submit_invalid_scene_names_the_file_and_field(live_server: Any, tmp_path: Path) -> None:
    good = write(tmp_path, "good.json", small_scene())
    scene, path = invalid_scene()
    bad = write(tmp_path, "bad.json", scene)
    out = tessera("submit", str(good), str(bad), server=live_server)
    assert out.returncode == 2
    assert out.stdout == ""
    assert "invalid scene" in out.stderr and "422 scene_invalid" in out.stderr
    assert f"bad.json: {path}: Input should be greater than 0" in out.stderr
    missing = tessera("submit", str(tmp_path / "nope.json"), server=live_server)
    assert missing.returncode == 2 and "nope.json" in missing.stderr


def test_wait_shows_progress_then_saves(live_server: Any, tmp_path: Path) -> None:
    job_id = tessera(
        "submit",
        str(write(tmp_path, "w.json", small_scene(640, 480, samples=4))),
        server=live_server,
    ).stdout.strip()
    target = tmp_path / "w.exr"
    out = tessera("wait", job_id, "-o", str(target), server=live_server)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith(job_id)]
    assert lines, out.stderr
    assert "tiles" in lines[-1] and "rays/s" in lines[-1] and "done in" in lines[-1]
    assert "100.0%" in lines[-1]
    assert target.read_bytes().startswith(b"v/1\x01")  # EXR, from the file's suffix


def test_get_and_its_errors(live_server: Any, tc: tessera_client.Client, tmp_path: Path) -> None:
    job = tc.submit(small_scene(32, 24)).wait(timeout=TIMEOUT_S)
    png = tmp_path / "g.png"
    out = tessera("get", job.id, "-o", str(png), server=live_server)
    assert out.returncode == 0, out.stderr
    assert png.read_bytes().startswith(b"\x89PNG")
    tif = tmp_path / "g.tif"
    assert tessera("get", job.id, "-o", str(tif), server=live_server).returncode == 0
    assert tif.read_bytes()[:4] in (b"II*\x00", b"MM\x00*")
    missing = tessera("get", "j_nope", "-o", str(tmp_path / "x.png"), server=live_server)
    assert missing.returncode == 1
    assert "no job 'j_nope'" in missing.stderr and "404 not_found" in missing.stderr
    usage = tessera("get", job.id, server=live_server)  # -o is required
    assert usage.returncode == 2


def test_cancel(live_server: Any, tc: tessera_client.Client, tmp_path: Path) -> None:
    job = tc.submit(slow_scene())
    out = tessera("cancel", job.id, server=live_server)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"{job.id} canceled"
    again = tessera("cancel", job.id, server=live_server)
    assert again.returncode == 1 and "already canceled" in again.stderr
    waited = tessera("wait", job.id, "-q", server=live_server)
    assert waited.returncode == 1 and "canceled" in waited.stderr
    partial = tessera("get", job.id, "-o", str(tmp_path / "p.png"), server=live_server)
    assert partial.returncode == 1 and "409 conflict" in partial.stderr


def test_devices(live_server: Any) -> None:
    out = tessera("devices", server=live_server)
    assert out.returncode == 0, out.stderr
    assert "cpu" in out.stdout and "ok" in out.stdout
    data = json.loads(tessera("devices", "--json", server=live_server).stdout)
    assert data["devices"] and data["devices"][0]["healthy"] is True


def test_server_from_environment_and_unreachable(live_server: Any) -> None:
    out = tessera("devices", env={"TESSERA_SERVER": live_server.url})
    assert out.returncode == 0, out.stderr
    down = tessera("devices", "--server", "http://127.0.0.1:9")
    assert down.returncode == 1
    assert "cannot reach the server at http://127.0.0.1:9" in down.stderr
    # and how to point at one
    assert "--server URL" in down.stderr and "TESSERA_SERVER=URL" in down.stderr


def test_token(server_factory: Any) -> None:
    srv = server_factory(env={"TESSERA_API_KEYS": "cli-key"})
    refused = tessera("devices", server=srv)
    assert refused.returncode == 1
    assert "401 unauthorized" in refused.stderr and "--token" in refused.stderr
    wrong = tessera("status", "--token", "nope", server=srv)
    assert wrong.returncode == 1 and "unknown bearer token" in wrong.stderr
    assert tessera("devices", "--token", "cli-key", server=srv).returncode == 0
    assert tessera("status", server=srv, env={"TESSERA_TOKEN": "cli-key"}).returncode == 0


@pytest.mark.parametrize("command", ["submit", "status", "wait", "get", "cancel", "devices"])
def test_help(command: str) -> None:
    out = tessera(command, "--help")
    assert out.returncode == 0
    assert "--server" in out.stdout and "TESSERA_SERVER" in out.stdout
    assert "--token" in out.stdout and "TESSERA_TOKEN" in out.stdout

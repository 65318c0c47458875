"""``quality=`` / ``budget_ms=`` in the client library and ``--quality`` / ``--budget`` in
``tessera submit``: the forms accepted and refused, what goes into the request, what the
response headers and events become; then against a real server (``live_servers.py``)."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import tessera_client as tc
from live_servers import decode, small_scene
from test_client_cli import TIMEOUT_S, tessera, write

SCENE: dict[str, Any] = {
    "camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]},
    "image": {"width": 8, "height": 6},
    "objects": [{"type": "sphere", "radius": 1}],
}

# --------------------------------------------------------------------------- parsing


@pytest.mark.parametrize(
    "value,expected",
    [
        ("flip=0.01", {"metric": "flip", "target": 0.01}),
        ("PSNR=40", {"metric": "psnr", "target": 40.0}),
        (" rmse = 0.02 ", {"metric": "rmse", "target": 0.02}),
        ("rmse:1", {"metric": "rmse", "target": 1.0}),
        (("psnr", 100), {"metric": "psnr", "target": 100.0}),
        ({"metric": "flip", "target": 0.5}, {"metric": "flip", "target": 0.5}),
    ],
)
def test_quality_forms(value: Any, expected: dict) -> None:
    assert tc.parse_quality(value) == expected


@pytest.mark.parametrize(
    "value,message",
    [
        ("flip", "METRIC=TARGET"),
        ("=0.1", "METRIC=TARGET"),
        ("flip=", "METRIC=TARGET"),
        ("ssim=0.1", "unknown quality metric 'ssim'"),
        ("flip=abc", "must be a number"),
        ("flip=0", "greater than 0"),
        ("rmse=-1", "greater than 0"),
        ("flip=nan", "greater than 0"),
        ("flip=1.5", "in (0, 1]"),
        ("psnr=101", "at most 100 dB"),
        (("psnr",), "(metric, target)"),
        ({"metric": "flip"}, "exactly the keys"),
        ({"metric": "flip", "target": 0.1, "x": 1}, "exactly the keys"),
    ],
)
def test_bad_quality_says_why(value: Any, message: str) -> None:
    with pytest.raises(ValueError) as e:
        tc.parse_quality(value)
    assert message in str(e.value)


@pytest.mark.parametrize(
    "value,ms",
    [
        (200, 200.0),
        (0.5, 0.5),
        ("200ms", 200.0),
        ("200", 200.0),
        ("1.5s", 1500.0),
        (" 2 s", 2000.0),
        ("1e3ms", 1000.0),
        ("3600s", 3_600_000.0),
    ],
)
def test_budget_forms(value: Any, ms: float) -> None:
    assert tc.parse_budget(value) == ms


@pytest.mark.parametrize(
    "value,message",
    [
        ("fast", "like 200ms"),
        ("2h", "like 200ms"),
        ("-5ms", "like 200ms"),
        (0, "greater than 0"),
        ("0s", "greater than 0"),
        ("3601s", "at most one hour"),
        (float("inf"), "greater than 0"),
    ],
)
def test_bad_budget_says_why(value: Any, message: str) -> None:
    with pytest.raises(ValueError) as e:
        tc.parse_budget(value)
    assert message in str(e.value)


def test_bad_types_are_type_errors() -> None:
    with pytest.raises(TypeError):
        tc.parse_quality(0.01)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        tc.parse_budget(True)


# --------------------------------------------------------------------------- requests


def _recorder(response: httpx.Response) -> tuple[list[httpx.Request], tc.Client]:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return response

    return seen, tc.Client("http://tessera.test", transport=httpx.MockTransport(handler), retry=0)


def test_render_puts_quality_and_budget_in_the_scene_and_reads_the_headers() -> None:
    headers = {
        "content-type": "image/png",
        "x-passes": "4",
        "x-samples-used": "6.5000",
        "x-stop-reason": "target",
        "x-quality-metric": "flip",
        "x-quality-estimate": "0.00931",
        "x-quality-target": "0.01",
        "x-budget-ms": "200",
        "x-first-pass-over-budget": "0",
    }
    seen, client = _recorder(httpx.Response(200, content=b"png", headers=headers))
    original = copy.deepcopy(SCENE)
    result = client.render_result(SCENE, quality="flip=0.01", budget_ms="200ms")
    assert SCENE == original  # the caller's dict is left alone
    body = json.loads(seen[0].content)
    assert body["image"] == {
        "width": 8,
        "height": 6,
        "quality": {"metric": "flip", "target": 0.01},
        "budget_ms": 200.0,
    }
    assert (result.passes, result.samples_used, result.stop_reason) == (4, 6.5, "target")
    assert (result.quality_metric, result.quality_estimate, result.quality_target) == (
        "flip",
        0.00931,
        0.01,
    )
    assert result.budget_ms == 200.0 and result.first_pass_over_budget is False
    # without them: the scene goes as it is, and the progressive fields stay None
    seen2, client2 = _recorder(httpx.Response(200, content=b"png"))
    plain = client2.render_result(SCENE)
    assert json.loads(seen2[0].content) == SCENE
    assert plain.passes is None and plain.stop_reason is None and plain.budget_ms is None


def test_budget_alone_and_a_scene_without_image() -> None:
    seen, client = _recorder(httpx.Response(200, content=b"png"))
    scene = {k: v for k, v in SCENE.items() if k != "image"}
    client.render(scene, budget_ms=50)
    assert json.loads(seen[0].content)["image"] == {"budget_ms": 50.0}


def test_bad_values_fail_before_any_request() -> None:
    seen, client = _recorder(httpx.Response(200, content=b"png"))
    with pytest.raises(ValueError, match="unknown quality metric"):
        client.render(SCENE, quality="ssim=0.9")
    with pytest.raises(ValueError, match="like 200ms"):
        client.submit(SCENE, budget_ms="soon")
    with pytest.raises(ValueError, match="CS1230"):
        client.render({"globalData": {}, "cameraData": {}}, quality="flip=0.1")
    assert seen == []


def test_submit_applies_them_to_every_scene_and_parses_pass_events() -> None:
    job = {"id": "j_1", "status": "running", "progress": {"tiles_done": 1, "tiles_total": 1}}
    done = {**job, "status": "done", "stats": {"passes": 3, "stop_reason": "target"}}
    stream = (
        f"event: status\ndata: {json.dumps(job)}\n\n"
        'event: pass\ndata: {"passes": 1, "samples": 1, "samples_mean": 1.0, "estimate": null, '
        '"seconds": 0.01, "metric": "psnr", "target": 40}\n\n'
        'event: pass\ndata: {"passes": 2, "samples": 2, "samples_mean": 2.0, "estimate": 38.5, '
        '"seconds": 0.02, "metric": "psnr", "target": 40, "new_field": 1}\n\n'
        f"event: done\ndata: {json.dumps(done)}\n\n"
    ).encode()
    bodies: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.method == "POST":
            bodies.append(json.loads(request.content))
            jobs = [{"id": f"j_{i}", "status": "queued"} for i in (1, 2)]
            return httpx.Response(202, json={"jobs": jobs, "ids": ["j_1", "j_2"]})
        return httpx.Response(200, content=stream, headers={"content-type": "text/event-stream"})

    client = tc.Client("http://tessera.test", transport=httpx.MockTransport(handler), retry=0)
    jobs = client.submit([SCENE, SCENE], quality=("psnr", 40), budget_ms=1000)
    for scene in bodies[0]["scenes"]:
        assert scene["image"]["quality"] == {"metric": "psnr", "target": 40.0}
        assert scene["image"]["budget_ms"] == 1000.0
    events = list(jobs[0].events())
    passes = [e for e in events if isinstance(e, tc.PassEvent)]
    assert [(p.passes, p.estimate, p.metric, p.target) for p in passes] == [
        (1, None, "psnr", 40),
        (2, 38.5, "psnr", 40),
    ]
    assert passes[1].raw["new_field"] == 1 and passes[1].type == "pass"
    assert jobs[0].status == "done" and jobs[0].stats is not None
    assert jobs[0].stats.raw["passes"] == 3


# --------------------------------------------------------------------------- a real server


def test_live_quality_render(tc_live: tc.Client) -> None:
    r = tc_live.render_result(small_scene(48, 32), quality="rmse=0.03", format="png")
    assert r.passes is not None and r.passes >= 2
    assert r.stop_reason in ("target", "converged", "max_samples")
    assert r.quality_metric == "rmse" and r.quality_target == 0.03
    assert r.samples_used is not None and r.samples_used >= 2
    if r.stop_reason == "target":
        assert r.quality_estimate is not None and r.quality_estimate <= 0.03


def test_live_budget_too_small_returns_the_first_pass(tc_live: tc.Client) -> None:
    scene = small_scene(48, 32)
    plain = tc_live.render(scene, format="exr")
    r = tc_live.render_result(scene, budget_ms=0.001, format="exr")
    assert (r.passes, r.stop_reason, r.first_pass_over_budget) == (1, "budget", True)
    assert r.quality_estimate is None
    assert np.array_equal(decode(r.data, ".exr"), decode(plain, ".exr"))  # pass 1 = classic


def test_live_job_with_quality_records_how_it_stopped(tc_live: tc.Client) -> None:
    job = tc_live.submit(small_scene(48, 32), quality="psnr=30").wait(timeout=TIMEOUT_S)
    assert job.status == "done", job.error
    raw = job.stats.raw if job.stats is not None else {}
    assert raw["error_metric"] == "psnr" and raw["error_target"] == 30
    assert raw["stop_reason"] in ("target", "converged", "max_samples") and raw["passes"] >= 2
    if raw["stop_reason"] == "target":
        assert raw["error_estimate"] >= 30


def test_cli_submit_quality_and_budget(live_server: Any, tmp_path: Path) -> None:
    scene = write(tmp_path, "q.json", small_scene(40, 30))
    out_dir = tmp_path / "out"
    out = tessera(
        "submit",
        str(scene),
        "--quality",
        "flip=0.2",
        "--budget",
        "30s",
        "--wait",
        "-o",
        str(out_dir),
        "--json",
        server=live_server,
    )
    assert out.returncode == 0, out.stderr
    (job,) = json.loads(out.stdout)
    assert (out_dir / "q.png").read_bytes().startswith(b"\x89PNG")
    with tc.Client(live_server.url) as client:
        stats = client.get_job(job["id"]).stats
    assert stats is not None and stats.raw["error_metric"] == "flip"
    assert stats.raw["error_target"] == 0.2 and stats.raw["budget_ms"] == 30000
    assert stats.raw["stop_reason"] in ("target", "budget", "converged", "max_samples")
    for args, message in (
        (["--quality", "ssim=0.1"], "unknown quality metric 'ssim'"),
        (["--quality", "flip=3"], "in (0, 1]"),
        (["--budget", "soon"], "like 200ms or 1.5s"),
    ):
        bad = tessera("submit", str(scene), *args, server=live_server)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
        assert bad.stdout == ""


@pytest.fixture
def tc_live(live_server: Any):
    with tc.Client(live_server.url) as client:
        yield client

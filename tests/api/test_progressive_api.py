"""POST /v1/render with image.quality / image.budget_ms: the progressive headers, the
first pass when the budget cannot fit one, and 422s naming the field and the rule."""

from __future__ import annotations

import httpx
import numpy as np
from helpers import decode, spec_scene, variant

NO_CACHE = {"Cache-Control": "no-cache, no-store"}


def test_quality_request_meets_its_estimate_and_says_how(client: httpx.Client) -> None:
    scene = variant(spec_scene(48, 32), 951)
    scene["image"]["quality"] = {"metric": "rmse", "target": 0.02}
    r = client.post("/v1/render", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    h = r.headers
    assert h["x-stop-reason"] in ("target", "converged", "max_samples")
    assert int(h["x-passes"]) >= 2 and float(h["x-samples-used"]) >= 2
    assert h["x-quality-metric"] == "rmse" and float(h["x-quality-target"]) == 0.02
    if h["x-stop-reason"] == "target":
        assert float(h["x-quality-estimate"]) <= 0.02


def test_budget_too_small_for_one_pass_returns_the_first_pass(client: httpx.Client) -> None:
    scene = variant(spec_scene(48, 32), 952)
    plain = client.post("/v1/render?format=exr32", json=scene, headers=NO_CACHE)
    scene["image"]["budget_ms"] = 0.001
    r = client.post("/v1/render?format=exr32", json=scene, headers=NO_CACHE)
    assert r.status_code == 200, r.text
    assert r.headers["x-stop-reason"] == "budget" and r.headers["x-passes"] == "1"
    assert r.headers["x-first-pass-over-budget"] == "1"
    assert r.headers["x-quality-estimate"] == "none"
    assert np.array_equal(decode(r.content, "exr32"), decode(plain.content, "exr32"))


def test_bad_quality_fields_are_422_naming_field_and_rule(client: httpx.Client) -> None:
    for image, path, rule in (
        ({"quality": {"metric": "ssim", "target": 0.1}}, "image.quality.metric", "rmse"),
        ({"quality": {"metric": "rmse", "target": 3}}, "image.quality", "(0, 1]"),
        ({"budget_ms": -5}, "image.budget_ms", "greater than 0"),
    ):
        scene = spec_scene(8, 8)
        scene["image"].update(image)
        r = client.post("/v1/render", json=scene, headers=NO_CACHE)
        assert r.status_code == 422, r.text
        errors = r.json()["error"]["errors"] if "error" in r.json() else r.json()["errors"]
        assert any(e["path"] == path and rule in e["message"] for e in errors), errors

"""POST /v1/estimate against a real server: the answer's shape and that its prediction
is of the render's order, every body form, and the validation errors (each naming its
path and rule). The arithmetic of the prediction is checked with a fake clock in
tests/unit/test_estimate_model.py."""

from __future__ import annotations

import json
import re
from pathlib import Path

import httpx
from helpers import spec_scene

DOC = Path(__file__).resolve().parents[2] / "docs" / "scene-format.md"


def animated(w: int = 48, h: int = 27) -> dict:
    section = DOC.read_text().split("## Animation (a Tessera extension of version 1)")[1]
    doc = json.loads(re.search(r"```json\n(.*?)```", section, re.S).group(1))
    doc["image"].update(width=w, height=h)
    return doc


def test_an_estimate_of_a_scene(client: httpx.Client) -> None:
    r = client.post("/v1/estimate", json=spec_scene(320, 240))
    assert r.status_code == 200, r.text
    e = r.json()
    assert e["frames"] == 1 and e["scenes"] == 1
    assert e["seconds"] == e["total_seconds"] > 0
    (part,) = e["parts"]
    assert part["method"] == "measured"  # 76,800 pixel-samples: rendered whole
    assert (
        abs(
            part["compile_seconds"] + part["render_seconds"] + part["encode_seconds"] - e["seconds"]
        )
        < 1e-5
    )


def test_a_sequence_and_a_batch(client: httpx.Client) -> None:
    r = client.post("/v1/estimate", json={"scene": animated(), "frames": "1-48x2"})
    assert r.status_code == 200, r.text
    e = r.json()
    assert e["frames"] == 24 and [p["frame"] for p in e["parts"]] == [1, 25, 47]
    assert abs(e["total_seconds"] - 24 * e["seconds"]) < 1e-5
    r = client.post("/v1/estimate", json={"scenes": [spec_scene(32, 32), spec_scene(64, 64)]})
    assert r.status_code == 200, r.text
    e = r.json()
    assert e["scenes"] == 2 and e["frames"] == 2 and len(e["parts"]) == 2


def test_the_errors_name_the_field(client: httpx.Client) -> None:
    cases = [
        ({"scene": spec_scene(), "frames": "1-48"}, "frames", "the scene has no animation block"),
        ({"scene": animated(), "frames": "9-1"}, "frames", "ends before it starts"),
        ({"scene": animated(), "frames": 5}, "frames", "must be a frame list"),
        ({"scenes": []}, "scenes", "must be a non-empty list"),
        ({"scenes": [spec_scene()], "x": 1}, "x", "unknown key beside scenes"),
        (
            {"scenes": [{"camera": {"eye": [0, 0, 1]}}]},
            "scenes[0].camera.look_at",
            "Field required",
        ),
    ]
    for body, path, says in cases:
        r = client.post("/v1/estimate", json=body)
        assert r.status_code == 422, (body, r.text)
        errors = r.json()["error"]["errors"]
        assert any(e["path"] == path and says in e["message"] for e in errors), (path, errors)

"""Every limit error names the setting (and its environment variable) that raises it, and
``GET /v1/limits`` reports the limits in force (docs/api-contract.md "Limits").

In-process app with a fake engine and small limits: each case trips one limit over HTTP
and reads the answer. The real-server tests (test_limits.py, test_hostile.py) check the
same refusals against the real engine.
"""

from __future__ import annotations

import asyncio
import base64
import json
from typing import Any

import httpx
import pytest
from fake_engine import FakeEngine
from helpers import spec_scene
from tessera.api import create_app
from tessera.api.errors import name_setting
from tessera.settings import Limits, Settings
from test_hostile import png

SMALL = {
    "max_objects": 5,
    "max_lights": 2,
    "max_materials": 3,
    "max_textures": 1,
    "max_pixels": 64 * 64,
    "max_depth_x_samples": 8,
    "max_json_depth": 10,
    "max_string_chars": 40,
    "max_body_bytes": 64 * 1024,
    "max_batch": 2,
    "max_texture_bytes": 1000,
    "max_scene_bytes": 600,
}


def _scene(**top: Any) -> dict:
    scene = spec_scene(16, 16)
    scene.update(top)
    return scene


def _image(**image: Any) -> dict:
    scene = spec_scene(16, 16)
    scene["image"].update(image)
    return scene


def _deep() -> dict:
    scene = spec_scene(16, 16)
    nested: Any = {"type": "sphere"}
    for _ in range(8):
        nested = {"type": "group", "children": [nested]}
    scene["objects"] = [nested]
    return scene


def _textured() -> dict:
    scene = spec_scene(16, 16)
    scene["textures"] = {"t": {"data": base64.b64encode(png(64, 64)).decode()}}
    scene["materials"]["red"]["texture"] = {"image": "t"}
    return scene


LIGHT = {"type": "point", "position": [0, 1, 0], "color": [1, 1, 1]}

# (case, route, body, the setting its refusal must name)
CASES = [
    ("objects", "/v1/render", _scene(objects=[{"type": "sphere"}] * 6), "limits.max_objects"),
    ("lights", "/v1/render", _scene(lights=[LIGHT] * 3), "limits.max_lights"),
    (
        "materials",
        "/v1/render",
        _scene(materials={f"m{i}": {} for i in range(4)}),
        "limits.max_materials",
    ),
    (
        "textures",
        "/v1/render",
        _scene(textures={"a": {"data": "x"}, "b": {"data": "y"}}),
        "limits.max_textures",
    ),
    ("pixels", "/v1/render", _image(width=65, height=64), "limits.max_pixels"),
    ("depth x samples", "/v1/render", _image(max_depth=5, samples=4), "limits.max_depth_x_samples"),
    ("json depth", "/v1/render", _deep(), "limits.max_json_depth"),
    ("string", "/v1/render", _scene(name="n" * 41), "limits.max_string_chars"),
    (
        "body",
        "/v1/render",
        _scene(pad="x" * 20, objects=[{"type": "sphere"}] * 2, blob=["y" * 39] * 2000),
        "limits.max_body_bytes",
    ),
    ("batch", "/v1/jobs", {"scenes": [spec_scene(8, 8)] * 3}, "limits.max_batch"),
    ("texture size", "/v1/render", _textured(), "limits.max_texture_bytes"),
    (
        "compiled size",
        "/v1/render",
        _scene(objects=[{"type": "sphere"}] * 5),
        "limits.max_scene_bytes",
    ),
]


def _env(setting: str) -> str:
    return "TESSERA_" + setting.upper().replace(".", "__")


def _run(settings: Settings, script) -> Any:
    async def main() -> Any:
        app = create_app(settings, engine_factory=lambda s: FakeEngine())
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://app") as client:
                return await script(client)

    return asyncio.run(main())


@pytest.fixture(scope="module")
def answers(tmp_path_factory: pytest.TempPathFactory) -> dict[str, httpx.Response]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("lim") / "data", limits=SMALL)

    async def script(c: httpx.AsyncClient) -> dict[str, httpx.Response]:
        out = {}
        for case, route, body, _ in CASES:
            out[case] = await c.post(route, content=json.dumps(body).encode())
        out["/v1/limits"] = await c.get("/v1/limits")
        return out

    return _run(settings, script)


@pytest.mark.parametrize(
    ("case", "setting"), [(c[0], c[3]) for c in CASES], ids=[c[0] for c in CASES]
)
def test_a_limit_error_names_its_setting(answers: dict, case: str, setting: str) -> None:
    r = answers[case]
    assert r.status_code in (413, 422), r.text
    body = r.json()["error"]
    assert body["code"] in ("limit_exceeded", "scene_invalid"), body
    texts = [body["message"]] + [e["message"] for e in body["errors"]]
    assert any(setting in t and _env(setting) in t for t in texts), texts


def test_the_limits_endpoint_reports_what_is_in_force(answers: dict) -> None:
    r = answers["/v1/limits"]
    assert r.status_code == 200, r.text
    limits = r.json()["limits"]
    for name, value in SMALL.items():
        entry = limits[f"limits.{name}"]
        assert entry["value"] == value
        assert entry["env"] == _env(f"limits.{name}")
        assert entry["description"]
    assert limits["limits.sync_timeout_s"]["value"] == Limits().sync_timeout_s
    assert limits["http.body_timeout_s"]["env"] == "TESSERA_HTTP__BODY_TIMEOUT_S"
    assert limits["jobs.max_queued"]["setting"] == "jobs.max_queued"


def test_the_defaults_admit_a_million_primitives() -> None:
    # the README's promise: scenes of millions of primitives over HTTP too, the bodies
    # they take (75 MB for a million spheres with centres) and a worker that parses them
    lim = Limits()
    assert lim.max_objects >= 1_000_000
    assert lim.max_body_bytes >= 113 * 10**6
    assert lim.worker_memory_bytes >= 3 * 2**30


@pytest.mark.parametrize(
    ("message", "named"),
    [
        ("the render took longer than this server's limit of 120 s", "limits.sync_timeout_s"),
        (
            "request headers of 20000 bytes are above this server's limit of 16384",
            "http.max_header_bytes",
        ),
        (
            "the request body did not arrive within this server's limit of 60 s",
            "http.body_timeout_s",
        ),
        ("the job queue is full (1000 of 1000 queued)", "jobs.max_queued"),
        (
            "the request needed more memory than a worker process may use",
            "limits.worker_memory_bytes",
        ),
        (
            "the scene expands to more than 1001000 groups, lights and primitives",
            "limits.max_lights",
        ),
    ],
)
def test_messages_raised_outside_a_scene_name_their_setting(message: str, named: str) -> None:
    out = name_setting(message)
    assert out.startswith(message) and named in out and _env(named) in out
    assert name_setting(out) == out  # named once


def test_other_messages_are_left_alone() -> None:
    assert name_setting("objects[0].radius: Input should be greater than 0") == (
        "objects[0].radius: Input should be greater than 0"
    )

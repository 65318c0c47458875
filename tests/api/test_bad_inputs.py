"""Bad requests against a real server: malformed JSON, wrong types, each scene rule (422
with the JSON path), bad formats, unknown ids. None of them renders anything."""

from __future__ import annotations

import copy
from collections.abc import Callable

import httpx
import pytest
from helpers import spec_scene

Mutation = Callable[[dict], object]


def _spot(**kw: object) -> dict:
    return {
        "type": "spot",
        "position": [0, 1, 0],
        "direction": [0, -1, 0],
        "color": [1, 1, 1],
        **kw,
    }


# (mutation of the spec scene, a path the error must name); one case per rule of the format.
SCENE_RULES: dict[str, tuple[Mutation, str]] = {
    "unknown key": (lambda s: s.update(colour=1), "colour"),
    "version 2": (lambda s: s.update(version=2), "version"),
    "camera missing": (lambda s: s.pop("camera"), "camera"),
    "camera wrong type": (lambda s: s.update(camera="front"), "camera"),
    "look_at == eye": (lambda s: s["camera"].update(look_at=s["camera"]["eye"]), "camera"),
    "up parallel": (lambda s: s["camera"].update(up=[0, 0, 1]), "camera"),
    "fov_y 180": (lambda s: s["camera"].update(fov_y=180), "camera.fov_y"),
    "width 0": (lambda s: s["image"].update(width=0), "image.width"),
    "width a string": (lambda s: s["image"].update(width="wide"), "image.width"),
    "height a float": (lambda s: s["image"].update(height=10.5), "image.height"),
    "samples not square": (lambda s: s["image"].update(samples=2), "image.samples"),
    "adaptive not above samples": (
        lambda s: s["image"].update(samples=4, adaptive={"threshold": 0.1, "max_samples": 4}),
        "image",
    ),
    "max_depth 17": (lambda s: s["image"].update(max_depth=17), "image.max_depth"),
    "encoding": (lambda s: s["image"].update(encoding="gamma"), "image.encoding"),
    "shadows not bool": (lambda s: s["image"].update(shadows="maybe"), "image.shadows"),
    "negative colour": (lambda s: s.update(ambient=[-0.1, 0, 0]), "ambient[0]"),
    "colour of 2": (lambda s: s.update(ambient=[0.1, 0]), "ambient[2]"),
    "coefficient < 0": (lambda s: s.update(coefficients={"ka": -1}), "coefficients.ka"),
    "light type": (lambda s: s["lights"].append({"type": "area", "color": [1, 1, 1]}), "lights[2]"),
    "zero direction": (
        lambda s: s["lights"].append(
            {"type": "directional", "direction": [0, 0, 0], "color": [1, 1, 1]}
        ),
        "lights[2].direction",
    ),
    "penumbra > angle": (lambda s: s["lights"].append(_spot(angle=10, penumbra=20)), "lights[2]"),
    "spot angle > 90": (lambda s: s["lights"].append(_spot(angle=95)), "lights[2].angle"),
    "attenuation < 0": (
        lambda s: s["lights"][0].update(attenuation=[1, -1, 0]),
        "lights[0].attenuation[1]",
    ),
    "unknown material": (lambda s: s["objects"][1].update(material="gold"), "objects[1].material"),
    "shininess < 0": (
        lambda s: s["materials"]["red"].update(shininess=-1),
        "materials.red.shininess",
    ),
    "ior 0": (lambda s: s["materials"]["red"].update(ior=0), "materials.red.ior"),
    "unknown texture": (
        lambda s: s["materials"]["red"].update(texture={"image": "wood"}),
        "materials.red.texture.image",
    ),
    "texture data and path": (
        lambda s: s.update(textures={"t": {"data": "AA==", "path": "a.png"}}),
        "textures.t",
    ),
    "texture path ..": (
        lambda s: s.update(textures={"t": {"path": "../etc/passwd"}}),
        "textures.t",
    ),
    "texture not an image": (
        lambda s: s.update(textures={"t": {"data": "AAAA"}}),
        "textures.t.data",
    ),
    "texture path on a server without a texture folder": (
        lambda s: s.update(textures={"t": {"path": "wood.png"}}),
        "textures.t.path",
    ),
    "radius 0": (lambda s: s["objects"][1].update(radius=0), "objects[1].radius"),
    "shape type": (lambda s: s["objects"].append({"type": "torus"}), "objects[3]"),
    "box min >= max": (
        lambda s: s["objects"][2]["children"][0].update(min=[1, 0, 0], max=[0, 1, 1]),
        "objects[2].children[0]",
    ),
    "cylinder y0 >= y1": (
        lambda s: s["objects"].append({"type": "cylinder", "y0": 1, "y1": 0}),
        "objects[3]",
    ),
    "cone y0 == y1": (
        lambda s: s["objects"].append({"type": "cone", "y0": 1, "y1": 1}),
        "objects[3]",
    ),
    "plane zero normal": (lambda s: s["objects"][0].update(normal=[0, 0, 0]), "objects[0].normal"),
    "two ops in one": (
        lambda s: s["objects"][1].update(transform=[{"translate": [1, 0, 0], "scale": 2}]),
        "objects[1].transform[0]",
    ),
    "zero scale": (
        lambda s: s["objects"][1].update(transform=[{"scale": [1, 0, 1]}]),
        "objects[1].transform[0]",
    ),
    "zero rotation axis": (
        lambda s: s["objects"][1].update(transform=[{"rotate": {"axis": [0, 0, 0], "angle": 3}}]),
        "objects[1].transform[0].rotate.axis",
    ),
    "singular matrix": (
        lambda s: s["objects"][1].update(
            transform=[{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]]}]
        ),
        "objects[1].transform",
    ),
    "matrix not affine": (
        lambda s: s["objects"][1].update(
            transform=[{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}]
        ),
        "objects[1].transform[0]",
    ),
    "bad child in a group": (
        lambda s: s["objects"][2]["children"].append({"type": "sphere", "radius": -2}),
        "objects[2].children[1].radius",
    ),
    "material on a group": (
        lambda s: s["objects"][2].update(material="red"),
        "objects[2].material",
    ),
    "objects not a list": (lambda s: s.update(objects={"a": 1}), "objects"),
}


def _renders(client: httpx.Client) -> float:
    """Renders the server finished so far (sync and jobs, every outcome), from /metrics."""
    total = 0.0
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("tessera_renders_total{"):
            total += float(line.rsplit(" ", 1)[1])
    return total


def _assert_error(r: httpx.Response, status: int, code: str, path: str | None = None) -> dict:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json")
    err = r.json()["error"]
    assert err["code"] == code, err
    assert err["message"]
    if path is not None:
        paths = [e["path"] for e in err["errors"]]
        assert path in paths, (path, paths)
    return err


@pytest.mark.parametrize("rule", list(SCENE_RULES))
def test_each_scene_rule_is_a_422_with_its_path(client: httpx.Client, rule: str) -> None:
    mutate, path = SCENE_RULES[rule]
    scene = copy.deepcopy(spec_scene(16, 16))
    mutate(scene)
    _assert_error(client.post("/v1/render", json=scene), 422, "scene_invalid", path)
    # the same scene inside a job body names it under "scene"
    prefixed = "scene" + (path if path.startswith("[") else "." + path)
    _assert_error(client.post("/v1/jobs", json={"scene": scene}), 422, "scene_invalid", prefixed)


def test_invalid_scenes_are_never_started(client: httpx.Client) -> None:
    before_renders = _renders(client)
    before_jobs = client.get("/v1/jobs").json()["total"]
    for mutate, _ in SCENE_RULES.values():
        scene = copy.deepcopy(spec_scene(16, 16))
        mutate(scene)
        assert client.post("/v1/render", json=scene).status_code == 422
        assert client.post("/v1/jobs", json={"scene": scene}).status_code == 422
    assert client.get("/v1/jobs").json()["total"] == before_jobs
    assert _renders(client) == before_renders


@pytest.mark.parametrize(
    ("body", "why"),
    [
        (b"{bad", "syntax"),
        (b"", "empty"),
        (b"   ", "blank"),
        (b'{"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}', "truncated"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b'{"a": 1} trailing', "trailing data"),
    ],
)
def test_malformed_json_is_a_400(client: httpx.Client, body: bytes, why: str) -> None:
    headers = {"Content-Type": "application/json"}
    _assert_error(client.post("/v1/render", content=body, headers=headers), 400, "malformed_json")
    _assert_error(client.post("/v1/jobs", content=body, headers=headers), 400, "malformed_json")


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_are_a_422_with_the_path(client: httpx.Client, literal: str) -> None:
    body = (
        '{"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0]}, "image": {"width": 8, "height": 8},'
        f' "objects": [{{"type": "sphere", "radius": {literal}}}]}}'
    )
    _assert_error(
        client.post("/v1/render", content=body), 422, "scene_invalid", "objects[0].radius"
    )


@pytest.mark.parametrize("body", ["[]", '"scene"', "42", "null", "true"])
def test_a_scene_must_be_an_object(client: httpx.Client, body: str) -> None:
    _assert_error(client.post("/v1/render", content=body), 422, "scene_invalid", "")
    assert client.post("/v1/jobs", content=body).status_code == 422


@pytest.mark.parametrize(
    ("body", "path"),
    [
        ({}, "scene"),
        ({"scene": {}, "scenes": [{}]}, "scene"),
        ({"scenes": []}, "scenes"),
        ({"scene": "x"}, "scene"),
        ({"scene": None, "scenes": "x"}, "scenes"),
        ({"scene": "SCENE", "priority": "high"}, "priority"),
        ({"scene": "SCENE", "priority": 10**6}, "priority"),
        ({"scene": "SCENE", "name": 3}, "name"),
        ({"scene": "SCENE", "client_token": ""}, "client_token"),
        ({"scene": "SCENE", "colour": 1}, "colour"),
    ],
)
def test_bad_job_envelopes(client: httpx.Client, body: dict, path: str) -> None:
    body = {k: (spec_scene(8, 8) if v == "SCENE" else v) for k, v in body.items()}
    _assert_error(client.post("/v1/jobs", json=body), 422, "scene_invalid", path)


def test_batch_errors_name_the_frame(client: httpx.Client) -> None:
    good = spec_scene(8, 8)
    bad = copy.deepcopy(good)
    bad["objects"][1]["radius"] = -1
    worse = copy.deepcopy(good)
    worse["image"]["width"] = "x"
    r = client.post("/v1/jobs", json={"scenes": [good, bad, good, worse]})
    err = _assert_error(r, 422, "scene_invalid", "scenes[1].objects[1].radius")
    assert "scenes[3].image.width" in [e["path"] for e in err["errors"]]


@pytest.mark.parametrize("fmt", ["bmp", "gif", "", "png2"])
def test_unknown_format_query_is_a_400(client: httpx.Client, fmt: str) -> None:
    r = client.post(f"/v1/render?format={fmt}", json=spec_scene(8, 8))
    _assert_error(r, 400, "bad_format", "format")
    r = client.post("/v1/jobs", json={"scene": spec_scene(8, 8), "format": fmt or "?"})
    _assert_error(r, 400, "bad_format", "format")


@pytest.mark.parametrize("accept", ["text/html", "application/json", "image/gif", "image/png;q=0"])
def test_unacceptable_accept_is_a_406(client: httpx.Client, accept: str) -> None:
    r = client.post("/v1/render", json=spec_scene(8, 8), headers={"Accept": accept})
    _assert_error(r, 406, "bad_format")


def test_unknown_job_ids_are_404(client: httpx.Client) -> None:
    for method, path in [
        ("GET", "/v1/jobs/j_0000000000000000"),
        ("DELETE", "/v1/jobs/j_0000000000000000"),
        ("GET", "/v1/jobs/j_0000000000000000/image"),
        ("GET", "/v1/jobs/j_0000000000000000/image?partial=1"),
        ("GET", "/v1/jobs/j_0000000000000000/events"),
        ("GET", "/v1/jobs/nonsense"),
        ("GET", "/v1/examples/no_such_example"),
        ("GET", "/v1/no_such_route"),
    ]:
        _assert_error(client.request(method, path), 404, "not_found")


def test_bad_query_parameters_are_422(client: httpx.Client) -> None:
    _assert_error(client.get("/v1/jobs?limit=0"), 422, "invalid_request", "limit")
    _assert_error(client.get("/v1/jobs?limit=abc"), 422, "invalid_request", "limit")
    _assert_error(client.get("/v1/jobs?offset=-1"), 422, "invalid_request", "offset")
    _assert_error(client.get("/v1/jobs?status=finished"), 422, "invalid_request", "status")


def test_wrong_method_is_405(client: httpx.Client) -> None:
    r = client.get("/v1/render")
    assert r.status_code == 405
    assert r.json()["error"]["code"] == "method_not_allowed"

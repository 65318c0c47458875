"""``GET /v1/formats``: the server lists the one table of file formats
(tessera.formats.table), and every output format it lists is one a render and a job give
back."""

from __future__ import annotations

import httpx
from helpers import spec_scene, submit, wait_job
from tessera.formats.table import KINDS, TABLE
from tessera.imageio import FORMATS


def test_formats_list_the_table(client: httpx.Client) -> None:
    r = client.get("/v1/formats")
    assert r.status_code == 200
    got = r.json()
    assert set(got) == set(KINDS) == {"scenes", "meshes", "textures", "images"}
    for kind in KINDS:
        assert [f["name"] for f in got[kind]] == [f.name for f in TABLE[kind]], kind
        for f, row in zip(got[kind], TABLE[kind], strict=True):
            assert f["extensions"] == list(row.extensions)
            assert (f["media_type"], f["reads"], f["writes"]) == (
                row.media_type,
                row.reads,
                row.writes,
            )
    assert [f["name"] for f in got["meshes"]] == ["gltf", "obj", "ply"]
    assert {f["name"] for f in got["scenes"] if f["reads"]} == {"tessera", "cs1230"}
    # The images are the writer's own table, in its order, with how pixels are stored.
    assert [f["name"] for f in got["images"]] == list(FORMATS)
    assert "exr32" in [f["name"] for f in got["images"]]
    for f in got["images"]:
        fmt = FORMATS[f["name"]]
        assert f["extensions"] == [fmt.extension] and f["media_type"] == fmt.media_type
        assert (f["pixel_type"], f["eight_bit"]) == (fmt.pixel_type, fmt.eight_bit)
        assert f["writes"] and not f["reads"] and f["description"] == fmt.description


def test_every_listed_image_format_renders_and_is_a_job_format(client: httpx.Client) -> None:
    listed = client.get("/v1/formats").json()["images"]
    scene = spec_scene(8, 6)
    for f in listed:
        r = client.post("/v1/render", params={"format": f["name"]}, json=scene)
        assert r.status_code == 200, (f["name"], r.text)
        assert r.headers["content-type"].split(";")[0] == f["media_type"]
        assert len(r.content) > 0
    job = submit(client, {"scene": scene, "format": listed[-1]["name"]})
    done = wait_job(client, job["id"])
    assert done["format"] == listed[-1]["name"]
    r = client.get(f"/v1/jobs/{job['id']}/image")
    assert r.headers["content-type"].split(";")[0] == listed[-1]["media_type"]


def test_the_job_format_description_names_every_format(client: httpx.Client) -> None:
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    text = schemas["JobRequestDoc"]["properties"]["format"]["description"]
    assert all(name in text for name in FORMATS)
    assert "/v1/formats" in spec["paths"]
    assert {"FormatList", "FileFormatInfo", "ImageFormatInfo"} <= set(schemas)

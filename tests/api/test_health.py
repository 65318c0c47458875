"""Health, readiness, metrics, devices, examples, the OpenAPI page and the web page."""

from __future__ import annotations

import re

import httpx
from helpers import spec_scene, submit, variant, wait_job
from tessera.api.app import web_directory


def _metric(text: str, name: str, **labels: str) -> float:
    """The value of one sample of the Prometheus text (0 when absent)."""
    want = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))
    for line in text.splitlines():
        m = re.match(r"^([a-z_]+)(?:\{(.*)\})? (\S+)$", line)
        if not m or m.group(1) != name:
            continue
        got = ",".join(sorted((m.group(2) or "").split(","))) if m.group(2) else ""
        if got == want:
            return float(m.group(3))
    return 0.0


def test_healthz(client: httpx.Client) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["version"] and body["uptime_s"] >= 0


def test_readyz(client: httpx.Client) -> None:
    r = client.get("/readyz")
    assert r.status_code == 200
    body = r.json()
    database = body.pop("database")
    assert body == {"status": "ready", "devices": 1}
    assert database["backend"] == "sqlite" and database["schema_version"] >= 2
    assert database["latency_ms"] >= 0 and database["server_id"]


def test_devices(client: httpx.Client) -> None:
    client.post("/v1/render", json=variant(spec_scene(16, 16), 501))
    devices = client.get("/v1/devices").json()["devices"]
    assert len(devices) >= 1
    d = devices[0]
    for key in (
        "id",
        "name",
        "type",
        "platform",
        "healthy",
        "error",
        "tiles",
        "busy_seconds",
        "rays",
    ):
        assert key in d, key
    assert d["type"] == "cpu" and d["healthy"] is True and d["error"] is None
    assert d["tiles"] >= 1 and d["rays"] >= 16 * 16 and d["busy_seconds"] > 0


def test_metrics(client: httpx.Client) -> None:
    before = client.get("/metrics").text
    job = submit(client, {"scene": variant(spec_scene(16, 16), 502)})
    wait_job(client, job["id"])
    client.post("/v1/render", json=variant(spec_scene(16, 16), 503))
    client.post("/v1/render", content=b"{")
    r = client.get("/metrics")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/plain")
    text = r.text
    for name in (
        "tessera_http_requests_total",
        "tessera_http_request_seconds_bucket",
        "tessera_render_seconds_bucket",
        "tessera_rays_total",
        "tessera_renders_total",
        "tessera_compile_cache_total",
        "tessera_result_cache_total",
        "tessera_queue_depth",
        "tessera_jobs",
    ):
        assert f"\n{name}" in text, name
    route = {"method": "POST", "route": "/v1/render"}
    assert _metric(text, "tessera_http_requests_total", **route, status="400") == (
        _metric(before, "tessera_http_requests_total", **route, status="400") + 1
    )
    for kind in ("job", "sync"):
        assert _metric(text, "tessera_renders_total", kind=kind, status="done") >= 1
        assert _metric(text, "tessera_rays_total", kind=kind) >= 16 * 16
        assert _metric(text, "tessera_render_seconds_count", kind=kind) >= 1
    assert _metric(text, "tessera_jobs", state="done") >= 1
    assert (
        sum(
            _metric(text, "tessera_compile_cache_total", result=k)
            for k in ("memory", "disk", "miss")
        )
        >= 2
    )


def test_examples(client: httpx.Client) -> None:
    names = client.get("/v1/examples").json()["examples"]
    assert "spec" in names
    scene = client.get("/v1/examples/spec").json()
    assert scene["version"] == 1 and scene["objects"]
    small = {**scene, "image": {**scene["image"], "width": 16, "height": 16}}
    assert client.post("/v1/render", json=small).status_code == 200


def test_openapi_documents_the_scene(client: httpx.Client) -> None:
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    for path in (
        "/v1/render",
        "/v1/jobs",
        "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}/image",
        "/v1/jobs/{job_id}/events",
        "/v1/devices",
        "/healthz",
        "/readyz",
        "/metrics",
    ):
        assert path in spec["paths"], path
    schemas = spec["components"]["schemas"]
    assert "Scene" in schemas and "Camera" in schemas and "JobRequestDoc" in schemas
    body = spec["paths"]["/v1/render"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["$ref"] == "#/components/schemas/Scene"
    fov = schemas["Camera"]["properties"]["fov_y"]
    assert fov.get("description")


def test_web_page(client: httpx.Client) -> None:
    r = client.get("/")
    if web_directory() is None:
        assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
        return
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    for name in sorted(p.name for p in web_directory().iterdir() if p.suffix in (".js", ".css")):
        assert client.get("/" + name).status_code == 200, name
    # the page never hides the API's JSON errors
    assert client.get("/no-such-file.js").json()["error"]["code"] == "not_found"
    assert client.get("/v1/render").status_code == 405

"""API keys on a real server (``--api-key`` twice plus TESSERA_API_KEYS): every endpoint but
health needs a bearer token, and a token sees only its own jobs (404 for others')."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import spec_scene, submit, variant, wait_job

ALICE, BOB, CAROL = "alice-secret-key", "bob-secret-key", "carol-from-env"


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("auth") / "data",
        args=["--api-key", ALICE, "--api-key", BOB],
        env={"TESSERA_API_KEYS": "ignored-when-flags-are-given"},
    )
    try:
        yield srv
    finally:
        assert srv.stop() in CLEAN_EXIT


@pytest.fixture(scope="module")
def env_auth_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(
        tmp_path_factory.mktemp("envauth") / "data", env={"TESSERA_API_KEYS": f"{CAROL}, other"}
    )
    try:
        yield srv
    finally:
        assert srv.stop() in CLEAN_EXIT


PROTECTED = [
    ("POST", "/v1/render"),
    ("POST", "/v1/jobs"),
    ("GET", "/v1/jobs"),
    ("GET", "/v1/jobs/j_0000000000000000"),
    ("DELETE", "/v1/jobs/j_0000000000000000"),
    ("GET", "/v1/jobs/j_0000000000000000/image"),
    ("GET", "/v1/jobs/j_0000000000000000/events"),
    ("GET", "/v1/devices"),
    ("GET", "/v1/examples"),
    ("GET", "/v1/examples/spec"),
    ("GET", "/v1/formats"),
    ("GET", "/metrics"),
]


@pytest.mark.parametrize(("method", "path"), PROTECTED)
@pytest.mark.parametrize(
    "header", [None, "Bearer wrong-key", "Basic YWxpY2U6eA==", "Bearer", "bearer  x"]
)
def test_every_endpoint_needs_a_valid_token(
    auth_server: Server, method: str, path: str, header: str | None
) -> None:
    headers = {"Authorization": header} if header else {}
    r = httpx.request(
        method, auth_server.url + path, headers=headers, json=spec_scene(8, 8), timeout=60
    )
    assert r.status_code == 401, (r.status_code, r.text)
    assert r.json()["error"]["code"] == "unauthorized"
    assert r.headers["www-authenticate"] == "Bearer"


def test_health_needs_no_token(auth_server: Server) -> None:
    assert httpx.get(auth_server.url + "/healthz", timeout=60).status_code == 200
    assert httpx.get(auth_server.url + "/readyz", timeout=60).status_code == 200


def test_a_token_sees_only_its_own_jobs(auth_server: Server) -> None:
    with auth_server.client(ALICE) as alice, auth_server.client(BOB) as bob:
        assert alice.post("/v1/render", json=spec_scene(8, 8)).status_code == 200
        mine = submit(alice, {"scene": variant(spec_scene(16, 16), 1), "client_token": "t1"})
        wait_job(alice, mine["id"])
        theirs = submit(bob, {"scene": variant(spec_scene(16, 16), 2)})
        wait_job(bob, theirs["id"])
        url = f"/v1/jobs/{mine['id']}"
        for method, path in [
            ("GET", url),
            ("GET", url + "/image"),
            ("GET", url + "/image?partial=1"),
            ("GET", url + "/events"),
            ("DELETE", url),
        ]:
            r = bob.request(method, path)
            assert r.status_code == 404, (method, path, r.text)
            assert r.json()["error"]["code"] == "not_found"
        assert alice.get(url).status_code == 200
        assert alice.get(url + "/image").status_code == 200
        assert [j["id"] for j in alice.get("/v1/jobs").json()["jobs"]] == [mine["id"]]
        assert [j["id"] for j in bob.get("/v1/jobs").json()["jobs"]] == [theirs["id"]]
        # client tokens are per caller: Bob's "t1" is not Alice's
        bobs_t1 = submit(bob, {"scene": variant(spec_scene(16, 16), 3), "client_token": "t1"})
        assert bobs_t1["id"] != mine["id"]
        wait_job(bob, bobs_t1["id"])
        assert bob.get("/v1/devices").status_code == 200
        assert "tessera_http_requests_total" in bob.get("/metrics").text


def test_keys_from_the_environment(env_auth_server: Server) -> None:
    with env_auth_server.client(CAROL) as carol:
        assert carol.get("/v1/jobs").status_code == 200
    with env_auth_server.client("other") as other:
        assert other.get("/v1/jobs").status_code == 200
    with env_auth_server.client(ALICE) as alice:
        assert alice.get("/v1/jobs").status_code == 401


def test_flags_win_over_the_environment(auth_server: Server) -> None:
    with auth_server.client("ignored-when-flags-are-given") as c:
        assert c.get("/v1/jobs").status_code == 401

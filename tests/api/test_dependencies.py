"""Job dependencies (issue 23) on real servers: ``after`` orders execution, a failed or
canceled dependency fails the jobs waiting for it (or not, with ``after_any_outcome``),
cycles and unknown or foreign ids are refused at submit, and dependencies survive a
SIGKILL of the server."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import httpx
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import compare_with_reference, long_scene, medium_scene, spec_scene, variant, wait_job


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """Two jobs render at once here, so an order comes from ``after``, not from a queue
    of one; API keys, so tenants can be told apart."""
    s = start_server(
        tmp_path_factory.mktemp("deps") / "data",
        env={"TESSERA_JOBS__MAX_RUNNING": "2", "TESSERA_API_KEYS": "alice,bob"},
    )
    try:
        yield s
    finally:
        assert s.stop() in CLEAN_EXIT


def _t(stamp: str) -> datetime:
    return datetime.fromisoformat(stamp)


def _submit(c: httpx.Client, body: dict) -> list[dict]:
    r = c.post("/v1/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()["jobs"]


def _refused(c: httpx.Client, body: dict) -> dict:
    r = c.post("/v1/jobs", json=body)
    assert r.status_code == 422, r.text
    return r.json()["error"]


def test_jobs_start_only_after_their_dependencies(srv: Server) -> None:
    with srv.client("alice") as c:
        (a,) = _submit(c, {"scene": medium_scene(31), "name": "first"})
        small = variant(spec_scene(64, 48), 31)
        (b,) = _submit(c, {"scene": small, "after": [a["id"]]})
        # c outranks both; it waits for a and b all the same
        (cc,) = _submit(
            c, {"scene": variant(small, 32), "after": [a["id"], b["id"]], "priority": 9}
        )
        assert (b["status"], cc["status"]) == ("waiting", "waiting")
        assert cc["after"] == [a["id"], b["id"]] and cc["after_any_outcome"] is False
        wait_job(c, a["id"], ("running",), min_tiles=1)
        listed = c.get("/v1/jobs", params={"status": "waiting"}).json()
        assert {j["id"] for j in listed["jobs"]} == {b["id"], cc["id"]}
        assert c.get(f"/v1/jobs/{b['id']}").json()["status"] == "waiting"
        a = wait_job(c, a["id"])
        b = wait_job(c, b["id"])
        cc = wait_job(c, cc["id"])
        assert _t(b["started_at"]) >= _t(a["finished_at"])
        assert _t(cc["started_at"]) >= _t(b["finished_at"])
        compare_with_reference(
            c.get(f"/v1/jobs/{cc['id']}/image").content, "png", variant(small, 32)
        )


def test_a_batch_in_order_by_index(srv: Server) -> None:
    frames = [variant(spec_scene(32, 24), 40 + k) for k in range(3)]
    with srv.client("alice") as c:
        jobs = _submit(c, {"scenes": frames, "after": {"1": [0], "2": [1]}})
        assert [j["status"] for j in jobs] == ["queued", "waiting", "waiting"]
        assert jobs[2]["after"] == [jobs[1]["id"]]
        done = [wait_job(c, j["id"]) for j in jobs]
        for before, after in zip(done, done[1:], strict=False):
            assert _t(after["started_at"]) >= _t(before["finished_at"])


def test_a_canceled_dependency_fails_its_dependents_unless_any_outcome(srv: Server) -> None:
    with srv.client("alice") as c:
        (a,) = _submit(c, {"scene": long_scene(33)})
        (b,) = _submit(c, {"scene": variant(spec_scene(32, 24), 33), "after": [a["id"]]})
        (d,) = _submit(c, {"scene": variant(spec_scene(32, 24), 34), "after": [b["id"]]})
        anyway = variant(spec_scene(32, 24), 35)
        (e,) = _submit(c, {"scene": anyway, "after": [a["id"]], "after_any_outcome": True})
        wait_job(c, a["id"], ("running",), min_tiles=1)
        assert c.delete(f"/v1/jobs/{a['id']}").status_code == 200
        b = wait_job(c, b["id"], ("failed",), timeout=30)
        assert a["id"] in b["error"] and "canceled" in b["error"] and b["attempts"] == 0
        d = wait_job(c, d["id"], ("failed",), timeout=30)
        assert b["id"] in d["error"]
        e = wait_job(c, e["id"], timeout=120)
        compare_with_reference(c.get(f"/v1/jobs/{e['id']}/image").content, "png", anyway)


def test_cycles_unknown_and_foreign_ids_are_refused(srv: Server) -> None:
    scene = spec_scene(16, 12)
    with srv.client("alice") as alice, srv.client("bob") as bob:
        (theirs,) = _submit(bob, {"scene": variant(scene, 36)})
        before = alice.get("/v1/jobs").json()["total"]
        err = _refused(
            alice, {"scenes": [scene, scene, scene], "after": {"0": [2], "1": [0], "2": [1]}}
        )
        assert err["errors"][0]["path"] == "after.0" and "cycle" in err["errors"][0]["message"]
        assert "scenes[0] -> scenes[2] -> scenes[1] -> scenes[0]" in err["errors"][0]["message"]
        err = _refused(alice, {"scene": scene, "after": {"0": [0]}})
        assert err["errors"][0]["path"] == "after.0" and "cycle" in err["errors"][0]["message"]
        err = _refused(alice, {"scenes": [scene, scene], "after": {"1": [5]}})
        assert err["errors"][0]["path"] == "after.1[0]"
        err = _refused(alice, {"scene": scene, "after": ["j_0000000000000000"]})
        assert err["code"] == "invalid_request" and err["errors"][0]["path"] == "after[0]"
        assert "j_0000000000000000" in err["errors"][0]["message"]
        err = _refused(alice, {"scene": scene, "after": [theirs["id"]]})  # bob's job
        assert err["errors"][0]["path"] == "after[0]"
        err = _refused(alice, {"scene": scene, "after": ["x"] * 101})
        assert err["code"] == "limit_exceeded" and "TESSERA_LIMITS__MAX_AFTER" in err["message"]
        assert alice.get("/v1/jobs").json()["total"] == before  # nothing was stored


def test_dependencies_survive_a_sigkill(tmp_path: Path) -> None:
    data = tmp_path / "data"
    small = variant(spec_scene(64, 48), 37)
    first = start_server(data)
    try:
        with first.client() as c:
            (a,) = _submit(c, {"scene": medium_scene(37)})
            (b,) = _submit(c, {"scene": small, "after": [a["id"]]})
            wait_job(c, a["id"], ("running",), min_tiles=3)
    finally:
        first.kill()
    second = start_server(data)
    try:
        with second.client() as c:
            assert c.get(f"/v1/jobs/{b['id']}").json()["status"] == "waiting"
            a = wait_job(c, a["id"], timeout=300)
            b = wait_job(c, b["id"], timeout=120)
            assert a["attempts"] == 2 and _t(b["started_at"]) >= _t(a["finished_at"])
            compare_with_reference(c.get(f"/v1/jobs/{b['id']}/image").content, "png", small)
    finally:
        assert second.stop() in CLEAN_EXIT

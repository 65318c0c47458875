"""Webhooks (issue 23) against a real receiver on 127.0.0.1 (allow-listed in the server's
environment): the signature verifies (computed here with hmac, not by tessera), 500s and
timeouts are retried with the same event, private addresses are refused at submit, and
no event is lost across a SIGKILL of the server (the outbox is in the job store)."""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from conftest import CLEAN_EXIT, Server, start_server
from helpers import medium_scene, spec_scene, variant, wait_job

FAST_RETRIES = {
    "TESSERA_WEBHOOKS__ALLOW_NETWORKS": "127.0.0.0/8",
    "TESSERA_WEBHOOKS__BACKOFF_S": "0.2",
    "TESSERA_WEBHOOKS__BACKOFF_MAX_S": "1",
    "TESSERA_WEBHOOKS__TIMEOUT_S": "1",
}


class Receiver:
    """An HTTP server that records every POST; ``plan[path]`` lists what the next
    requests to that path get: a status code, or ``"sleep"`` (no answer for 3 s)."""

    def __init__(self) -> None:
        self.requests: list[dict] = []
        self.plan: dict[str, list] = {}
        self.default = 200
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                with outer.lock:
                    outer.requests.append(
                        {
                            "path": self.path,
                            "headers": dict(self.headers),
                            "body": body,
                            "at": time.time(),
                        }
                    )
                    todo = outer.plan.get(self.path) or []
                    what = todo.pop(0) if todo else outer.default
                if what == "sleep":
                    time.sleep(3.0)
                    what = 200
                self.send_response(what)
                self.send_header("Content-Length", "2")
                self.end_headers()
                self.wfile.write(b"ok")

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def at(self, path: str) -> list[dict]:
        with self.lock:
            return [r for r in self.requests if r["path"] == path]

    def wait(self, path: str, n: int, timeout: float = 60.0) -> list[dict]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.at(path)
            if len(got) >= n:
                return got
            time.sleep(0.05)
        raise AssertionError(f"{path}: {len(self.at(path))} of {n} requests after {timeout} s")

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture(scope="module")
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(
        tmp_path_factory.mktemp("hooks") / "data",
        env={**FAST_RETRIES, "TESSERA_API_KEYS": "alice,bob"},
    )
    try:
        yield s
    finally:
        assert s.stop() in CLEAN_EXIT


def _verify(secret: str, req: dict, tolerance_s: float = 300.0) -> dict:
    """What a receiver does (docs/api-contract.md, Webhooks): check the signature and the
    timestamp, then read the event."""
    header = req["headers"]["Tessera-Signature"]
    parts = dict(p.split("=", 1) for p in header.split(","))
    t = int(parts["t"])
    want = hmac.new(secret.encode(), f"{t}.".encode() + req["body"], hashlib.sha256).hexdigest()
    assert hmac.compare_digest(parts["v1"], want), "signature does not verify"
    assert abs(time.time() - t) <= tolerance_s
    return json.loads(req["body"])


def _secret(c: httpx.Client) -> str:
    r = c.get("/v1/webhooks/secret")
    assert r.status_code == 200, r.text
    return r.json()["secret"]


def _deliveries(c: httpx.Client, job_id: str) -> list[dict]:
    r = c.get(f"/v1/jobs/{job_id}/deliveries")
    assert r.status_code == 200, r.text
    return r.json()["deliveries"]


def _settled(c: httpx.Client, job_id: str, timeout: float = 60.0) -> list[dict]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = _deliveries(c, job_id)
        if got and all(d["status"] != "pending" for d in got):
            return got
        time.sleep(0.1)
    raise AssertionError(f"deliveries of {job_id} still pending: {_deliveries(c, job_id)}")


def test_signed_event_verifies_per_tenant(srv: Server, receiver: Receiver) -> None:
    with srv.client("alice") as alice, srv.client("bob") as bob:
        sa, sb = _secret(alice), _secret(bob)
        assert sa != sb and sa == _secret(alice)
        r = alice.post(
            "/v1/jobs",
            json={"scene": variant(spec_scene(16, 12), 50), "notify": {"url": receiver.url("/a")}},
        )
        assert r.status_code == 202, r.text
        job = r.json()["jobs"][0]
        assert job["notify"] == {
            "url": receiver.url("/a"),
            "events": ["done", "failed", "canceled"],
        }
        job = wait_job(alice, job["id"])
        (req,) = receiver.wait("/a", 1)
        event = _verify(sa, req)
        with pytest.raises(AssertionError):
            _verify(sb, req)  # bob's secret does not sign alice's events
        tampered = dict(req, body=req["body"].replace(b"job.done", b"job.fail"))
        with pytest.raises(AssertionError):
            _verify(sa, tampered)
        assert event["type"] == "job.done" and event["id"].startswith("evt_")
        assert req["headers"]["Tessera-Event-Id"] == event["id"]
        assert event["job"]["id"] == job["id"] and event["job"]["status"] == "done"
        (d,) = _settled(alice, job["id"])
        assert (d["event_id"], d["status"], d["attempts"]) == (event["id"], "delivered", 1)
        assert d["attempt_log"][0]["status_code"] == 200
        assert bob.get(f"/v1/jobs/{job['id']}/deliveries").status_code == 404


def test_500s_and_timeouts_are_retried_with_the_same_event(srv: Server, receiver: Receiver) -> None:
    receiver.plan["/flaky"] = [500, 503, "sleep"]
    with srv.client("alice") as c:
        body = {"scene": variant(spec_scene(16, 12), 51), "notify": {"url": receiver.url("/flaky")}}
        job = c.post("/v1/jobs", json=body).json()["jobs"][0]
        wait_job(c, job["id"])
        reqs = receiver.wait("/flaky", 4, timeout=60)
        (d,) = _settled(c, job["id"])
        assert d["status"] == "delivered" and d["attempts"] == 4
        log = d["attempt_log"]
        assert [a["status_code"] for a in log] == [500, 503, None, 200]
        assert "500" in log[0]["error"] and "no answer" in log[2]["error"]
        assert len({r["headers"]["Tessera-Event-Id"] for r in reqs}) == 1  # one event
        assert len({r["body"] for r in reqs}) == 1
        gaps = [b["at"] - a["at"] for a, b in zip(reqs, reqs[1:], strict=False)]
        assert gaps[0] >= 0.15 and gaps[1] >= 0.35  # 0.2 s, then doubled
        for r in reqs:
            _verify(_secret(c), r)  # each attempt is signed again, with its own time


def test_cancel_and_progress_events(srv: Server, receiver: Receiver) -> None:
    with srv.client("alice") as c:
        body = {
            "scene": medium_scene(52),
            "notify": {"url": receiver.url("/c"), "events": ["canceled", "progress"]},
        }
        job = c.post("/v1/jobs", json=body).json()["jobs"][0]
        wait_job(c, job["id"], ("running",), min_tiles=1)
        assert c.delete(f"/v1/jobs/{job['id']}").status_code == 200
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            types = [json.loads(r["body"])["type"] for r in receiver.at("/c")]
            if "job.canceled" in types:
                break
            time.sleep(0.1)
        events = [json.loads(r["body"]) for r in receiver.at("/c")]
        (canceled,) = [e for e in events if e["type"] == "job.canceled"]
        assert canceled["job"]["status"] == "canceled"
        progress = [e for e in events if e["type"] == "job.progress"]
        assert {e["type"] for e in events} == {"job.progress", "job.canceled"}
        # progress events come while it runs, none after the cancel (deliveries run in
        # parallel, so they may arrive in any order: created_at orders them)
        assert all(e["created_at"] <= canceled["created_at"] for e in progress)
        assert all(e["job"]["status"] == "running" for e in progress)


def test_private_addresses_are_refused_at_submit(srv: Server, tmp_path: Path) -> None:
    scene = spec_scene(16, 12)
    with srv.client("alice") as c:
        for url in ("http://10.1.2.3/x", "http://169.254.169.254/latest", "http://[fe80::1]/"):
            r = c.post("/v1/jobs", json={"scene": scene, "notify": {"url": url}})
            assert r.status_code == 422, (url, r.text)
            err = r.json()["error"]["errors"][0]
            assert (
                err["path"] == "notify.url" and "TESSERA_WEBHOOKS__ALLOW_NETWORKS" in err["message"]
            )
        r = c.post("/v1/jobs", json={"scene": scene, "notify": {"url": "ftp://example.com/"}})
        assert r.status_code == 422 and r.json()["error"]["errors"][0]["path"] == "notify.url"
    plain = start_server(tmp_path / "data")  # no allow-list: loopback is refused too
    try:
        with plain.client() as c:
            for url in ("http://127.0.0.1:9/x", "http://localhost:9/x"):
                r = c.post("/v1/jobs", json={"scene": scene, "notify": {"url": url}})
                assert r.status_code == 422, r.text
                err = r.json()["error"]["errors"][0]
                assert err["path"] == "notify.url" and "loopback" in err["message"]
            assert c.get("/v1/jobs").json()["total"] == 0
    finally:
        assert plain.stop() in CLEAN_EXIT


def test_no_event_is_lost_across_a_sigkill(tmp_path: Path, receiver: Receiver) -> None:
    data = tmp_path / "data"
    receiver.plan["/kill"] = [503] * 10_000  # refused until the restart
    first = start_server(data, env=FAST_RETRIES)
    try:
        with first.client() as c:
            secret = _secret(c)
            notify = {"url": receiver.url("/kill")}
            small = [variant(spec_scene(16, 12), 60 + k) for k in range(4)]
            jobs = c.post("/v1/jobs", json={"scenes": small, "notify": notify}).json()["jobs"]
            for j in jobs:
                wait_job(c, j["id"])
            running = c.post("/v1/jobs", json={"scene": medium_scene(61), "notify": notify})
            running = running.json()["jobs"][0]
            wait_job(c, running["id"], ("running",), min_tiles=2)
            receiver.wait("/kill", 4)  # the events were tried and refused
    finally:
        first.kill()
    receiver.plan["/kill"] = []
    before = len(receiver.at("/kill"))
    second = start_server(data, env=FAST_RETRIES)
    try:
        with second.client() as c:
            assert _secret(c) == secret  # the key is kept in the data folder
            wait_job(c, running["id"], timeout=300)
            want = {j["id"] for j in jobs} | {running["id"]}
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                ok = [r for r in receiver.at("/kill")[before:]]
                got = {json.loads(r["body"])["job"]["id"] for r in ok}
                if want <= got:
                    break
                time.sleep(0.1)
            assert want <= got, (want, got)
            for r in ok:
                event = _verify(secret, r)
                assert event["type"] == "job.done"
            for j in want:
                (d,) = _settled(c, j)
                assert d["status"] == "delivered"
    finally:
        assert second.stop() in CLEAN_EXIT

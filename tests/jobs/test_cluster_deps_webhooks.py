"""Dependencies and webhooks with two real servers on one real PostgreSQL (issue 23): a
job waits on A for a job that A was rendering when it was killed (SIGKILL); B takes the
orphan over once its lease runs out, and its finish releases the waiting job, which B
renders next. Both jobs' ``done`` events reach a real receiver, signed with the tenant
secret both servers derive from the shared webhooks.secret."""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time
from datetime import datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from real_servers import helpers, servers


def _receiver() -> tuple[ThreadingHTTPServer, list[dict]]:
    got: list[dict] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802
            body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            got.append({"headers": dict(self.headers), "body": body})
            self.send_response(200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        def log_message(self, *args) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, got


def test_a_dependency_orphaned_by_a_kill_releases_its_job_on_the_other_server(
    pg_server, tmp_path: Path
) -> None:
    httpd, got = _receiver()
    url = f"http://127.0.0.1:{httpd.server_address[1]}/hook"
    env = {
        "TESSERA_DATABASE__URL": pg_server.create_database(),
        "TESSERA_DATABASE__LEASE_S": "2",
        "TESSERA_SHARED_DIR": str(tmp_path / "shared"),
        "TESSERA_WEBHOOKS__ALLOW_NETWORKS": "127.0.0.1/32",
        "TESSERA_WEBHOOKS__SECRET": "the-cluster-key",
        "TESSERA_WEBHOOKS__BACKOFF_S": "0.2",
    }
    a = servers.start_server(tmp_path / "a", env=env)
    b = None
    small = helpers.variant(helpers.spec_scene(64, 48), 77)
    try:
        with a.client() as ca:
            secret = ca.get("/v1/webhooks/secret").json()["secret"]
            notify = {"url": url}
            first = helpers.submit(ca, {"scene": helpers.medium_scene(77), "notify": notify})
            then = helpers.submit(ca, {"scene": small, "after": [first["id"]], "notify": notify})
            assert then["status"] == "waiting"
            helpers.wait_job(ca, first["id"], ("running",), min_tiles=3)
        a.kill()
        b = servers.start_server(tmp_path / "b", env=env)
        with b.client() as cb:
            assert cb.get("/v1/webhooks/secret").json()["secret"] == secret
            first = helpers.wait_job(cb, first["id"], timeout=300)
            then = helpers.wait_job(cb, then["id"], timeout=120)
            assert first["attempts"] == 2 and then["attempts"] == 1
            started = datetime.fromisoformat(then["started_at"])
            assert started >= datetime.fromisoformat(first["finished_at"])
            helpers.compare_with_reference(
                cb.get(f"/v1/jobs/{then['id']}/image").content, "png", small
            )
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and len(got) < 2:
                time.sleep(0.1)
            events = []
            for req in got:
                parts = dict(
                    p.split("=", 1) for p in req["headers"]["Tessera-Signature"].split(",")
                )
                mac = hmac.new(
                    secret.encode(), f"{parts['t']}.".encode() + req["body"], hashlib.sha256
                ).hexdigest()
                assert hmac.compare_digest(mac, parts["v1"])
                events.append(json.loads(req["body"]))
            assert sorted((e["job"]["id"], e["type"]) for e in events) == sorted(
                [(first["id"], "job.done"), (then["id"], "job.done")]
            )
            (d,) = cb.get(f"/v1/jobs/{then['id']}/deliveries").json()["deliveries"]
            assert d["status"] == "delivered"
    finally:
        a.kill()
        if b is not None:
            assert b.stop() in servers.CLEAN_EXIT, b.log()[-3000:]
        httpd.shutdown()
        httpd.server_close()

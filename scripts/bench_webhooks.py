#!/usr/bin/env python3
"""Webhook benchmark (issue 23): a real server, real PoCL renders, a receiver on 127.0.0.1.

    .venv/bin/python scripts/bench_webhooks.py overhead [--jobs 1000] [--rounds 2]
    .venv/bin/python scripts/bench_webhooks.py outage   [--jobs 100] [--down 30]
    .venv/bin/python scripts/bench_webhooks.py all      (both, the issue's sizes)

* overhead: one server (SQLite store), N distinct 64x64 jobs submitted one POST each,
  without and then with ``notify`` (the ``done`` event to the receiver), alternating for
  ``--rounds`` so machine load hits both alike: the batch's wall time from the first
  submit to the last job done, and with webhooks also to the last event received.
* outage: N jobs with ``notify`` while the receiver's port is closed (connection refused)
  for ``--down`` seconds, then the receiver starts on that port: every job's ``done``
  event must arrive (at least once; repeats counted by event id), and the time from the
  receiver's start to the last event is reported. Default retry settings (backoff 1 s
  doubling to 300 s), as a server runs them.

Results are printed and written to ``--out`` (default artifacts/webhooks/<mode>.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_jobstore import Server, _port, _scene  # noqa: E402 - the sibling benchmark's parts


class Receiver:
    """Records every POST's event id and arrival time; starts when asked, on ``port``."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.events: list[tuple[str, str, float]] = []  # (event id, job id, time)
        self.lock = threading.Lock()
        self.httpd: ThreadingHTTPServer | None = None

    def start(self) -> Receiver:
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                job = json.loads(body).get("job", {}).get("id", "?")
                with outer.lock:
                    outer.events.append(
                        (self.headers.get("Tessera-Event-Id", ""), job, time.time())
                    )
                self.send_response(200)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        return self

    def jobs_seen(self) -> set[str]:
        with self.lock:
            return {j for _, j, _ in self.events}

    def close(self) -> None:
        if self.httpd is not None:
            self.httpd.shutdown()
            self.httpd.server_close()


ENV = {
    "TESSERA_LOG_LEVEL": "warning",
    "TESSERA_WEBHOOKS__ALLOW_NETWORKS": "127.0.0.0/8",
    "TESSERA_JOBS__MAX_QUEUED": "100000",
}


def _done(srv: Server) -> int:
    r = httpx.get(srv.url + "/v1/jobs", params={"status": "done", "limit": 1}, timeout=30)
    r.raise_for_status()
    return int(r.json().get("total", 0))


def _batch(srv: Server, n: int, offset: int, notify: dict | None) -> tuple[float, list[str]]:
    ids = []
    with httpx.Client(base_url=srv.url, timeout=60) as c:
        t0 = time.perf_counter()
        for k in range(n):
            body: dict = {"scene": _scene(offset + k)}
            if notify:
                body["notify"] = notify
            r = c.post("/v1/jobs", json=body)
            assert r.status_code == 202, r.text
            ids.append(r.json()["ids"][0])
        while True:
            pending = c.get("/v1/jobs", params={"status": "queued", "limit": 1}).json()["total"]
            running = c.get("/v1/jobs", params={"status": "running", "limit": 1}).json()["total"]
            if pending + running == 0:
                break
            time.sleep(0.05)
        return time.perf_counter() - t0, ids


def overhead(args) -> dict:
    out: dict = {"jobs": args.jobs, "rounds": []}
    offset = 0
    for rnd in range(args.rounds):
        for hooks in (False, True):
            work = Path(tempfile.mkdtemp(prefix="bench-hooks-"))
            recv = Receiver(_port()).start() if hooks else None
            srv = Server(work, "srv", ENV).start()
            try:
                httpx.post(srv.url + "/v1/jobs", json={"scene": _scene(10**6 + offset)}, timeout=60)
                time.sleep(1.0)  # warm: kernels built, first job done
                notify = {"url": f"http://127.0.0.1:{recv.port}/hook"} if recv else None
                t0 = time.perf_counter()
                wall, ids = _batch(srv, args.jobs, offset, notify)
                row = {
                    "round": rnd,
                    "webhooks": hooks,
                    "jobs_per_s": args.jobs / wall,
                    "wall_s": wall,
                }
                if recv is not None:
                    want = set(ids)
                    deadline = time.monotonic() + 120
                    while not want <= recv.jobs_seen() and time.monotonic() < deadline:
                        time.sleep(0.05)
                    row["events_wall_s"] = time.perf_counter() - t0
                    row["events_received"] = len(want & recv.jobs_seen())
                out["rounds"].append(row)
                print(json.dumps(row), flush=True)
            finally:
                srv.stop()
                if recv is not None:
                    recv.close()
            offset += args.jobs + 1
    walls = {h: [r["wall_s"] for r in out["rounds"] if r["webhooks"] == h] for h in (False, True)}
    out["added_wall"] = min(walls[True]) / min(walls[False]) - 1.0
    out["load"] = os.getloadavg()
    return out


def outage(args) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench-outage-"))
    port = _port()
    recv = Receiver(port)
    srv = Server(work, "srv", ENV).start()
    try:
        notify = {"url": f"http://127.0.0.1:{port}/hook"}
        t0 = time.perf_counter()
        _, ids = _batch(srv, args.jobs, 0, notify)
        rendered = time.perf_counter() - t0
        time.sleep(max(0.0, args.down - rendered))
        recv.start()
        up = time.perf_counter()
        up_wall = time.time()
        want = set(ids)
        deadline = time.monotonic() + args.wait
        while not want <= recv.jobs_seen() and time.monotonic() < deadline:
            time.sleep(0.1)
        got = recv.jobs_seen()
        with recv.lock:
            ev = list(recv.events)
        ids_seen = [e for e, _, _ in ev]
        row = {
            "jobs": args.jobs,
            "down_s": round(up - t0, 1),
            "events_received_jobs": len(want & got),
            "missing": len(want - got),
            "repeats": len(ids_seen) - len(set(ids_seen)),
            "last_event_after_up_s": round(max(t for _, _, t in ev) - up_wall, 2) if ev else None,
        }
        print(json.dumps(row), flush=True)
        return row
    finally:
        srv.stop()
        recv.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("mode", choices=("overhead", "outage", "all"))
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--down", type=float, default=30.0)
    ap.add_argument("--wait", type=float, default=180.0, help="seconds to wait for the events")
    ap.add_argument("--out", default="artifacts/webhooks")
    args = ap.parse_args(argv)
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    modes = ("overhead", "outage") if args.mode == "all" else (args.mode,)
    for m in modes:
        a = argparse.Namespace(**vars(args))
        a.jobs = args.jobs or (1000 if m == "overhead" else 100)
        res = overhead(a) if m == "overhead" else outage(a)
        (outdir / f"{m}.json").write_text(json.dumps(res, indent=1))
        print(
            m, json.dumps(res if m == "outage" else {k: v for k, v in res.items() if k != "rounds"})
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Job-store benchmark (issue 24): real servers, real PoCL renders, a throwaway PostgreSQL.

    .venv/bin/python scripts/bench_jobstore.py throughput [--jobs 200] [--rounds 2]
    .venv/bin/python scripts/bench_jobstore.py submit     [--jobs 1000]
    .venv/bin/python scripts/bench_jobstore.py cluster    [--jobs 500]
    .venv/bin/python scripts/bench_jobstore.py kill       [--jobs 500] [--kills 10] [--lease 5]
    .venv/bin/python scripts/bench_jobstore.py all        (the three, the issue's sizes)

* throughput: one server, N distinct 64x64 jobs submitted one POST each, SQLite then
  PostgreSQL, alternating for ``--rounds`` (so machine load hits both alike): jobs/s from
  the first submit to the last done, and submit latency p50/p99.
* submit: the stores alone in this process, SQLite and PostgreSQL alternately: submit
  latency p50/p99 and claim + finish (what the store adds to a POST and to a job).
* cluster: two servers on one PostgreSQL, N jobs submitted round-robin: every job done,
  none started twice (``attempts`` = 1), each server's share.
* kill: the same while one server (A) is SIGKILLed while it renders a job, and restarted,
  ``--kills`` times (B stays up):
  jobs lost (not done at the end), results duplicated (done twice: impossible by
  construction, counted from the servers' metrics), and for each job the killed server was
  running, the time from the kill to its start on another server (target: lease + 5 s).

Results are printed and written to ``--out`` (default artifacts/jobstore/<mode>.json).
PostgreSQL runs with fsync on, as SQLite runs with synchronous=FULL.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from importlib.resources import files
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def _scene(k: int) -> dict:
    scene = json.loads((files("tessera") / "examples" / "spec.json").read_text())
    scene["image"].update(width=64, height=64)
    scene["image"]["background"] = [(k % 1000) / 1e4, (k // 1000) / 1e4, 0.0]  # distinct hash
    return scene


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, work: Path, name: str, env: dict[str, str]):
        self.work, self.name, self.env = work, name, env
        self.proc: subprocess.Popen | None = None
        self.port = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> Server:
        self.port = self.port or _port()  # a restart keeps the port: clients keep the URL
        env = {k: v for k, v in os.environ.items() if not k.startswith("TESSERA_")}
        env.update(self.env)
        log = open(self.work / f"{self.name}.log", "ab")  # noqa: SIM115 - the child holds it
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tessera.cli", "serve", "--port", str(self.port),
             "--data-dir", str(self.work / self.name)],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SystemExit(f"{self.name} exited; see {self.work / (self.name + '.log')}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise SystemExit(f"{self.name} not ready in 120 s")

    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.kill()

    def renders_done(self) -> float:
        text = httpx.get(self.url + "/metrics", timeout=10).text
        total = 0.0
        for line in text.splitlines():
            if (
                line.startswith("tessera_renders_total{")
                and 'kind="job"' in line
                and 'status="done"' in line
            ):
                total += float(line.rsplit(" ", 1)[1])
        return total


def _submit_all(urls: list[str], n: int, offset: int) -> tuple[list[str], list[float]]:
    ids, lat = [], []
    clients = [httpx.Client(base_url=u, timeout=30) for u in urls]
    try:
        for k in range(n):
            c = clients[k % len(clients)]
            for _ in range(50):
                try:
                    t0 = time.perf_counter()
                    # a client token: a retry after a kill returns the job, not a copy
                    body = {"scene": _scene(offset + k), "client_token": f"bench-{offset + k}"}
                    r = c.post("/v1/jobs", json=body)
                    lat.append(time.perf_counter() - t0)
                    break
                except httpx.TransportError:  # the server was just killed: the next one
                    c = clients[(clients.index(c) + 1) % len(clients)]
                    time.sleep(0.2)
            assert r.status_code == 202, r.text
            ids.append(r.json()["ids"][0])
    finally:
        for c in clients:
            c.close()
    return ids, lat


def _rows(url: str, ids: list[str]) -> dict[str, tuple]:
    import psycopg

    with psycopg.connect(url) as conn:
        rows = conn.execute(
            "SELECT id, status, attempts, lease_owner, started_at FROM jobs WHERE id = ANY(%s)",
            (ids,),
        ).fetchall()
    return {r[0]: r[1:] for r in rows}


def _pending(url: str) -> int:
    import psycopg

    with psycopg.connect(url) as conn:
        sql = "SELECT COUNT(*) FROM jobs WHERE status IN ('queued', 'running')"
        return conn.execute(sql).fetchone()[0]


def _running(url: str) -> list[tuple]:
    import psycopg

    with psycopg.connect(url) as conn:
        sql = "SELECT id, lease_owner FROM jobs WHERE status = 'running'"
        return conn.execute(sql).fetchall()


def _wait_done(count, n: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if count() >= n:
            return
        time.sleep(0.1)
    raise SystemExit(f"only {count()} of {n} jobs done after {timeout:.0f} s")


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def throughput(args, pg) -> dict:
    out: dict = {"jobs": args.jobs, "rounds": []}
    offset = 0
    for rnd in range(args.rounds):
        for backend in ("sqlite", "postgresql"):
            work = Path(tempfile.mkdtemp(prefix=f"bench-{backend}-"))
            env = {"TESSERA_LOG_LEVEL": "warning"}
            if backend == "postgresql":
                env["TESSERA_DATABASE__URL"] = pg.create_database("tp")
            srv = Server(work, "srv", env).start()
            try:
                httpx.post(srv.url + "/v1/jobs", json={"scene": _scene(10**6 + offset)}, timeout=60)
                time.sleep(1.0)  # warm: kernels built, first job done
                offset += 1
                t0 = time.perf_counter()
                ids, lat = _submit_all([srv.url], args.jobs, offset)
                offset += args.jobs
                with httpx.Client(base_url=srv.url, timeout=30) as c:

                    def done() -> int:
                        return c.get("/v1/jobs?status=done&limit=1").json()["total"] - 1

                    _wait_done(done, args.jobs, 600)
                wall = time.perf_counter() - t0
            finally:
                srv.stop()
            row = {
                "round": rnd,
                "backend": backend,
                "jobs_per_s": round(args.jobs / wall, 2),
                "wall_s": round(wall, 2),
                "submit_p50_ms": round(1000 * statistics.median(lat), 2),
                "submit_p99_ms": round(1000 * _pct(lat, 0.99), 2),
            }
            print(json.dumps(row), flush=True)
            out["rounds"].append(row)
    for b in ("sqlite", "postgresql"):
        out[b] = statistics.mean(r["jobs_per_s"] for r in out["rounds"] if r["backend"] == b)
    out["postgresql_over_sqlite"] = round(out["postgresql"] / out["sqlite"], 3)
    return out


def store_submit(args, pg) -> dict:
    """The stores alone, in this process: ``submit`` of one job alternately on SQLite and
    PostgreSQL (interleaved, so load hits both alike), then a claim and a finish."""
    from tessera.jobs.store import NewJob, open_url

    scene = json.dumps(_scene(0))
    stores = {
        "sqlite": open_url(None, sqlite_path=Path(tempfile.mkdtemp()) / "jobs.sqlite3"),
        "postgresql": open_url(pg.create_database("sub"), sqlite_path=Path("unused")),
    }
    lat: dict[str, dict[str, list[float]]] = {b: {"submit": [], "claim+finish": []} for b in stores}
    try:
        for k in range(args.jobs):
            for name, store in stores.items():
                t0 = time.perf_counter()
                store.submit([NewJob(scene, f"h{k}", 64, 64, "png")], max_queued=10**6)
                t1 = time.perf_counter()
                rec = store.claim_next()
                store.finish(rec.id, "done", result_path="x")
                t2 = time.perf_counter()
                lat[name]["submit"].append(t1 - t0)
                lat[name]["claim+finish"].append(t2 - t1)
    finally:
        for store in stores.values():
            store.close()
    return {
        f"{b}_{op}_{q}_ms": round(1000 * _pct(xs, p), 3)
        for b, ops in lat.items()
        for op, xs in ops.items()
        for q, p in (("p50", 0.5), ("p99", 0.99))
    }


def _cluster(args, pg, kills: int) -> dict:
    url = pg.create_database("cl")
    work = Path(tempfile.mkdtemp(prefix="bench-cluster-"))
    env = {
        "TESSERA_DATABASE__URL": url,
        "TESSERA_DATABASE__LEASE_S": str(args.lease),
        "TESSERA_SHARED_DIR": str(work / "shared"),
        "TESSERA_LOG_LEVEL": "warning",
        "TESSERA_JOBS__MAX_QUEUED": str(args.jobs + 10),
        "TESSERA_JOBS__MAX_ATTEMPTS": str(kills + 3),
    }
    servers = [Server(work, "a", env).start(), Server(work, "b", env).start()]
    done_before_kill = [0.0, 0.0]  # metrics of killed incarnations
    orphans: dict[str, float] = {}  # job id -> when its server was killed
    try:
        import threading

        t0 = time.perf_counter()
        got: dict = {}

        def feed() -> None:
            got["ids"], got["lat"] = _submit_all([s.url for s in servers], args.jobs, 0)

        feeder = threading.Thread(target=feed)
        feeder.start()
        kills_done = 0
        while kills_done < kills and (feeder.is_alive() or _pending(url) > 0):
            time.sleep(args.kill_every)
            victim = servers[0]  # one server killed again and again; the other stays
            tag = f":{victim.pid()}:"
            deadline = time.monotonic() + 5.0  # when it runs a job: each kill orphans one
            while time.monotonic() < deadline and not any(
                tag in (owner or "") for _, owner in _running(url)
            ):
                time.sleep(0.01)
            try:
                done_before_kill[0] += victim.renders_done()
            except httpx.HTTPError:
                pass
            victim.kill()
            at = time.time()
            for jid, owner in _running(url):
                if tag in (owner or ""):
                    orphans[jid] = at
            kills_done += 1
            print(f"killed {victim.name} (#{kills_done}); {len(orphans)} orphan(s)", flush=True)
            victim.start()
        feeder.join()
        submit_s = time.perf_counter() - t0
        ids, lat = got["ids"], got["lat"]

        def done() -> int:
            return sum(1 for r in _rows(url, ids).values() if r[0] == "done")

        _wait_done(done, args.jobs, 900)
        wall = time.perf_counter() - t0
        rows = _rows(url, ids)
        shares = [s.renders_done() for s in servers]
        renders = sum(done_before_kill) + sum(shares)
    finally:
        for s in servers:
            s.stop()
    resumed = [rows[j][3] - at for j, at in orphans.items() if rows[j][3] is not None]
    result = {
        "jobs": args.jobs,
        "kills": kills,
        "lease_s": args.lease,
        "done": sum(1 for r in rows.values() if r[0] == "done"),
        "lost": sum(1 for r in rows.values() if r[0] != "done"),
        "started_more_than_once": sum(1 for r in rows.values() if r[1] > 1),
        "results_recorded_by_servers": renders,
        "duplicated_results": max(0, renders - args.jobs),
        "results_per_server": [d + s for d, s in zip(done_before_kill, shares, strict=True)],
        "wall_s": round(wall, 2),
        "submit_s": round(submit_s, 2),
        "submit_p99_ms": round(1000 * _pct(lat, 0.99), 2),
    }
    if kills:
        result.update(
            kills_during_batch=kills_done,
            orphans=len(orphans),
            orphan_resume_max_s=round(max(resumed), 2) if resumed else None,
            orphan_resume_target_s=args.lease + 5,
        )
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mode", choices=("throughput", "submit", "cluster", "kill", "all"))
    p.add_argument("--jobs", type=int)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--kills", type=int, default=10)
    p.add_argument("--kill-every", type=float, default=3.0, help="seconds between kills")
    p.add_argument("--lease", type=float, default=5.0)
    p.add_argument("--out", type=Path, default=ROOT / "artifacts" / "jobstore")
    args = p.parse_args()
    from tessera.bench.pgtemp import TempPostgres

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the servers and PostgreSQL

    modes = ["throughput", "submit", "cluster", "kill"] if args.mode == "all" else [args.mode]
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = args.jobs
    with TempPostgres(fsync=True) as pg:
        for mode in modes:
            if mode == "throughput":
                args.jobs = jobs or 200
                result = throughput(args, pg)
            elif mode == "submit":
                args.jobs = jobs or 1000
                result = store_submit(args, pg)
            else:
                args.jobs = jobs or 500
                result = _cluster(args, pg, args.kills if mode == "kill" else 0)
            print(json.dumps({mode: result}, indent=2), flush=True)
            (args.out / f"{mode}.json").write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

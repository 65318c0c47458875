#!/usr/bin/env python3
"""What one job's lifecycle costs each job-store backend, counted, not timed (issue 24).

    .venv/bin/python scripts/count_jobstore_trips.py [--json OUT]

PostgreSQL: the store talks to a throwaway server (``tessera.bench.pgtemp``, fsync on)
through a TCP proxy in this process that reads the frontend protocol: **round trips**
(the client sending after the server answered: one wait for the network each), the
statements executed (``Query`` and ``Execute`` messages), ``Parse`` messages (a
statement prepared: after the first few uses of a statement on a connection, none), and
**WAL flushes** (``pg_stat_wal.wal_sync``: fsyncs of the WAL, a commit that waits for
the disk). SQLite: statements (``sqlite3``'s trace callback), transactions (``BEGIN``)
and commits that sync the file (every commit: ``synchronous=FULL``); no network.

Each step of a job's life is counted on its own, the mean over 5 jobs after 8 others
went through the same steps (connections open, statements prepared: the steady state of
a busy server), as the benchmark's server does them: a submit with a client token, the claim,
the ``status`` event sent to the other servers, progress writes, a lease renewal, the
finish, the runner reading the job back, the ``done`` event; and the write probe a
submit runs at most once a second (``check_storage``).
"""

from __future__ import annotations

import argparse
import json
import selectors
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

WARM, MEASURED = 8, 5
scene = json.dumps({"camera": {}, "image": {"width": 64, "height": 64}})


class Proxy:
    """127.0.0.1:port -> the PostgreSQL server, counting each connection's traffic."""

    def __init__(self, upstream: tuple[str, int]):
        self.upstream = upstream
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(64)
        self.port = self.sock.getsockname()[1]
        self.lock = threading.Lock()
        self.trips = 0
        self.messages: dict[str, int] = {}
        self.connects = 0
        self._stop = False
        threading.Thread(target=self._accept, daemon=True).start()

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return {
                "round_trips": self.trips,
                "statements": self.messages.get("Q", 0) + self.messages.get("E", 0),
                "parses": self.messages.get("P", 0),
                "connects": self.connects,
            }

    def _accept(self) -> None:
        while not self._stop:
            try:
                client, _ = self.sock.accept()
            except OSError:
                return
            server = socket.create_connection(self.upstream)
            threading.Thread(target=self._pump, args=(client, server), daemon=True).start()

    def _pump(self, client: socket.socket, server: socket.socket) -> None:
        sel = selectors.DefaultSelector()
        sel.register(client, selectors.EVENT_READ, "c")
        sel.register(server, selectors.EVENT_READ, "s")
        buf = b""
        started = False  # the startup message (no type byte) has gone
        answered = True  # the server spoke since the client last did: the next send is a trip
        listening = False  # a LISTEN connection (the Follower's): not a store round trip
        with self.lock:
            self.connects += 1
        try:
            while True:
                for key, _ in sel.select():
                    data = key.fileobj.recv(1 << 16)
                    if not data:
                        return
                    if key.data == "s":
                        answered = True
                        client.sendall(data)
                        continue
                    buf += data
                    with self.lock:
                        if answered and started and not listening:
                            self.trips += 1
                        answered = False
                        while True:
                            if not started:
                                if len(buf) < 4:
                                    break
                                (n,) = struct.unpack("!I", buf[:4])
                                if len(buf) < n:
                                    break
                                buf, started = buf[n:], True
                                continue
                            if len(buf) < 5:
                                break
                            kind = chr(buf[0])
                            (n,) = struct.unpack("!I", buf[1:5])
                            if len(buf) < 1 + n:
                                break
                            if kind == "Q" and b"LISTEN" in buf[5 : 1 + n]:
                                listening = True
                            if not listening:
                                self.messages[kind] = self.messages.get(kind, 0) + 1
                            buf = buf[1 + n :]
                    server.sendall(data)
        except OSError:
            return
        finally:
            client.close()
            server.close()


def wal_fsyncs(store, admin_url: str) -> int:
    """WAL fsyncs so far (PostgreSQL 14+). A backend publishes its counts when idle, at
    most once a second: each of the store's connections is told to publish first."""
    import psycopg

    for conn in list(store._pool._pool):  # the idle ones: all of them between steps
        conn.execute("SELECT pg_stat_force_next_flush()")
    with psycopg.connect(admin_url, autocommit=True) as conn:
        (n,) = conn.execute("SELECT wal_sync FROM pg_stat_wal").fetchone()
    return int(n)


def steps(store, *, notify: dict | None, events) -> list[tuple[str, object]]:
    """One job's life, as (name, callable) in order."""
    from tessera.jobs.store import NewJob

    tag = f"{time.time_ns()}"
    job = NewJob(scene, f"h{tag}", 64, 64, "png", notify=notify)
    held: dict = {}

    def submit():
        held["rec"] = store.submit(
            [job], max_queued=10**6, client_token=f"ct-{tag}", request_hash="r"
        )[0][0]

    def claim():
        held["rec"] = store.claim_next()
        assert held["rec"] is not None and held["rec"].id == held["id"]

    def remember():
        held["id"] = held["rec"].id

    out = [
        ("submit", lambda: (submit(), remember())),
        ("claim_next", claim),
        ("status event (NOTIFY)", lambda: events("status", held["id"])),
        ("update_progress", lambda: store.update_progress(held["id"], 1, 4)),
    ]
    if notify is not None:
        out.append(("add_progress_event", lambda: store.add_progress_event(held["id"], 1, 4)))
    out += [
        ("renew (1 job)", lambda: store.renew([held["id"]])),
        (
            "finish",
            lambda: store.finish(
                held["id"], "done", stats={"x": 1}, result_path="r", tiles_done=4, tiles_total=4
            ),
        ),
        ("get (publish final)", lambda: store.get(held["id"])),
        ("done event (NOTIFY)", lambda: events("done", held["id"])),
        ("writable (<= 1/s)", store.writable),
    ]
    return out


def count(store, *, pg=None, proxy=None, notify=None) -> dict[str, dict[str, int]]:
    """Each step of a job's life counted (a warm-up job first)."""
    if pg is not None:

        def events(name: str, job_id: str) -> None:
            store.notify_many([("tessera_events", json.dumps({"j": job_id, "n": name}))])

        def measure(fn) -> dict[str, int]:
            fa = wal_fsyncs(store, pg.url())
            a = proxy.snapshot()
            fn()
            b = proxy.snapshot()
            fb = wal_fsyncs(store, pg.url())
            d = {k: b[k] - a[k] for k in a}
            d["wal_flushes"] = fb - fa
            return d
    else:
        trace: list[str] = []
        store._db.set_trace_callback(trace.append)

        def events(name: str, job_id: str) -> None:
            return None  # one server per file: nobody to tell

        def measure(fn) -> dict[str, int]:
            trace.clear()
            fn()
            sql = [s.strip().upper() for s in trace]
            begins = sum(1 for s in sql if s.startswith("BEGIN"))
            commits = sum(1 for s in sql if s.startswith("COMMIT"))
            return {
                "statements": sum(
                    1 for s in sql if not s.startswith(("BEGIN", "COMMIT", "ROLLBACK"))
                ),
                "transactions": begins,
                "synced_commits": commits,
            }

    for _ in range(WARM):  # warm: the pool's connections open, statements prepared
        for _, fn in steps(store, notify=notify, events=events):
            fn()
    sums: dict[str, dict[str, int]] = {}
    for _ in range(MEASURED):  # psycopg prepares a statement at its 5th use: a mean
        for name, fn in steps(store, notify=notify, events=events):
            for k, v in measure(fn).items():
                sums.setdefault(name, {}).setdefault(k, 0)
                sums[name][k] += v
    return {n: {k: round(v / MEASURED, 2) for k, v in row.items()} for n, row in sums.items()}


def total(rows: dict[str, dict[str, int]], skip=("writable (<= 1/s)",)) -> dict[str, int]:
    out: dict[str, int] = {}
    for name, row in rows.items():
        if name in skip:
            continue
        for k, v in row.items():
            out[k] = round(out.get(k, 0) + v, 2)
    return out


def table(title: str, rows: dict[str, dict[str, int]]) -> str:
    cols = list(next(iter(rows.values())))
    lines = [f"{title}", "| step | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, row in {**rows, "**job total** (without writable)": total(rows)}.items():
        lines.append(f"| {name} | " + " | ".join(str(row[c]) for c in cols) + " |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    from tessera.bench.pgtemp import TempPostgres
    from tessera.jobs.store import open_url

    result: dict = {}
    with TempPostgres(fsync=True) as pg:
        # the WAL writer flushes too (asynchronous commits): rarely, so that the counts
        # are the commits that wait for their flush
        pg.admin("ALTER SYSTEM SET wal_writer_delay = '10s'")
        pg.admin("SELECT pg_reload_conf()")
        proxy = Proxy(("127.0.0.1", pg.port))
        for label, notify in (
            ("no webhook", None),
            ("webhook (done, progress)", {"url": "http://h/", "events": ["done", "progress"]}),
        ):
            with tempfile.TemporaryDirectory() as tmp:
                s = open_url(None, sqlite_path=Path(tmp) / "jobs.sqlite3")
                try:
                    result[f"sqlite, {label}"] = count(s, notify=notify)
                finally:
                    s.close()
            url = pg.create_database("trips").replace(
                f"127.0.0.1:{pg.port}", f"127.0.0.1:{proxy.port}"
            )
            s = open_url(url + "?sslmode=disable&gssencmode=disable", sqlite_path=Path("unused"))
            try:
                result[f"postgresql, {label}"] = count(s, pg=pg, proxy=proxy, notify=notify)
            finally:
                s.close()
    for title, rows in result.items():
        print(table(title, rows) + "\n")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

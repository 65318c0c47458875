"""A throwaway PostgreSQL server for the tests and the job-store benchmark.

Debian's ``postgresql`` package (``/usr/lib/postgresql/<N>/bin``): ``initdb`` into a new
temporary folder, ``pg_ctl start`` on a free port of 127.0.0.1 (the socket in the same
folder), ``pg_ctl stop`` and the folder removed at the end. PostgreSQL refuses to run as
root, so as root the server runs as the ``postgres`` user (the package creates it), else
``nobody``, through ``runuser``; as anyone else, as that user.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path


class PostgresUnavailable(RuntimeError):
    """PostgreSQL cannot be started here (the reason is the message)."""


def _bin_dir() -> Path:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=_version)
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    if initdb:
        return Path(initdb).parent
    raise PostgresUnavailable(
        "no initdb: install Debian's postgresql package (scripts/install-system-deps.sh)"
    )


def _version(path: str) -> int:
    try:
        return int(Path(path).parts[-3])
    except (ValueError, IndexError):
        return 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TempPostgres:
    """One server; ``url(dbname)`` for its databases, ``create_database()`` for a new one."""

    def __init__(self, *, fsync: bool = True, max_connections: int = 200):
        self.bin = _bin_dir()
        self.user = None
        if os.geteuid() == 0:
            for name in ("postgres", "nobody"):
                try:
                    pwd.getpwnam(name)
                    self.user = name
                    break
                except KeyError:
                    continue
            if self.user is None or not shutil.which("runuser"):
                raise PostgresUnavailable("running as root without a postgres user or runuser")
        self.dir = Path(tempfile.mkdtemp(prefix="tessera-pg-"))
        self.data = self.dir / "data"
        self.port = _free_port()
        self.fsync = fsync
        self.max_connections = max_connections
        self.log = self.dir / "server.log"
        self._count = 0
        self.started = False

    def _run(self, *cmd: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
        argv = list(cmd)
        if self.user is not None:
            argv = ["runuser", "-u", self.user, "--", *argv]
        return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)

    def start(self) -> TempPostgres:
        if self.user is not None:
            uid = pwd.getpwnam(self.user)
            os.chown(self.dir, uid.pw_uid, uid.pw_gid)
        r = self._run(
            str(self.bin / "initdb"),
            "-D",
            str(self.data),
            "-A",
            "trust",
            "-U",
            "postgres",
            "--no-sync",
            "-E",
            "UTF8",
        )
        if r.returncode != 0:
            self.cleanup()
            raise PostgresUnavailable(f"initdb failed: {(r.stderr or r.stdout).strip()[-800:]}")
        opts = (
            f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 "
            f"-c max_connections={self.max_connections} -c fsync={'on' if self.fsync else 'off'}"
        )
        r = self._run(
            str(self.bin / "pg_ctl"), "-D", str(self.data), "-o", opts, "-l", str(self.log), "-w",
            "-t", "60", "start",
        )  # fmt: skip
        if r.returncode != 0:
            why = (r.stderr or r.stdout).strip() + "\n" + self._log_tail()
            self.cleanup()
            raise PostgresUnavailable(f"pg_ctl start failed: {why.strip()[-800:]}")
        self.started = True
        return self

    def _log_tail(self) -> str:
        try:
            return self.log.read_text(errors="replace")[-800:]
        except OSError:
            return ""

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/{dbname}"

    def admin(self, sql: str, *args: object) -> list[tuple]:
        """Run one statement on the ``postgres`` database (autocommit)."""
        import psycopg

        with psycopg.connect(self.url(), autocommit=True) as conn:
            cur = conn.execute(sql, args or None)  # type: ignore[arg-type]
            return cur.fetchall() if cur.description else []

    def create_database(self, prefix: str = "t") -> str:
        """A new empty database; its URL."""
        self._count += 1
        name = f"{prefix}_{os.getpid()}_{self._count}"
        self.admin(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def stop(self) -> None:
        if self.started:
            self._run(
                str(self.bin / "pg_ctl"), "-D", str(self.data), "-m", "immediate", "-w", "stop"
            )
            self.started = False
        self.cleanup()

    def cleanup(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> TempPostgres:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

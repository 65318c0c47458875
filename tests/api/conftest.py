"""Real servers for the API tests: ``tessera serve`` in a child process on 127.0.0.1.

Each server gets a free port and its own temporary data directory, renders on
the real engine (PoCL), and stops at fixture teardown (SIGTERM, then SIGKILL
after a grace period). Linux's ``PR_SET_PDEATHSIG`` also stops it if pytest
itself dies, so no server outlives a run.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

START_TIMEOUT_S = 120.0  # opening the engine is < 1 s; a cold machine may be slow
STOP_TIMEOUT_S = 20.0
# uvicorn re-raises the SIGTERM it handled once it has shut down cleanly
CLEAN_EXIT = (0, -signal.SIGTERM)

# Small tiles give the progress tests many tiles; short progress throttling shows them.
BASE_ENV = {
    "TESSERA_TILE_SIZE": "32",
    "TESSERA_JOBS__PROGRESS_INTERVAL_S": "0.05",
    "TESSERA_LOG_LEVEL": "info",
}


_LIVE: list[Server] = []  # servers running now, whose logs a failing test report shows


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator:
    """On a failure, attach the tail of every live server's log to the report."""
    report = yield
    if report.failed:
        for srv in _LIVE:
            report.sections.append((f"server :{srv.port} log (tail)", srv.log()[-6000:]))
    return report


def free_port() -> int:
    """A port nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class PortTaken(Exception):
    """Someone bound the free port between our look and the server's bind."""


@dataclass
class Server:
    """A running ``tessera serve`` child process."""

    data_dir: Path
    port: int
    env: dict[str, str]
    proc: subprocess.Popen
    log_path: Path

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def client(self, token: str | None = None, timeout: float = 60.0) -> httpx.Client:
        """An httpx client for this server (bearer ``token`` if given)."""
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def log(self) -> str:
        """What the server printed so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_ready(self, timeout: float = START_TIMEOUT_S) -> None:
        """Poll /readyz until 200; fail with the server's log if it dies or never gets ready."""
        deadline = time.monotonic() + timeout
        last = "no answer"
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if "address already in use" in self.log().lower():
                    raise PortTaken(self.port)
                pytest.fail(f"server exited with {self.proc.returncode}:\n{self.log()[-4000:]}")
            try:
                r = httpx.get(self.url + "/readyz", timeout=2.0)
                if r.status_code == 200:
                    return
                last = r.text
            except httpx.TransportError as e:
                last = repr(e)
            time.sleep(0.05)
        pytest.fail(f"server not ready after {timeout:.0f} s ({last}):\n{self.log()[-4000:]}")

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM (graceful: running jobs are re-queued), SIGKILL if it hangs; the exit code."""
        if self in _LIVE:
            _LIVE.remove(self)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: the crash the recovery test needs."""
        if self in _LIVE:
            _LIVE.remove(self)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)


def start_server(
    data_dir: Path,
    *,
    env: dict[str, str] | None = None,
    args: list[str] | None = None,
    wait: bool = True,
) -> Server:
    """Start ``python -m tessera.cli serve`` on a free port with ``data_dir``
    (a new port if another process took the first one meanwhile)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("TESSERA_")}
    full_env.update(BASE_ENV)
    full_env.update(env or {})
    for attempt in range(3):
        port = free_port()
        log_path = data_dir.parent / f"{data_dir.name}-server-{port}.log"
        cmd = [
            sys.executable,
            "-m",
            "tessera.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--data-dir",
            str(data_dir),
            *(args or []),
        ]
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(
                cmd, env=full_env, stdout=log, stderr=subprocess.STDOUT, preexec_fn=_die_with_parent
            )
        server = Server(data_dir, port, full_env, proc, log_path)
        _LIVE.append(server)
        if not wait:
            return server
        try:
            server.wait_ready()
            return server
        except PortTaken:
            server.stop()
            if attempt == 2:
                raise
        except BaseException:
            server.stop()
            raise
    raise AssertionError("unreachable")


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The shared server: default limits, no API keys, one job at a time."""
    srv = start_server(tmp_path_factory.mktemp("srv") / "data")
    try:
        yield srv
    finally:
        code = srv.stop()
        assert code in CLEAN_EXIT, f"server exit status {code}:\n{srv.log()[-3000:]}"


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    """A client of the shared server."""
    with server.client() as c:
        yield c


@pytest.fixture
def blocker(client: httpx.Client) -> Iterator[dict]:
    """A long job that occupies the server's one job slot (running, tiles landing);
    canceled after."""
    from helpers import long_scene, submit, wait_job

    job = submit(client, {"scene": long_scene(int(time.time() * 1000) % 997), "name": "blocker"})
    job = wait_job(client, job["id"], ("running",), min_tiles=1)
    try:
        yield job
    finally:
        client.delete(f"/v1/jobs/{job['id']}")
        wait_job(client, job["id"], ("canceled", "done"))

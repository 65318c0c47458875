"""What the client commands share (``submit``, ``status``, ``wait``, ``get``, ``cancel``,
``devices``): the ``--server``/``--token`` options, one way to print a server error, and
the live progress bar.

These commands talk to a running server through :mod:`tessera_client`; they never import
the renderer, so they work on a machine without OpenCL.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, TextIO

from . import EXIT_FAILURE, EXIT_USAGE

if TYPE_CHECKING:
    import tessera_client

DEFAULT_SERVER = "http://127.0.0.1:8000"


def server_url(text: str) -> str:
    """argparse type of ``--server``: ``127.0.0.1:8000`` or ``host`` alone means
    ``http://...`` (what ``tessera serve`` prints as ``--host``/``--port``); a URL with a
    scheme is kept as given."""
    text = text.strip()
    if "://" not in text:
        text = "http://" + text
    return text.rstrip("/")


def add_connection_args(p: argparse.ArgumentParser) -> None:
    """``--server`` (``$TESSERA_SERVER``) and ``--token`` (``$TESSERA_TOKEN``)."""
    g = p.add_argument_group("server")
    g.add_argument(
        "--server",
        metavar="URL",
        type=server_url,
        default=os.environ.get("TESSERA_SERVER") or DEFAULT_SERVER,
        help="the Tessera server (env TESSERA_SERVER; default %(default)s)",
    )
    g.add_argument(
        "--token",
        metavar="TOKEN",
        default=os.environ.get("TESSERA_TOKEN") or None,
        help="bearer token, when the server requires one (env TESSERA_TOKEN)",
    )


def client(args: argparse.Namespace) -> tessera_client.Client:
    """A client for ``args.server`` with ``args.token``; its retries are told on stderr."""
    import logging

    import tessera_client

    log = logging.getLogger("tessera_client")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(f"{prog(args)}: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    return tessera_client.Client(args.server, token=args.token)


def prog(args: argparse.Namespace) -> str:
    """``tessera COMMAND`` for messages."""
    return f"tessera {args.command}"


def report(args: argparse.Namespace, exc: BaseException, *, sources: Sequence[str] = ()) -> int:
    """Print what went wrong (the server's message and each field path); the exit status.

    ``sources`` names the scene of each ``scenes[i]`` (the files of a batch submit), so a
    path like ``scenes[1].objects[0].radius`` prints as ``b.json: objects[0].radius``.
    """
    import tessera_client as tc

    out = sys.stderr
    name = prog(args)
    if isinstance(exc, tc.APIError):
        where = " ".join(str(p) for p in (exc.status_code, exc.code) if p)
        headline = exc.message.split(": ", 1)[0] if exc.errors else exc.message
        errors = list(exc.errors)
        if len(errors) == 1 and not errors[0].path and errors[0].message.startswith(headline):
            headline, errors = errors[0].message, []  # one error of the whole request: once
        print(f"{name}: {headline}" + (f" ({where})" if where else ""), file=out)
        for err in errors:
            print(f"  {_source_path(err.path, sources)}: {err.message}", file=out)
        if isinstance(exc, tc.Unauthorized):
            print("  (pass --token or set TESSERA_TOKEN)", file=out)
        return EXIT_USAGE if isinstance(exc, tc.SceneRejected | tc.BadFormat) else EXIT_FAILURE
    if isinstance(exc, tc.TransportError):
        print(f"{name}: cannot reach the server at {args.server}: {exc}", file=out)
        print(
            "  (start one with `tessera serve`, or point at a running one with --server URL "
            "or TESSERA_SERVER=URL)",
            file=out,
        )
        return EXIT_FAILURE
    if isinstance(exc, tc.WaitTimeout | tc.JobError):
        print(f"{name}: {exc}", file=out)
        return EXIT_FAILURE
    if isinstance(exc, FileNotFoundError | IsADirectoryError | PermissionError):
        print(f"{name}: {exc}", file=out)
        return EXIT_USAGE
    if isinstance(exc, OSError):
        print(f"{name}: {exc}", file=out)
        return EXIT_FAILURE
    raise exc


def _source_path(path: str, sources: Sequence[str]) -> str:
    """``scenes[1].objects[0]`` -> ``b.json: objects[0]`` when ``sources[1]`` is b.json."""
    if not sources:
        return path or "(scene)"
    for prefix, index in (("scene", 0), *((f"scenes[{i}]", i) for i in range(len(sources)))):
        if path == prefix or path.startswith(prefix + ".") or path.startswith(prefix + "["):
            rest = path[len(prefix) :].lstrip(".")
            return f"{sources[index]}: {rest or '(scene)'}"
    return path or "(request)"


# --------------------------------------------------------------------------- progress


def tiles_text(done: int, total: int, cached: bool, unit: str = "tiles") -> str:
    """``12/30 tiles`` (a sequence job: ``3/48 frames``); a job answered from the result
    cache rendered none: ``cached``."""
    if cached and not total:
        return "from the result cache (no tiles rendered)"
    return f"{done}/{total or '?'} {unit}"


def _si(value: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if value >= scale:
            return f"{value / scale:.2f} {unit}"
    return f"{value:.0f} "


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds < 0:
        return "--"
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class ProgressBar:
    """A one-line progress bar on a stream (stderr): tiles done, rays/s, ETA.

    On a terminal the line is redrawn in place (at most 10 times a second); otherwise (a
    pipe, a log file, a test) a line is written at most once a second and at the end.
    Rays per second come from the tile events' ``rays`` when the server sends them;
    otherwise the pixel rate stands in for them live (Mpx/s), and the final line gives
    the job's measured rays/s.
    """

    WIDTH = 24

    def __init__(self, label: str, *, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.first_tile: float | None = None
        self.tiles_at_first = 0
        self.done = 0
        self.total = 0
        self.rays = 0
        self.have_rays = False
        self.pixels = 0
        self.status = "queued"
        self.passes = 0  # progressive jobs (quality / budget): the last pass event
        self.estimate: str | None = None
        self.cached = False  # done from the result cache: no tiles were rendered
        self.unit = "tiles"  # what progress counts ("frames": a sequence job)
        self._last_draw = 0.0
        self._drawn = False

    def update_job(self, job: Any) -> None:
        """A status/done event (or a polled Job)."""
        self.status = job.status
        self.cached = bool(job.raw.get("cache_hit"))
        if job.raw.get("frames"):  # a sequence job: progress counts frames
            self.unit = "frames"
        if job.progress.tiles_total:
            self.done = max(self.done, job.progress.tiles_done)
            self.total = job.progress.tiles_total
        self.draw()

    def tile(self, event: Any) -> None:
        """A tile event."""
        now = time.monotonic()
        if self.first_tile is None:
            self.first_tile, self.tiles_at_first = now, max(0, event.tiles_done - 1)
        self.status = "running"
        self.done = max(self.done, event.tiles_done)
        self.total = event.tiles_total
        self.pixels += event.w * event.h
        if event.rays is not None:
            self.rays += int(event.rays)
            self.have_rays = True
        self.draw()

    def pass_(self, event: Any) -> None:
        """A pass event (a progressive job)."""
        self.status = "running"
        self.passes = event.passes
        if event.estimate is not None:
            self.estimate = f"{event.metric or 'error'} ~{event.estimate:.4g}"
        self.draw(force=True)

    def line(self, final_rays_per_second: float | None = None) -> str:
        """The text of the bar now."""
        cached = self.cached and not self.total
        frac = 1.0 if cached else self.done / self.total if self.total else 0.0
        filled = int(round(frac * self.WIDTH))
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        parts = [
            f"{self.label} [{bar}] {frac * 100:5.1f}%",
            tiles_text(self.done, self.total, self.cached, self.unit),
        ]
        if self.passes:
            parts.append(f"pass {self.passes}" + (f" {self.estimate}" if self.estimate else ""))
        now = time.monotonic()
        running = now - self.first_tile if self.first_tile is not None else 0.0
        if final_rays_per_second is not None:
            parts.append(f"{_si(final_rays_per_second)}rays/s")
        elif self.have_rays and running > 0:
            parts.append(f"{_si(self.rays / running)}rays/s")
        elif self.pixels and running > 0:
            parts.append(f"{self.pixels / running / 1e6:.2f} Mpx/s")
        else:
            parts.append("-- rays/s")
        if self.status in ("done", "failed", "canceled"):
            parts.append(f"{self.status} in {_duration(now - self.t0)}")
        else:
            tiles_run = self.done - self.tiles_at_first
            eta = (
                running / tiles_run * (self.total - self.done)
                if tiles_run > 0 and running > 0
                else math.nan
            )
            parts.append(f"ETA {_duration(eta)}" if self.status == "running" else self.status)
        return "  ".join(parts)

    def draw(self, *, force: bool = False) -> None:
        """Redraw if enough time passed (always when ``force``)."""
        now = time.monotonic()
        if not force and now - self._last_draw < (0.1 if self.tty else 1.0):
            return
        self._last_draw = now
        self._write(self.line())

    def finish(self, job: Any) -> None:
        """The final line, with the measured rays/s of a done job."""
        self.update_job(job)
        rps = job.stats.rays_per_second if job.stats is not None else None
        self._write(self.line(rps if job.status == "done" else None), end="\n")

    def _write(self, text: str, end: str = "") -> None:
        if self.tty:
            self.stream.write("\r\x1b[2K" + text + end)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._drawn = True


def follow(
    job: tessera_client.Job,
    *,
    label: str | None = None,
    timeout: float | None = None,
    quiet: bool = False,
) -> tessera_client.Job:
    """Follow ``job``'s events with a progress bar on stderr until it finishes; return it.

    Raises :class:`tessera_client.WaitTimeout` after ``timeout`` seconds.
    """
    import tessera_client as tc

    bar = None if quiet else ProgressBar(label or job.id)
    if bar is not None:
        bar.update_job(job)
    try:
        for event in job.events(timeout=timeout):  # keeps ``job`` up to date
            if bar is None:
                continue
            if isinstance(event, tc.TileEvent):
                bar.tile(event)
            elif isinstance(event, tc.PassEvent):
                bar.pass_(event)
            elif isinstance(event, tc.StatusEvent):
                bar.update_job(event.job)
    except tc.WaitTimeout:
        if bar is not None:
            bar.draw(force=True)
        raise
    if bar is not None:
        bar.finish(job)
    return job

"""Prometheus metrics, one ``CollectorRegistry`` per app (so tests can run several apps).

Exposed at ``GET /metrics`` in the text format:

* ``tessera_http_requests_total{method,route,status}`` and ``tessera_http_request_seconds``
* ``tessera_render_seconds{kind}`` (kind: ``sync`` or ``job``) and ``tessera_rays_total{kind}``
* ``tessera_renders_total{kind,status}``
* ``tessera_compile_cache_total{result}`` (``memory``, ``disk`` or ``miss`` per render)
* ``tessera_result_cache_total{result}`` (``hit`` or ``miss``)
* ``tessera_jobs{state}`` and ``tessera_queue_depth``, read from the store at scrape time
* ``tessera_memory_budget_bytes``, ``tessera_memory_used_bytes``, ``tessera_memory_peak_bytes``
  and ``tessera_memory_renders``: the memory admission budget (tessera.memory)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

# The *_created series double every counter's output and nothing here reads them.
disable_created_metrics()

_RENDER_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 900)
_REQUEST_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30)


class _JobsCollector(Collector):
    """Jobs per state and queue depth, counted in SQLite when scraped."""

    def __init__(self, counts: Callable[[], dict[str, int]]):
        self._counts = counts

    def collect(self) -> Iterator[Metric]:
        counts = self._counts()
        jobs = GaugeMetricFamily("tessera_jobs", "jobs in the store by state", labels=["state"])
        for state, n in counts.items():
            jobs.add_metric([state], n)
        yield jobs
        yield GaugeMetricFamily(
            "tessera_queue_depth", "jobs waiting to run", value=counts.get("queued", 0)
        )


class _MemoryCollector(Collector):
    """The memory admission budget's state when scraped."""

    def __init__(self, snapshot: Callable[[], dict[str, int]]):
        self._snapshot = snapshot

    def collect(self) -> Iterator[Metric]:
        snap = self._snapshot()
        for key, text in (
            ("budget_bytes", "memory renders may hold together (0: no budget)"),
            ("used_bytes", "memory held by admitted renders now"),
            ("peak_bytes", "most memory admitted renders held at once"),
            ("renders", "renders holding memory now"),
        ):
            yield GaugeMetricFamily(f"tessera_memory_{key}", text, value=snap[key])


class Metrics:
    """The app's collectors and the hooks that feed them (``memory``: the memory
    budget's snapshot)."""

    def __init__(
        self,
        job_counts: Callable[[], dict[str, int]] | None = None,
        memory: Callable[[], dict[str, int]] | None = None,
    ):
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "tessera_http_requests", "HTTP requests", ["method", "route", "status"], registry=r
        )
        self.request_seconds = Histogram(
            "tessera_http_request_seconds",
            "HTTP request time until the response is sent",
            ["route"],
            buckets=_REQUEST_BUCKETS,
            registry=r,
        )
        self.render_seconds = Histogram(
            "tessera_render_seconds",
            "render time (engine total, compile included)",
            ["kind"],
            buckets=_RENDER_BUCKETS,
            registry=r,
        )
        self.rays = Counter("tessera_rays", "rays traced", ["kind"], registry=r)
        self.renders = Counter(
            "tessera_renders", "renders finished by outcome", ["kind", "status"], registry=r
        )
        self.compile_cache = Counter(
            "tessera_compile_cache",
            "kernel program lookups per render by where the program came from",
            ["result"],
            registry=r,
        )
        self.result_cache = Counter(
            "tessera_result_cache", "result cache lookups", ["result"], registry=r
        )
        for result in ("memory", "disk", "miss"):
            self.compile_cache.labels(result)
        for result in ("hit", "miss"):
            self.result_cache.labels(result)
        if job_counts is not None:
            r.register(_JobsCollector(job_counts))
        if memory is not None:
            r.register(_MemoryCollector(memory))

    def observe_request(self, method: str, route: str, status: int, seconds: float) -> None:
        """One HTTP request answered."""
        self.requests.labels(method, route, str(status)).inc()
        self.request_seconds.labels(route).observe(seconds)

    def observe_render(self, kind: str, status: str, stats: dict | None) -> None:
        """One render finished (``stats`` is ``RenderStats.as_dict()`` when it succeeded)."""
        self.renders.labels(kind, status).inc()
        if stats:
            self.render_seconds.labels(kind).observe(float(stats.get("total_seconds") or 0.0))
            self.rays.labels(kind).inc(int(stats.get("rays") or 0))
            cache = str(stats.get("compile_cache") or "miss")
            self.compile_cache.labels(cache).inc()

    def render_text(self) -> bytes:
        """The Prometheus text exposition."""
        return generate_latest(self.registry)

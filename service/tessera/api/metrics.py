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

With API keys a tenant's scrape shows only its own series (:meth:`Metrics.render_text`
with its owner id): its requests and its jobs. The server-wide exposition is for an
admin key (``auth.admin_keys``) or a server without keys.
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
    """Jobs per state and queue depth (of one tenant, or all), counted in the store when
    scraped."""

    def __init__(self, counts: Callable[..., dict[str, int]], owner: str | None = None):
        self._counts = counts
        self._owner = owner

    def collect(self) -> Iterator[Metric]:
        counts = self._counts() if self._owner is None else self._counts(self._owner)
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


class _Tenant:
    """One tenant's own series (a registry per API key: their number is the keys')."""

    def __init__(self, owner: str, job_counts: Callable[..., dict[str, int]] | None):
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "tessera_http_requests",
            "HTTP requests of this tenant",
            ["method", "route", "status"],
            registry=self.registry,
        )
        if job_counts is not None:
            self.registry.register(_JobsCollector(job_counts, owner))


class Metrics:
    """The app's collectors and the hooks that feed them. ``job_counts(owner=None)``:
    jobs per state (a tenant's with an owner id); ``memory``: the budget's snapshot."""

    def __init__(
        self,
        job_counts: Callable[..., dict[str, int]] | None = None,
        memory: Callable[[], dict[str, int]] | None = None,
    ):
        self.registry = CollectorRegistry()
        self._job_counts = job_counts
        self._tenants: dict[str, _Tenant] = {}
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

    def tenant(self, owner: str) -> _Tenant:
        """The series of one tenant (created on its first request)."""
        t = self._tenants.get(owner)
        if t is None:
            t = self._tenants.setdefault(owner, _Tenant(owner, self._job_counts))
        return t

    def observe_request(
        self, method: str, route: str, status: int, seconds: float, tenant: str | None = None
    ) -> None:
        """One HTTP request answered (``tenant``: the owner id of its API key, if any)."""
        self.requests.labels(method, route, str(status)).inc()
        self.request_seconds.labels(route).observe(seconds)
        if tenant is not None:
            self.tenant(tenant).requests.labels(method, route, str(status)).inc()

    def observe_render(self, kind: str, status: str, stats: dict | None) -> None:
        """One render finished (``stats`` is ``RenderStats.as_dict()`` when it succeeded)."""
        self.renders.labels(kind, status).inc()
        if stats:
            self.render_seconds.labels(kind).observe(float(stats.get("total_seconds") or 0.0))
            self.rays.labels(kind).inc(int(stats.get("rays") or 0))
            cache = str(stats.get("compile_cache") or "miss")
            self.compile_cache.labels(cache).inc()

    def render_text(self, tenant: str | None = None) -> bytes:
        """The Prometheus text exposition: server-wide, or one tenant's own series."""
        if tenant is not None:
            return generate_latest(self.tenant(tenant).registry)
        return generate_latest(self.registry)

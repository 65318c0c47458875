"""The webhook deliverer in this process against a real receiver on 127.0.0.1, on both
store backends (issue 23): retries end after webhooks.retry_for_s, the address rule is
applied again at delivery, and a receiver that does not answer never holds up the event
loop. The address rule itself on literal addresses (no DNS)."""

from __future__ import annotations

import asyncio
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import SimpleNamespace

import pytest
from tessera.jobs.store import NewJob
from tessera.jobs.webhooks import Deliverer, address_problem, networks, pinned
from tessera.settings import Webhooks


class Receiver:
    """Answers every POST with ``status`` after ``delay`` seconds; counts them."""

    def __init__(self, status: int = 200, delay: float = 0.0) -> None:
        self.hits: list[float] = []
        self.hosts: list[str | None] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                outer.hits.append(time.time())
                outer.hosts.append(self.headers.get("Host"))
                time.sleep(delay)
                self.send_response(status)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/hook"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def _job(store, url: str) -> str:
    notify = {"url": url, "events": ["done"]}
    (rec,), _ = store.submit(
        [NewJob("{}", "h", 8, 8, "png", notify=notify)], max_queued=10, owner="o"
    )
    assert store.claim_next().id == rec.id and store.finish(rec.id, "done")
    return rec.id


def _deliver_for(store, seconds: float, **webhooks) -> list[float]:
    """Run a Deliverer for ``seconds``; the largest gap of a 10 ms ticker meanwhile."""
    settings = SimpleNamespace(webhooks=Webhooks(**webhooks))

    async def main() -> list[float]:
        d = Deliverer(store, settings, b"k" * 32)
        d.start()
        gaps, last = [], time.monotonic()
        end = last + seconds
        while time.monotonic() < end:
            await asyncio.sleep(0.01)
            now = time.monotonic()
            gaps.append(now - last)
            last = now
        await d.stop()
        return gaps

    return asyncio.run(main())


FAST = {"backoff_s": 0.2, "backoff_max_s": 0.4, "timeout_s": 1.0}


def test_retries_end_after_retry_for_s(backend) -> None:
    store = backend.open()
    rx = Receiver(status=500)
    try:
        job = _job(store, rx.url)
        _deliver_for(store, 3.0, allow_networks=["127.0.0.0/8"], retry_for_s=1.2, **FAST)
        ((ev, attempts),) = store.deliveries(job)
        assert ev.status == "gave_up" and ev.last_error == "the receiver answered 500"
        # 0.2 + 0.4 + 0.4 ... within 1.2 s: 3 to 5 attempts, each one request
        assert 3 <= ev.attempts <= 5 and len(rx.hits) == ev.attempts
        assert all(a["status_code"] == 500 for a in attempts)
        assert rx.hits[-1] - ev.created_at <= 1.2 + 1.0
    finally:
        rx.close()


def test_delivered_events_are_pruned_periodically_after_the_retention(backend) -> None:
    store = backend.open()
    rx, down = Receiver(status=200), Receiver(status=500)
    settings = SimpleNamespace(
        webhooks=Webhooks(
            allow_networks=["127.0.0.0/8"], retention_s=1.0, prune_interval_s=0.3, **FAST
        )
    )
    try:
        ok, failing = _job(store, rx.url), _job(store, down.url)
        seen: dict[str, list] = {"ok": [], "failing": [], "at": []}

        async def main() -> int:
            d = Deliverer(store, settings, b"k" * 32)
            d.start()
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                await asyncio.sleep(0.1)
                seen["ok"].append([e.status for e, _ in store.deliveries(ok)])
                seen["at"].append(time.time())
                seen["failing"].append([e.status for e, _ in store.deliveries(failing)])
            await d.stop()
            return d.pruned

        pruned = asyncio.run(main())
        assert len(rx.hits) == 1 and ["delivered"] in seen["ok"]  # it was listed a while
        assert seen["ok"][-1] == [] and pruned == 1  # then pruned, by a later round
        gone = seen["at"][seen["ok"].index([], seen["ok"].index(["delivered"]))]
        assert gone - rx.hits[0] >= 1.0  # not before retention_s after its delivery
        # the failing event is being retried (pending): listed all along, never pruned
        assert all(seen["failing"]) and seen["failing"][-1] == ["pending"]
    finally:
        rx.close()
        down.close()


def test_the_address_rule_is_applied_again_at_delivery(backend) -> None:
    store = backend.open()
    rx = Receiver()
    try:
        job = _job(store, rx.url)  # as if allowed at submit, and the allow-list changed
        _deliver_for(store, 1.0, allow_networks=[], retry_for_s=60, **FAST)
        ((ev, attempts),) = store.deliveries(job)
        assert rx.hits == [] and ev.status == "pending" and ev.attempts >= 1
        assert "loopback" in attempts[0]["error"] and attempts[0]["status_code"] is None
        # allowed again: the same event goes out
        _deliver_for(store, 1.0, allow_networks=["127.0.0.1/32"], retry_for_s=60, **FAST)
        ((ev, _),) = store.deliveries(job)
        assert ev.status == "delivered" and len(rx.hits) == 1
    finally:
        rx.close()


def test_a_silent_receiver_never_holds_up_the_event_loop(backend) -> None:
    store = backend.open()
    rx = Receiver(delay=3.0)
    try:
        jobs = [_job(store, rx.url) for _ in range(3)]
        gaps = _deliver_for(store, 2.5, allow_networks=["127.0.0.0/8"], retry_for_s=60, **FAST)
        assert len(rx.hits) >= 3  # three deliveries waited on the receiver at once
        assert max(gaps) < 0.25, max(gaps)  # and the loop went on ticking meanwhile
        for job in jobs:
            ((ev, attempts),) = store.deliveries(job)
            assert "no answer within 1 s" in attempts[0]["error"]
    finally:
        rx.close()


@pytest.mark.parametrize(
    ("addr", "allow", "refused"),
    [
        ("93.184.216.34", [], None),
        ("2606:2800:220:1:248:1893:25c8:1946", [], None),
        ("127.0.0.1", [], "loopback"),
        ("::1", [], "loopback"),
        ("10.0.0.7", [], "private"),
        ("192.168.1.1", [], "private"),
        ("172.16.0.1", [], "private"),
        ("169.254.169.254", [], "link-local"),
        ("fe80::1", [], "link-local"),
        ("::ffff:10.0.0.1", [], "private"),
        ("100.64.0.1", [], "not a public address"),
        ("224.0.0.1", [], "multicast"),
        ("0.0.0.0", [], "unspecified"),
        ("10.0.0.7", ["10.0.0.0/8"], None),
        ("10.0.0.7", ["10.1.0.0/16"], "private"),
        ("::ffff:127.0.0.1", ["127.0.0.0/8"], None),
    ],
)
def test_address_rule(addr: str, allow: list[str], refused: str | None) -> None:
    problem = address_problem(addr, networks(allow))
    if refused is None:
        assert problem is None
    else:
        assert problem is not None and refused in problem
        assert "TESSERA_WEBHOOKS__ALLOW_NETWORKS" in problem


def test_allow_networks_setting_from_the_environment(monkeypatch) -> None:
    from pydantic import ValidationError
    from tessera.settings import Settings

    monkeypatch.setenv("TESSERA_WEBHOOKS__ALLOW_NETWORKS", "127.0.0.0/8, 10.20.0.0/16,fd00::/8")
    assert Settings().webhooks.allow_networks == ["127.0.0.0/8", "10.20.0.0/16", "fd00::/8"]
    monkeypatch.setenv("TESSERA_WEBHOOKS__ALLOW_NETWORKS", "10.0.0.0/8,not-a-range")
    with pytest.raises(ValidationError, match="not a CIDR range"):
        Settings()


def test_http_goes_to_the_checked_address_with_the_name_as_host(backend) -> None:
    store = backend.open()
    rx = Receiver()
    try:
        port = rx.httpd.server_address[1]
        job = _job(store, f"http://localhost:{port}/hook")
        _deliver_for(store, 1.0, allow_networks=["127.0.0.0/8", "::1/128"], retry_for_s=60, **FAST)
        ((ev, _),) = store.deliveries(job)
        assert ev.status == "delivered" and rx.hosts == [f"localhost:{port}"]
    finally:
        rx.close()


def test_pinned_targets() -> None:
    assert pinned("http://h.example:8080/p?q=1", ["::1", "10.0.0.1"]) == [
        ("http://10.0.0.1:8080/p?q=1", "h.example:8080"),
        ("http://[::1]:8080/p?q=1", "h.example:8080"),
    ]
    assert pinned("http://h.example/p", ["10.0.0.1"]) == [("http://10.0.0.1/p", "h.example")]
    assert pinned("https://h.example/p", ["10.0.0.1"]) == [("https://h.example/p", None)]

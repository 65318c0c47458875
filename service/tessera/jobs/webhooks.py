"""Webhooks: job events POSTed to the URL a submit names (``notify``), from a durable outbox.

* **Outbox.** An event (``done``, ``failed``, ``canceled``, optionally ``progress``) is a
  row of ``webhook_events``, written in the job store's transaction that made it (the
  job's finish, cancel, a dependency's failure): a server killed at any moment loses
  none. :class:`Deliverer` leases due events (``claim_events``; a lease that runs out
  makes the event due again, on this server after a restart or on another one) and POSTs
  them: **at least once**; each event's ``id`` lets a receiver drop a repeat.
* **Signature.** Each tenant (bearer token) has its own secret, derived from the
  server's key (:func:`tenant_secret`). The header ``Tessera-Signature: t=<unix
  seconds>,v1=<hex HMAC-SHA256(secret, "<t>.<body>")>`` signs the timestamp with the
  body, so a receiver refuses old (replayed) requests as well as forged ones.
* **Retries.** Anything but a 2xx (a 3xx too: redirects are not followed), a timeout or
  a connection error is retried after ``webhooks.backoff_s``, doubling up to
  ``webhooks.backoff_max_s``, until ``webhooks.retry_for_s`` after the event; then it is
  given up. Every attempt is recorded (``GET /v1/jobs/{id}/deliveries``).
* **Addresses.** A URL's host is resolved and every address checked
  (:func:`check_url`): private, loopback, link-local, multicast, reserved and other
  non-public addresses are refused unless inside ``webhooks.allow_networks``; at submit
  (422 naming ``notify.url``) and again before every attempt (a name that resolves
  elsewhere now is refused and retried); an ``http://`` attempt connects to the
  addresses checked (:func:`pinned`).
* **Pruning.** Delivered and given-up events older than ``webhooks.retention_s`` (their
  last attempt), with their attempts, are deleted by each server's deliverer every
  ``webhooks.prune_interval_s`` and at start (:meth:`JobStore.prune_events`).
* **Never in the way.** Delivery is an asyncio task with an ``httpx.AsyncClient``;
  store calls go to threads; renders never wait for it.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import ipaddress
import logging
import os
import secrets
import socket
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from ..errors import TesseraError
from .store import BaseJobStore
from .store.records import WebhookEvent

log = logging.getLogger("tessera.webhooks")

SIGNATURE_HEADER = "Tessera-Signature"
EVENT_ID_HEADER = "Tessera-Event-Id"
EVENT_TYPE_HEADER = "Tessera-Event"
DEFAULT_EVENTS = ("done", "failed", "canceled")
KEY_FILE = "webhooks.key"
POLL_S = 0.5


class UrlRefused(TesseraError):
    """A webhook URL that may not be used (422 naming ``path``)."""

    def __init__(self, message: str, path: str = "notify.url"):
        self.path = path
        super().__init__(message)


# ------------------------------------------------------------------ secrets


def server_key(secret: str | None, data_dir: Path) -> bytes:
    """The server's webhook key: ``webhooks.secret``, else a random one kept in
    ``data_dir/webhooks.key`` (made once, mode 0600)."""
    if secret:
        return secret.encode()
    path = data_dir / KEY_FILE
    try:
        return path.read_bytes().strip()
    except FileNotFoundError:
        pass
    data_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_hex(32).encode()
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
        f.flush()
        os.fsync(f.fileno())
    try:
        os.link(tmp, path)  # two servers starting at once keep the first key
    except FileExistsError:
        pass
    finally:
        tmp.unlink(missing_ok=True)
    return path.read_bytes().strip()


def tenant_secret(key: bytes, owner: str | None) -> str:
    """The signing secret of one tenant (``owner``: its token's hash; None without auth)."""
    digest = hmac.new(key, b"tessera-webhook:" + (owner or "").encode(), hashlib.sha256)
    return "whsec_" + digest.hexdigest()


def sign(secret: str, body: bytes, t: int) -> str:
    """The ``Tessera-Signature`` header of ``body`` sent at ``t`` (unix seconds)."""
    mac = hmac.new(secret.encode(), f"{t}.".encode() + body, hashlib.sha256).hexdigest()
    return f"t={t},v1={mac}"


# ------------------------------------------------------------------ addresses


def networks(cidrs: list[str]) -> list[ipaddress.IPv4Network | ipaddress.IPv6Network]:
    return [ipaddress.ip_network(c, strict=False) for c in cidrs]


def address_problem(addr: str, allow: list[Any]) -> str | None:
    """Why a webhook may not go to ``addr`` (None: it may)."""
    ip = ipaddress.ip_address(addr.split("%", 1)[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    if any(ip in net for net in allow):
        return None
    kind = (
        "loopback"
        if ip.is_loopback
        else "link-local"
        if ip.is_link_local
        else "multicast"
        if ip.is_multicast
        else "unspecified"
        if ip.is_unspecified
        else "private"
        if ip.is_private
        else None
        if ip.is_global
        else "not a public address"
    )
    if kind is None:
        return None
    return (
        f"{ip} is {kind if kind.startswith('not') else 'a ' + kind + ' address'}; webhooks "
        "go only to public addresses unless this server allows the range (setting "
        "webhooks.allow_networks; environment TESSERA_WEBHOOKS__ALLOW_NETWORKS)"
    )


def split_url(url: str) -> tuple[str, int]:
    """(host, port) of an http(s) URL; :class:`UrlRefused` otherwise."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as e:
        raise UrlRefused(f"not a URL: {e}") from None
    if parts.scheme not in ("http", "https"):
        raise UrlRefused("the URL must start with http:// or https://")
    if not parts.hostname:
        raise UrlRefused("the URL has no host")
    return parts.hostname, port or (443 if parts.scheme == "https" else 80)


async def check_url(url: str, allow: list[Any]) -> list[str]:
    """Resolve the URL's host and check every address (:class:`UrlRefused` naming the
    first refused, or a name that does not resolve); the addresses."""
    host, port = split_url(url)
    loop = asyncio.get_running_loop()
    try:
        infos = await loop.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        raise UrlRefused(f"the host {host!r} does not resolve: {e}") from None
    addrs = sorted({info[4][0] for info in infos})
    for addr in addrs:
        problem = address_problem(addr, allow)
        if problem is not None:
            raise UrlRefused(f"the host {host!r} resolves to {problem}")
    return addrs


def pinned(url: str, addrs: list[str]) -> list[tuple[str, str | None]]:
    """Where to send: an ``http://`` URL goes to the addresses just checked (IPv4 first),
    with the name in ``Host``, so a name re-resolved between the check and the connection
    (DNS rebinding) cannot point it elsewhere; ``https://`` keeps the name (TLS checks the
    certificate against it), each as ``(url, Host header or None)``."""
    parts = urlsplit(url)
    if parts.scheme != "http" or not addrs:
        return [(url, None)]
    host = parts.netloc.rsplit("@", 1)[-1]
    port = f":{parts.port}" if parts.port else ""
    out = []
    for addr in sorted(addrs, key=lambda a: (":" in a, a)):
        literal = f"[{addr}]" if ":" in addr else addr
        out.append((parts._replace(netloc=literal + port).geturl(), host))
    return out


# ------------------------------------------------------------------ delivery


class Deliverer:
    """The asyncio task that delivers the outbox's due events."""

    def __init__(self, store: BaseJobStore, settings: Any, key: bytes):
        w = settings.webhooks
        self.store = store
        self.key = key
        self.allow = networks(w.allow_networks)
        self.timeout_s = w.timeout_s
        self.retry_for_s = w.retry_for_s
        self.backoff_s = w.backoff_s
        self.backoff_max_s = w.backoff_max_s
        self.concurrency = w.concurrency
        self.lease_s = w.timeout_s + 30.0
        self.retention_s = w.retention_s
        self.prune_interval_s = w.prune_interval_s
        self._next_prune = 0.0  # monotonic: at start, then every prune_interval_s
        self.pruned = 0  # events this deliverer deleted (retention_s)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._task: asyncio.Task | None = None
        self._inflight: set[asyncio.Task] = set()
        self._soonest = 0.0  # when the earliest retry this server scheduled is due

    def secret(self, owner: str | None) -> str:
        return tenant_secret(self.key, owner)

    def start(self) -> None:
        """Start delivering (in the running event loop)."""
        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        self.store.on_event = self.wake
        self._task = self._loop.create_task(self._run(), name="tessera-webhooks")

    def wake(self) -> None:
        """An event was written (any thread): look now."""
        loop, ev = self._loop, self._wake
        if loop is not None and ev is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(ev.set)
            except RuntimeError:  # the loop closed meanwhile
                pass

    async def stop(self) -> None:
        """Stop; an event in flight stays leased and is sent again later (at least once)."""
        self.store.on_event = None
        tasks = [t for t in (self._task, *self._inflight) if t is not None]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _run(self) -> None:
        import httpx

        assert self._wake is not None
        async with httpx.AsyncClient(
            timeout=self.timeout_s, follow_redirects=False, trust_env=False
        ) as client:
            while True:
                self._wake.clear()
                await self._prune_if_due()
                free = self.concurrency - len(self._inflight)
                due: list[WebhookEvent] = []
                if free > 0:
                    try:
                        due = await asyncio.to_thread(self.store.claim_events, free, self.lease_s)
                    except Exception as e:  # noqa: BLE001 - the store is away: later
                        log.warning("webhook events not read: %s", e)
                for ev in due:
                    task = asyncio.create_task(self._deliver(client, ev))
                    self._inflight.add(task)
                    task.add_done_callback(self._done)
                if len(due) < max(free, 1):
                    # until a wake-up, this server's next retry, or a look for the others'
                    wait = min(POLL_S, max(0.01, self._soonest - time.time()))
                    try:
                        await asyncio.wait_for(self._wake.wait(), wait)
                    except TimeoutError:
                        pass

    async def _prune_if_due(self) -> None:
        """Every ``prune_interval_s``: delete the finished events older than
        ``retention_s`` (in a thread; a store that refuses is tried at the next interval)."""
        now = time.monotonic()
        if now < self._next_prune:
            return
        self._next_prune = now + self.prune_interval_s
        try:
            n = await asyncio.to_thread(self.store.prune_events, time.time() - self.retention_s)
        except Exception as e:  # noqa: BLE001 - the store is away: next time
            log.warning("webhook outbox not pruned: %s", e)
            return
        self.pruned += n
        if n:
            log.info("webhook outbox: %d delivered or given-up event(s) pruned", n)

    def _done(self, task: asyncio.Task) -> None:
        self._inflight.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("webhook delivery failed: %r", task.exception())
        if self._wake is not None:
            self._wake.set()  # a slot is free

    async def _deliver(self, client: Any, ev: WebhookEvent) -> None:
        import httpx

        body = ev.payload.encode()
        t0 = time.monotonic()
        code: int | None = None
        error: str | None = None
        try:
            addrs = await check_url(ev.url, self.allow)  # again: it may resolve elsewhere now
            t = int(time.time())
            headers = {
                "Content-Type": "application/json",
                "User-Agent": "tessera-webhooks",
                SIGNATURE_HEADER: sign(self.secret(ev.owner), body, t),
                EVENT_ID_HEADER: ev.id,
                EVENT_TYPE_HEADER: f"job.{ev.kind}",
            }
            targets = pinned(ev.url, addrs)
            for k, (url, host) in enumerate(targets):
                try:
                    r = await client.post(
                        url, content=body, headers={**headers, **({"Host": host} if host else {})}
                    )
                    break
                except httpx.ConnectError:
                    if k == len(targets) - 1:
                        raise
            code = r.status_code
            if not 200 <= code < 300:
                error = f"the receiver answered {code}"
        except UrlRefused as e:
            error = f"refused: {e}"
        except httpx.TimeoutException:
            error = f"no answer within {self.timeout_s:g} s (webhooks.timeout_s)"
        except httpx.HTTPError as e:
            error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        ms = round((time.monotonic() - t0) * 1000, 3)
        delivered = error is None
        next_at = None
        if not delivered:
            delay = min(self.backoff_s * 2**ev.attempts, self.backoff_max_s)
            if time.time() + delay <= ev.created_at + self.retry_for_s:
                next_at = time.time() + delay
                now = time.time()
                self._soonest = next_at if self._soonest <= now else min(self._soonest, next_at)
            log.info(
                "webhook %s of job %s, attempt %d: %s (%s)",
                ev.id,
                ev.job_id,
                ev.attempts + 1,
                error,
                "retrying" if next_at else "given up",
            )
        await asyncio.to_thread(
            self.store.record_attempt,
            ev.id,
            status_code=code,
            error=error,
            duration_ms=ms,
            delivered=delivered,
            next_at=next_at,
        )

"""Device health: a device that fails too many tasks is blocked for a while (issue 23).

Every failed task (a tile or pixel chunk whose launch raised) counts against its device.
A device that has failed ``max_failures`` tasks within ``window_s`` seconds, or that
cannot go on (its kernel build failed; a Ray device whose node left the cluster), is
**blocked** for ``cooldown_s``: it gets no work, and ``devices()`` shows it
blocked, until when, why and its recent failures. When the cooldown ends it gets work
again **on probation**: its next task is the probe. A success clears its count and ends
the probation; a failure on probation blocks it again at once.

:class:`DeviceHealth` is the bookkeeping only (thread-safe, its own clock for tests);
``TileScheduler`` acts on what it answers.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any


@dataclass(frozen=True)
class HealthPolicy:
    """When a device is blocked and for how long (settings ``device_health.*``)."""

    max_failures: int = 3
    window_s: float = 60.0
    cooldown_s: float = 300.0


@dataclass
class _State:
    failures: deque[float] = field(default_factory=deque)  # times of recent failures
    blocked_until: float | None = None
    reason: str | None = None
    probation: bool = False
    blocks: int = 0  # times blocked since the scheduler opened


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class DeviceHealth:
    """Recent failures, blocks and probation of each device (keyed by the runner)."""

    def __init__(self, policy: HealthPolicy | None = None, clock: Callable[[], float] = time.time):
        self.policy = policy or HealthPolicy()
        self.clock = clock
        self._lock = threading.Lock()
        self._states: dict[int, _State] = {}

    def _state(self, runner: Any) -> _State:
        return self._states.setdefault(id(runner), _State())

    def _trim(self, st: _State, now: float) -> None:
        while st.failures and st.failures[0] <= now - self.policy.window_s:
            st.failures.popleft()

    def failed(self, runner: Any, reason: str, *, usable: bool = True) -> float | None:
        """A task failed on ``runner`` (``usable``: its runner says it can go on). Returns
        the time it is blocked until, or None when it goes on working."""
        with self._lock:
            now = self.clock()
            st = self._state(runner)
            st.failures.append(now)
            self._trim(st, now)
            if usable and not st.probation and len(st.failures) < self.policy.max_failures:
                return None
            return self._block(st, now, reason)

    def block(self, runner: Any, reason: str) -> float:
        """Block ``runner`` now (a failure outside a task: its build); until when."""
        with self._lock:
            now = self.clock()
            st = self._state(runner)
            st.failures.append(now)
            self._trim(st, now)
            return self._block(st, now, reason)

    def _block(self, st: _State, now: float, reason: str) -> float:
        why = (
            "failed its probe after the cooldown"
            if st.probation
            else f"{len(st.failures)} failure(s) within {self.policy.window_s:g} s"
        )
        st.blocked_until = now + self.policy.cooldown_s
        st.reason = f"{why}; last: {reason}"
        st.probation = False
        st.blocks += 1
        return st.blocked_until

    def succeeded(self, runner: Any) -> None:
        """A task landed on ``runner``: its count is cleared and its probation over."""
        st = self._states.get(id(runner))
        if st is None or not (st.failures or st.probation):
            return  # the common case: nothing to clear, no lock taken
        with self._lock:
            st.failures.clear()
            st.probation = False

    def blocked_for(self, runner: Any) -> float:
        """Seconds ``runner`` stays blocked (0: not blocked)."""
        with self._lock:
            st = self._states.get(id(runner))
            if st is None or st.blocked_until is None:
                return 0.0
            return max(0.0, st.blocked_until - self.clock())

    def release(self, runner: Any) -> bool:
        """The cooldown is over: on probation, it may get work. False when it is not
        blocked, or its cooldown has not ended yet."""
        with self._lock:
            st = self._states.get(id(runner))
            if st is None or st.blocked_until is None or st.blocked_until > self.clock():
                return False
            st.blocked_until = None
            st.probation = True
            return True

    def lift(self, runner: Any) -> None:
        """End its block now (a probe of its own rendered): on probation."""
        with self._lock:
            st = self._states.get(id(runner))
            if st is not None and st.blocked_until is not None:
                st.blocked_until = None
                st.probation = True

    def describe(self, runner: Any) -> dict[str, Any]:
        """What ``GET /v1/devices`` shows of it."""
        with self._lock:
            now = self.clock()
            st = self._states.get(id(runner)) or _State()
            self._trim(st, now)
            blocked = st.blocked_until is not None
            return {
                "blocked": blocked,
                "blocked_until": _iso(st.blocked_until) if blocked else None,
                "block_reason": st.reason if blocked else None,
                "recent_failures": len(st.failures),
                "probation": st.probation,
                "blocks": st.blocks,
            }

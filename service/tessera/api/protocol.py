"""uvicorn's h11 protocol with a header read timeout.

uvicorn closes idle keep-alive connections but lets a connection that sends half a
request line, or headers a byte a minute, stay open for ever (a slow-loris client
holds a socket and memory per connection). :class:`GuardedH11Protocol` starts a
timer when a connection opens and whenever it waits for the next request; the
timer is cancelled once a request's headers are complete, and closes the
connection when it fires. The header size limit is h11's
``max_incomplete_event_size`` (``http.max_header_bytes``); the body timeout is
:class:`tessera.api.middleware.BodyLimit`'s.
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

HEADER_TIMEOUT_S = 10.0


def guarded_protocol(header_timeout_s: float) -> type[H11Protocol]:
    """The protocol class for uvicorn's ``http=`` with this header timeout."""

    class Guarded(GuardedH11Protocol):
        timeout_s = header_timeout_s

    return Guarded


class GuardedH11Protocol(H11Protocol):
    timeout_s: float = HEADER_TIMEOUT_S
    _header_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: Any) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def _arm(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.timeout_s, self._header_timeout)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _waiting_for_headers(self) -> bool:
        cycle = self.cycle
        return cycle is None or cycle.response_complete

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self._waiting_for_headers():
            self._arm()
        else:
            self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        # keep-alive: uvicorn's own timer covers the idle wait; once bytes of the next
        # request arrive, data_received arms ours again

    def _header_timeout(self) -> None:
        self._header_timer = None
        if self._waiting_for_headers() and not self.transport.is_closing():
            self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

"""A ``text/event-stream`` parser (the WHATWG "server-sent events" rules), fed raw bytes.

Written here rather than taken from a library so that the client has no dependency beyond
httpx, and because the rules are short: lines end in CRLF, LF or CR; a blank line
dispatches the event; ``field: value`` (one optional space after the colon); ``data`` lines
are joined with ``\\n``; lines starting with ``:`` are comments (keep-alives); an event with
no ``data`` is not dispatched; ``id`` persists across events; ``retry`` sets the reconnect
delay in milliseconds.
"""

from __future__ import annotations

import codecs
from collections.abc import Iterable, Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class ServerSentEvent:
    """One dispatched event: its type (``message`` by default), data and last event id."""

    event: str
    data: str
    id: str | None = None
    retry: int | None = None


class SSEDecoder:
    """Incremental decoder: ``feed(chunk)`` returns the events completed by that chunk."""

    def __init__(self) -> None:
        self._text = codecs.getincrementaldecoder("utf-8")(errors="replace")
        self._buffer = ""
        self._trailing_cr = False
        self._event = ""
        self._data: list[str] = []
        self._has_data = False
        self.last_event_id: str | None = None
        self.retry: int | None = None

    def feed(self, chunk: bytes) -> list[ServerSentEvent]:
        """Decode ``chunk`` (any split, even inside a UTF-8 sequence or a CRLF)."""
        return self._lines(self._text.decode(chunk))

    def close(self) -> list[ServerSentEvent]:
        """End of stream: a trailing line is processed; an undispatched event is dropped."""
        text = self._text.decode(b"", final=True)
        out = self._lines(text)
        if self._buffer:
            self._line(self._buffer)
            self._buffer = ""
        return out  # spec: an event without its blank line at EOF is discarded

    def _lines(self, text: str) -> list[ServerSentEvent]:
        out: list[ServerSentEvent] = []
        if self._trailing_cr and text.startswith("\n"):
            text = text[1:]  # the LF of a CRLF split across chunks
        self._trailing_cr = False
        start = 0
        i = 0
        n = len(text)
        while i < n:
            ch = text[i]
            if ch == "\r" or ch == "\n":
                line = self._buffer + text[start:i]
                self._buffer = ""
                event = self._line(line)
                if event is not None:
                    out.append(event)
                if ch == "\r":
                    if i + 1 < n and text[i + 1] == "\n":
                        i += 1
                    elif i + 1 == n:
                        self._trailing_cr = True
                start = i + 1
            i += 1
        self._buffer += text[start:]
        return out

    def _line(self, line: str) -> ServerSentEvent | None:
        if line == "":
            return self._dispatch()
        if line.startswith(":"):
            return None  # comment / keep-alive
        name, sep, value = line.partition(":")
        if sep and value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event = value
        elif name == "data":
            self._data.append(value)
            self._has_data = True
        elif name == "id":
            if "\0" not in value:
                self.last_event_id = value
        elif name == "retry":
            if value.isdigit():
                self.retry = int(value)
        return None

    def _dispatch(self) -> ServerSentEvent | None:
        event, data, has_data = self._event, "\n".join(self._data), self._has_data
        self._event, self._data, self._has_data = "", [], False
        if not has_data:
            return None
        return ServerSentEvent(event or "message", data, self.last_event_id, self.retry)


def iter_sse(chunks: Iterable[bytes]) -> Iterator[ServerSentEvent]:
    """Events from an iterable of byte chunks (e.g. ``response.iter_bytes()``)."""
    decoder = SSEDecoder()
    for chunk in chunks:
        yield from decoder.feed(chunk)
    yield from decoder.close()

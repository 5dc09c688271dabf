"""Server-sent event streams of jobs that a client can resume (``Last-Event-ID``).

A stream reads one :class:`~server.workers.Subscription` of the job manager and numbers
what it sends: ``id: <stream>.<n>``. It opens with a ``retry:`` hint and sends a
``: keep-alive`` comment when nothing happened for a while (proxies close idle streams).
When the client drops, the stream is parked with its subscription (which keeps queueing
events) for ``grace`` seconds; a reconnect that sends ``Last-Event-ID`` within that time
gets every event after that id, the ones already sent but maybe lost included, and goes on
live. A reconnect with an unknown or expired id starts over with a fresh ``status``
snapshot (a whole state, so nothing is inconsistent, only replayed).
"""

from __future__ import annotations

import collections
import contextlib
import json
import secrets
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

RETRY_MS = 2000
KEEP_ALIVE_S = 15.0
GRACE_S = 30.0
MAX_PARKED = 256
KEEP_BYTES = 4 << 20
"""Bytes of sent events kept per stream for a resume (tree events are the large ones)."""


@dataclass
class _Stream:
    token: str
    job_id: str
    sub: Any
    seq: int = 0
    sent: collections.deque = field(default_factory=collections.deque)
    sent_bytes: int = 0
    parked_at: float | None = None
    ended: bool = False

    def remember(self, seq: int, text: str) -> None:
        self.sent.append((seq, text))
        self.sent_bytes += len(text)
        while self.sent_bytes > KEEP_BYTES and len(self.sent) > 1:
            self.sent_bytes -= len(self.sent.popleft()[1])

    def after(self, seq: int) -> list[str] | None:
        """The sent events after ``seq``; None when some of them are no longer kept."""
        if seq >= self.seq:
            return []
        if not self.sent or self.sent[0][0] > seq + 1:
            return None
        return [text for n, text in self.sent if n > seq]


def _format(ev: dict[str, Any], event_id: str) -> str:
    data = json.dumps(ev["data"], separators=(",", ":"))
    return f"id: {event_id}\nevent: {ev['event']}\ndata: {data}\n\n"


class EventStreams:
    """The app's resumable streams over ``manager.subscribe(job_id)``."""

    def __init__(self, keep_alive: float = KEEP_ALIVE_S, grace: float = GRACE_S):
        self.keep_alive = keep_alive
        self.grace = grace
        self._parked: dict[str, _Stream] = {}

    def open(self, manager, job_id: str, last_event_id: str | None) -> AsyncIterator[str] | None:
        """The text of the stream (None: no such job)."""
        self._expire()
        stream, backlog = self._resume(job_id, last_event_id)
        if stream is None:
            sub = manager.subscribe(job_id)
            if sub is None:
                return None
            stream = _Stream(secrets.token_hex(6), job_id, sub)
            backlog = []
        return self._run(stream, backlog)

    def _resume(self, job_id: str, last: str | None) -> tuple[_Stream | None, list[str]]:
        token, _, seq = (last or "").strip().partition(".")
        stream = self._parked.get(token)
        if stream is None or stream.job_id != job_id or not seq.isdigit():
            return None, []
        backlog = stream.after(int(seq))
        if backlog is None:
            return None, []
        del self._parked[token]
        stream.parked_at = None
        return stream, backlog

    async def _run(self, stream: _Stream, backlog: list[str]) -> AsyncIterator[str]:
        try:
            yield f"retry: {RETRY_MS}\n\n"
            for text in backlog:
                yield text
            while True:
                try:
                    ev = await stream.sub.next(timeout=self.keep_alive)
                except StopAsyncIteration:
                    break
                if ev is None:
                    yield ": keep-alive\n\n"
                    continue
                stream.seq += 1
                text = _format(ev, f"{stream.token}.{stream.seq}")
                stream.remember(stream.seq, text)
                yield text
            stream.ended = True
        finally:
            self._park_or_close(stream)

    def _park_or_close(self, stream: _Stream) -> None:
        if stream.ended or stream.sub.closed:
            stream.sub.close()
            return
        stream.parked_at = time.monotonic()
        self._parked[stream.token] = stream
        while len(self._parked) > MAX_PARKED:
            oldest = next(iter(self._parked))
            self._parked.pop(oldest).sub.close()

    def _expire(self) -> None:
        now = time.monotonic()
        for token, stream in list(self._parked.items()):
            if stream.parked_at is not None and now - stream.parked_at > self.grace:
                del self._parked[token]
                with contextlib.suppress(Exception):
                    stream.sub.close()

    def close_all(self) -> None:
        for stream in self._parked.values():
            with contextlib.suppress(Exception):
                stream.sub.close()
        self._parked.clear()

"""How long the server's event loop was kept from running.

A probe task sleeps ``tick`` seconds and measures how late it wakes. Code that blocks the
loop (a request parsing a 4,000-vertex profile on it took 30 s) delays every other request
by as long, and shows here as a lag of that size; a busy machine only delays a wake-up by a
scheduler slice or two. ``/api/health`` reports it, so a client can tell a stalled server
from a slow network, and a test can ask whether the loop stalled while it sent something
without timing its own requests (which a loaded machine inflates).
"""

from __future__ import annotations

import asyncio
import collections
from dataclasses import dataclass, field

TICK_S = 0.05
STALL_S = 0.005
"""Wake-ups later than this are kept (with their tick) to answer "the worst since tick N"."""
KEPT_STALLS = 2000


@dataclass
class LoopLag:
    """The probe's record: ticks counted, the worst lag, and the recent stalls."""

    tick_s: float = TICK_S
    ticks: int = 0
    worst_s: float = 0.0
    stalls: collections.deque[tuple[int, float]] = field(
        default_factory=lambda: collections.deque(maxlen=KEPT_STALLS)
    )

    async def run(self) -> None:
        """Sleep a tick, record how late the wake-up was; until cancelled."""
        loop = asyncio.get_running_loop()
        while True:
            t0 = loop.time()
            await asyncio.sleep(self.tick_s)
            self.record(loop.time() - t0 - self.tick_s)

    def record(self, lag_s: float) -> None:
        self.ticks += 1
        lag_s = max(lag_s, 0.0)
        self.worst_s = max(self.worst_s, lag_s)
        if lag_s > STALL_S:
            self.stalls.append((self.ticks, lag_s))

    def worst_since(self, tick: int) -> float | None:
        """The largest lag of the ticks after ``tick``; None when the kept stalls no longer
        reach back that far (some may have been dropped)."""
        if len(self.stalls) == self.stalls.maxlen and self.stalls[0][0] > tick + 1:
            return None
        return max((lag for t, lag in self.stalls if t > tick), default=0.0)

    def report(self, since: int | None = None) -> dict[str, float | int | None]:
        """``/api/health``'s ``loop``: milliseconds."""
        worst = None if since is None else self.worst_since(since)
        return {
            "tick": self.ticks,
            "tick_ms": self.tick_s * 1e3,
            "worst_ms": self.worst_s * 1e3,
            "worst_since_ms": None if worst is None else worst * 1e3,
        }


__all__ = ["TICK_S", "LoopLag"]

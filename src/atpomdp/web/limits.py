"""The one rate limiter of the web app: events counted per key in a sliding window.

Used for failed logins (per username and address), wrong join codes (per address; and per known
join code, counting the wrong codes one typo away from it: see :mod:`atpomdp.web.joining`) and
demo starts (per address). In memory only: a restart forgets the counts (acceptable for a
classroom server; a proxy can add more).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Hashable


class SlidingWindowLimiter:
    """Counts events per key; a key with ``limit`` events within ``window_s`` seconds must wait
    until the oldest of them leaves the window. At most ``max_keys`` keys are remembered (the
    stalest are forgotten first), so a flood of keys cannot exhaust memory."""

    def __init__(
        self,
        limit: int,
        window_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        max_keys: int = 10_000,
    ) -> None:
        if limit < 1 or window_s <= 0:
            raise ValueError(
                "A rate limit needs at least 1 event in a window over 0 s. "
                f"Got {limit} in {window_s} s instead."
            )
        self.limit = limit
        self.window_s = window_s
        self.clock = clock
        self.max_keys = max_keys
        self._events: dict[Hashable, deque[float]] = {}
        self._lock = threading.Lock()

    def retry_after(self, key: Hashable) -> float | None:
        """Seconds the key must still wait, or ``None`` if it may go on now."""
        now = self.clock()
        with self._lock:
            recent = self._recent(key, now)
            if len(recent) < self.limit:
                return None
            return max(1.0, recent[-self.limit] + self.window_s - now)

    def record(self, key: Hashable) -> float:
        """Count an event for ``key`` now; returns its time, for :meth:`discard`."""
        now = self.clock()
        with self._lock:
            if key not in self._events and len(self._events) >= self.max_keys:
                self._prune(now)
            self._recent(key, now).append(now)
        return now

    def discard(self, key: Hashable, at: float) -> None:
        """Take back the event recorded for ``key`` at ``at`` (counted ahead, it turned out not
        to be one); nothing if it has left the window or been forgotten."""
        with self._lock:
            times = self._events.get(key)
            if times is not None and at in times:
                times.remove(at)

    def reset(self, key: Hashable) -> None:
        with self._lock:
            self._events.pop(key, None)

    def _recent(self, key: Hashable, now: float) -> deque[float]:
        times = self._events.setdefault(key, deque())
        while times and now - times[0] >= self.window_s:
            times.popleft()
        return times

    def _prune(self, now: float) -> None:
        for key in list(self._events):
            if not self._recent(key, now):
                del self._events[key]
        while len(self._events) >= self.max_keys:  # still full: forget the stalest key
            stalest = min(self._events, key=lambda k: self._events[k][-1])
            del self._events[stalest]

    def __len__(self) -> int:
        return len(self._events)

"""The web app's one rate limiter: a sliding window per key, with bounded memory."""

from __future__ import annotations

import pytest

from atpomdp.web.limits import SlidingWindowLimiter


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_the_limiter_blocks_after_the_allowed_failures_until_the_window_passes() -> None:
    clock = FakeClock()
    limiter = SlidingWindowLimiter(3, 60, clock=clock)
    key, other = ("alice", "10.0.0.1"), ("alice", "10.0.0.2")
    for _ in range(3):
        assert limiter.retry_after(key) is None
        limiter.record(key)
        clock.now += 5
    assert limiter.retry_after(key) == pytest.approx(60 - 15)
    assert limiter.retry_after(other) is None
    clock.now += 44
    assert limiter.retry_after(key) is not None
    clock.now += 2  # the first failure has left the window
    assert limiter.retry_after(key) is None
    limiter.record(key)
    assert limiter.retry_after(key) is not None
    limiter.reset(key)
    assert limiter.retry_after(key) is None


def test_the_limiter_memory_is_bounded() -> None:
    clock = FakeClock()
    limiter = SlidingWindowLimiter(2, 60, clock=clock, max_keys=50)
    for i in range(500):
        limiter.record((f"user{i}", "ip"))
        clock.now += 0.01
    assert len(limiter) <= 50
    limiter.record(("user499", "ip"))
    assert limiter.retry_after(("user499", "ip")) is not None


def test_a_limit_that_allows_nothing_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1 event"):
        SlidingWindowLimiter(0, 60)


def test_an_event_counted_ahead_can_be_taken_back() -> None:
    clock = FakeClock()
    limiter = SlidingWindowLimiter(2, 60, clock=clock)
    first = limiter.record("ip")
    clock.now += 1
    second = limiter.record("ip")
    assert limiter.retry_after("ip") is not None
    limiter.discard("ip", second)
    assert limiter.retry_after("ip") is None
    limiter.discard("ip", second)  # already gone: nothing changes
    limiter.discard("elsewhere", first)
    limiter.record("ip")
    assert limiter.retry_after("ip") is not None

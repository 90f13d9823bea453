"""Joining with a typed code, for the tablet's and the robot's join forms alike.

Wrong codes are counted per client address (:class:`~atpomdp.web.limits.SlidingWindowLimiter`,
``join_failures_per_minute``). Past the limit the address is not locked out: its attempts go
through a slow lane, one at a time and each after ``join_slow_seconds``, so guessing from it
crawls while a child behind the same school address who types a correct code still gets in.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Protocol

from fastapi import Request
from fastapi.concurrency import run_in_threadpool

from atpomdp.tutoring.store import StudentRecord
from atpomdp.web.auth import client_address
from atpomdp.web.limits import SlidingWindowLimiter
from atpomdp.web.settings import Settings

#: Longest join code the forms take (codes are 6 characters; a little room for spaces).
JOIN_CODE_MAX = 64


class SlowLanes:
    """One lane per client address whose wrong join codes are over the limit: its attempts
    are checked one at a time, each after a pause. Guessing from that address is slowed to one
    try per pause, while every child behind it still gets in with a correct code."""

    def __init__(self) -> None:
        self._lanes: dict[str, tuple[asyncio.Lock, int]] = {}  # address -> (lane, users)

    @asynccontextmanager
    async def through(self, client: str, pause_s: float) -> AsyncIterator[None]:
        lane, users = self._lanes.get(client, (asyncio.Lock(), 0))
        self._lanes[client] = (lane, users + 1)
        try:
            async with lane:
                await asyncio.sleep(pause_s)
                yield
        finally:
            lane, users = self._lanes[client]
            if users == 1:
                del self._lanes[client]
            else:
                self._lanes[client] = (lane, users - 1)

    def __len__(self) -> int:
        return len(self._lanes)


class JoinCodeLookup(Protocol):
    """What joining needs of the session hub (which imports the robot channel, which imports
    this module): finding a student by a typed code."""

    def student_by_join_code(self, code: str) -> StudentRecord | None: ...


@dataclass(frozen=True)
class JoinAttempt:
    """What a typed join code found: the student (``None``: no such code), and whether the
    address was slowed for too many wrong codes."""

    student: StudentRecord | None
    slowed: bool


async def try_join_code(request: Request, code: str) -> JoinAttempt:
    """Look up a typed join code, for the tablet's and the robot's join forms alike.

    Wrong codes are counted per client address; past ``join_failures_per_minute`` the
    address's attempts go through its slow lane (:class:`SlowLanes`), but a correct code is
    never refused.
    """
    settings: Settings = request.app.state.settings
    hub: JoinCodeLookup = request.app.state.hub
    failures: SlidingWindowLimiter = request.app.state.join_failures
    client = client_address(request)
    slowed = failures.retry_after(client) is not None
    if slowed:
        async with request.app.state.join_lanes.through(client, settings.join_slow_seconds):
            student = await run_in_threadpool(hub.student_by_join_code, code)
    else:
        student = await run_in_threadpool(hub.student_by_join_code, code)
    if student is None:
        failures.record(client)
    return JoinAttempt(student, slowed)


def join_code_refusal(attempt: JoinAttempt) -> str:
    """What to tell a child whose code was not known."""
    if attempt.slowed:
        return (
            "That join code is not known. Many wrong codes came from this network just now, so "
            "each try takes a moment. Check the code with your teacher and try again."
        )
    return "That join code is not known. Check it with your teacher and try again."

"""Joining with a typed code, for the tablet's and the robot's join forms alike.

Wrong codes are limited two ways, each with a :class:`~atpomdp.web.limits.SlidingWindowLimiter`
and neither ever refusing a correct code:

- per client address (``join_failures_per_minute``): every wrong code counts against the
  address it came from. Past the limit the address's tries (right or wrong) go through its slow
  lane, one at a time and each after ``join_slow_seconds``, before they are looked up, so
  guessing from it crawls while a child behind the same school address who types a correct code
  still gets in. Each try is counted as it arrives and taken back if its code was right, so a
  burst of tries sent at once sees itself: only the first ``join_failures_per_minute`` of them go
  at full speed;
- per join code (``join_near_misses_per_minute``): a wrong code does not say which code it aimed
  at, so it counts against every known code it is one typo away from (:func:`one_typo_apart`,
  after the lookup's own case folding). Past the limit, further near misses of that code go
  through the code's own slow lane, whatever address they come from: someone who has seen most
  of a code over a child's shoulder and tries its neighbours one after another, from however
  many addresses, crawls. The code itself, typed exactly, is never slowed by this count, so it
  cannot hold back guesses sent all at once (the right one among them is answered at once);
  those are held by the per-address limit.

The child is told the same either way a code is unknown (the per-code lane only delays the
answer; it never says that a code is near). The delay itself is noticeable, but only near a
code that has already drawn ``join_near_misses_per_minute`` near misses within the minute.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Hashable, Iterable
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


def join_code_forms(typed: str) -> tuple[str, ...]:
    """The forms of a typed code the lookup tries: as typed (spaces around it dropped), then in
    upper and in lower case; none for a blank or over-long entry."""
    cleaned = typed.strip() if isinstance(typed, str) else ""
    if not cleaned or len(cleaned) > JOIN_CODE_MAX:
        return ()
    return tuple(dict.fromkeys((cleaned, cleaned.upper(), cleaned.lower())))


def one_typo_apart(a: str, b: str) -> bool:
    """Whether ``b`` is ``a`` with exactly one typo: one character changed, added or left out,
    or two neighbouring characters swapped (an optimal-string-alignment distance of exactly 1).
    """
    if len(a) == len(b):
        differ = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
        if len(differ) == 1:
            return True
        return (
            len(differ) == 2
            and differ[1] == differ[0] + 1
            and a[differ[0]] == b[differ[1]]
            and a[differ[1]] == b[differ[0]]
        )
    if abs(len(a) - len(b)) != 1:
        return False
    short, long = (a, b) if len(a) < len(b) else (b, a)
    i = next((i for i, (x, y) in enumerate(zip(short, long)) if x != y), len(short))
    return short[i:] == long[i + 1 :]


def near_codes(typed: str, known: Iterable[str]) -> list[str]:
    """The known codes that ``typed`` misses by one typo (compared in upper case, as the lookup
    finds a code typed in either case). A scan: a school's studies give out a few hundred codes,
    and each comparison is a few character tests."""
    forms = join_code_forms(typed)
    if not forms:
        return []
    guess = forms[0].upper()
    return [code for code in known if one_typo_apart(guess, code.upper())]


class SlowLanes:
    """One lane per key (a client address, or a join code) whose wrong codes are over their
    limit: tries through a lane are let through one at a time, each after a pause, so guessing
    through it is slowed to one try per pause. A lane exists only while someone waits in it."""

    def __init__(self) -> None:
        self._lanes: dict[Hashable, tuple[asyncio.Lock, int]] = {}  # key -> (lane, users)

    @asynccontextmanager
    async def through(self, key: Hashable, pause_s: float) -> AsyncIterator[None]:
        lane, users = self._lanes.get(key, (asyncio.Lock(), 0))
        self._lanes[key] = (lane, users + 1)
        try:
            async with lane:
                await asyncio.sleep(pause_s)
                yield
        finally:
            lane, users = self._lanes[key]
            if users == 1:
                del self._lanes[key]
            else:
                self._lanes[key] = (lane, users - 1)

    def __len__(self) -> int:
        return len(self._lanes)


class JoinCodeLookup(Protocol):
    """What joining needs of the session hub (which imports the robot channel, which imports
    this module): finding a student by a typed code, and the codes given out."""

    def student_by_join_code(self, code: str) -> StudentRecord | None: ...

    def join_codes(self) -> list[str]: ...


@dataclass(frozen=True)
class JoinAttempt:
    """What a typed join code found: the student (``None``: no such code), and whether the
    address was slowed for too many wrong codes (which the child is told: it is their network's
    doing, not a hint about the code)."""

    student: StudentRecord | None
    slowed: bool


async def try_join_code(request: Request, code: str) -> JoinAttempt:
    """Look up a typed join code, for the tablet's and the robot's join forms alike.

    A wrong code counts against its address and against each known code it is one typo from;
    an address or a code over its limit sends the try through its slow lane
    (:class:`SlowLanes`). A correct code is never refused, and never waits for its own count.
    """
    state = request.app.state
    settings: Settings = state.settings
    hub: JoinCodeLookup = state.hub
    failures: SlidingWindowLimiter = state.join_failures
    client = client_address(request)
    slowed = failures.retry_after(client) is not None
    counted = failures.record(client)  # with no wait since the check: a burst sees itself
    if slowed:
        async with state.join_lanes.through(client, settings.join_slow_seconds):
            student = await run_in_threadpool(hub.student_by_join_code, code)
    else:
        student = await run_in_threadpool(hub.student_by_join_code, code)
    if student is not None:
        failures.discard(client, counted)
        return JoinAttempt(student, slowed)
    near = near_codes(code, await run_in_threadpool(hub.join_codes))
    near_misses: SlidingWindowLimiter = state.join_near_misses
    pressed = sorted(target for target in near if near_misses.retry_after(target) is not None)
    for target in near:  # checked, then counted, with no wait between: concurrent tries see it
        near_misses.record(target)
    for target in pressed:
        async with state.join_code_lanes.through(target, settings.join_slow_seconds):
            pass
    return JoinAttempt(None, slowed)


def join_code_refusal(attempt: JoinAttempt) -> str:
    """What to tell a child whose code was not known."""
    if attempt.slowed:
        return (
            "That join code is not known. Many wrong codes came from this network just now, so "
            "each try takes a moment. Check the code with your teacher and try again."
        )
    return "That join code is not known. Check it with your teacher and try again."

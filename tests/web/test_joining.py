"""Joining by code: the one-typo neighbourhood, and the per-code limit over a running server.

A wrong code counts against every known code it is one typo away from; past the per-code limit
such near misses crawl through that code's slow lane from any address, while the code itself
typed right, and every other code, go straight through.
"""

from __future__ import annotations

import asyncio
from typing import Any

import httpx
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.web.joining import near_codes, one_typo_apart

Rig = Any  # tests/web/conftest.py's Rig

letters = st.text(alphabet="ABC2", max_size=7)


def edit_distance(a: str, b: str) -> int:
    """Optimal string alignment distance (Levenshtein plus adjacent swaps), by the textbook
    dynamic programme: the reference the one-typo test is checked against."""
    d = [[i + j if i * j == 0 else 0 for j in range(len(b) + 1)] for i in range(len(a) + 1)]
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            cost = a[i - 1] != b[j - 1]
            d[i][j] = min(d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                d[i][j] = min(d[i][j], d[i - 2][j - 2] + 1)
    return d[len(a)][len(b)]


@given(letters, letters)
def test_one_typo_apart_is_symmetric_and_means_distance_exactly_one(a: str, b: str) -> None:
    assert one_typo_apart(a, b) == one_typo_apart(b, a)
    assert one_typo_apart(a, b) == (edit_distance(a, b) == 1)


@given(st.text(alphabet="ABCDEFGHJK23456789", min_size=2, max_size=8), st.data())
def test_every_single_typo_of_a_code_is_one_typo_apart(code: str, data: st.DataObject) -> None:
    i = data.draw(st.integers(0, len(code) - 1))
    letter = data.draw(st.sampled_from("ABCDEFGHJK23456789"))
    typos = {
        code[:i] + letter + code[i + 1 :],  # changed
        code[:i] + letter + code[i:],  # added
        code[:i] + code[i + 1 :],  # left out
    }
    typos |= {code[:j] + code[j + 1] + code[j] + code[j + 2 :] for j in range(len(code) - 1)}
    for typo in typos - {code}:  # every swap of neighbours, and the drawn edits
        assert one_typo_apart(code, typo), typo
    assert not one_typo_apart(code, code)


def test_near_codes_fold_case_and_spaces_as_the_lookup_does() -> None:
    known = ["KQ4M7P", "KQ4M7R", "ZZ9XW3"]
    assert near_codes(" kq4m7x ", known) == ["KQ4M7P", "KQ4M7R"]
    assert near_codes("qk4m7p", known) == ["KQ4M7P"]  # a swap
    assert near_codes("KQ4M7P", known) == ["KQ4M7R"]  # the code itself is not its own near miss
    assert near_codes("  ", known) == [] and near_codes("Q4M7", known) == []


# --- over a running server ----------------------------------------------------------------------

PAUSE_S = 1.0  # each near miss through a slowed code's lane takes this long
NEAR_MISS_LIMIT = 3
PLAIN_REFUSAL = "That join code is not known. Check it with your teacher and try again."


def test_near_misses_of_one_code_from_many_addresses_crawl_while_right_codes_go_straight_in(
    make_rig, sqlite_db_url: str, thread_server
) -> None:
    rig = make_rig(
        sqlite_db_url,
        join_near_misses_per_minute=NEAR_MISS_LIMIT,
        join_failures_per_minute=60,
        join_slow_seconds=PAUSE_S,
    )
    token = rig.add_student("s7", join_code="KQ4M7P")
    other = rig.add_student("s8", join_code="ZZ9XW3")
    lanes = rig.app.state.join_code_lanes
    probes = ["KQ4M7A", "KQ4M7B", "KQ4M7C", "KQ4M7D", "KQ4M7E", "KQ4M7F", "KQ4M7G", "KQ4M7H"]

    async def join(http: httpx.AsyncClient, code: str, address: str) -> httpx.Response:
        return await http.post("/join", data={"code": code}, headers={"x-forwarded-for": address})

    async def scenario() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=60) as http:
            # Up to the limit, near misses (each from its own address) are answered at once.
            for n, probe in enumerate(probes[:NEAR_MISS_LIMIT]):
                first = await join(http, probe, f"203.0.113.{n}")
                assert first.status_code == 404 and PLAIN_REFUSAL in first.text
            assert len(lanes) == 0
            # Past it, the code's further near misses queue in its lane, whatever the address.
            queued = [
                asyncio.create_task(join(http, probe, f"203.0.113.{n + NEAR_MISS_LIMIT}"))
                for n, probe in enumerate(probes[NEAR_MISS_LIMIT:])
            ]
            for _ in range(500):
                if len(lanes) == 1:
                    break
                await asyncio.sleep(0.01)
            assert len(lanes) == 1
            # While they wait: the child whose code it is gets in, from a probing address or
            # from another, and another child's typo and code are answered without waiting.
            for address in ("203.0.113.4", "198.51.100.8"):
                right = await join(http, "kq4m7p", address)
                assert right.status_code == 303
                assert right.headers["location"] == f"/tablet/{token}"
            typo = await join(http, "ZZ9XW4", "198.51.100.9")
            assert typo.status_code == 404 and PLAIN_REFUSAL in typo.text
            elsewhere = await join(http, "zz9xw3", "198.51.100.9")
            assert elsewhere.headers["location"] == f"/tablet/{other}"
            assert len(lanes) == 1 and not all(task.done() for task in queued)
            # The queued near misses come back one after another, told only that the code is
            # not known (no word of a code being near, no word of the network).
            started = asyncio.get_running_loop().time()
            slowed = await asyncio.gather(*queued)
            waited = asyncio.get_running_loop().time() - started
            assert [r.status_code for r in slowed] == [404] * len(queued)
            assert all(PLAIN_REFUSAL in r.text and "network" not in r.text for r in slowed)
            assert waited >= (len(queued) - 1) * PAUSE_S  # one lane: one try per pause
            assert len(lanes) == 0  # the lane is gone once nobody waits in it
            assert rig.app.state.join_near_misses.retry_after("ZZ9XW3") is None

    with thread_server(rig.app) as server:
        asyncio.run(scenario())


def test_a_burst_of_wrong_codes_sent_at_once_from_one_address_is_slowed_past_the_limit(
    make_rig, sqlite_db_url: str, thread_server
) -> None:
    """Tries are counted as they arrive (a right code's count is taken back), so a burst sent
    before any answer comes back cannot all go at full speed."""
    limit, burst = 3, 8
    rig = make_rig(sqlite_db_url, join_failures_per_minute=limit, join_slow_seconds=0.2)
    token = rig.add_student("s7", join_code="KQ4M7P")
    school = {"x-forwarded-for": "203.0.113.9"}

    async def scenario() -> list[int]:
        async with httpx.AsyncClient(base_url=server.url, timeout=60) as http:
            replies = await asyncio.gather(
                *(
                    http.post("/join", data={"code": f"NOPE{n:02d}"}, headers=school)
                    for n in range(burst)
                )
            )
            return [reply.status_code for reply in replies]

    with thread_server(rig.app) as server:
        statuses = asyncio.run(scenario())
        assert sorted(statuses) == [404] * limit + [429] * (burst - limit)
        # Right codes are not left counted: a class joining from the school address is not
        # slowed by having joined.
        rig.app.state.join_failures.reset("203.0.113.9")
        with httpx.Client(base_url=server.url) as http:
            for _ in range(limit + 2):
                right = http.post("/join", data={"code": "KQ4M7P"}, headers=school)
                assert right.headers["location"] == f"/tablet/{token}"
            wrong = http.post("/join", data={"code": "NOPE99"}, headers=school)
        assert wrong.status_code == 404

"""The child's side end to end in a real browser (headless chromium): joining, answering,
every kind of help, reloading, a dropped connection, the robot page and the goodbye.

The app runs in a live server thread with the run's solved policy; where a test needs a
particular help action it queues it on the test-only steerable policy (``rig.policy.force``).
"""

from __future__ import annotations

import re
import time
from typing import Any

from playwright.sync_api import Page, expect

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.script import GOODBYE_LINES, RIGHT_ANSWER_LINES
from atpomdp.tutoring.session import ManualClock
from atpomdp.web.app import create_app

FAST_CAPTIONS = {"caption_ms_per_char": 2.0, "caption_min_ms": 120}
ATTEMPTS = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
ROBOT = ".robot-area .robot"


# --- what the child sees and does ---------------------------------------------------------------


def shown_problem(page: Page) -> tuple[int, int]:
    text = page.locator("#expression").inner_text()
    dividend, divisor = (int(n) for n in re.findall(r"\d+", text))
    return dividend, divisor


def right(problem: tuple[int, int]) -> str:
    quotient, remainder = divmod(*problem)
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def wrong(problem: tuple[int, int]) -> str:
    return str(problem[0] // problem[1] + 1)


def answerable(page: Page) -> None:
    """Wait until the robot has finished talking and the answer box takes input."""
    expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)


def tap(page: Page, text: str) -> None:
    """Type ``text`` on the on-screen keypad (spaces are left out; R puts them itself), then
    Check."""
    for char in text.replace(" ", ""):
        page.locator(f'.key[data-key="{char}"]').click()
    page.locator("#enter-key").click()


def controls_while_speaking(page: Page) -> list[bool]:
    """Whether each answer control is disabled, sampled at a moment the robot is speaking."""
    for _ in range(200):
        sample = page.evaluate(
            """() => document.querySelector('.robot-area .robot').classList.contains('is-speaking')
                ? [document.getElementById('answer-input').disabled,
                   ...Array.from(document.querySelectorAll('.key')).map((k) => k.disabled)]
                : null"""
        )
        if sample is not None:
            return sample
        time.sleep(0.005)
    raise AssertionError("the robot never spoke")


def attempts(rig: Any, student_id: str) -> list[Any]:
    return [e for e in rig.store.events(student_id) if e.type in ATTEMPTS]


def only_student(rig: Any) -> str:
    (student,) = rig.store.list_students()
    return student.student_id


# --- the tests ------------------------------------------------------------------------------------


def test_a_demo_child_answers_wrong_then_right_with_the_keyboard_only(
    make_rig, sqlite_db_url, thread_server, page: Page, shoot, assert_accessible
) -> None:
    rig = make_rig(sqlite_db_url, allow_demo=True, **FAST_CAPTIONS)
    with thread_server(rig.app) as server:
        page.goto(server.url + "/")
        assert_accessible(page, "the start page")
        shoot(page, "start")
        for _ in range(12):
            page.keyboard.press("Tab")
            if page.evaluate("document.activeElement.textContent.trim()") == "Try a demo":
                break
        page.keyboard.press("Enter")
        expect(page.locator("#start-button")).to_be_focused(timeout=10_000)
        assert_accessible(page, "the tablet before the session")
        page.keyboard.press("Enter")

        assert all(controls_while_speaking(page)), (
            "answer controls must be disabled while the robot speaks"
        )
        answerable(page)
        expect(page.locator("#answer-input")).to_be_focused()
        problem = shown_problem(page)
        rig.policy.force(HelpAction.HINT)
        page.keyboard.type(wrong(problem))
        page.keyboard.press("Enter")
        expect(page.locator("#help-content .help-title")).to_have_text("Hint", timeout=10_000)
        expect(page.locator("#attempt-info")).to_have_text("Try 2 of 3")
        answerable(page)
        assert_accessible(page, "the tablet with a hint")
        shoot(page, "hint")

        page.keyboard.type(right(problem).lower())  # "r" works as well as "R"
        page.keyboard.press("Enter")
        page.wait_for_function(
            "(lines) => lines.includes(document.getElementById('caption').textContent)",
            arg=[text for text, _ in RIGHT_ANSWER_LINES],
            timeout=10_000,
        )
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3", timeout=10_000)
        answerable(page)
        assert shown_problem(page) != problem
    logged = attempts(rig, only_student(rig))
    assert [e.type for e in logged] == [EventType.ATTEMPT_WRONG, EventType.ATTEMPT_RIGHT]
    assert all(0 < e.data["seconds"] < 30 for e in logged)


def test_a_child_with_a_join_code_gets_every_kind_of_help_by_touch(
    make_rig, sqlite_db_url, thread_server, page: Page, shoot, assert_accessible
) -> None:
    rig = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    rig.add_student("p07", join_code="TABLET", difficulty_group="hard")
    with thread_server(rig.app) as server:
        page.goto(server.url + "/")
        page.locator("#join-code").fill("tablet")
        page.get_by_role("button", name="Join").click()
        page.locator("#start-button").click()
        answerable(page)

        # Problem 1: a worked example (boxes fill as the robot narrates), then a hint on the boxes.
        problem = shown_problem(page)
        rig.policy.force(HelpAction.WORKED_EXAMPLE, HelpAction.HINT)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_contain_text("Watch", timeout=10_000)
        title = page.locator("#help-content .help-title").inner_text()
        example = tuple(int(n) for n in re.findall(r"\d+", title))
        boxes = long_division_layout(*example).boxes
        answerable(page)
        filled = page.locator("#help-content .box--filled")
        expect(filled).to_have_count(len(boxes))
        assert [filled.nth(i).inner_text().replace("\n", "") for i in range(len(boxes))] == [
            str(b.value) for b in boxes
        ]
        shoot(page, "worked-example")
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_have_text("Hint", timeout=10_000)
        expect(page.locator("#help-content .box")).to_have_count(
            len(long_division_layout(*problem).boxes)
        )
        answerable(page)
        tap(page, right(problem))
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3", timeout=10_000)
        answerable(page)

        # Problem 2: an interactive tutorial (one wrong entry, then right ones), then tic-tac-toe.
        problem = shown_problem(page)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL, HelpAction.BREAK)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_contain_text(
            "solve one together", timeout=10_000
        )
        example = tuple(
            int(n)
            for n in re.findall(r"\d+", page.locator("#help-content .help-title").inner_text())
        )
        values = {b.box_id: b.value for b in long_division_layout(*example).boxes}
        box_input = page.locator("#box-input")
        expect(box_input).to_be_enabled(timeout=10_000)
        assert_accessible(page, "the interactive tutorial")
        shoot(page, "tutorial")
        first = page.locator(".box--current").get_attribute("data-box")
        tap(page, str(values[first] + 1))
        expect(page.locator(".box--current")).to_have_attribute(
            "data-box", first
        )  # a wrong entry stays
        expect(box_input).to_be_enabled(timeout=10_000)
        while page.locator(".box--current").count():
            current = page.locator(".box--current").get_attribute("data-box")
            tap(page, str(values[current]))
            page.wait_for_function(
                "(id) => !document.querySelector('.box--current') || "
                "document.querySelector('.box--current').dataset.box !== id",
                arg=current,
                timeout=10_000,
            )
            if page.locator(".box--current").count():
                expect(page.locator("#box-input")).to_be_enabled(timeout=10_000)
        expect(page.locator("#help-content .help-title")).to_contain_text("All done")
        answerable(page)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_have_text(
            "Tic-tac-toe break", timeout=10_000
        )
        expect(page.locator(".ttt-cell")).to_have_count(9)
        assert_accessible(page, "the tic-tac-toe board")
        while not page.locator(".ttt-result").count():
            playable = page.locator(".ttt-cell:not([disabled])")
            page.wait_for_function(
                "() => document.querySelector('.ttt-result') || "
                "document.querySelector('.ttt-cell:not([disabled])')",
                timeout=10_000,
            )
            if page.locator(".ttt-result").count():
                break
            playable.first.click()
            page.wait_for_timeout(50)
        shoot(page, "tic-tac-toe")
        answerable(page)
        assert shown_problem(page) == problem  # back to the same problem after the break
        tap(page, right(problem))
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3", timeout=10_000)
        answerable(page)

        # Problem 3: think aloud, then no help.
        problem = shown_problem(page)
        rig.policy.force(HelpAction.THINK_ALOUD, HelpAction.NO_ACTION)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_have_text(
            "Think out loud", timeout=10_000
        )
        expect(page.locator("#help-content .help-text")).to_contain_text(str(problem[1]))
        answerable(page)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-text")).to_have_text(
            "Have another go! You can do it.", timeout=10_000
        )
        answerable(page)
        shoot(page, "no-action")

    events = rig.store.events("p07")
    started = [e.data["action"] for e in events if e.type is EventType.HELP_STARTED]
    assert started == [
        "worked-example",
        "hint",
        "interactive-tutorial",
        "break",
        "think-aloud",
        "no-action",
    ]
    tutorial = next(
        e
        for e in events
        if e.type is EventType.HELP_FINISHED and e.data["action"] == "interactive-tutorial"
    )
    assert tutorial.data["finished"] is True and tutorial.data["total_wrong_tries"] == 1
    assert any(e.type is EventType.BREAK_RESULT for e in events)


def test_reload_and_a_dropped_connection_resume_then_the_session_ends_with_a_goodbye(
    make_rig, sqlite_db_url, thread_server, page: Page, shoot, assert_accessible
) -> None:
    clock = ManualClock(1_800_000_000_000)
    rig = make_rig(sqlite_db_url, clock=clock, session_minutes=2.0, **FAST_CAPTIONS)
    token = rig.add_student("r01", join_code="ROBOTS")
    server = thread_server(rig.app).__enter__()
    try:
        page.goto(f"{server.url}/tablet/{token}")
        robot_link = page.locator(".robot-link a").get_attribute("href")
        robot_page = page.context.new_page()
        robot_page.goto(server.url + robot_link)
        expect(robot_page.locator("#connection")).to_have_text("Connected", timeout=10_000)
        assert_accessible(robot_page, "the robot page")

        page.locator("#start-button").click()
        answerable(page)
        problem = shown_problem(page)
        expect(robot_page.locator("#caption")).not_to_be_empty(timeout=10_000)
        rig.policy.force(HelpAction.THINK_ALOUD)
        tap(page, wrong(problem))
        expect(page.locator("#help-content .help-title")).to_have_text(
            "Think out loud", timeout=10_000
        )
        prompt = page.locator("#help-content .help-text").inner_text()
        expect(robot_page.locator("#caption")).to_have_text(
            prompt, timeout=10_000
        )  # the robot said it too
        answerable(page)
        shoot(robot_page, "robot-page")

        page.reload()
        answerable(page)
        assert shown_problem(page) == problem
        expect(page.locator("#attempt-info")).to_have_text("Try 2 of 3")
        expect(page.locator("#help-content .help-text")).to_have_text(prompt)

        # The server goes away and comes back on the same address: the tablet reconnects.
        port = server.port
        server.__exit__(None, None, None)
        expect(page.locator("#connection")).to_have_text("Reconnecting…", timeout=10_000)
        expect(page.locator("#answer-input")).to_be_disabled()
        server = thread_server(create_app(rig.settings, rig.runtime), port=port).__enter__()
        expect(page.locator("#connection")).to_have_text("Connected", timeout=15_000)
        answerable(page)
        assert shown_problem(page) == problem
        tap(page, right(problem))
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3", timeout=10_000)
        answerable(page)

        clock.advance(121)  # the session's time is up: the server ends it at this clean point
        expect(page.locator("#goodbye-card")).to_be_visible(timeout=10_000)
        goodbye = {line for pair in GOODBYE_LINES for line in pair}
        page.wait_for_function(
            "(lines) => lines.includes(document.getElementById('caption').textContent)",
            arg=sorted(line.format(session=1) for line in goodbye),
            timeout=10_000,
        )
        assert_accessible(page, "the goodbye")
        shoot(page, "goodbye")
    finally:
        server.__exit__(None, None, None)
    logged = attempts(rig, "r01")
    assert [(e.type, e.data["attempt"]) for e in logged] == [
        (EventType.ATTEMPT_WRONG, 1),
        (EventType.ATTEMPT_RIGHT, 2),
    ]
    ends = [e for e in rig.store.events("r01") if e.type is EventType.SESSION_END]
    assert [e.data["reason"] for e in ends] == ["time limit"]


def test_while_the_database_cannot_store_the_tablet_waits_then_sends_the_answer_again(
    make_rig, sqlite_db_url, thread_server, page: Page, shoot
) -> None:
    from sqlalchemy.exc import OperationalError

    rig = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    rig.add_student("p09", join_code="WAITING")
    store, real_commit = rig.store, rig.store.commit
    database = {"full": False}

    def commit(*args: Any, **kwargs: Any) -> None:
        if database["full"]:
            raise OperationalError("COMMIT", {}, Exception("database or disk is full"))
        real_commit(*args, **kwargs)

    store.commit = commit  # the real store, its commits refused while "full"
    with thread_server(rig.app) as server:
        page.goto(server.url + "/")
        page.locator("#join-code").fill("waiting")
        page.get_by_role("button", name="Join").click()
        page.locator("#start-button").click()
        answerable(page)
        problem = shown_problem(page)
        database["full"] = True
        tap(page, right(problem))
        expect(page.locator("#connection")).to_contain_text("Waiting for the tutor", timeout=10_000)
        expect(page.locator("#answer-input")).to_be_disabled()
        shoot(page, "waiting")
        time.sleep(3)  # the tablet keeps trying; nothing is stored meanwhile
        assert attempts(rig, "p09") == []
        database["full"] = False
        expect(page.locator("#connection")).to_have_text("Connected", timeout=15_000)
        answerable(page)  # the next question: the answer was taken when the database came back
        assert shown_problem(page) != problem
    assert [e.type for e in attempts(rig, "p09")] == [
        EventType.ATTEMPT_RIGHT
    ]  # sent again, counted once


def test_a_tablet_whose_answer_gets_no_reply_keeps_input_off_and_reconnects(
    make_rig, sqlite_db_url, thread_server, page: Page
) -> None:
    """The server's replies stop arriving on an open socket (a proxy or a sleeping radio ate
    them): the answer controls stay off while the tablet waits, and after its 15-s no-reply
    limit (run on the browser's own clock, fast-forwarded) it opens a new socket and carries on
    from where the server says the session stands."""
    rig = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    token = rig.add_student("p11")
    sockets: list[Any] = []
    withheld = {"replies": False}

    def relay(route: Any) -> None:
        server = route.connect_to_server()
        first = not sockets  # only the first socket goes dead; a new one is a working line
        sockets.append(route)
        server.on_message(
            lambda message: None if first and withheld["replies"] else route.send(message)
        )

    page.clock.install()
    page.route_web_socket(re.compile(r".*/ws/tablet/.*"), relay)
    with thread_server(rig.app) as server:
        page.goto(f"{server.url}/tablet/{token}")
        page.locator("#start-button").click()
        answerable(page)
        problem = shown_problem(page)
        rig.policy.force(HelpAction.NO_ACTION)
        withheld["replies"] = True
        tap(page, wrong(problem))
        expect(page.locator("#answer-input")).to_be_disabled()
        page.clock.fast_forward(10_000)
        expect(
            page.locator("#answer-input")
        ).to_be_disabled()  # still waiting: nothing to type into
        assert len(sockets) == 1
        page.clock.fast_forward(6_000)  # past the no-reply limit
        expect(page.locator("#attempt-info")).to_have_text(
            "Try 2 of 3", timeout=10_000
        )  # the server's word
        answerable(page)
        assert len(sockets) == 2
    assert [e.type for e in attempts(rig, "p11")] == [EventType.ATTEMPT_WRONG]


def test_a_tablet_that_hears_nothing_for_a_minute_reopens_its_socket(
    make_rig, sqlite_db_url, thread_server, page: Page
) -> None:
    """Idle between inputs, the tablet pings every 25 s. While the pongs come back it keeps its
    socket however long the quiet lasts; once nothing at all arrives on it (not even a pong) for
    over its 60-s silence limit, it gives the socket up and opens a new one, and carries on
    from the server's state (run on the browser's own clock, fast-forwarded a ping at a time)."""
    rig = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    token = rig.add_student("p12")
    sockets: list[Any] = []
    pongs: list[int] = []  # the socket number of each pong the tablet was given
    silent = {"first": False}

    def relay(route: Any) -> None:
        server = route.connect_to_server()
        number = len(sockets)
        sockets.append(route)

        def downstream(message: str | bytes) -> None:
            if number == 0 and silent["first"]:
                return  # the first socket goes silent: nothing reaches the tablet
            if '"pong"' in str(message):
                pongs.append(number)
            route.send(message)

        server.on_message(downstream)

    def ping_interval_passes(expected_pongs: int) -> None:
        page.clock.fast_forward(25_000)
        for _ in range(200):  # the pong travels over the real socket
            if len(pongs) >= expected_pongs:
                return
            page.wait_for_timeout(25)

    page.clock.install()
    page.route_web_socket(re.compile(r".*/ws/tablet/.*"), relay)
    with thread_server(rig.app) as server:
        page.goto(f"{server.url}/tablet/{token}")
        page.locator("#start-button").click()
        answerable(page)
        for n in range(1, 5):  # 100 s of quiet, every ping answered: the socket is kept
            ping_interval_passes(n)
        assert pongs == [0, 0, 0, 0] and len(sockets) == 1
        silent["first"] = True
        ping_interval_passes(5)
        ping_interval_passes(5)  # 50 s since the last pong: not yet given up
        assert len(sockets) == 1 and pongs == [0, 0, 0, 0]
        ping_interval_passes(5)  # 75 s of silence: over the limit
        for _ in range(400):
            if len(sockets) == 2:
                break
            page.wait_for_timeout(25)
        assert len(sockets) == 2
        answerable(page)
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3")  # the server's word
    assert attempts(rig, "p12") == []

"""A child takes the pretest on the tablet in a real browser (headless chromium), with the
keyboard only: the long-division boxes, the answers, a skip and a reload mid-test; then the
first session starts from the pretest level. axe-core checks the test screen; screenshots go
to ``artifacts/screenshots/``."""

from __future__ import annotations

import time
from typing import Any

from playwright.sync_api import Page, expect

from atpomdp.tutoring.assessment import TEST_QUESTIONS
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.events import EventType

FAST_CAPTIONS = {"caption_ms_per_char": 2.0, "caption_min_ms": 120}


def right_answer(dividend: int, divisor: int) -> str:
    quotient, remainder = divmod(dividend, divisor)
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def focused_id(page: Page) -> str:
    return page.evaluate("document.activeElement ? document.activeElement.id : ''")


def tab_to(page: Page, element_id: str) -> None:
    for _ in range(30):
        if focused_id(page) == element_id:
            return
        page.keyboard.press("Tab")
    raise AssertionError(f"Tab never reached #{element_id}")


def saved_on_server(rig: Any, student_id: str, boxes: dict[str, str]) -> None:
    """Wait until the pending test holds these boxes of the current question."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        pending = rig.store.get_pending_test(student_id)
        if pending is not None and pending.state["boxes"] == boxes:
            return
        time.sleep(0.02)
    raise AssertionError(f"the boxes {boxes} were not saved within 10 s")


def test_a_child_takes_the_pretest_by_keyboard_and_the_first_session_starts_from_it(
    make_rig, sqlite_db_url: str, thread_server, page: Page, shoot, assert_accessible
) -> None:
    rig: Any = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    token = rig.add_student("k01", join_code="KEYBRD", difficulty_group="easy")
    rig.app.state.study.set_tablet_test("k01", "pretest")
    # Question 2: boxes right, answer wrong (0, 1). Question 3: skipped (0, 0). The rest right.
    accuracy, strategy = [1, 0, 0, 1, 1, 1, 1, 1], [1, 1, 0, 1, 1, 1, 1, 1]
    with thread_server(rig.app) as server:
        page.goto(f"{server.url}/tablet/{token}")
        start = page.locator("#start-button")
        expect(start).to_have_text("Start the test", timeout=10_000)
        expect(start).to_be_focused(timeout=10_000)
        page.keyboard.press("Enter")
        caption = page.locator("#caption")
        for number, question in enumerate(TEST_QUESTIONS, start=1):
            expect(page.locator("#test-progress")).to_have_text(
                f"Question {number} of 8", timeout=10_000
            )
            expect(page.locator("#test-box-q0")).to_be_focused(
                timeout=15_000
            )  # after the robot has read it
            expect(caption).to_have_text(
                f"Question {number} of 8: what is {question.dividend} divided by "
                f"{question.divisor}?"
            )
            if number == 3:
                tab_to(page, "test-skip")
                page.keyboard.press("Enter")
                continue
            if number == 4:  # a reload in the middle of a question comes back to it
                page.keyboard.type("1")
                page.keyboard.press("Enter")
                expect(page.locator("#test-box-p0")).to_be_focused()
                saved_on_server(rig, "k01", {"q0": "1"})
                page.reload()
                expect(page.locator("#test-progress")).to_have_text(
                    "Question 4 of 8", timeout=10_000
                )
                expect(page.locator("#test-box-q0")).to_have_value("1")
                expect(page.locator("#test-box-p0")).to_be_focused(
                    timeout=15_000
                )  # the first empty box
            boxes = long_division_layout(question.dividend, question.divisor).boxes
            for box in boxes:
                if number == 4 and box.box_id == "q0":
                    continue
                page.keyboard.type(str(box.value))
                page.keyboard.press("Enter")  # on to the next box, then to the answer
            expect(page.locator("#test-answer-input")).to_be_focused()
            if number == 2:
                assert_accessible(page, "a test question with its boxes filled")
                shoot(page, "test-question")
                page.keyboard.type(str(question.quotient + 1))
            else:
                page.keyboard.type(right_answer(question.dividend, question.divisor).lower())
            page.keyboard.press("Enter")
        # The test is over: the robot says so, and the first session starts.
        expect(page.locator("#test-area")).to_be_hidden(timeout=10_000)
        expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)
        expect(page.locator("#expression")).not_to_be_empty()
        assert_accessible(page, "the first session after the test")
        shoot(page, "session-after-test")

    (pretest,) = [e for e in rig.store.events("k01") if e.type is EventType.PRETEST]
    assert pretest.session_number == 0
    assert pretest.data == {"accuracy": accuracy, "strategy": strategy, "score": 13 / 16}
    student = rig.store.get_student("k01")
    assert student is not None and student.pretest_level == 3  # 0.8125: the top band (from 0.75)
    assert rig.store.get_pending_test("k01") is None
    starts = [e for e in rig.store.events("k01") if e.type is EventType.SESSION_START]
    assert len(starts) == 1 and sum(starts[0].data["belief"][24:32]) > 0.69

"""The study service: students with fresh join codes, balanced (concealed or seeded)
randomisation recorded with the study, one rule for when a test may be entered or set, and
results saved with their event in one transaction; on SQLite and PostgreSQL."""

from __future__ import annotations

import itertools
from collections import Counter

import pytest

from atpomdp.service import study as study_module
from atpomdp.service.study import (
    ALLOCATION,
    CODE_DRAWS,
    SeedMismatchError,
    StudyRuleError,
    StudyService,
)
from atpomdp.service.study import TestResult as Result
from atpomdp.storage import SqlStore
from atpomdp.tutoring.assessment import TestScore
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.session import ManualClock
from atpomdp.tutoring.store import StudentRecord

START_MS = 1_750_000_000_000


def service(store: SqlStore, seed: int | None = None) -> StudyService:
    return StudyService(store, ManualClock(START_MS), allocation_seed=seed)


def session_events(student: StudentRecord, number: int, *, ended: bool) -> list[Event]:
    events = [
        Event(
            student.student_id,
            student.condition,
            number,
            START_MS,
            EventType.SESSION_START,
            None,
            {},
        )
    ]
    if ended:
        events.append(
            Event(
                student.student_id,
                student.condition,
                number,
                START_MS + 1,
                EventType.SESSION_END,
                None,
                {},
            )
        )
    return events


def test_a_student_and_the_pretest_entered_with_them_are_written_together(
    sql_store: SqlStore,
) -> None:
    studies = service(sql_store)
    student = studies.create_student(
        group="easy", student_id="P1", pretest=Result(0.6, {"score": 0.6})
    )
    assert student.pretest_level == 2 and sql_store.get_student("P1") == student
    (event,) = sql_store.events("P1")
    assert (event.type, event.session_number, event.data, event.timestamp_ms) == (
        EventType.PRETEST,
        0,
        {"score": 0.6},
        START_MS,
    )
    stray = Event("someone-else", "pomdp", 0, START_MS, EventType.PRETEST, None, {})
    with pytest.raises(ValueError, match="must be about them"):
        sql_store.add_student(StudentRecord("P2"), events=[stray])
    assert sql_store.get_student("P2") is None and sql_store.events("someone-else") == []


def test_a_taken_or_demo_student_code_is_refused(sql_store: SqlStore) -> None:
    studies = service(sql_store)
    studies.create_student(group="easy", student_id="P1")
    with pytest.raises(StudyRuleError, match="already taken"):
        studies.create_student(group="easy", student_id="P1")
    with pytest.raises(StudyRuleError, match="kept for demo sessions"):
        studies.create_student(group="easy", student_id="demo-1")


def test_taken_join_codes_are_drawn_again_and_the_draws_are_bounded(
    sql_store: SqlStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    studies = service(sql_store)
    codes = itertools.chain(["AAAAAA", "AAAAAA", "BBBBBB"], itertools.repeat("BBBBBB"))
    monkeypatch.setattr(study_module, "random_code", lambda length=6: next(codes))
    first = studies.create_student(group="easy", student_id="P1")
    second = studies.create_student(group="easy", student_id="P2")  # AAAAAA is taken: draws again
    assert (first.join_code, second.join_code) == ("AAAAAA", "BBBBBB")
    with pytest.raises(RuntimeError, match=f"in {CODE_DRAWS} tries"):
        studies.create_demo_student()  # every draw is taken
    assert len(sql_store.list_students()) == 2


def test_concealed_allocation_records_no_seed_and_stays_balanced(sql_store: SqlStore) -> None:
    studies = service(sql_store)
    made = studies.create_students(9, group="hard")
    counts = Counter(s.condition for s in made)
    assert abs(counts["pomdp"] - counts["fixed"]) == 1
    assert sql_store.study_setting(ALLOCATION) == {"method": "concealed"}
    with pytest.raises(
        SeedMismatchError,
        match="allocated concealed .* this server allocates reproducibly from the seed 3",
    ):
        service(sql_store, seed=3).create_student(group="hard")
    assert len(sql_store.list_students()) == 9


def test_a_seeded_allocation_is_reproducible_recorded_and_kept(
    sql_store: SqlStore, tmp_path
) -> None:
    studies = service(sql_store, seed=7)
    made = [s.condition for s in studies.create_students(6, group="easy")]
    assert sql_store.study_setting(ALLOCATION) == {"method": "seeded", "seed": 7}
    from atpomdp.service.study import balanced_condition

    replay: list[StudentRecord] = []
    for i in range(6):
        replay.append(StudentRecord(f"R{i}", condition=balanced_condition(replay, "easy", 7)))
    assert made == [s.condition for s in replay]
    for other in (8, None):
        with pytest.raises(SeedMismatchError, match="allocated reproducibly from the seed 7"):
            service(sql_store, seed=other).create_student(group="easy")
    assert len(sql_store.list_students()) == 6
    by_hand = service(sql_store, seed=8).create_student(group="easy", condition="fixed")
    assert by_hand.condition == "fixed"  # a condition set by hand draws nothing


def test_one_rule_says_when_each_test_may_be_entered_or_set(sql_store: SqlStore) -> None:
    studies = service(sql_store)
    student = studies.create_student(group="easy", student_id="P1")
    assert studies.test_refusal(student, "pretest") is None
    assert "once the student has had a session" in str(studies.test_refusal(student, "posttest"))
    studies.set_tablet_test("P1", "pretest")
    for kind in ("pretest", "posttest"):
        assert "already waiting on the student's tablet" in str(studies.test_refusal(student, kind))
    with pytest.raises(StudyRuleError, match="withdraw it first"):
        studies.enter_test("P1", "pretest", Result(0.5, {"score": 0.5}))
    studies.withdraw_tablet_test("P1")
    with pytest.raises(StudyRuleError, match="No test is waiting"):
        studies.withdraw_tablet_test("P1")
    sql_store.commit("P1", {}, session_events(student, 1, ended=False))
    assert "before the first session" in str(studies.test_refusal(student, "pretest"))
    assert "none is in progress" in str(studies.test_refusal(student, "posttest"))
    sql_store.commit("P1", {}, session_events(student, 1, ended=True)[1:])
    assert studies.test_refusal(student, "posttest") is None
    updated = studies.enter_test("P1", "posttest", Result(0.75, {"score": 0.75}))
    assert updated.posttest_score == 0.75
    assert "already been recorded" in str(studies.test_refusal(updated, "posttest"))
    (posttest,) = [e for e in sql_store.events("P1") if e.type is EventType.POSTTEST]
    assert posttest.session_number == 2  # after the last session


def test_a_tablet_result_is_saved_with_its_event_once_and_clears_the_pending_test(
    sql_store: SqlStore,
) -> None:
    studies = service(sql_store)
    studies.create_student(group="easy", student_id="P1")
    studies.set_tablet_test("P1", "pretest")
    score = TestScore((1, 1, 1, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0, 0, 0, 0))
    recorded = studies.record_tablet_result("P1", "pretest", score)
    assert recorded.pretest_score == score.score and sql_store.get_pending_test("P1") is None
    again = studies.record_tablet_result("P1", "pretest", score)  # as after a crash and a retry
    assert again == recorded
    pretests = [e for e in sql_store.events("P1") if e.type is EventType.PRETEST]
    assert [e.data for e in pretests] == [score.to_dict()]
    assert sql_store.state_version("P1") == 0  # the engine's snapshot is left alone

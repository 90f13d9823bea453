"""The simulated study through the real engine: design, determinism, parallel runs, the log."""

from __future__ import annotations

import csv
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from atpomdp.domain.model import LAYOUT
from atpomdp.study.analysis import load_events
from atpomdp.study.design import (
    AUTO_REFERENCE_MAX_PER_ARM,
    StudyConfig,
    StudyConfigError,
    plan_study,
    session_start_ms,
)
from atpomdp.study.simulate import run_study, summarize, write_outputs
from atpomdp.tutoring import assessment
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import knowledge_level_for_score, normalized_learning_gain
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.events import EventType, read_events, to_csv_text
from atpomdp.tutoring.rules import carry_over_beliefs
from atpomdp.tutoring.store import InMemoryStore

SMALL = dict(per_arm=3, sessions=2, minutes=4.0, seed=5, solver_time_limit=3.0, engine="reference")


@pytest.fixture(scope="module")
def small_run(paper_policy):
    return run_study(StudyConfig(**SMALL, workers=1), policy=paper_policy)


def by_student(events):
    out = defaultdict(list)
    for e in events:
        out[e.student_id].append(e)
    return out


def test_same_seed_same_log_and_another_seed_another(small_run, paper_policy) -> None:
    again = run_study(StudyConfig(**SMALL, workers=1), policy=paper_policy)
    assert to_csv_text(again.events) == to_csv_text(small_run.events)
    assert again.students == small_run.students
    other = run_study(StudyConfig(**{**SMALL, "seed": 6}, workers=1), policy=paper_policy)
    assert to_csv_text(other.events) != to_csv_text(small_run.events)


def test_parallel_run_equals_the_serial_run(small_run, paper_policy) -> None:
    parallel = run_study(StudyConfig(**SMALL, workers=2), policy=paper_policy)
    assert to_csv_text(parallel.events) == to_csv_text(small_run.events)
    assert parallel.students == small_run.students


def test_assignment_is_random_and_balanced() -> None:
    orders = set()
    for seed in range(6):
        plan = plan_study(StudyConfig(per_arm=5, seed=seed))
        assert Counter(plan.conditions) == {"pomdp": 5, "fixed": 5}
        assert len(set(plan.student_ids)) == 10
        orders.add(plan.conditions)
    assert len(orders) > 1
    three = plan_study(StudyConfig(per_arm=2, conditions=("fixed",), seed=1))
    assert three.conditions == ("fixed", "fixed")


def test_each_child_has_pretest_sessions_and_posttest_in_order(small_run) -> None:
    config = small_run.config
    events = by_student(small_run.events)
    assert list(events) == [s.student_id for s in small_run.students]
    for outcome in small_run.students:
        log = events[outcome.student_id]
        assert log[0].type is EventType.PRETEST and log[0].session_number == 0
        assert log[-1].type is EventType.POSTTEST and log[-1].session_number == config.sessions + 1
        pre, post = (
            assessment.TestScore.from_dict(log[0].data),
            assessment.TestScore.from_dict(log[-1].data),
        )
        assert (pre.score, post.score) == (outcome.pretest_score, outcome.posttest_score)
        assert outcome.pretest_level == knowledge_level_for_score(pre.score)
        assert outcome.difficulty_group == ("easy" if outcome.pretest_level <= 1 else "hard")
        assert outcome.nlg == normalized_learning_gain(pre.score, post.score)
        starts = [e for e in log if e.type is EventType.SESSION_START]
        ends = [e for e in log if e.type is EventType.SESSION_END]
        assert [e.session_number for e in starts] == [e.session_number for e in ends] == [1, 2]
        assert all(e.condition == outcome.condition for e in log)
        assert [e.timestamp_ms for e in log] == sorted(e.timestamp_ms for e in log)
        attempts = [e for e in log if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)]
        decisions = [e for e in log if e.type is EventType.DECISION]
        assert outcome.attempts == len(attempts) and outcome.help_actions == len(decisions)
        assert outcome.right_attempts == sum(e.type is EventType.ATTEMPT_RIGHT for e in attempts)
        assert {e.data["attempt"] for e in decisions} <= {2, 3}


def test_every_child_meets_the_same_problem_sequence(small_run) -> None:
    bank = ProblemBank.default()
    for outcome in small_run.students:
        shown = [
            e
            for e in small_run.events
            if e.student_id == outcome.student_id and e.type is EventType.PROBLEM_SHOWN
        ]
        for e in shown:
            assert (
                e.problem_id
                == bank.problem_for(outcome.difficulty_group, e.data["index"]).problem_id
            )
        first = shown[0]
        assert (first.data["index"], first.session_number) == (0, 1)


def test_sessions_run_to_the_time_limit_and_help_takes_time(small_run) -> None:
    config = small_run.config
    session_ms = config.minutes * 60_000
    for log in by_student(small_run.events).values():
        for number in range(1, config.sessions + 1):
            in_session = [e for e in log if e.session_number == number]
            assert in_session[0].timestamp_ms == session_start_ms(number)
            end = in_session[-1]
            assert end.type is EventType.SESSION_END and end.data["reason"] == "time limit"
            assert end.timestamp_ms - session_start_ms(number) >= session_ms
            before_end = [
                e
                for e in in_session
                if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
            ]
            assert before_end[-1].timestamp_ms - session_start_ms(number) < session_ms + 600_000
    # the gap between choosing a help and the next attempt's start is the help's duration
    gaps = defaultdict(list)
    for log in by_student(small_run.events).values():
        for i, e in enumerate(log):
            if e.type is not EventType.DECISION:
                continue
            following = next(
                (
                    f
                    for f in log[i + 1 :]
                    if f.type
                    in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG, EventType.SESSION_END)
                ),
                None,
            )
            if following is not None and following.type is not EventType.SESSION_END:
                gaps[e.data["action"]].append(
                    following.timestamp_ms - e.timestamp_ms - following.data["seconds"] * 1000
                )
    assert all(min(v) > 0 for v in gaps.values())
    if "interactive-tutorial" in gaps and "hint" in gaps:
        assert np.median(gaps["interactive-tutorial"]) > np.median(gaps["hint"])


def test_the_belief_is_carried_across_sessions(small_run) -> None:
    for log in by_student(small_run.events).values():
        ends = [e for e in log if e.type is EventType.SESSION_END]
        starts = [e for e in log if e.type is EventType.SESSION_START]
        np.testing.assert_allclose(
            starts[1].data["belief"],
            carry_over_beliefs(np.array([ends[0].data["belief"]]), LAYOUT)[0],
            atol=1e-15,
        )


def test_the_pomdp_arm_acts_on_the_policy_and_the_fixed_arm_on_the_progression(small_run) -> None:
    decisions = [e for e in small_run.events if e.type is EventType.DECISION]
    assert decisions
    for e in decisions:
        values = np.array(e.data["action_values"])
        pomdp_choice = HelpAction(int(np.argmax(values))).label
        assert (
            e.data["action"] if e.condition == "pomdp" else e.data["alternative_action"]
        ) == pomdp_choice
    fixed_actions = {e.data["action"] for e in decisions if e.condition == "fixed"}
    assert fixed_actions <= {
        "think-aloud",
        "hint",
        "worked-example",
        "interactive-tutorial",
        "break",
    }


def test_interactive_help_is_worked_through_by_the_child(paper_policy) -> None:
    result = run_study(
        StudyConfig(
            per_arm=2,
            sessions=1,
            minutes=15.0,
            seed=2,
            solver_time_limit=3.0,
            engine="reference",
            conditions=("fixed",),
            workers=1,
        ),
        policy=paper_policy,
    )
    finished = [e for e in result.events if e.type is EventType.HELP_FINISHED]
    tutorials = [
        e
        for e in finished
        if e.data["action"] == "interactive-tutorial" and "interrupted" not in e.data
    ]
    breaks = [e for e in result.events if e.type is EventType.BREAK_RESULT]
    assert tutorials and all(
        e.data["finished"] and e.data["boxes_done"] == e.data["n_boxes"] for e in tutorials
    )
    assert breaks and all(e.data["result"] in ("child", "robot", "draw") for e in breaks)
    assert all(
        b == 1 for b in Counter(e.student_id for e in breaks).values()
    )  # one break per session


def test_a_database_run_writes_the_same_log(tmp_path: Path, paper_policy) -> None:
    config = dict(
        per_arm=1,
        sessions=1,
        minutes=3.0,
        seed=9,
        solver_time_limit=3.0,
        engine="reference",
        workers=1,
    )
    in_memory = run_study(StudyConfig(**config), policy=paper_policy)
    db = tmp_path / "study.db"
    on_disk = run_study(StudyConfig(**config, db=str(db)), policy=paper_policy)
    assert to_csv_text(on_disk.events) == to_csv_text(in_memory.events)
    from atpomdp.storage import SqlStore, default_sqlite_url, make_engine

    store = SqlStore(make_engine(default_sqlite_url(db)))
    students = {s.student_id: s for s in store.list_students()}
    for outcome in on_disk.students:
        record = students[outcome.student_id]
        assert (record.pretest_score, record.posttest_score, record.pretest_level) == (
            outcome.pretest_score,
            outcome.posttest_score,
            outcome.pretest_level,
        )


def test_outputs_are_the_engines_log_files_and_a_student_table(small_run, tmp_path: Path) -> None:
    paths = write_outputs(small_run, tmp_path / "out")
    assert paths["events"].name == "events.csv"  # a small study's log: CSV, the deployed columns
    assert read_events(paths["events"]) == small_run.events
    for log_format in ("jsonl", "parquet"):
        other = write_outputs(small_run, tmp_path / log_format, log_format=log_format)["events"]
        assert other.name == f"events.{log_format}" and load_events(other) == small_run.events
    with paths["students"].open() as f:
        rows = list(csv.DictReader(f))
    assert [r["student_id"] for r in rows] == [s.student_id for s in small_run.students]
    for row, s in zip(rows, small_run.students, strict=True):
        assert (
            float(row["pretest_score"]) == s.pretest_score
            and int(row["initial_knowledge"]) == s.initial_knowledge
        )
        assert row["nlg"] == ("" if s.nlg is None else str(s.nlg))
    meta = json.loads(paths["study"].read_text())
    assert meta["config"]["per_arm"] == 3 and meta["engine"] == "reference"


def test_summary_per_arm(small_run) -> None:
    rows = {row.condition: row for row in summarize(small_run.students, ("pomdp", "fixed"))}
    for condition, row in rows.items():
        arm = [s for s in small_run.students if s.condition == condition]
        assert row.n == len(arm) == 3
        assert row.mean_pretest == pytest.approx(sum(s.pretest_score for s in arm) / 3)
        decisions = [
            e for e in small_run.events if e.type is EventType.DECISION and e.condition == condition
        ]
        assert row.actions_per_session == pytest.approx(
            len(decisions) / (3 * small_run.config.sessions)
        )


def test_auto_engine_switches_at_the_documented_size() -> None:
    assert StudyConfig(per_arm=AUTO_REFERENCE_MAX_PER_ARM).resolved_engine() == "reference"
    assert StudyConfig(per_arm=AUTO_REFERENCE_MAX_PER_ARM + 1).resolved_engine() == "vectorized"
    assert (
        StudyConfig(per_arm=AUTO_REFERENCE_MAX_PER_ARM + 1, db="x.db").resolved_engine()
        == "reference"
    )


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"per_arm": 0}, "per_arm"),
        ({"sessions": 0}, "sessions"),
        ({"minutes": -1.0}, "minutes"),
        ({"conditions": ("pomdp", "pomdp")}, "conditions"),
        ({"conditions": ("pomdp", "random")}, "conditions"),
        ({"variation": 1.0}, "variation"),
        ({"difficulty": "medium"}, "difficulty"),
        ({"engine": "fast"}, "engine"),
        ({"seed": -1}, "seed"),
        ({"engine": "vectorized", "db": "x.db"}, "db"),
    ],
)
def test_bad_settings_name_the_field(settings: dict, field: str) -> None:
    with pytest.raises(StudyConfigError, match=f"'{field}'") as caught:
        StudyConfig(**{"per_arm": 2, **settings})
    assert caught.value.field == field


def test_unknown_parameter_preset_names_the_setting(paper_policy) -> None:
    with pytest.raises(StudyConfigError, match="student_params") as caught:
        run_study(StudyConfig(per_arm=1, student_params="nosuch"), policy=paper_policy)
    assert caught.value.field == "student_params"


def test_the_store_gets_every_event(paper_policy) -> None:
    from atpomdp.study.design import build_context
    from atpomdp.study.simulate import run_reference

    config = StudyConfig(per_arm=1, sessions=1, minutes=2.0, seed=3, solver_time_limit=3.0)
    store = InMemoryStore()
    outcomes, events = run_reference(
        build_context(config, paper_policy), plan_study(config), store=store
    )
    assert events == store.events() and len(outcomes) == 2
    assert {s.student_id for s in outcomes} == {
        store.get_student(s.student_id).student_id for s in outcomes
    }


def test_a_database_that_already_holds_a_study_is_refused(tmp_path: Path, paper_policy) -> None:
    config = dict(
        per_arm=1,
        sessions=1,
        minutes=1.0,
        seed=1,
        solver_time_limit=3.0,
        engine="reference",
        workers=1,
    )
    db = str(tmp_path / "used.db")
    run_study(StudyConfig(**config, db=db), policy=paper_policy)
    with pytest.raises(StudyConfigError, match="already holds students") as caught:
        run_study(StudyConfig(**config, db=db), policy=paper_policy)
    assert caught.value.field == "db"

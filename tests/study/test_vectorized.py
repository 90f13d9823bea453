"""The vectorised study: the engine's rules on arrays, checked against the engine itself.

The strongest check replays vectorised children through a real TutorSession: given a child's
answers (right or wrong), attempt seconds and help durations, the engine is deterministic, so
its decisions, speeds, problems and session ends must be exactly the vectorised log's. The
distribution test then compares whole studies run both ways.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from atpomdp.domain.model import A1, A2, LAYOUT
from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.study.design import StudyConfig, build_context, plan_study, session_start_ms
from atpomdp.study.simulate import run_study
from atpomdp.study.vectorized import LookaheadTable, run_vectorized
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.event_table import table_to_events
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.rules import SpeedSettings
from atpomdp.tutoring.session import ManualClock, TutorEngine
from atpomdp.tutoring.speed import classify_time
from atpomdp.tutoring.store import InMemoryStore, StudentRecord

ATTEMPTS = (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
COMPARED = {
    EventType.SESSION_START: ("pretest_level",),
    EventType.PROBLEM_SHOWN: ("index", "dividend", "divisor", "level"),
    EventType.ATTEMPT_RIGHT: ("seconds", "attempt", "speed"),
    EventType.ATTEMPT_WRONG: ("seconds", "attempt", "speed"),
    EventType.OBSERVATION: ("observation", "action"),
    EventType.DECISION: ("action", "alternative_action", "attempt"),
    EventType.HELP_STARTED: ("action",),
    EventType.SESSION_END: ("reason", "mid_problem"),
}


@pytest.fixture(scope="module")
def context(paper_policy):
    return build_context(StudyConfig(per_arm=1, solver_time_limit=3.0), paper_policy)


@pytest.fixture(scope="module")
def table(context) -> LookaheadTable:
    return LookaheadTable.build(context.planner_model, context.policy, LAYOUT, 3)


def belief_on(kind: int, weights: list[float]) -> np.ndarray:
    b = np.zeros(32)
    b[[(k * 2 + e) * 4 + kind for k in range(4) for e in range(2)]] = np.asarray(weights) / np.sum(
        weights
    )
    return b


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from([A1, A2]),
    weights=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8).filter(lambda w: sum(w) > 1e-3),
)
def test_lookahead_table_gives_the_policys_lookahead_values(
    table, context, kind: int, weights: list[float]
) -> None:
    belief = belief_on(kind, weights)
    expected = context.policy.lookahead_values(context.planner_model, belief)
    np.testing.assert_allclose(table.values(belief[None, :], kind)[0], expected, rtol=0, atol=1e-9)


times = st.floats(0.5, 400.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    histories=st.lists(
        st.lists(st.one_of(times, st.sampled_from([10.0, 20.0])), max_size=40),
        min_size=1,
        max_size=6,
    ),
    new=st.lists(st.one_of(times, st.sampled_from([10.0, 20.0])), min_size=6, max_size=6),
)
def test_vectorised_speed_rule_is_the_engines(
    histories: list[list[float]], new: list[float]
) -> None:
    rule = SpeedSettings()
    width = 48
    H = np.full((len(histories), width), np.inf)
    for i, h in enumerate(histories):
        H[i, : len(h)] = np.sort(h)
    counts = np.array([len(h) for h in histories])
    seconds = np.array(new[: len(histories)])
    got = rules.classify_speeds(H, counts, seconds, rule)
    expected = [
        classify_time(np.array(h), t, rule).index for h, t in zip(histories, seconds, strict=False)
    ]
    assert got.tolist() == expected
    inserted = rules.insert_times(H, seconds)
    for i, h in enumerate(histories):
        np.testing.assert_array_equal(inserted[i, : len(h) + 1], np.sort([*h, seconds[i]]))
        assert np.isinf(inserted[i, len(h) + 1 :]).all()


def _replay(
    context, student_id: str, condition: str, pretest_level: int, group: str, log: list[Event]
) -> list[Event]:
    """Drive a real TutorSession with a vectorised child's answers, times and help durations."""
    store = InMemoryStore()
    store.add_student(
        StudentRecord(
            student_id, condition=condition, pretest_level=pretest_level, difficulty_group=group
        )
    )
    clock = ManualClock(0)
    engine = TutorEngine(
        params=context.planner_params,
        model=context.planner_model,
        policy=LookaheadPolicy(context.planner_model, context.policy),
        store=store,
        bank=context.bank,
        settings=context.settings,
        clock=clock,
    )
    for number in range(1, context.config.sessions + 1):
        clock.ms = session_start_ms(number)
        session = engine.open_session(student_id)
        events = [e for e in log if e.session_number == number]
        for i, e in enumerate(events):
            if e.type not in ATTEMPTS:
                continue
            if session.end_if_time_up() is not None:
                break
            problem = session.problem
            text = (
                problem.answer_text
                if e.type is EventType.ATTEMPT_RIGHT
                else str(problem.quotient + 1)
            )
            clock.advance(e.data["seconds"])
            reply = session.submit_answer(text, e.data["seconds"])
            if reply.decision is None:
                continue
            following = next(
                f for f in events[i + 1 :] if f.type in ATTEMPTS or f.type is EventType.SESSION_END
            )
            help_ms = following.timestamp_ms - clock.ms
            if following.type in ATTEMPTS:
                help_ms -= round(following.data["seconds"] * 1000)
            while session.phase == "help":  # finish an interactive help; its time is added below
                view = session.view()["help"]["view"]
                if "current_box" in view:
                    example = DivisionProblem.from_dict(view["example"])
                    session.submit_help_input(str(example.layout().box(view["current_box"]).value))
                else:
                    session.submit_help_input(str(view["legal_moves"][0]))
            clock.advance(help_ms / 1000)
        if session.phase != "ended":
            session.end_if_time_up()
    return store.events()


def _comparable(events: list[Event]) -> list[tuple]:
    return [
        (
            e.type,
            e.session_number,
            e.timestamp_ms,
            e.problem_id,
            tuple(e.data.get(k) for k in COMPARED[e.type]),
        )
        for e in events
        if e.type in COMPARED
    ]


def test_vectorised_children_replayed_through_the_engine_give_the_same_log(paper_policy) -> None:
    config = StudyConfig(
        per_arm=20, sessions=2, minutes=8.0, seed=17, solver_time_limit=3.0, engine="vectorized"
    )
    ctx = build_context(config, paper_policy)
    outcomes, events = run_vectorized(ctx, plan_study(config), workers=1)
    logs = defaultdict(list)
    for e in (e for table in events for e in table_to_events(table)):
        logs[e.student_id].append(e)
    seen_actions = set()
    for outcome in outcomes:
        log = logs[outcome.student_id]
        engine_log = _replay(
            ctx,
            outcome.student_id,
            outcome.condition,
            outcome.pretest_level,
            outcome.difficulty_group,
            log,
        )
        assert _comparable(engine_log) == _comparable(log), outcome.student_id
        seen_actions |= {e.data["action"] for e in log if e.type is EventType.DECISION}
    # the replay covered the rules that matter: both arms' help, breaks, sessions ending mid-problem
    assert {
        "break",
        "think-aloud",
        "hint",
        "worked-example",
        "interactive-tutorial",
    } <= seen_actions
    ends = [e for log in logs.values() for e in log if e.type is EventType.SESSION_END]
    assert {e.data["mid_problem"] for e in ends} == {True, False}


def test_vectorised_runs_are_deterministic_and_independent_of_workers(context) -> None:
    config = StudyConfig(
        per_arm=9, sessions=1, minutes=5.0, seed=4, solver_time_limit=3.0, engine="vectorized"
    )
    ctx = build_context(config, context.policy)
    plan = plan_study(config)
    one = run_vectorized(ctx, plan, workers=1, block_size=5)
    two = run_vectorized(ctx, plan, workers=2, block_size=5)
    again = run_vectorized(ctx, plan_study(config), workers=1, block_size=5)
    assert one[0] == two[0] == again[0]
    assert [t.num_rows for t in one[1]] == [t.num_rows for t in two[1]]  # one table per block
    assert all(
        a.equals(b) and a.equals(c) for a, b, c in zip(one[1], two[1], again[1], strict=True)
    )
    streamed: list = []
    assert run_vectorized(ctx, plan, workers=2, block_size=5, on_events=streamed.append)[1] == []
    assert all(
        a.equals(b) for a, b in zip(one[1], streamed, strict=True)
    )  # handed on in block order
    other = run_vectorized(
        ctx,
        plan_study(
            StudyConfig(**{**config.to_dict(), "seed": 5, "conditions": ("pomdp", "fixed")})
        ),
        workers=1,
        block_size=5,
    )
    assert other[0] != one[0]


def test_compact_log_keeps_the_schema_without_the_bulky_fields(context) -> None:
    config = StudyConfig(
        per_arm=2, sessions=1, minutes=5.0, seed=1, solver_time_limit=3.0, engine="vectorized"
    )
    result = run_study(config, context=build_context(config, context.policy))
    types = {e.type for e in result.events}
    assert {
        EventType.PRETEST,
        EventType.POSTTEST,
        EventType.SESSION_START,
        EventType.SESSION_END,
        EventType.DECISION,
    } <= types
    assert not any("belief" in e.data or "action_values" in e.data for e in result.events)
    pretests = [e for e in result.events if e.type is EventType.PRETEST]
    assert [e.student_id for e in pretests] == [s.student_id for s in result.students]
    assert all(
        e.data["score"] == s.pretest_score for e, s in zip(pretests, result.students, strict=True)
    )


def _per_student(result) -> dict[str, dict[str, np.ndarray]]:
    """Per-student statistics of each arm (students are the independent units)."""
    sessions = result.config.sessions
    actions = defaultdict(lambda: np.zeros(len(HelpAction)))
    medium = defaultdict(list)
    for e in result.iter_events():
        if e.type is EventType.DECISION:
            actions[e.student_id][HelpAction.from_label(e.data["action"])] += 1
        elif e.type in ATTEMPTS:
            medium[e.student_id].append(e.data["speed"] == "med")
    out = {}
    for condition in result.config.conditions:
        arm = [s for s in result.students if s.condition == condition]
        stats_of = {
            "attempts per session": np.array([s.attempts / sessions for s in arm]),
            "attempt accuracy": np.array([s.right_attempts / max(1, s.attempts) for s in arm]),
            "help per session": np.array([s.help_actions / sessions for s in arm]),
            "posttest": np.array([s.posttest_score for s in arm]),
            "nlg": np.array([s.nlg for s in arm if s.nlg is not None]),
            "final knowledge": np.array([s.final_knowledge for s in arm], dtype=float),
            "medium-speed share": np.array([np.mean(medium[s.student_id]) for s in arm]),
        }
        for action in HelpAction:
            stats_of[f"{action.label} per session"] = np.array(
                [actions[s.student_id][action] / sessions for s in arm]
            )
        out[condition] = stats_of
    return out


def test_reference_and_vectorised_studies_agree_in_distribution(context) -> None:
    settings_ = dict(sessions=2, minutes=10.0, solver_time_limit=3.0)
    reference = run_study(
        StudyConfig(per_arm=250, seed=101, engine="reference", workers=2, **settings_),
        policy=context.policy,
    )
    vectorised = run_study(
        StudyConfig(per_arm=2500, seed=202, engine="vectorized", workers=1, **settings_),
        policy=context.policy,
    )
    a, b = _per_student(reference), _per_student(vectorised)
    tests = 0
    for condition in ("pomdp", "fixed"):
        for name, x in a[condition].items():
            y = b[condition][name]
            if x.std() == 0 and y.std() == 0:
                assert x.mean() == y.mean(), (condition, name)
                continue
            se = np.sqrt(x.var(ddof=1) / x.size + y.var(ddof=1) / y.size)
            assert abs(x.mean() - y.mean()) < 4 * se, (condition, name, x.mean(), y.mean(), se)
            assert stats.ks_2samp(x, y).pvalue > 1e-3, (condition, name)
            tests += 1
    assert tests >= 20
    # and the arms differ where they should: only the fixed arm follows the progression
    assert (
        a["fixed"]["think-aloud per session"].mean() > a["pomdp"]["think-aloud per session"].mean()
    )


def test_the_lookahead_table_is_kept_on_disk_and_read_back_the_same(
    table, context, tmp_path
) -> None:
    def cached() -> LookaheadTable:
        return LookaheadTable.cached(
            context.planner_model, context.policy, LAYOUT, 3, directory=tmp_path
        )

    first = cached()
    (stored,) = tmp_path.glob("lookahead-*.npz")
    again = cached()  # read from the file
    for kept in (first, again):
        assert kept.attempt_kinds == table.attempt_kinds
        assert (kept.n_actions, kept.n_observations, kept.discount) == (
            table.n_actions,
            table.n_observations,
            table.discount,
        )
        for kind in table.attempt_kinds:
            np.testing.assert_array_equal(kept.faces[kind], table.faces[kind])
            np.testing.assert_array_equal(kept.reward[kind], table.reward[kind])
            assert len(kept.gain[kind]) == len(table.gain[kind])
            for a, b in zip(kept.gain[kind], table.gain[kind], strict=True):
                np.testing.assert_array_equal(a, b)
    stored.write_bytes(b"not an npz archive")  # a damaged file is built again
    np.testing.assert_array_equal(cached().gain[2][0], table.gain[2][0])
    other = context.policy.alphas.copy()
    other[0, 0] -= 1.0  # another policy: another file
    LookaheadTable.cached(
        context.planner_model,
        dataclasses.replace(context.policy, alphas=other),
        LAYOUT,
        3,
        directory=tmp_path,
    )
    assert len(list(tmp_path.glob("lookahead-*.npz"))) == 2


def test_a_study_simulated_in_this_process_uses_one_blas_thread(context) -> None:
    from threadpoolctl import threadpool_info

    config = StudyConfig(
        per_arm=2, sessions=1, minutes=2.0, seed=3, solver_time_limit=3.0, engine="vectorized"
    )
    seen: list[set[int]] = []

    def on_events(table) -> None:  # called while the blocks are simulated, in this process
        seen.append(
            {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}
        )

    run_vectorized(
        build_context(config, context.policy), plan_study(config), workers=1, on_events=on_events
    )
    assert seen and all(threads == {1} for threads in seen)

"""The study analysis on small synthetic logs whose numbers are computed independently here."""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.study.analysis import (
    ACTIONS,
    ALL_ACTIONS,
    PERFECT_PRETEST,
    AnalysisError,
    analyze_events,
    load_events,
    load_log,
)
from atpomdp.study.stats import (
    ChiSquareResult,
    NotComputed,
    PowerResult,
    TTestResult,
    n_per_arm_for_power,
)
from atpomdp.tutoring.assessment import TestScore as Score
from atpomdp.tutoring.event_table import events_to_table, write_parquet
from atpomdp.tutoring.events import Event, EventType, write_csv, write_jsonl

# --------------------------------------------------------------------------- a scripted study

# A session script is a list of steps: ("R", seconds) a right attempt, ("W", seconds) a wrong one,
# ("H", action, alternative) a help decision (the action given and what the other policy would
# have chosen), logged as a decision event followed by a help_started event.


@dataclass(frozen=True)
class Kid:
    student_id: str
    condition: str
    pre_points: int | None  # out of 16 (8 questions x accuracy + strategy)
    post_points: int | None
    sessions: tuple[tuple[tuple, ...], ...]

    @property
    def pre(self) -> float | None:
        return None if self.pre_points is None else self.pre_points / 16

    @property
    def post(self) -> float | None:
        return None if self.post_points is None else self.post_points / 16


def score_data(points: int, with_score: bool = True) -> dict:
    accuracy = [1] * min(points, 8) + [0] * (8 - min(points, 8))
    strategy = [1] * max(0, points - 8) + [0] * (8 - max(0, points - 8))
    data = Score(tuple(accuracy), tuple(strategy)).to_dict()
    if not with_score:
        del data["score"]
    return data


def kid_events(
    kid: Kid, *, help_started: bool = True, decisions: bool = True, with_score: bool = True
) -> list[Event]:
    events: list[Event] = []
    clock = [1_000]

    def add(type_: EventType, session: int, **data) -> None:
        clock[0] += 1_000
        events.append(Event(kid.student_id, kid.condition, session, clock[0], type_, "Q1", data))

    if kid.pre_points is not None:
        add(EventType.PRETEST, 0, **score_data(kid.pre_points, with_score))
    for number, steps in enumerate(kid.sessions, start=1):
        add(EventType.SESSION_START, number, belief=[1 / 32] * 32)
        attempt = 1
        for step in steps:
            if step[0] in ("R", "W"):
                add(
                    EventType.ATTEMPT_RIGHT if step[0] == "R" else EventType.ATTEMPT_WRONG,
                    number,
                    answer="1",
                    seconds=float(step[1]),
                    attempt=attempt,
                    speed="med",
                )
                add(EventType.OBSERVATION, number, observation=f"{step[0]}-med", action="no-action")
                attempt = 1 if step[0] == "R" or attempt == 3 else attempt + 1
            else:
                _, action, alternative = step
                if decisions:
                    add(
                        EventType.DECISION,
                        number,
                        action=action,
                        alternative_action=alternative,
                        attempt=attempt,
                    )
                if help_started:
                    add(EventType.HELP_STARTED, number, action=action, view={})
                    add(EventType.HELP_FINISHED, number, action=action)
        add(EventType.SESSION_END, number, reason="time limit")
    if kid.post_points is not None:
        add(EventType.POSTTEST, len(kid.sessions) + 1, **score_data(kid.post_points, with_score))
    return events


def study_events(kids, **options) -> list[Event]:
    return [e for kid in kids for e in kid_events(kid, **options)]


def H(action: str, alternative: str) -> tuple:
    return ("H", action, alternative)


KIDS = (
    Kid(
        "F1",
        "fixed",
        4,
        8,
        (
            (
                ("W", 10),
                H("think-aloud", "hint"),
                ("R", 20),
                ("W", 30),
                H("think-aloud", "think-aloud"),
                ("W", 12),
                H("hint", "worked-example"),
                ("R", 25),
            ),
            (("W", 5), H("think-aloud", "break"), ("W", 6), H("break", "break"), ("R", 40)),
        ),
    ),
    Kid(
        "F2",
        "fixed",
        8,
        9,
        (
            (("R", 15), ("W", 14), H("think-aloud", "no-action"), ("R", 16)),
            (
                ("W", 50),
                H("think-aloud", "interactive-tutorial"),
                ("W", 52),
                H("hint", "interactive-tutorial"),
            ),
        ),
    ),
    Kid(
        "F3",
        "fixed",
        2,
        10,
        (
            (
                ("W", 9),
                H("think-aloud", "interactive-tutorial"),
                ("W", 8),
                H("hint", "interactive-tutorial"),
                ("W", 7),
                ("W", 11),
                H("think-aloud", "worked-example"),
                ("R", 30),
            ),
        ),
    ),
    Kid(
        "F4",
        "fixed",
        6,
        None,
        (  # no posttest: in the action analyses only
            (("W", 20), H("think-aloud", "hint"), ("R", 21)),
        ),
    ),
    Kid(
        "P1",
        "pomdp",
        3,
        12,
        (
            (
                ("W", 10),
                H("interactive-tutorial", "think-aloud"),
                ("R", 60),
                ("W", 9),
                H("worked-example", "think-aloud"),
                ("R", 22),
            ),
            (
                ("W", 3),
                H("break", "think-aloud"),
                ("R", 33),
                ("W", 35),
                H("no-action", "think-aloud"),
                ("W", 30),
            ),
        ),
    ),
    Kid(
        "P2",
        "pomdp",
        10,
        14,
        (
            (("R", 12), ("W", 13), H("no-action", "think-aloud"), ("R", 14)),
            (("R", 10), ("W", 11), H("hint", "think-aloud"), ("W", 12), H("hint", "hint")),
        ),
    ),
    Kid(
        "P3",
        "pomdp",
        0,
        6,
        (
            (
                ("W", 40),
                H("interactive-tutorial", "think-aloud"),
                ("W", 41),
                H("interactive-tutorial", "hint"),
                ("W", 42),
                ("W", 4),
                H("break", "think-aloud"),
                ("R", 50),
            ),
        ),
    ),
    Kid(
        "P4",
        "pomdp",
        16,
        16,
        (  # perfect pretest: excluded from the analysis
            (("W", 10), H("no-action", "think-aloud"), ("R", 10)),
        ),
    ),
)
SAMPLE = [k for k in KIDS if k.pre_points != 16]


def helps(kid: Kid, session: int | None = None) -> list[tuple[str, str]]:
    return [
        (s[1], s[2])
        for i, steps in enumerate(kid.sessions, 1)
        if session in (None, i)
        for s in steps
        if s[0] == "H"
    ]


def attempts(kid: Kid) -> list[tuple[bool, float]]:
    return [
        (s[0] == "R", float(s[1])) for steps in kid.sessions for s in steps if s[0] in ("R", "W")
    ]


def nlg(kid: Kid) -> float:
    return (kid.post - kid.pre) / (1 - kid.pre)


@pytest.fixture(scope="module")
def analysis():
    return analyze_events(study_events(KIDS))


def by_id(rows):
    return {r.student_id: r for r in rows}


# --------------------------------------------------------------------------- tables


def test_conditions_come_fixed_first(analysis):
    assert analysis.conditions == ("fixed", "pomdp")
    assert analysis.arms == ("fixed", "pomdp")


def test_student_table(analysis):
    rows = by_id(analysis.students)
    assert set(rows) == {k.student_id for k in KIDS}
    for kid in KIDS:
        row = rows[kid.student_id]
        done = attempts(kid)
        assert row.condition == kid.condition
        assert row.pretest == kid.pre and row.posttest == kid.post
        assert row.sessions == len(kid.sessions)
        assert row.attempts == len(done)
        assert row.attempts_right == sum(ok for ok, _ in done)
        assert row.attempt_accuracy == pytest.approx(sum(ok for ok, _ in done) / len(done))
        assert row.attempts_per_session == pytest.approx(len(done) / len(kid.sessions))
        assert row.mean_seconds == pytest.approx(np.mean([s for _, s in done]))
        assert row.sd_seconds == pytest.approx(np.std([s for _, s in done], ddof=1))
        assert row.help_actions == len(helps(kid))
    assert rows["F1"].nlg == pytest.approx((8 / 16 - 4 / 16) / (1 - 4 / 16))
    assert rows["F4"].nlg is None and rows["F4"].excluded is None


def test_perfect_pretest_is_excluded_from_the_whole_analysis(analysis):
    rows = by_id(analysis.students)
    assert rows["P4"].excluded == PERFECT_PRETEST and rows["P4"].nlg is None
    assert [s.student_id for s in analysis.students if s.excluded] == ["P4"]
    assert analysis.excluded_count() == 1
    assert "P4" not in {s.student_id for s in analysis.sample}
    assert "P4" not in {h.student_id for h in analysis.help_counts}
    pomdp_total = next(
        r for r in analysis.action_rates if r.condition == "pomdp" and r.action == ALL_ACTIONS
    )
    assert pomdp_total.students == 3
    assert pomdp_total.total == sum(len(helps(k)) for k in SAMPLE if k.condition == "pomdp")
    assert analysis.comparison("nlg", "student").result.n_b == 3
    assert any("1 student(s) with a perfect pretest" in note for note in analysis.notes)
    # still listed in the case table, as a student of the log
    assert sum(c.received for c in analysis.cases if c.student_id == "P4") == 1


def test_help_counts_per_student_per_session(analysis):
    counts = {(h.student_id, h.session_number, h.action): h.count for h in analysis.help_counts}
    assert (
        len(counts)
        == len(analysis.help_counts)
        == sum(len(k.sessions) for k in SAMPLE) * len(ACTIONS)
    )
    for kid in SAMPLE:
        for number in range(1, len(kid.sessions) + 1):
            given_ = Counter(a for a, _ in helps(kid, number))
            for action in ACTIONS:
                assert counts[(kid.student_id, number, action)] == given_[action]


def test_action_rates_are_means_over_students_of_per_session_rates(analysis):
    rates = {(r.condition, r.action): r for r in analysis.action_rates}
    for arm in ("fixed", "pomdp"):
        kids = [k for k in SAMPLE if k.condition == arm]
        for action in (*ACTIONS, ALL_ACTIONS):
            per_kid = [
                sum(1 for a, _ in helps(k) if action in (a, ALL_ACTIONS)) / len(k.sessions)
                for k in kids
            ]
            row = rates[(arm, action)]
            assert row.students == len(kids)
            assert row.mean == pytest.approx(np.mean(per_kid))
            assert row.sd == pytest.approx(np.std(per_kid, ddof=1))
            assert row.sem == pytest.approx(scipy.stats.sem(per_kid))
            assert row.total == sum(round(r * len(k.sessions)) for r, k in zip(per_kid, kids))


def test_score_summaries(analysis):
    summaries = {(s.condition, s.measure): s for s in analysis.score_summaries}
    for arm in ("fixed", "pomdp"):
        kids = [k for k in SAMPLE if k.condition == arm]
        for measure, values in (
            ("pretest", [k.pre for k in kids]),
            ("posttest", [k.post for k in kids if k.post is not None]),
            ("nlg", [nlg(k) for k in kids if k.post is not None]),
        ):
            row = summaries[(arm, measure)]
            assert row.n == len(values)
            assert row.mean == pytest.approx(np.mean(values))
            assert row.sd == pytest.approx(np.std(values, ddof=1))


# --------------------------------------------------------------------------- tests


def test_paired_tests_match_scipy(analysis):
    for arm in ("fixed", "pomdp"):
        kids = [k for k in SAMPLE if k.condition == arm and k.post is not None]
        result = analysis.comparison("test score", "paired", within=arm).result
        ref = scipy.stats.ttest_rel(
            [k.pre for k in kids], [k.post for k in kids]
        )  # scipy.stats.ttest_rel(pre, post)
        assert isinstance(result, TTestResult)
        assert result.statistic == pytest.approx(ref.statistic)
        assert result.p_value == pytest.approx(ref.pvalue)
        assert result.dof == len(kids) - 1


@pytest.mark.parametrize("equal_var", [True, False])
def test_nlg_between_arms_matches_scipy(analysis, equal_var):
    fixed = [nlg(k) for k in SAMPLE if k.condition == "fixed" and k.post is not None]
    pomdp = [nlg(k) for k in SAMPLE if k.condition == "pomdp"]
    result = analysis.comparison("nlg", "student" if equal_var else "welch").result
    ref = scipy.stats.ttest_ind(
        fixed, pomdp, equal_var=equal_var
    )  # scipy.stats.ttest_ind(fixed, pomdp, equal_var=...)
    assert isinstance(result, TTestResult)
    assert result.statistic == pytest.approx(ref.statistic)
    assert result.p_value == pytest.approx(ref.pvalue)
    assert result.dof == pytest.approx(ref.df)
    assert (result.n_a, result.n_b) == (3, 3)


def test_pretest_and_help_totals_between_arms_match_scipy(analysis):
    fixed = [k for k in SAMPLE if k.condition == "fixed"]
    pomdp = [k for k in SAMPLE if k.condition == "pomdp"]
    pre = analysis.comparison("pretest", "student").result
    ref = scipy.stats.ttest_ind(
        [k.pre for k in fixed], [k.pre for k in pomdp]
    )  # F4 counts: it has a pretest
    assert pre.statistic == pytest.approx(ref.statistic) and pre.n_a == 4
    totals = analysis.comparison("help actions", "student").result
    ref = scipy.stats.ttest_ind([len(helps(k)) for k in fixed], [len(helps(k)) for k in pomdp])
    assert totals.statistic == pytest.approx(ref.statistic)


def test_action_distribution_chi_square_matches_scipy(analysis):
    table = [
        [
            sum(a == action for k in SAMPLE if k.condition == arm for a, _ in helps(k))
            for action in ACTIONS
        ]
        for arm in ("fixed", "pomdp")
    ]
    ref = scipy.stats.chi2_contingency(
        table, correction=False
    )  # scipy.stats.chi2_contingency(table, correction=False)
    chi = analysis.action_distribution
    assert isinstance(chi, ChiSquareResult)
    assert chi.observed == tuple(tuple(row) for row in table)
    assert chi.statistic == pytest.approx(ref.statistic)
    assert chi.p_value == pytest.approx(ref.pvalue)
    assert chi.dof == ref.dof == 5
    assert chi.n_reported == len(SAMPLE) == 7  # N = students, as in the paper
    assert chi.apa().startswith("χ²(5, N = 7) = ")


def test_policy_agreement_and_the_alternative_chi_square(analysis):
    shares = {p.condition: p for p in analysis.policy_agreement}
    for arm in ("fixed", "pomdp"):
        decisions = [d for k in SAMPLE if k.condition == arm for d in helps(k)]
        differing = sum(a != alt for a, alt in decisions)
        assert (shares[arm].decisions, shares[arm].differing) == (len(decisions), differing)
        assert shares[arm].share_differing == pytest.approx(differing / len(decisions))
    assert shares["pomdp"].share_differing == pytest.approx(9 / 10)  # only P2's last hint agreed
    decisions = [d for k in SAMPLE if k.condition == "pomdp" for d in helps(k)]
    table = [
        [sum(a == x for a, _ in decisions) for x in ACTIONS],
        [sum(alt == x for _, alt in decisions) for x in ACTIONS],
    ]
    nonzero = [j for j in range(len(ACTIONS)) if table[0][j] + table[1][j]]
    reduced = [[row[j] for j in nonzero] for row in table]
    ref = scipy.stats.chi2_contingency(reduced, correction=False)
    alt = analysis.alternative_distribution
    assert isinstance(alt, ChiSquareResult)
    assert alt.statistic == pytest.approx(ref.statistic) and alt.dof == ref.dof
    assert alt.n_reported == 3
    assert alt.row_labels == ("received", "fixed policy")


def test_case_summaries_follow_each_help_to_the_next_attempt(analysis):
    cases = {(c.student_id, c.action): c for c in analysis.cases}
    # P1: tutorial -> right (60 s); worked example -> right; break (after a 3 s guess) -> right;
    # no-action -> wrong.
    assert (cases[("P1", "break")].received, cases[("P1", "break")].next_accuracy) == (1, 1.0)
    assert cases[("P1", "break")].mean_seconds_before == 3.0
    assert cases[("P1", "no-action")].next_accuracy == 0.0
    # P2's last hint ends the session with no attempt after it.
    hint = cases[("P2", "hint")]
    assert (hint.received, hint.next_attempts, hint.next_right, hint.next_accuracy) == (
        2,
        1,
        0,
        0.0,
    )
    # F2's last hint too; a kind never received has no accuracy.
    assert (cases[("F2", "hint")].received, cases[("F2", "hint")].next_attempts) == (1, 0)
    assert cases[("F2", "hint")].next_accuracy is None
    assert (
        cases[("F2", "break")].received == 0 and cases[("F2", "break")].mean_seconds_before is None
    )
    # what the other policy would have chosen
    assert cases[("P1", "think-aloud")].alternative == 4
    assert cases[("F3", "interactive-tutorial")].alternative == 2
    for kid in KIDS:
        rows = [c for c in analysis.cases if c.student_id == kid.student_id]
        assert [c.action for c in rows] == list(ACTIONS)
        assert sum(c.received for c in rows) == len(helps(kid))
        assert sum(c.alternative for c in rows) == len(helps(kid))


def test_case_next_attempt_accuracy_against_the_scripts(analysis):
    expected: dict[tuple[str, str], list[bool]] = {}
    for kid in KIDS:
        for steps in kid.sessions:
            waiting: list[str] = []
            for step in steps:
                if step[0] == "H":
                    waiting.append(step[1])
                else:
                    for action in waiting:
                        expected.setdefault((kid.student_id, action), []).append(step[0] == "R")
                    waiting = []
    for c in analysis.cases:
        after = expected.get((c.student_id, c.action), [])
        assert (c.next_attempts, c.next_right) == (len(after), sum(after))


def test_power_for_the_observed_nlg_effect(analysis):
    fixed = [nlg(k) for k in SAMPLE if k.condition == "fixed" and k.post is not None]
    pomdp = [nlg(k) for k in SAMPLE if k.condition == "pomdp"]
    pooled = math.sqrt((np.var(fixed, ddof=1) * 2 + np.var(pomdp, ddof=1) * 2) / 4)
    d = (np.mean(fixed) - np.mean(pomdp)) / pooled
    assert analysis.comparison("nlg", "student").result.cohen_d == pytest.approx(d)
    power = analysis.power
    assert isinstance(power, PowerResult)
    assert power.effect_size == pytest.approx(abs(d))
    assert power.n_per_arm == n_per_arm_for_power(d).n_per_arm
    assert (power.alpha, power.power) == (0.05, 0.8)


# --------------------------------------------------------------------------- edge cases


def test_an_arm_with_one_student_gives_reasons_not_nan():
    kids = [KIDS[0], KIDS[4], KIDS[5]]  # one fixed, two pomdp
    result = analyze_events(study_events(kids))
    nlg_test = result.comparison("nlg", "welch").result
    assert isinstance(nlg_test, NotComputed)
    assert (
        "fixed n = 1, pomdp n = 2" in nlg_test.reason
        and "at least 2 values. Got 1" in nlg_test.reason
    )
    paired = result.comparison("test score", "paired", within="fixed").result
    assert isinstance(paired, NotComputed) and "1 student(s) with both tests" in paired.reason
    assert (
        isinstance(result.power, NotComputed)
        and "nlg t-test was not computed" in result.power.reason
    )
    # the arm-level tables are still there
    assert isinstance(result.action_distribution, ChiSquareResult)
    assert {s.measure for s in result.score_summaries if s.condition == "fixed"} == {
        "pretest",
        "posttest",
        "nlg",
    }
    fixed_nlg = next(
        s for s in result.score_summaries if s.condition == "fixed" and s.measure == "nlg"
    )
    assert fixed_nlg.sd is None and fixed_nlg.n == 1


def test_a_constant_nlg_in_both_arms_is_reported_as_such():
    kids = [replace(k, pre_points=8, post_points=12) for k in SAMPLE if k.post_points is not None]
    result = analyze_events(study_events(kids))
    student = result.comparison("nlg", "student").result
    assert isinstance(student, NotComputed) and "both samples are constant" in student.reason
    paired = result.comparison("test score", "paired", within="pomdp").result
    assert isinstance(paired, NotComputed) and "every difference is the same" in paired.reason


def test_a_log_without_decisions_has_no_disagreement_share():
    result = analyze_events(study_events(KIDS, decisions=False))
    assert isinstance(result.alternative_distribution, NotComputed)
    assert "no decision events" in result.alternative_distribution.reason
    assert all(p.decisions == 0 and p.share_differing is None for p in result.policy_agreement)
    assert sum(s.help_actions for s in result.students) == sum(len(helps(k)) for k in KIDS)


def test_help_actions_fall_back_to_decisions():
    with_help = analyze_events(study_events(KIDS))
    from_decisions = analyze_events(study_events(KIDS, help_started=False))
    assert from_decisions.help_counts == with_help.help_counts
    assert from_decisions.cases == with_help.cases
    assert any("read from their decision events" in note for note in from_decisions.notes)
    assert not any("decision events" in note for note in with_help.notes)


def test_scores_from_points_when_the_score_is_missing():
    result = analyze_events(study_events(KIDS, with_score=False))
    assert by_id(result.students)["F1"].pretest == 4 / 16
    assert result.excluded_count() == 1


def test_one_condition_only():
    result = analyze_events(study_events([k for k in KIDS if k.condition == "pomdp"]))
    assert result.conditions == ("pomdp",) and result.arms is None
    assert isinstance(result.comparison("nlg", "student").result, NotComputed)
    assert isinstance(result.action_distribution, NotComputed)
    assert "at least 2 rows" in result.action_distribution.reason
    assert isinstance(result.comparison("test score", "paired", within="pomdp").result, TTestResult)
    assert any("exactly two conditions" in note for note in result.notes)


def test_bad_logs_are_refused_with_the_student_named():
    events = study_events(KIDS[:1])
    with pytest.raises(AnalysisError, match="event log is empty"):
        analyze_events([])
    mixed = [*events, replace(events[3], condition="pomdp")]
    with pytest.raises(AnalysisError, match="'F1' has events in more than one condition"):
        analyze_events(mixed)
    with pytest.raises(AnalysisError, match="'F1' has more than one pretest event"):
        analyze_events([*events, events[0]])
    help_index = next(i for i, e in enumerate(events) if e.type is EventType.HELP_STARTED)
    bad = list(events)
    bad[help_index] = replace(events[help_index], data={"action": "nap"})
    with pytest.raises(
        AnalysisError, match="help_started event of student 'F1' \\(session 1\\).*Got 'nap'"
    ):
        analyze_events(bad)
    attempt_index = next(i for i, e in enumerate(events) if e.type is EventType.ATTEMPT_WRONG)
    bad = list(events)
    bad[attempt_index] = replace(events[attempt_index], data={"seconds": "slow"})
    with pytest.raises(AnalysisError, match="number of seconds >= 0 in 'seconds'. Got 'slow'"):
        analyze_events(bad)
    bad = [replace(events[0], data={"score": 1.5}), *events[1:]]
    with pytest.raises(
        AnalysisError, match="pretest 'score' of student 'F1' must be in \\[0, 1\\]. Got 1.5"
    ):
        analyze_events(bad)


def _blocks(events: list[Event]) -> list[list[Event]]:
    out: dict[tuple[str, int], list[Event]] = {}
    for e in events:
        out.setdefault((e.student_id, e.session_number), []).append(e)
    return list(out.values())


@settings(max_examples=15, deadline=None)
@given(st.permutations(range(len(_blocks(study_events(KIDS))))))
def test_the_analysis_does_not_depend_on_how_sessions_are_interleaved(order):
    blocks = _blocks(study_events(KIDS))
    shuffled = [e for i in order for e in blocks[i]]
    result = analyze_events(shuffled)
    reference = analyze_events(study_events(KIDS))
    assert by_id(result.students) == by_id(reference.students)
    assert sorted(result.help_counts, key=repr) == sorted(reference.help_counts, key=repr)
    assert sorted(result.cases, key=repr) == sorted(reference.cases, key=repr)
    assert result.comparisons == reference.comparisons


def test_within_a_session_the_log_order_counts_not_the_clock():
    events = study_events(KIDS)
    clock_set_back = [replace(e, timestamp_ms=10**9 - e.timestamp_ms) for e in events]
    assert analyze_events(clock_set_back).cases == analyze_events(events).cases


step = st.one_of(
    st.tuples(st.sampled_from(["R", "W"]), st.integers(1, 90)),
    st.tuples(st.just("H"), st.sampled_from(ACTIONS), st.sampled_from(ACTIONS)),
)
random_kid = st.builds(
    lambda i, arm, pre, gain, sessions: Kid(
        f"{arm}{i}", arm, pre, min(16, pre + gain), tuple(map(tuple, sessions))
    ),
    st.integers(0, 10**6),
    st.sampled_from(["fixed", "pomdp"]),
    st.integers(0, 16),
    st.integers(0, 8),
    st.lists(st.lists(step, max_size=8), min_size=1, max_size=3),
)


@settings(max_examples=30, deadline=None)
@given(st.lists(random_kid, min_size=1, max_size=8, unique_by=lambda k: k.student_id))
def test_random_studies_count_every_help_once(kids):
    result = analyze_events(study_events(kids))
    sample = [k for k in kids if k.pre_points != 16]
    assert result.excluded_count() == len(kids) - len(sample)
    assert sum(h.count for h in result.help_counts) == sum(len(helps(k)) for k in sample)
    for rate in result.action_rates:
        if rate.action != ALL_ACTIONS:
            assert rate.total == sum(
                a == rate.action
                for k in sample
                if k.condition == rate.condition
                for a, _ in helps(k)
            )
    for agreement in result.policy_agreement:
        decisions = [d for k in sample if k.condition == agreement.condition for d in helps(k)]
        assert agreement.differing == sum(a != alt for a, alt in decisions)
    for kid in kids:
        row = by_id(result.students)[kid.student_id]
        assert row.nlg == (None if kid.pre_points == 16 else pytest.approx(nlg(kid)))


# --------------------------------------------------------------------------- reading logs


def test_load_events_from_files_and_directories(tmp_path: Path):
    events = study_events(KIDS)
    with (tmp_path / "study.csv").open("w", newline="") as f:
        write_csv(events, f)
    with (tmp_path / "study.jsonl").open("w") as f:
        write_jsonl(events, f)
    assert load_events(tmp_path / "study.csv") == events
    assert load_events(str(tmp_path / "study.jsonl")) == events
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "events.csv").write_text((tmp_path / "study.csv").read_text())
    assert load_events(folder) == events
    write_parquet(events, tmp_path / "study.parquet")
    assert load_events(tmp_path / "study.parquet") == events
    (folder / "events.parquet").write_bytes((tmp_path / "study.parquet").read_bytes())
    assert load_log(folder).equals(events_to_table(events))  # the Parquet log is preferred
    with pytest.raises(
        AnalysisError, match="holds none of events.parquet, events.jsonl, events.csv"
    ):
        load_events(_empty_dir(tmp_path))
    with pytest.raises(AnalysisError, match="does not exist"):
        load_events(tmp_path / "missing.jsonl")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(
        AnalysisError, match="must be a .parquet, .csv or .jsonl file, a directory, a SQLite file"
    ):
        load_events(tmp_path / "notes.txt")


def _empty_dir(root: Path) -> Path:
    path = root / "empty"
    path.mkdir()
    return path


def test_load_events_from_a_sqlite_database(tmp_path: Path):
    from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
    from atpomdp.tutoring.store import StudentRecord

    events = study_events(KIDS[:2] + KIDS[4:6])
    path = tmp_path / "study.db"
    engine = make_engine(default_sqlite_url(path))
    upgrade(engine)
    store = SqlStore(engine)
    for kid in KIDS[:2] + KIDS[4:6]:
        store.add_student(StudentRecord(kid.student_id, condition=kid.condition))
        store.commit(kid.student_id, {}, [e for e in events if e.student_id == kid.student_id])
    engine.dispose()
    from_file = load_events(path)
    from_url = load_events(default_sqlite_url(path))
    assert from_file == from_url
    assert Counter(e.type for e in from_file) == Counter(e.type for e in events)
    assert analyze_events(from_file).students == analyze_events(events).students


def test_load_events_from_a_database_without_the_schema(tmp_path: Path):
    path = tmp_path / "blank.sqlite"
    path.write_bytes(b"")
    with pytest.raises(AnalysisError, match="Could not read events from the database"):
        load_events(path)


# --------------------------------------------------------------------------- a real engine's log


def _finish_help(session) -> None:
    view = session.view()["help"]["view"]
    reply = session.submit_help_input(str(view["legal_moves"][0]) if "legal_moves" in view else "0")
    assert reply.kind in ("help", "invalid")


def test_the_engine_log_is_read_as_the_engine_meant_it(paper_params, paper_model, paper_policy):
    from atpomdp.tutoring.session import ManualClock, SessionSettings, TutorEngine
    from atpomdp.tutoring.store import InMemoryStore, StudentRecord

    store = InMemoryStore()
    clock = ManualClock(0)
    engine = TutorEngine(
        params=paper_params,
        model=paper_model,
        policy=LookaheadPolicy(paper_model, paper_policy),
        store=store,
        settings=SessionSettings(session_minutes=4.0),
        clock=clock,
    )
    pattern = [False, False, True, False, True, False, False, False, True, True]
    given_actions: dict[str, list[tuple[str, str]]] = {}
    outcomes: dict[str, list[bool]] = {}
    tests: list[Event] = []
    for sid, condition, level in (
        ("f1", "fixed", 1),
        ("f2", "fixed", 0),
        ("p1", "pomdp", 1),
        ("p2", "pomdp", 0),
    ):
        store.add_student(StudentRecord(sid, condition=condition, pretest_level=level))
        tests.append(
            Event(sid, condition, 0, 0, EventType.PRETEST, None, score_data(4 + 2 * level))
        )
        for _ in range(2):
            session = engine.open_session(sid)
            turn = 0
            while session.phase != "ended":
                while session.phase == "help":
                    _finish_help(session)
                right = pattern[turn % len(pattern)]
                seconds = 20.0 + turn
                clock.advance(seconds)
                reply = session.submit_answer(
                    session.problem.answer_text if right else "1", seconds
                )
                outcomes.setdefault(sid, []).append(right)
                if reply.decision is not None:
                    given_actions.setdefault(sid, []).append(
                        (reply.decision.action.label, reply.decision.alternative_action.label)
                    )
                turn += 1
                if session.phase == "answer":
                    session.end_if_time_up()
        tests.append(
            Event(sid, condition, 3, clock.ms, EventType.POSTTEST, None, score_data(9 + level))
        )

    result = analyze_events(store.events() + tests)
    students = by_id(result.students)
    for sid, made in outcomes.items():
        row = students[sid]
        assert row.sessions == 2
        assert row.attempts == len(made) and row.attempts_right == sum(made)
        assert row.help_actions == len(given_actions[sid])
        assert row.pretest == (4 + 2 * int(sid[1] == "1")) / 16
    for agreement in result.policy_agreement:
        decisions = [
            d for sid, ds in given_actions.items() if sid[0] == agreement.condition[0] for d in ds
        ]
        assert agreement.decisions == len(decisions)
        assert agreement.differing == sum(a != alt for a, alt in decisions)
    fixed_received = Counter(a for sid in ("f1", "f2") for a, _ in given_actions[sid])
    assert fixed_received["no-action"] == 0  # the fixed progression never gives no-action
    assert isinstance(result.comparison("nlg", "student").result, TTestResult)
    json.dumps([c.__dict__ for c in result.cases])  # plain values throughout


def test_a_parquet_log_is_analysed_row_group_by_row_group_from_its_columns(tmp_path: Path):
    from atpomdp.study.analysis import analyze_log, log_pieces
    from atpomdp.tutoring.event_table import ParquetEventWriter

    events = study_events(KIDS)
    with ParquetEventWriter(tmp_path / "events.parquet") as writer:
        for kid in KIDS:  # one row group per student, as a large study writes a block each
            writer.write(events_to_table(e for e in events if e.student_id == kid.student_id))
    pieces = list(log_pieces(tmp_path))
    assert len(pieces) == len(KIDS)
    assert (
        "seconds" in pieces[0].column("other_info").type.names
        and "belief" not in pieces[0].column("other_info").type.names
    )
    assert analyze_log(tmp_path) == analyze_events(events)

"""The study's policies: a fit of the study's logged events, a policy solved from it, both in
the background; the switch between sessions (a session in progress keeps its policy), the
switch log, and the study keeping its policy across a restart; on SQLite and PostgreSQL."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from atpomdp.domain import load_params
from atpomdp.fitting.simulate import simulate_model_children
from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.service.policies import PolicyRuleError, PolicyService, comparison
from atpomdp.service.study import StudyService
from atpomdp.storage import SqlStore
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.session import ManualClock, TutorEngine
from atpomdp.tutoring.store import StudentRecord

START_MS = 1_750_000_000_000
#: Seconds each background solve may take (a short solve still makes a valid policy).
SOLVE_SECONDS = 2.0
#: How long a test waits for a background job before failing.
JOB_TIMEOUT = 240.0


def tutor(
    store: SqlStore, paper_model, paper_policy
) -> tuple[TutorEngine, StudyService, PolicyService]:
    """A tutor as the web app builds one: engine, study service and policy service."""
    clock = ManualClock(START_MS)
    engine = TutorEngine(
        params=load_params("paper"),
        model=paper_model,
        policy=LookaheadPolicy(paper_model, paper_policy),
        store=store,
        clock=clock,
    )
    study = StudyService(store, clock)
    policies = PolicyService(
        store,
        engine,
        params=load_params("paper"),
        policy=paper_policy,
        label="paper",
        study_events=study.study_events,
        solver_time_limit=SOLVE_SECONDS,
    )
    return engine, study, policies


def log_children(store: SqlStore, n: int) -> None:
    """``n`` children's logs (drawn from the variant preset) stored as the study's data."""
    events = simulate_model_children(load_params("variant"), n, np.random.default_rng(4))
    for student_id in sorted({e.student_id for e in events}):
        own = [replace(e, condition="pomdp") for e in events if e.student_id == student_id]
        store.add_student(StudentRecord(student_id, "pomdp"), events=own)


def finished(policies: PolicyService):
    job = policies.wait(JOB_TIMEOUT)
    assert job is not None and not job.running, job
    assert job.error is None, job.error
    return job


def test_fit_solve_and_switch_between_sessions(sql_store, paper_model, paper_policy) -> None:
    engine, study, policies = tutor(sql_store, paper_model, paper_policy)
    started = policies.current_policy_id
    assert engine.current_policy.policy_id == started
    with pytest.raises(PolicyRuleError, match="no data"):
        policies.start_fit("ada")

    log_children(sql_store, 40)
    child = study.create_student(group="easy", condition="pomdp")
    first = engine.open_session(child.student_id)  # session 1 starts on the policy started with
    assert first.runs_on.policy_id == started
    assert sql_store.sessions(child.student_id)[0].policy_id == started

    job = policies.start_fit("ada")
    assert job.running and job.kind == "fit"
    with pytest.raises(PolicyRuleError, match="already running"):
        policies.start_fit("bea")
    assert "fit 1" == finished(policies).result
    state = policies.state()
    assert state.fit is not None and state.fit.requested_by == "ada"
    assert state.fit.start_policy_id == started
    assert state.fit.report["children"] == 41
    paper = load_params("paper")
    rows = {row.name: row for row in state.comparison}
    assert len(rows) == len(state.fit.report["estimates"])
    assert rows["prob_correct_answer[0]"].solved == pytest.approx(paper.prob_correct_answer[0])
    fitted = load_params("paper").model_validate_json(state.fit.params)
    assert rows["prob_correct_answer[0]"].fitted == pytest.approx(fitted.prob_correct_answer[0])
    assert fitted.prob_correct_answer != paper.prob_correct_answer
    assert fitted.action_rewards == paper.action_rewards  # the planner's, kept
    assert state.fit_policy is None

    policies.start_solve("ada", state.fit.id)
    result = finished(policies).result
    state = policies.state()
    assert state.fit_policy is not None and result == f"policy {state.fit_policy.id}"
    new = state.fit_policy.id
    assert new != started and state.current.id == started  # solved, not yet used

    switch = policies.switch("bea", new)
    assert (switch.researcher, switch.from_policy_id, switch.to_policy_id) == ("bea", started, new)
    assert policies.current_policy_id == new
    with pytest.raises(PolicyRuleError, match="already runs"):
        policies.switch("bea", new)

    # The session in progress goes on with the policy it started with, after the switch.
    resumed = engine.open_session(child.student_id)
    assert resumed.session_number == 1 and resumed.runs_on.policy_id == started
    assert resumed.runs_on.model is paper_model
    resumed.end("stopped by researcher")
    # The next session starts on the new policy, and says so in the log and the sessions table.
    second = engine.open_session(child.student_id)
    assert second.session_number == 2 and second.runs_on.policy_id == new
    assert [s.policy_id for s in sql_store.sessions(child.student_id)] == [started, new]
    starts = [
        e.data.get("policy")
        for e in sql_store.events(child.student_id)
        if e.type is EventType.SESSION_START
    ]
    assert starts == [started, new]

    # The log is durable: a restarted tutor (started with the paper policy again) keeps the
    # study's policy and the log.
    engine_again, _, policies_again = tutor(sql_store, paper_model, paper_policy)
    assert engine_again.current_policy.policy_id == new
    log = policies_again.state().switches
    assert [(s.researcher, s.from_policy_id, s.to_policy_id) for s in log] == [
        ("bea", started, new)
    ]


def test_a_session_in_progress_across_a_restart_keeps_its_policy(
    sql_store, paper_model, paper_policy
) -> None:
    engine, study, policies = tutor(sql_store, paper_model, paper_policy)
    started = policies.current_policy_id
    child = study.create_student(group="easy", condition="pomdp")
    engine.open_session(child.student_id)
    # Another policy of the same model (its vectors scaled: a different policy, another id).
    other = paper_policy.__class__(
        alphas=paper_policy.alphas * 0.5,
        alpha_actions=paper_policy.alpha_actions,
        actions=paper_policy.actions,
        states=paper_policy.states,
    )
    from atpomdp.domain.solved import policy_digest

    other_id = policy_digest(paper_model, other)
    sql_store.add_policy(
        policy_id=other_id,
        label="other",
        params=load_params("paper").to_json(),
        policy=other.to_dict(),
    )
    policies.switch("ada", other_id)
    # Restart: the new engine starts on the switched-to policy and is given the one the open
    # session runs on, which the session then finishes on.
    engine_again, _, _ = tutor(sql_store, paper_model, paper_policy)
    assert engine_again.current_policy.policy_id == other_id
    resumed = engine_again.open_session(child.student_id)
    assert resumed.session_number == 1 and resumed.runs_on.policy_id == started
    resumed.end("stopped by researcher")
    assert engine_again.open_session(child.student_id).runs_on.policy_id == other_id


def test_an_unknown_policy_or_fit_is_refused(sql_store, paper_model, paper_policy) -> None:
    _, _, policies = tutor(sql_store, paper_model, paper_policy)
    with pytest.raises(PolicyRuleError, match="no policy"):
        policies.switch("ada", "0123456789ab")
    with pytest.raises(PolicyRuleError, match="no fit 7"):
        policies.start_solve("ada", 7)
    assert policies.state().switches == []


def test_the_table_marks_an_entry_changed_when_its_interval_leaves_out_the_solved_value() -> None:
    def entry(name, start, fitted, low, high):
        field = name.split("[")[0]
        return {
            "name": name,
            "field": field,
            "start": start,
            "fitted": fitted,
            "low": low,
            "high": high,
        }

    rows = comparison(
        {
            "estimates": [
                entry("prob_correct_answer[0]", 0.3, 0.5, 0.45, 0.55),  # interval leaves out 0.3
                entry("prob_correct_answer[1]", 0.5, 0.52, 0.4, 0.6),  # covers it
                entry("action_prob_knowledge_gain_mult[1]", 2.0, 6.0, None, None),  # log 3: moved
                entry("action_prob_knowledge_gain_mult[2]", 2.0, 2.1, None, None),  # barely moved
                entry("prob_knowledge_gain[0]", 0.001, 1e-6, 1e-40, 0.9),  # uninformative
            ]
        }
    )
    assert [row.changed for row in rows] == [True, False, True, False, False]
    assert [row.informative for row in rows] == [True, True, False, False, False]
    assert rows[2].moved == pytest.approx(np.log(3.0))


def test_a_fit_that_fails_says_why_and_keeps_nothing(sql_store, paper_model, paper_policy) -> None:
    _, _, policies = tutor(sql_store, paper_model, paper_policy)
    # A child with an attempt but neither a pretest nor a session start: no level to start from.
    attempt = Event("X1", "pomdp", 1, START_MS, EventType.ATTEMPT_RIGHT, "p1", {"seconds": 12.0})
    sql_store.add_student(StudentRecord("X1", "pomdp"), events=[attempt])
    policies.start_fit("ada")
    job = policies.wait(JOB_TIMEOUT)
    assert job is not None and not job.running
    assert job.error is not None and "pretest" in job.error and "X1" in job.error
    assert policies.state().fit is None
    policies.start_fit("ada")  # a failed job does not block the next one
    policies.wait(JOB_TIMEOUT)

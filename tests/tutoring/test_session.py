"""The session engine end to end: flow, speed, policies, time limit, persistence and resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from atpomdp.domain.model import A0W, A1, A2
from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import EventType
from atpomdp.tutoring.rules import FIXED_PROGRESSION
from atpomdp.tutoring.session import ManualClock, SessionSettings, TutorEngine, WrongPhaseError
from atpomdp.tutoring.store import InMemoryStore, StudentRecord


class ForcedPolicy:
    """A policy (the toolkit's ``Policy``) that lets a test dictate the help: the paper's
    lookahead policy, except that the next forced action gets the highest action value on a
    second or third attempt (the engine itself is untouched)."""

    def __init__(self, model, value_function, actions: list[HelpAction]) -> None:
        self.inner = LookaheadPolicy(model, value_function)
        self.actions = list(actions)

    def action(self, belief) -> int:
        return int(np.argmax(self.action_values(belief)))

    def value(self, belief) -> float:
        return self.inner.value(belief)

    def action_values(self, belief):
        values = self.inner.action_values(belief)
        if self.actions and np.flatnonzero(belief.reshape(-1, 4).sum(0))[0] >= 2:
            values = values.copy()
            values[int(self.actions.pop(0))] = values.max() + 1.0
        return values


def make_engine_for(paper_params, paper_model, policy, store, minutes: float = 15.0, clock=None):
    if isinstance(policy, AlphaVectorPolicy):
        policy = LookaheadPolicy(paper_model, policy)
    return TutorEngine(
        params=paper_params,
        model=paper_model,
        policy=policy,
        store=store,
        settings=SessionSettings(session_minutes=minutes),
        clock=clock or ManualClock(1_000_000),
    )


@pytest.fixture()
def engine(paper_params, paper_model, paper_policy):
    store = InMemoryStore()
    store.add_student(StudentRecord("kid", condition="pomdp", pretest_level=2))
    return make_engine_for(paper_params, paper_model, paper_policy, store)


def wrong_answer(session) -> str:
    return str(session.problem.quotient + 1)


def test_right_answer_moves_on_and_wrong_gets_help(engine) -> None:
    s = engine.open_session("kid")
    assert (s.phase, s.attempt, s.session_number) == ("answer", 1, 1)
    first = s.problem
    reply = s.submit_answer(first.answer_text, 30)
    assert reply.kind == "right" and reply.correct and reply.decision is None
    assert s.problem != first and s.attempt == 1
    reply = s.submit_answer(wrong_answer(s), 30)
    assert reply.kind == "wrong" and s.attempt == 2
    assert reply.decision is not None
    assert reply.view["help"]["action"] == reply.decision.action.label
    assert s.view()["help"]["action"] == reply.decision.action.label


def test_three_wrong_attempts_move_on_and_belief_updates_every_attempt(engine) -> None:
    s = engine.open_session("kid")
    problem = s.problem
    beliefs = []
    for attempt in (1, 2, 3):
        assert s.problem == problem and s.attempt == attempt
        while s.phase == "help":
            s.end_if_time_up()
            _finish_help(s)
        s.submit_answer(wrong_answer(s), 40)
        beliefs.append(s.belief)
    assert s.problem != problem and s.attempt == 1
    events = engine.store.events("kid")
    observations = [e for e in events if e.type is EventType.OBSERVATION]
    attempts = [e for e in events if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)]
    assert len(observations) == len(attempts) == 3
    decisions = [e for e in events if e.type is EventType.DECISION]
    assert [d.data["attempt"] for d in decisions] == [2, 3]  # help only before attempts 2 and 3
    # after the third wrong attempt the belief is on A0w
    assert np.flatnonzero(beliefs[-1].reshape(-1, 4).sum(0)).tolist() == [A0W]
    np.testing.assert_allclose(beliefs[-1].sum(), 1.0)


def _finish_help(s) -> None:
    view = s.view()["help"]
    if view["action"] == "break":
        s.submit_help_input(str(view["view"]["legal_moves"][0]))
    else:  # tutorial: type each box's expected value
        layout = view["view"]["layout"]
        example = view["view"]["example"]
        from atpomdp.tutoring.content.division import long_division_layout

        boxes = {
            b.box_id: b.value
            for b in long_division_layout(example["dividend"], example["divisor"]).boxes
        }
        s.submit_help_input(str(boxes[view["view"]["current_box"]]))
        assert layout is not None


def test_invalid_answer_is_not_an_attempt(engine) -> None:
    s = engine.open_session("kid")
    reply = s.submit_answer("sixteen", 10)
    assert reply.kind == "invalid" and "number" in reply.utterances[0].text.lower()
    assert s.attempt == 1
    types = [e.type for e in engine.store.events("kid")]
    assert EventType.INVALID_INPUT in types and EventType.ATTEMPT_WRONG not in types


def test_first_ten_attempts_are_medium_then_z_score(engine) -> None:
    s = engine.open_session("kid")
    for _ in range(10):
        s.submit_answer(s.problem.answer_text, 30 + _)
    reply = s.submit_answer(s.problem.answer_text, 500)  # far slower than the child's own times
    assert reply.observation == "R-slow"
    speeds = [
        e.data["speed"] for e in engine.store.events("kid") if e.type is EventType.ATTEMPT_RIGHT
    ]
    assert speeds[:10] == ["med"] * 10


def test_each_help_action_runs(paper_params, paper_model, paper_policy) -> None:
    forced = [
        HelpAction.THINK_ALOUD,
        HelpAction.HINT,
        HelpAction.WORKED_EXAMPLE,
        HelpAction.INTERACTIVE_TUTORIAL,
        HelpAction.BREAK,
        HelpAction.NO_ACTION,
    ]
    store = InMemoryStore()
    store.add_student(StudentRecord("kid", condition="pomdp", pretest_level=0))
    eng = make_engine_for(
        paper_params, paper_model, ForcedPolicy(paper_model, paper_policy, forced), store
    )
    s = eng.open_session("kid")
    seen = []
    while len(seen) < len(forced):
        problem_before = s.problem
        reply = s.submit_answer(wrong_answer(s), 30)
        if reply.decision is not None:
            seen.append(reply.decision.action)
            if reply.decision.action is HelpAction.BREAK:
                assert s.phase == "help"
                while s.phase == "help":
                    _finish_help(s)
                assert s.problem == problem_before  # back to the same problem after the break
            while s.phase == "help":
                _finish_help(s)
    assert seen == forced
    summary = Counter(e.type for e in store.events("kid"))
    assert summary[EventType.BREAK_RESULT] == 1
    assert summary[EventType.HELP_STARTED] == len(forced)


def test_decisions_record_the_other_condition(paper_params, paper_model, paper_policy) -> None:
    store = InMemoryStore()
    store.add_student(StudentRecord("f", condition="fixed", pretest_level=1))
    eng = make_engine_for(paper_params, paper_model, paper_policy, store)
    s = eng.open_session("f")
    actions = []
    for _ in range(6):
        reply = s.submit_answer(wrong_answer(s), 30)
        while s.phase == "help":
            _finish_help(s)
        if reply.decision:
            actions.append(reply.decision)
    # the fixed arm follows the progression (no break before halfway) ...
    assert [d.action for d in actions] == list(FIXED_PROGRESSION)
    # ... and records what the POMDP would have done, with the belief and values behind it
    for d in actions:
        assert len(d.belief) == 32 and len(d.action_values) == 6
        assert d.alternative_action == HelpAction(int(np.argmax(d.action_values)))


def test_time_limit_ends_session_and_next_session_carries_belief(
    paper_params, paper_model, paper_policy
) -> None:
    store = InMemoryStore()
    store.add_student(StudentRecord("t", pretest_level=1))
    clock = ManualClock(0)
    eng = make_engine_for(paper_params, paper_model, paper_policy, store, minutes=1.0, clock=clock)
    s = eng.open_session("t")
    clock.advance(30)
    s.submit_answer(s.problem.answer_text, 30)
    clock.advance(40)
    reply = s.submit_answer(wrong_answer(s), 40)  # past the minute, mid-problem
    assert reply.kind == "ended" and s.phase == "ended"
    saved = s.belief
    assert np.flatnonzero(saved.reshape(-1, 4).sum(0)).tolist() == [A1]
    types = [e.type for e in store.events("t")]
    assert types[-1] is EventType.SESSION_END
    s2 = eng.open_session("t")
    assert s2.session_number == 2 and s2.attempt == 1
    b = s2.belief.reshape(-1, 4)
    np.testing.assert_allclose(b[:, A0W], saved.reshape(-1, 4)[:, A1])
    assert np.all(b[:, [A1, A2]] == 0)
    assert s2.speed.times == s.speed.times  # attempt times persist across sessions


def test_reopening_resumes_bit_for_bit(engine) -> None:
    s = engine.open_session("kid")
    for _ in range(4):
        s.submit_answer(wrong_answer(s), 25)
        while s.phase == "help":
            _finish_help(s)
    again = engine.open_session("kid")
    assert again.to_state() == s.to_state()
    assert np.array_equal(again.belief, s.belief)


def test_wrong_phase_input_is_refused_and_changes_nothing(
    paper_params, paper_model, paper_policy
) -> None:
    store = InMemoryStore()
    store.add_student(StudentRecord("k"))
    eng = make_engine_for(
        paper_params,
        paper_model,
        ForcedPolicy(paper_model, paper_policy, [HelpAction.BREAK]),
        store,
    )
    s = eng.open_session("k")
    s.submit_answer(wrong_answer(s), 20)
    assert s.phase == "help"
    before = s.to_state()
    with pytest.raises(WrongPhaseError):
        s.submit_answer("3", 5)
    assert s.to_state() == before
    assert eng.open_session("k").to_state() == before


CHILD = textwrap.dedent(
    """
    import json, sys
    from atpomdp.domain import build_model, load_params
    from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy
    from atpomdp.storage import SqlStore, make_engine, upgrade
    from atpomdp.tutoring.session import ManualClock, TutorEngine
    from atpomdp.tutoring.store import StudentRecord

    url, policy_path, answers = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    params = load_params("paper"); model = build_model(params)
    sql = make_engine(url); upgrade(sql); store = SqlStore(sql)
    store.add_student(StudentRecord("crash", pretest_level=1))
    clock = ManualClock(5_000)
    policy = LookaheadPolicy(model, AlphaVectorPolicy.load(policy_path))
    engine = TutorEngine(params=params, model=model, policy=policy, store=store, clock=clock)
    session = engine.open_session("crash")
    for i, (text, seconds) in enumerate(answers):
        clock.advance(seconds)
        while session.phase == "help":
            view = session.view()["help"]["view"]
            session.submit_help_input(str(view["legal_moves"][0]) if "legal_moves" in view else "0")
        session.submit_answer(text, seconds)
        print(json.dumps({"done": i + 1, "clock": clock.ms}), flush=True)
    print("WAITING", flush=True)
    sys.stdin.read()  # block until killed
    """
)


def test_crash_between_attempts_loses_nothing(
    tmp_path: Path, paper_params, paper_model, paper_policy
) -> None:
    """Kill the tutor process between two attempts; reopening gives exactly the state it had."""
    policy_path = tmp_path / "policy.json"
    paper_policy.save(policy_path)
    url = default_sqlite_url(tmp_path / "crash.db")
    answers = [["1", 20.0], ["2", 31.5], ["7", 12.25], ["9 R 1", 44.0]]
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, url, str(policy_path), json.dumps(answers)],
        stdout=subprocess.PIPE,
        stdin=subprocess.PIPE,
        text=True,
    )
    lines = []
    for line in proc.stdout:
        lines.append(line.strip())
        if line.strip() == "WAITING":
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    last = json.loads(lines[-2])
    assert last["done"] == len(answers)

    # the same inputs in memory, uninterrupted, give the reference state
    reference_store = InMemoryStore()
    reference_store.add_student(StudentRecord("crash", pretest_level=1))
    clock = ManualClock(5_000)
    reference = make_engine_for(
        paper_params, paper_model, paper_policy, reference_store, clock=clock
    )
    ref = reference.open_session("crash")
    for text, seconds in answers:
        clock.advance(seconds)
        while ref.phase == "help":
            view = ref.view()["help"]["view"]
            ref.submit_help_input(str(view["legal_moves"][0]) if "legal_moves" in view else "0")
        ref.submit_answer(text, seconds)

    sql = make_engine(url)
    upgrade(sql)
    store = SqlStore(sql)
    recovered = make_engine_for(
        paper_params, paper_model, paper_policy, store, clock=ManualClock(last["clock"])
    )
    again = recovered.open_session("crash")
    assert again.to_state() == ref.to_state()
    assert np.array_equal(again.belief, ref.belief)
    ours = [(e.type, e.problem_id, e.data) for e in store.events("crash")]
    theirs = [(e.type, e.problem_id, e.data) for e in reference_store.events("crash")]
    assert ours == theirs


def test_time_up_after_a_finished_problem_skips_nothing(
    paper_params, paper_model, paper_policy
) -> None:
    store = InMemoryStore()
    store.add_student(StudentRecord("t2", pretest_level=1))
    clock = ManualClock(0)
    eng = make_engine_for(
        paper_params,
        paper_model,
        ForcedPolicy(paper_model, paper_policy, [HelpAction.HINT]),
        store,
        minutes=1.0,
        clock=clock,
    )
    s = eng.open_session("t2")
    first = s.problem
    clock.advance(20)
    s.submit_answer(wrong_answer(s), 20)
    clock.advance(50)  # past the minute, then the second attempt is right
    reply = s.submit_answer(first.answer_text, 50)
    assert reply.kind == "ended"
    end = store.events("t2")[-1]
    assert end.type is EventType.SESSION_END and end.data["mid_problem"] is False
    s2 = eng.open_session("t2")
    assert s2.problem == eng.bank.problem_for("easy", 1)  # the next problem, none skipped


# --- what the robot says, and the end of the time ----------------------------------------------


def _texts(reply_or_utterances) -> list[str]:
    utterances = getattr(reply_or_utterances, "utterances", reply_or_utterances)
    return [u.text for u in utterances]


def _forced_engine(paper_params, paper_model, paper_policy, actions, minutes=15.0):
    store = InMemoryStore()
    store.add_student(StudentRecord("kid", condition="pomdp", pretest_level=2))
    clock = ManualClock(1_000_000)
    return make_engine_for(
        paper_params,
        paper_model,
        ForcedPolicy(paper_model, paper_policy, actions),
        store,
        minutes,
        clock,
    ), clock


def test_the_first_problem_is_not_the_next_one_and_help_goes_back_to_the_same_problem(
    paper_params, paper_model, paper_policy
) -> None:
    from atpomdp.tutoring import script

    eng, _ = _forced_engine(paper_params, paper_model, paper_policy, [HelpAction.BREAK])
    s = eng.open_session("kid")
    opening = _texts(s.opening())
    assert opening[2] in script.FIRST_QUESTION_LINES or s.problem.word_text
    assert not any(line in script.QUESTION_LINES for line in opening)
    problem = s.problem
    s.submit_answer(wrong_answer(s), 30)
    assert s.view()["help"]["action"] == "break"
    said: list[str] = []
    while s.phase == "help":
        said = _texts(s.submit_help_input(str(s.view()["help"]["view"]["legal_moves"][0])))
    assert s.problem == problem
    back = next(i for i, line in enumerate(said) if line in script.BACK_FROM_BREAK_LINES)
    assert said[back + 1] == script.SAME_QUESTION_LINE or problem.word_text
    assert not any(line in script.QUESTION_LINES for line in said)


def test_after_the_last_wrong_try_the_answer_is_shown_and_told_before_the_next_problem(
    engine,
) -> None:
    s = engine.open_session("kid")
    problem = s.problem
    for _ in range(3):
        while s.phase == "help":
            _finish_help(s)
        reply = s.submit_answer(wrong_answer(s), 30)
    said = _texts(reply)
    answer = f"The answer is {problem.quotient}" + (
        f" remainder {problem.remainder}." if problem.remainder else "."
    )
    assert answer in said
    assert said.index(answer) < said.index("Let's move on to the next one.")
    assert reply.solution is not None and reply.solution["dividend"] == problem.dividend
    assert all(box["value"] is not None for box in reply.solution["layout"]["boxes"])
    assert s.problem != problem


def test_close_but_not_quite_only_for_a_close_answer(engine) -> None:
    s = engine.open_session("kid")
    problem = s.problem
    far = str(problem.quotient * 10 + 7) + " R " + str(problem.remainder)
    assert not any("lose" in line for line in _texts(s.submit_answer(far, 30)))
    while s.phase == "help":
        _finish_help(s)
    close = f"{problem.quotient} R {problem.remainder + 1}"
    assert any(
        "Close, but not quite" in line or "So close" in line
        for line in _texts(s.submit_answer(close, 30))
    )


def test_time_up_during_a_game_ends_after_the_game_with_its_last_board_and_line(
    paper_params, paper_model, paper_policy
) -> None:
    from atpomdp.tutoring.help.tictactoe import RESULT_LINES

    eng, clock = _forced_engine(
        paper_params, paper_model, paper_policy, [HelpAction.BREAK], minutes=1.0
    )
    s = eng.open_session("kid")
    first = s.submit_answer(wrong_answer(s), 30)
    assert s.view()["help"]["action"] == "break", (first.kind, _texts(first))
    clock.advance(61)  # the time runs out during the game
    assert s.end_if_time_up() is None  # the game goes on
    while True:
        reply = s.submit_help_input(str(s.view()["help"]["view"]["legal_moves"][0]))
        if reply.kind == "ended":
            break
        clock.advance(2)
    said = _texts(reply)
    results = {u.text for lines in RESULT_LINES.values() for u in lines}
    last_result = max(i for i, line in enumerate(said) if line in results)
    assert reply.feedback is not None and reply.feedback.data["result"] is not None
    assert (
        "Goodbye" in " ".join(said[last_result + 1 :])
        or "Bye" in " ".join(said[last_result + 1 :])
        or "See you" in " ".join(said[last_result + 1 :])
    )
    assert not any("problem" in line for line in said[last_result + 1 :])


def test_a_session_left_alone_ends_at_its_time_limit_recorded_then(
    paper_params, paper_model, paper_policy
) -> None:
    eng, clock = _forced_engine(
        paper_params, paper_model, paper_policy, [HelpAction.INTERACTIVE_TUTORIAL], minutes=2.0
    )
    s = eng.open_session("kid")
    started = s.active["started_ms"]
    s.submit_answer(wrong_answer(s), 30)
    assert s.phase == "help"
    clock.advance(3600)  # the tablet was closed an hour ago, mid-tutorial
    reopened = eng.open_session("kid")
    reply = reopened.end_if_time_up(abandoned=True)
    assert reply is not None and reply.kind == "ended"
    (end,) = [e for e in eng.store.events("kid") if e.type is EventType.SESSION_END]
    assert end.timestamp_ms == started + 120_000 and end.data["reason"] == "time limit"


def test_a_help_activity_with_no_input_ends_a_minute_after_the_time_limit(
    paper_params, paper_model, paper_policy
) -> None:
    eng, clock = _forced_engine(
        paper_params, paper_model, paper_policy, [HelpAction.INTERACTIVE_TUTORIAL], minutes=1.0
    )
    s = eng.open_session("kid")
    s.submit_answer(wrong_answer(s), 30)
    clock.advance(61)
    assert s.end_if_time_up() is None
    clock.advance(58)
    assert s.end_if_time_up() is None
    clock.advance(2)
    assert s.end_if_time_up() is not None and s.phase == "ended"

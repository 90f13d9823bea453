"""The tutoring session engine: one interface for the terminal, the web app and the simulator.

A :class:`TutorEngine` holds what every session shares (the model, the solved policy, the
problem bank, the settings and the store). ``engine.open_session(student_id)`` resumes the
child's session in progress or starts the next one. The session presents a problem, takes
attempts (answer text + seconds taken), classifies their speed with the child's own z-score,
updates the AT-POMDP belief, chooses help before attempts 2 and 3, runs the help activity and
moves on after a right answer or a third wrong one, until the session's time is up.

Every public call commits the child's full state and the new events to the store before it
returns, so a crash loses nothing and a re-opened session continues bit for bit.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np

from atpomdp.domain.model import StateLayout
from atpomdp.domain.params import ATPOMDPParams
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import Policy
from atpomdp.tutoring import rules, script
from atpomdp.tutoring.actions import HelpAction, Utterance, as_kind
from atpomdp.tutoring.content.answers import NotAnAnswer, ParsedAnswer, is_close, parse_answer
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.help.base import Feedback, HelpActivity, InvalidHelpInput
from atpomdp.tutoring.help.hint import Hint
from atpomdp.tutoring.help.no_action import NoAction
from atpomdp.tutoring.help.think_aloud import ThinkAloud
from atpomdp.tutoring.help.tictactoe import DEFAULT_BLUNDER_PROBABILITY, TicTacToeBreak
from atpomdp.tutoring.help.tutorial import InteractiveTutorial
from atpomdp.tutoring.help.worked_example import WorkedExample
from atpomdp.tutoring.policies import (
    Decision,
    DecisionContext,
    FixedPolicy,
    POMDPTutorPolicy,
)
from atpomdp.tutoring.rules import SpeedSettings
from atpomdp.tutoring.speed import SpeedClassifier
from atpomdp.tutoring.store import StudentRecord, TutorStore, UnknownStudentError

STATE_FORMAT = 1
Phase = Literal["answer", "help", "ended"]

_ACTIVITY_CLASSES: dict[HelpAction, type[HelpActivity]] = {
    HelpAction.NO_ACTION: NoAction,
    HelpAction.THINK_ALOUD: ThinkAloud,
    HelpAction.HINT: Hint,
    HelpAction.WORKED_EXAMPLE: WorkedExample,
    HelpAction.INTERACTIVE_TUTORIAL: InteractiveTutorial,
    HelpAction.BREAK: TicTacToeBreak,
}
_INTERACTIVE = frozenset({HelpAction.INTERACTIVE_TUTORIAL, HelpAction.BREAK})


class Clock(Protocol):
    def now_ms(self) -> int: ...


class SystemClock:
    """Wall-clock milliseconds since the epoch."""

    def now_ms(self) -> int:
        return time.time_ns() // 1_000_000


@dataclass
class ManualClock:
    """A clock that moves only when told: tests and the simulator run instantly."""

    ms: int = 0

    def now_ms(self) -> int:
        return self.ms

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError(f"a clock cannot go back; got {seconds} s")
        self.ms += int(round(seconds * 1000))


@dataclass(frozen=True)
class SessionSettings:
    """The deployed tutor's rules, each a named setting a study may change.

    Attributes
    ----------
    session_minutes : float
        Session length; the session ends at the first clean point after it: an answer has
        been taken, or the help activity running then (a tutorial, a game) has finished, so
        the child sees its end before the goodbye.
    abandoned_after_seconds : float
        A session whose time is up but whose help activity gets no input for this long after
        the time limit (the tablet was closed or went to sleep) ends anyway, recorded at the
        time limit.
    max_attempts : int
        Attempts per problem before moving on (3 in the study).
    initial_confidence : float
        Belief put on the pretest knowledge level at the first session (0.7).
    break_halfway_fraction : float
        The fixed condition's break comes at the first wrong attempt after this fraction of
        the session (0.5).
    tictactoe_blunder_probability : float
        How often the robot misses a block in tic-tac-toe, so children can win.
    speed : SpeedSettings
        The attempt-speed classifier's rule (10 medium warm-up attempts, trimmed z-score,
        slow above 2.0, fast below -1.0).
    """

    session_minutes: float = 15.0
    abandoned_after_seconds: float = 60.0
    max_attempts: int = 3
    initial_confidence: float = 0.7
    break_halfway_fraction: float = 0.5
    tictactoe_blunder_probability: float = DEFAULT_BLUNDER_PROBABILITY
    speed: SpeedSettings = field(default_factory=SpeedSettings)

    def __post_init__(self) -> None:
        if not self.session_minutes > 0:
            raise ValueError(
                f"The 'session_minutes' setting must be positive. Got {self.session_minutes} "
                "instead."
            )
        if not self.abandoned_after_seconds >= 0:
            raise ValueError(
                "The 'abandoned_after_seconds' setting must be >= 0. Got "
                f"{self.abandoned_after_seconds} instead."
            )
        if self.max_attempts != rules.MAX_ATTEMPTS:
            raise ValueError(
                f"The 'max_attempts' setting must be {rules.MAX_ATTEMPTS}: the AT-POMDP's attempt "
                f"states model three. Got {self.max_attempts} instead."
            )
        if not 0.0 <= self.initial_confidence <= 1.0:
            raise ValueError(
                "The 'initial_confidence' setting must be in [0, 1]. Got "
                f"{self.initial_confidence} instead."
            )
        if not 0.0 <= self.break_halfway_fraction <= 1.0:
            raise ValueError(
                "The 'break_halfway_fraction' setting must be in [0, 1]. Got "
                f"{self.break_halfway_fraction} instead."
            )

    @property
    def session_ms(self) -> int:
        return int(round(self.session_minutes * 60_000))


@dataclass(frozen=True)
class Reply:
    """What the engine answers to one input."""

    kind: Literal["invalid", "right", "wrong", "help", "ended"]
    utterances: list[Utterance]
    view: dict[str, Any]
    correct: bool | None = None
    observation: str | None = None
    decision: Decision | None = None
    feedback: Feedback | None = None
    #: After the last wrong attempt: the problem that was missed, its answer and the filled
    #: long-division boxes, for the screen to show while the robot explains it.
    solution: dict[str, Any] | None = None


class SessionEndedError(RuntimeError):
    """Input arrived for a session that has ended."""


class WrongPhaseError(RuntimeError):
    """Input of the wrong kind for the session's phase (an answer during a tutorial...)."""


@dataclass(frozen=True)
class SessionPolicy:
    """A solved policy sessions run on: ``model`` (the one it was solved for, which the
    session's belief updates use) and ``policy`` (which chooses the help). ``policy_id`` names
    it in the log (``None``: an unnamed policy, whose sessions log no id)."""

    policy_id: str | None
    model: TabularPOMDP
    policy: Policy


class UnknownPolicyError(LookupError):
    """A saved session names a policy the engine was not given."""


class TutorEngine:
    """What all sessions share; opens sessions for students.

    A session runs on the policy that was the engine's current one when it started, to its end
    (the id is kept in the session's state): :meth:`use_policy` changes the policy of the
    sessions that start from then on, never of one in progress.
    """

    def __init__(
        self,
        *,
        params: ATPOMDPParams,
        model: TabularPOMDP,
        policy: Policy,
        store: TutorStore,
        bank: ProblemBank | None = None,
        settings: SessionSettings | None = None,
        clock: Clock | None = None,
        policy_id: str | None = None,
    ) -> None:
        self.params = params
        self.layout = StateLayout.of(params)
        self.store = store
        self.bank = bank or ProblemBank.default()
        self.settings = settings or SessionSettings()
        self.clock: Clock = clock or SystemClock()
        self._states = model.states  # every policy's model has these
        self._policies: dict[str | None, SessionPolicy] = {}
        self.use_policy(SessionPolicy(policy_id, model, policy))

    @property
    def current_policy(self) -> SessionPolicy:
        """The policy sessions starting now run on."""
        return self._current

    @property
    def model(self) -> TabularPOMDP:
        return self._current.model

    @property
    def policy(self) -> Policy:
        return self._current.policy

    def add_policy(self, policy: SessionPolicy) -> None:
        """Know ``policy`` by its id, for sessions in progress that started on it."""
        if policy.model.states != self._states:
            raise ValueError(
                f"Policy {policy.policy_id!r} is for a model with other states than the engine's."
            )
        self._policies[policy.policy_id] = policy

    def use_policy(self, policy: SessionPolicy) -> None:
        """Make ``policy`` the one sessions starting from now on run on (those in progress keep
        theirs)."""
        self.add_policy(policy)
        self._current = policy

    def policy_for(self, policy_id: str | None) -> SessionPolicy:
        """The policy named ``policy_id``; ``UnknownPolicyError`` if the engine has not got it."""
        try:
            return self._policies[policy_id]
        except KeyError:
            raise UnknownPolicyError(
                f"A session in progress runs on policy {policy_id!r}, which this tutor was not "
                "given."
            ) from None

    def open_session(self, student_id: str) -> TutorSession:
        """The student's session in progress, or a new one (the next session number)."""
        student = self.store.get_student(student_id)
        if student is None:
            raise UnknownStudentError(student_id)
        session = TutorSession(self, student, self.store.load_state(student_id))
        if session.phase == "ended":
            session._start()
        return session

    def saved_session(self, student_id: str) -> TutorSession | None:
        """The student's session as last committed, in progress or ended (``None``: no such
        student). Only reads: nothing is started or written."""
        student = self.store.get_student(student_id)
        if student is None:
            return None
        return TutorSession(self, student, self.store.load_state(student_id))

    def past_time_limit(self, state: dict[str, Any] | None) -> bool:
        """Whether a saved state has a session still running past its time limit (its tablet
        was closed or went to sleep), so it should be ended without opening every session."""
        active = None if state is None else state.get("active")
        if active is None:
            return False
        return bool(
            rules.time_up(self.clock.now_ms() - int(active["started_ms"]), self.settings.session_ms)
        )

    def session_in_progress(self, student_id: str) -> TutorSession | None:
        """The student's session in progress as last committed, or ``None`` (no such student,
        or no session open). Only reads: nothing is started or written."""
        session = self.saved_session(student_id)
        return None if session is None or session.phase == "ended" else session


class TutorSession:
    """One child's tutoring session. Drive it with :meth:`submit_answer` and
    :meth:`submit_help_input`; read :meth:`view` for what the screen shows."""

    def __init__(
        self, engine: TutorEngine, student: StudentRecord, state: dict[str, Any] | None
    ) -> None:
        self.engine = engine
        self.student = student
        self._pending: list[Event] = []
        self._greeting: list[Utterance] = []  # set when a new session starts, not on a resume
        self._load(state)

    # ------------------------------------------------------------------ state
    def _load(self, state: dict[str, Any] | None) -> None:
        engine, settings = self.engine, self.engine.settings
        active = None if state is None else state["active"]
        # A session in progress goes on with the policy it started on; otherwise the current.
        self.runs_on = (
            engine.current_policy
            if active is None or "policy" not in active
            else engine.policy_for(active["policy"])
        )
        self.pomdp = POMDPTutorPolicy(self.runs_on.model, self.runs_on.policy)
        if state is None:
            self.sessions_completed = 0
            self.problem_index = 0
            self.speed = SpeedClassifier(settings=settings.speed)
            self.fixed = FixedPolicy(settings.break_halfway_fraction)
            self.pomdp.reset(
                rules.initial_beliefs(
                    engine.params,
                    np.array([self.student.pretest_level]),
                    settings.initial_confidence,
                )[0]
            )
            self.active: dict[str, Any] | None = None
            self.last_ended_ms: int | None = None
        else:
            if state.get("format") != STATE_FORMAT:
                raise ValueError(
                    f"student {self.student.student_id!r}: unknown state format "
                    f"{state.get('format')!r}"
                )
            self.sessions_completed = int(state["sessions_completed"])
            self.problem_index = int(state["problem_index"])
            self.speed = SpeedClassifier.from_state(state["speed"], settings.speed)
            self.fixed = FixedPolicy.from_state(state["fixed"], settings.break_halfway_fraction)
            self.pomdp.reset(np.array(state["belief"], dtype=float))
            self.active = state["active"]
            self.last_ended_ms = state.get("last_ended_ms")
        self.activity: HelpActivity | None = None
        if self.active is not None and self.active["help"] is not None:
            help_state = self.active["help"]
            cls = _ACTIVITY_CLASSES[HelpAction.from_label(help_state["action"])]
            self.activity = cls.from_state(help_state["state"])

    def to_state(self) -> dict[str, Any]:
        """The child's whole state as JSON-compatible data (floats round-trip exactly)."""
        active = None
        if self.active is not None:
            active = dict(self.active)
            if self.activity is not None:
                active["help"] = dict(active["help"], state=self.activity.to_state())
        return {
            "format": STATE_FORMAT,
            "sessions_completed": self.sessions_completed,
            "problem_index": self.problem_index,
            "belief": [float(x) for x in self.pomdp.belief],
            "speed": self.speed.to_state(),
            "fixed": self.fixed.to_state(),
            "active": active,
            "last_ended_ms": self.last_ended_ms,
        }

    def _commit(self) -> None:
        events, self._pending = self._pending, []
        self.engine.store.commit(self.student.student_id, self.to_state(), events)

    def _guarded(self, action: Callable[[], Reply]) -> Reply:
        """Run one input; on any error restore the last committed state, then re-raise."""
        try:
            reply = action()
            self._commit()
            return reply
        except BaseException:
            self._pending = []
            self._load(self.engine.store.load_state(self.student.student_id))
            raise

    # ------------------------------------------------------------------ reading
    @property
    def phase(self) -> Phase:
        if self.active is None:
            return "ended"
        return "help" if self.activity is not None and not self.activity.finished else "answer"

    @property
    def session_number(self) -> int:
        return self.active["session_number"] if self.active else self.sessions_completed

    @property
    def attempt(self) -> int:
        return int(self.active["attempt"]) if self.active else 0

    @property
    def problem(self) -> DivisionProblem | None:
        return self.engine.bank.get(self.active["problem_id"]) if self.active else None

    @property
    def belief(self) -> np.ndarray:
        return self.pomdp.belief.copy()

    def _elapsed_ms(self) -> int:
        assert self.active is not None
        return self.engine.clock.now_ms() - int(self.active["started_ms"])

    def _time_up(self) -> bool:
        return self.active is None or bool(
            rules.time_up(self._elapsed_ms(), self.engine.settings.session_ms)
        )

    def time_left_s(self) -> float:
        if self.active is None:
            return 0.0
        return max(0.0, (self.engine.settings.session_ms - self._elapsed_ms()) / 1000.0)

    def view(self) -> dict[str, Any]:
        """What the screen shows now, JSON-serialisable."""
        problem = self.problem
        out: dict[str, Any] = {
            "student_id": self.student.student_id,
            "condition": self.student.condition,
            "session_number": self.session_number,
            "phase": self.phase,
            "attempt": self.attempt,
            "time_left_s": self.time_left_s(),
            "problem": None,
            "help": None,
        }
        if problem is not None:
            out["problem"] = {
                "id": problem.problem_id,
                "dividend": problem.dividend,
                "divisor": problem.divisor,
                "level": problem.level,
                "word_text": problem.word_text,
                "expression": problem.expression,
            }
        if self.activity is not None:
            out["help"] = {
                "action": self.activity.action.label,
                "interactive": self.activity.action in _INTERACTIVE,
                "finished": self.activity.finished,
                "view": self.activity.view(),
            }
        return out

    # ------------------------------------------------------------------ inputs
    def submit_answer(self, text: str, seconds: float) -> Reply:
        """One attempt: the typed answer and the seconds it took."""
        return self._guarded(lambda: self._answer(text, seconds))

    def submit_help_input(self, value: str) -> Reply:
        """One input to the running interactive help (a tutorial step, a tic-tac-toe cell)."""
        return self._guarded(lambda: self._help_input(value))

    def end(self, reason: str = "ended") -> Reply:
        """End the session now (a researcher's stop, or the time limit while the child is idle)."""
        return self._guarded(lambda: self._end(reason))

    def end_if_time_up(self, abandoned: bool = False) -> Reply | None:
        """End the session if its time is up and it is at a clean point (waiting for an answer),
        or if it was left: ``abandoned`` (no tablet has been connected since), or stuck in a
        help activity for ``abandoned_after_seconds`` past the time limit. A left session's
        end is recorded when its time ran out (or at the child's last input, if later), not
        when it is noticed; at a clean point it is recorded now."""
        if self.active is None or not self._time_up():
            return None
        overdue_s = (self.engine.clock.now_ms() - self._deadline_ms()) / 1000.0
        if abandoned or (
            self.phase == "help" and overdue_s >= self.engine.settings.abandoned_after_seconds
        ):
            return self._guarded(lambda: self._end("time limit", at_ms=self._time_up_ms()))
        if self.phase == "answer":
            return self.end("time limit")
        return None

    def record(self, type_: EventType, **data: Any) -> None:
        """Log something that happened around the session but changes none of its state (a
        physical robot attached, detached or timed out); committed at once."""
        if self.active is None:
            raise SessionEndedError("No session is running; there is nothing to log this in.")
        self._event(type_, **data)
        try:
            self._commit()
        except BaseException:
            self._pending = []
            raise

    def _deadline_ms(self) -> int:
        assert self.active is not None
        return int(self.active["started_ms"]) + self.engine.settings.session_ms

    def _time_up_ms(self) -> int:
        """When a session that ran out of time really ended: its time limit, or the last thing
        the child did if that came later (finishing a help activity), never in the future."""
        assert self.active is not None
        last = int(self.active.get("last_event_ms", self.active["started_ms"]))
        return min(self.engine.clock.now_ms(), max(self._deadline_ms(), last))

    # ------------------------------------------------------------------ internals
    def _event(self, type_: EventType, at_ms: int | None = None, **data: Any) -> None:
        timestamp_ms = self.engine.clock.now_ms() if at_ms is None else at_ms
        if (
            self.active is not None and type_ is not EventType.INVALID_INPUT
        ):  # refused input moves nothing
            self.active["last_event_ms"] = timestamp_ms
        self._pending.append(
            Event(
                student_id=self.student.student_id,
                condition=self.student.condition,
                session_number=self.session_number,
                timestamp_ms=timestamp_ms,
                type=type_,
                problem_id=self.active["problem_id"] if self.active else None,
                data=data,
            )
        )

    def _start(self) -> None:
        number = self.sessions_completed + 1
        belief = rules.carry_over_beliefs(self.pomdp.belief[None, :], self.engine.layout)[0]
        self.runs_on = self.engine.current_policy
        self.pomdp = POMDPTutorPolicy(self.runs_on.model, self.runs_on.policy)
        self.pomdp.reset(belief)
        self.fixed.start_session()
        self.active = {
            "session_number": number,
            "started_ms": self.engine.clock.now_ms(),
            "attempt": 1,
            "problem_id": None,
            "last_action": HelpAction.NO_ACTION.label,
            "help": None,
            "turn": 0,
        }
        data: dict[str, Any] = {
            "belief": [float(x) for x in self.pomdp.belief],
            "pretest_level": self.student.pretest_level,
        }
        if self.runs_on.policy_id is not None:  # logged, and kept to the session's end
            self.active["policy"] = data["policy"] = self.runs_on.policy_id
        self._event(EventType.SESSION_START, **data)
        self._greeting = as_kind("greeting", script.greeting(number, variant=number))
        self._show_problem()
        self._commit()

    def opening(self) -> list[Utterance]:
        """What the robot says when the session opens (the greeting and the first problem) or
        is resumed (welcome back, and the help activity or the problem where the child was)."""
        problem = self.problem
        if problem is None:
            return []
        if not self._greeting:
            return self.resume_lines()
        intro = script.introduce_question(
            problem.dividend,
            problem.divisor,
            problem.word_text,
            variant=self.problem_index,
            first=True,
        )
        return self._greeting + as_kind("question", intro)

    def resume_lines(self) -> list[Utterance]:
        """What the robot says to a child coming back to this session in progress."""
        problem = self.problem
        if problem is None:
            return []
        if self.phase == "help" and self.activity is not None:
            if self.activity.action is HelpAction.BREAK:
                return [
                    Utterance(
                        "Welcome back! Let's finish our game. Your turn!", script.WAVE, kind="game"
                    )
                ]
            return [
                Utterance(
                    "Welcome back! Let's keep going: fill in the next box.",
                    script.WAVE,
                    kind="help",
                )
            ]
        again = script.same_question(problem.dividend, problem.divisor, problem.word_text)
        return [
            Utterance("Welcome back! Let's carry on.", script.WAVE, kind="greeting"),
            *as_kind("question", again),
        ]

    def _show_problem(self) -> list[Utterance]:
        assert self.active is not None
        problem = self.engine.bank.problem_for(self.student.difficulty_group, self.problem_index)
        self.active.update(
            problem_id=problem.problem_id,
            attempt=1,
            last_action=HelpAction.NO_ACTION.label,
            help=None,
        )
        self.activity = None
        self._event(
            EventType.PROBLEM_SHOWN,
            index=self.problem_index,
            dividend=problem.dividend,
            divisor=problem.divisor,
            level=problem.level,
        )
        return as_kind(
            "question",
            script.introduce_question(
                problem.dividend, problem.divisor, problem.word_text, variant=self.problem_index
            ),
        )

    def _variant(self) -> int:
        assert self.active is not None
        self.active["turn"] += 1
        return int(self.active["turn"])

    def _require(self, phase: Phase) -> None:
        if self.active is None:
            raise SessionEndedError(
                f"session {self.session_number} of {self.student.student_id!r} has ended"
            )
        if self.phase != phase:
            raise WrongPhaseError(f"the session is in its {self.phase!r} phase, not {phase!r}")

    def _answer(self, text: str, seconds: float) -> Reply:
        self._require("answer")
        assert self.active is not None
        if not (isinstance(seconds, (int, float)) and np.isfinite(seconds) and seconds >= 0):
            raise ValueError(
                f"The 'seconds' of an attempt must be a finite number >= 0. Got {seconds!r} "
                "instead."
            )
        problem = self.problem
        assert problem is not None
        try:
            answer = parse_answer(text)
        except NotAnAnswer as exc:
            self._event(EventType.INVALID_INPUT, text=text[:200], message=str(exc))
            return Reply("invalid", [Utterance(str(exc), kind="feedback")], self.view())
        correct = answer.quotient == problem.quotient and answer.remainder == problem.remainder
        attempt = int(self.active["attempt"])
        if self.activity is not None:
            self._event(
                EventType.HELP_FINISHED,
                action=self.activity.action.label,
                **self.activity.summary(),
            )
            self.activity = None
            self.active["help"] = None
        speed = self.speed.record(float(seconds))
        self._event(
            EventType.ATTEMPT_RIGHT if correct else EventType.ATTEMPT_WRONG,
            answer=str(answer),
            text=text[:200],
            seconds=float(seconds),
            attempt=attempt,
            speed=speed.label,
        )
        n_speeds = len(self.engine.params.speed_obs)
        o = int(
            rules.observation_indices(np.array([correct]), np.array([speed.index]), n_speeds)[0]
        )
        observation = self.runs_on.model.observations[o]
        last_action = HelpAction.from_label(self.active["last_action"])
        belief = self.pomdp.observe(last_action, observation)
        self._event(
            EventType.OBSERVATION,
            observation=observation,
            action=last_action.label,
            belief=[float(x) for x in belief],
        )
        self.fixed.observe(correct)
        variant = self._variant()
        if rules.problem_done(correct, attempt):
            time_up = self._time_up()
            solution = None
            if correct:
                utterances = as_kind("feedback", script.right_answer(variant))
            else:
                utterances = as_kind(
                    "feedback", script.out_of_tries(problem, variant, moving_on=not time_up)
                )
                solution = {
                    "dividend": problem.dividend,
                    "divisor": problem.divisor,
                    "answer": str(ParsedAnswer(problem.quotient, problem.remainder)),
                    "layout": problem.layout().to_dict(include_values=True),
                }
            self.problem_index += 1
            self.active["attempt"] = 1
            if time_up:
                return replace(
                    self._finish_session(utterances, "time limit", correct, observation),
                    solution=solution,
                )
            utterances += self._show_problem()
            return Reply(
                "right" if correct else "wrong",
                utterances,
                self.view(),
                correct,
                observation,
                solution=solution,
            )
        utterances = as_kind(
            "feedback", script.wrong_answer(attempt, variant, close=is_close(answer, problem))
        )
        self.active["attempt"] = attempt + 1
        if self._time_up():
            return self._finish_session(utterances, "time limit", correct, observation)
        decision = self._decide()
        utterances += self._open_help(decision.action, problem)
        return Reply("wrong", utterances, self.view(), correct, observation, decision)

    def _decide(self) -> Decision:
        assert self.active is not None
        context = DecisionContext(
            attempt=int(self.active["attempt"]),
            elapsed_ms=self._elapsed_ms(),
            session_ms=self.engine.settings.session_ms,
        )
        pomdp_action, values = self.pomdp.choose(context)
        fixed_action = self.fixed.choose(context)
        self.fixed.commit(fixed_action)
        if self.student.condition == "pomdp":
            action, alternative = pomdp_action, fixed_action
        else:
            action, alternative = fixed_action, pomdp_action
        decision = Decision(
            action, alternative, [float(x) for x in self.pomdp.belief], [float(v) for v in values]
        )
        self._event(EventType.DECISION, attempt=context.attempt, **decision.to_dict())
        return decision

    def _open_help(self, action: HelpAction, problem: DivisionProblem) -> list[Utterance]:
        assert self.active is not None
        variant = self._variant()
        activity = self._make_activity(action, problem, variant)
        utterances = as_kind("game" if action is HelpAction.BREAK else "help", activity.opening())
        self.activity = activity
        self.active["last_action"] = action.label
        self.active["help"] = {
            "action": action.label,
            "state": activity.to_state(),
            "started_ms": self.engine.clock.now_ms(),
        }
        self._event(EventType.HELP_STARTED, action=action.label, view=activity.view())
        return utterances

    def _make_activity(
        self, action: HelpAction, problem: DivisionProblem, variant: int
    ) -> HelpActivity:
        if action is HelpAction.NO_ACTION:
            return NoAction(encourage=False, variant=variant)
        if action is HelpAction.THINK_ALOUD:
            return ThinkAloud(problem.dividend, problem.divisor, problem.word_text, variant=variant)
        if action is HelpAction.HINT:
            return Hint(problem, variant=variant)
        if action is HelpAction.BREAK:
            seed = zlib.crc32(f"{self.student.student_id}/{self.session_number}/{variant}".encode())
            return TicTacToeBreak(
                seed, blunder_probability=self.engine.settings.tictactoe_blunder_probability
            )
        example = self.engine.bank.comparable_problem(
            problem, avoid_ids=(problem.problem_id,), rng_or_index=variant
        )
        if action is HelpAction.WORKED_EXAMPLE:
            return WorkedExample(problem, example, variant=variant)
        return InteractiveTutorial(problem, example, variant=variant)

    def _help_input(self, value: str) -> Reply:
        self._require("help")
        assert self.activity is not None and self.active is not None
        activity = self.activity
        try:
            feedback = activity.submit(value)
        except InvalidHelpInput as exc:
            self._event(
                EventType.INVALID_INPUT,
                action=activity.action.label,
                text=str(value)[:200],
                message=str(exc),
            )
            return Reply("invalid", [Utterance(str(exc), kind="feedback")], self.view())
        self._event(
            EventType.HELP_INPUT,
            action=activity.action.label,
            value=str(value)[:200],
            accepted=feedback.accepted,
            **feedback.data,
        )
        utterances = as_kind(
            "game" if activity.action is HelpAction.BREAK else "help", list(feedback.utterances)
        )
        if activity.finished:
            summary = activity.summary()
            if activity.action is HelpAction.BREAK:
                self._event(EventType.BREAK_RESULT, **summary)
            self._event(EventType.HELP_FINISHED, action=activity.action.label, **summary)
            self.activity = None
            self.active["help"] = None
            if self._time_up():  # the game or tutorial has had its end: now the goodbye
                return replace(
                    self._finish_session(utterances, "time limit", None, None), feedback=feedback
                )
            problem = self.problem
            assert problem is not None
            if activity.action is HelpAction.BREAK:
                utterances += as_kind("game", script.back_from_break(self._variant()))
            utterances += as_kind(
                "question",
                script.same_question(problem.dividend, problem.divisor, problem.word_text),
            )
        return Reply("help", utterances, self.view(), feedback=feedback)

    def _end(self, reason: str, at_ms: int | None = None) -> Reply:
        if self.active is None:
            raise SessionEndedError(
                f"session {self.session_number} of {self.student.student_id!r} has ended"
            )
        if self.activity is not None:
            self._event(
                EventType.HELP_FINISHED,
                at_ms,
                action=self.activity.action.label,
                interrupted=True,
                **self.activity.summary(),
            )
        return self._finish_session([], reason, None, None, at_ms)

    def _finish_session(
        self,
        utterances: list[Utterance],
        reason: str,
        correct: bool | None,
        observation: str | None,
        at_ms: int | None = None,
    ) -> Reply:
        assert self.active is not None
        number = int(self.active["session_number"])
        mid_problem = bool(rules.ends_mid_problem(int(self.active["attempt"])))
        if mid_problem:
            self.problem_index += 1  # an unfinished problem is not resumed next session
        self._event(
            EventType.SESSION_END,
            at_ms,
            reason=reason,
            belief=[float(x) for x in self.pomdp.belief],
            mid_problem=mid_problem,
        )
        self.sessions_completed = number
        self.last_ended_ms = self._pending[-1].timestamp_ms
        self.active = None
        self.activity = None
        utterances = utterances + as_kind("goodbye", script.goodbye(number, variant=number))
        return Reply("ended", utterances, self.view(), correct, observation)

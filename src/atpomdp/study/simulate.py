"""The simulated study: simulated children through the real tutoring engine, as in the paper.

:func:`run_study` runs the paper's design with simulated students: random balanced assignment
to the conditions, the pretest (whose score sets each child's pretest knowledge level and so
the first session's belief), ``sessions`` tutoring sessions of ``minutes`` each (the engine
carries the belief and the attempt times across them), then the posttest. Every child meets
the same problem sequence (the default bank, one of two difficulty groups).

The reference path drives :class:`~atpomdp.tutoring.session.TutorSession` itself: the
session chooses the help, the child (:class:`~atpomdp.study.student.SimulatedStudent`)
answers, fills tutorial boxes and plays the tic-tac-toe moves. A :class:`ManualClock` per
child moves by each attempt's seconds and each help's duration; sessions are days apart.
Before each attempt the runner ends the session if its time is up (as a classroom screen
would), and the engine ends it after an attempt that finishes the time. Everything is
committed to an :class:`InMemoryStore` (or a SQL store when ``db`` is given), so the event
log is exactly what a real study writes.

Each child's randomness comes from their own ``SeedSequence`` (spawned from the study
seed), and each child has their own clock, so results do not depend on how students are
split across worker processes: a parallel run equals the serial run event for event.

For large studies :mod:`atpomdp.study.vectorized` applies the same rules to many children
at once with numpy; ``engine="auto"`` uses it above :data:`AUTO_REFERENCE_MAX_PER_ARM`.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa

from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy
from atpomdp.study.design import (
    STUDENT_COLUMNS,
    StudentOutcome,
    StudyConfig,
    StudyConfigError,
    StudyContext,
    StudyPlan,
    available_cores,
    build_context,
    difficulty_group_for,
    plan_study,
    session_start_ms,
    single_threaded_children,
)
from atpomdp.study.student import SimulatedStudent
from atpomdp.study.vectorized import run_vectorized
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import (
    TestScore,
    knowledge_level_for_score,
    normalized_learning_gain,
)
from atpomdp.tutoring.event_table import (
    EventLogWriter,
    default_log_format,
    events_to_table,
    log_path,
    table_to_events,
)
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.session import ManualClock, TutorEngine, TutorSession
from atpomdp.tutoring.store import InMemoryStore, StudentRecord, TutorStore
from atpomdp.tutoring.vocabulary import as_condition

#: The attempt number (1-3) each attempt component of the state means.
_INTERACTIVE = (HelpAction.INTERACTIVE_TUTORIAL, HelpAction.BREAK)


@dataclass
class StudyResult:
    """What :func:`run_study` produced: per-child outcomes and the event log.

    The log is kept as events (the reference path) or as event tables, one per block (the
    vectorised path); it is not kept at all when it was handed to ``on_events`` as the study
    ran (``events_kept`` is then false).
    """

    config: StudyConfig
    engine: Literal["reference", "vectorized"]
    students: list[StudentOutcome]
    seconds: float
    _events: list[Event] | list[pa.Table] = field(repr=False)
    events_kept: bool = True

    def _check_kept(self) -> None:
        if not self.events_kept:
            raise RuntimeError(
                "this study's events were written to its log as it ran, not kept in memory"
            )

    def log_pieces(self) -> Iterator[pa.Table | list[Event]]:
        """The log as it is kept: one table per block, or the one list of events."""
        self._check_kept()
        if self._events and isinstance(self._events[0], pa.Table):
            yield from self._events
        else:
            yield self._events

    def iter_events(self) -> Iterator[Event]:
        """The events, students in order, each child's in the order they were committed."""
        for piece in self.log_pieces():
            yield from table_to_events(piece) if isinstance(piece, pa.Table) else piece

    @property
    def events(self) -> list[Event]:
        """All events as a list (for very large vectorised studies prefer :meth:`event_table`)."""
        return list(self.iter_events())

    def event_table(self) -> pa.Table:
        """The whole log as one event table."""
        self._check_kept()
        if self._events and isinstance(self._events[0], pa.Table):
            return pa.concat_tables(self._events).unify_dictionaries()
        return events_to_table(self._events)


# --------------------------------------------------------------------------- the reference path
@dataclass
class _Counts:
    attempts: int = 0
    right: int = 0
    help_actions: int = 0


def _test_event(
    student_id: str, condition: str, number: int, kind: EventType, score: TestScore
) -> Event:
    return Event(
        student_id, condition, number, session_start_ms(number), kind, None, score.to_dict()
    )


def _drive_interactive(
    session: TutorSession, child: SimulatedStudent, clock: ManualClock, seconds: float
) -> None:
    """The child works through a tutorial or a tic-tac-toe game taking ``seconds`` in all.

    A tutorial's time is shared over its boxes (each try at a box takes half a box's share);
    a game's over at most five moves of the child; what is left is the robot's wrap-up.
    """
    help_view = session.view()["help"]
    action = HelpAction.from_label(help_view["action"])
    if action is HelpAction.INTERACTIVE_TUTORIAL:
        per_input = seconds / len(help_view["view"]["layout"]["boxes"]) / 2.0
    else:
        per_input = seconds / 6.0
    spent = 0.0
    while session.phase == "help":
        view = session.view()["help"]["view"]
        value = (
            child.tutorial_entry(view)
            if action is HelpAction.INTERACTIVE_TUTORIAL
            else child.tictactoe_move(view)
        )
        clock.advance(per_input)
        spent += per_input
        reply = session.submit_help_input(value)
        if reply.kind == "invalid":
            raise RuntimeError(
                f"the simulated child's input {value!r} to the {action.label} was refused: "
                f"{reply.utterances}"
            )
    clock.advance(max(0.0, seconds - spent))


def run_session(
    session: TutorSession,
    child: SimulatedStudent,
    clock: ManualClock,
    counts: _Counts | None = None,
) -> None:
    """Drive one session to its end: the session chooses help, the child answers."""
    counts = counts if counts is not None else _Counts()
    child.begin_session()
    action = HelpAction.NO_ACTION
    while session.phase != "ended":
        if session.phase == "help":
            raise RuntimeError(
                f"session of {session.student.student_id!r} is in a help activity the runner did "
                "not start"
            )
        if session.end_if_time_up() is not None:
            break
        expected = int(rules.ATTEMPT_NUMBER_OF_KIND[child.attempt])
        if session.attempt != expected:
            raise RuntimeError(
                f"the session is at attempt {session.attempt} but the simulated child at {expected}"
            )
        problem = session.problem
        if problem is None:
            raise RuntimeError(
                f"session of {session.student.student_id!r} is waiting for an answer without a "
                "problem"
            )
        answer, seconds, info = child.step(action, problem)
        clock.advance(seconds)
        reply = session.submit_answer(answer, seconds)
        if reply.kind == "invalid" or reply.correct != info["correct"]:
            raise RuntimeError(
                f"the engine read the simulated answer {answer!r} to {problem.expression} as "
                f"{reply.kind}"
            )
        counts.attempts += 1
        counts.right += int(info["correct"])
        if reply.decision is None:
            action = HelpAction.NO_ACTION
            continue
        counts.help_actions += 1
        action = reply.decision.action
        seconds = child.help_seconds(action)
        if action in _INTERACTIVE:
            _drive_interactive(session, child, clock, seconds)
        else:
            clock.advance(seconds)


def simulate_student(
    context: StudyContext,
    student_id: str,
    condition: str,
    seed: np.random.SeedSequence,
    store: TutorStore,
) -> StudentOutcome:
    """One child's whole study through the engine, committed to ``store``."""
    config = context.config
    child = SimulatedStudent(context.population, seed=seed)
    observation, info = child.reset()
    pretest: TestScore = observation["pretest"]
    level = knowledge_level_for_score(pretest.score)
    record = StudentRecord(
        student_id,
        condition=as_condition(condition),
        pretest_level=level,
        difficulty_group=difficulty_group_for(config.difficulty, level),
        pretest_score=pretest.score,
    )
    store.add_student(record)
    store.commit(
        student_id,
        store.load_state(student_id),
        [_test_event(student_id, condition, 0, EventType.PRETEST, pretest)],
    )
    clock = ManualClock(session_start_ms(1))
    engine = TutorEngine(
        params=context.planner_params,
        model=context.planner_model,
        policy=LookaheadPolicy(context.planner_model, context.policy),
        store=store,
        bank=context.bank,
        settings=context.settings,
        clock=clock,
    )
    counts = _Counts()
    for number in range(1, config.sessions + 1):
        clock.ms = session_start_ms(number)
        session = engine.open_session(student_id)
        if session.session_number != number:
            raise RuntimeError(
                f"student {student_id!r}: expected session {number}, the engine opened "
                f"{session.session_number}"
            )
        run_session(session, child, clock, counts)
    posttest = child.take_test()
    store.update_student(replace(record, posttest_score=posttest.score))
    post_number = config.sessions + 1
    store.commit(
        student_id,
        store.load_state(student_id),
        [_test_event(student_id, condition, post_number, EventType.POSTTEST, posttest)],
    )
    return StudentOutcome(
        student_id=student_id,
        condition=condition,
        difficulty_group=record.difficulty_group,
        pretest_score=pretest.score,
        pretest_level=level,
        posttest_score=posttest.score,
        nlg=normalized_learning_gain(pretest.score, posttest.score),
        initial_knowledge=int(info["knowledge"]),
        initial_engagement=int(info["engagement"]),
        final_knowledge=child.knowledge,
        final_engagement=child.engagement,
        sessions=config.sessions,
        attempts=counts.attempts,
        right_attempts=counts.right,
        help_actions=counts.help_actions,
    )


_WORKER_CONTEXT: StudyContext | None = None


def _init_worker(context: StudyContext) -> None:
    global _WORKER_CONTEXT
    _WORKER_CONTEXT = context


def _run_chunk(
    items: Sequence[tuple[str, str, np.random.SeedSequence]], context: StudyContext | None = None
) -> tuple[list[StudentOutcome], list[Event]]:
    """Some children, each through the engine, in a store of their own."""
    context = context or _WORKER_CONTEXT
    if context is None:
        raise RuntimeError("a study worker was started without its context")
    store = InMemoryStore()
    outcomes = [
        simulate_student(context, sid, condition, seed, store) for sid, condition, seed in items
    ]
    return outcomes, store.events()


def default_workers(n_students: int) -> int:
    """Processes worth starting: one per core, but only with at least 4 children each."""
    return max(1, min(available_cores(), n_students // 4))


def run_reference(
    context: StudyContext,
    plan: StudyPlan,
    *,
    workers: int = 1,
    store: TutorStore | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[StudentOutcome], list[Event]]:
    """Every child of ``plan`` through the engine; with ``workers > 1`` in worker processes
    (chunks of children in input order, so the result equals the serial run)."""
    items = list(zip(plan.student_ids, plan.conditions, plan.student_seeds, strict=True))
    advance = progress or (lambda n: None)
    if store is not None:
        outcomes = []
        for item in items:
            outcomes.append(simulate_student(context, *item, store=store))
            advance(1)
        return outcomes, store.events()
    if workers <= 1 or len(items) < 2:
        outcomes, events = [], []
        for item in items:
            chunk_outcomes, chunk_events = _run_chunk([item], context)
            outcomes += chunk_outcomes
            events += chunk_events
            advance(1)
        return outcomes, events
    size = max(1, math.ceil(len(items) / (workers * 4)))
    chunks = [items[i : i + size] for i in range(0, len(items), size)]
    results: dict[int, tuple[list[StudentOutcome], list[Event]]] = {}
    with (
        single_threaded_children(),
        ProcessPoolExecutor(
            workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=(context,)
        ) as pool,
    ):
        futures = {pool.submit(_run_chunk, chunk): i for i, chunk in enumerate(chunks)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            advance(len(chunks[futures[future]]))
    outcomes, events = [], []
    for i in range(len(chunks)):
        outcomes += results[i][0]
        events += results[i][1]
    return outcomes, events


def _sql_store(db: str) -> TutorStore:
    """A migrated SQL store for a new study; one that already holds students is refused."""
    from atpomdp.runtime import database_url
    from atpomdp.storage import SqlStore, make_engine, upgrade

    engine = make_engine(database_url(db))
    upgrade(engine)
    store = SqlStore(engine)
    if store.list_students():
        raise StudyConfigError(
            "db",
            f"The 'db' study setting must name a new or empty database; {db} already holds "
            "students.",
        )
    return store


def run_study(
    config: StudyConfig,
    *,
    policy: AlphaVectorPolicy | None = None,
    context: StudyContext | None = None,
    progress: Callable[[int], None] | None = None,
    on_events: Callable[[pa.Table], None] | None = None,
) -> StudyResult:
    """Run the study ``config`` describes; ``progress(n)`` is told of each ``n`` children done.

    ``policy`` is the planner's solved policy (solved and cached when omitted); a ready
    ``context`` (from :func:`build_context` with the same config) may be given instead.
    With ``on_events`` the log goes there as event tables, students in order (block by block
    as the vectorised path runs, so a large log is never whole in memory) instead of into the
    result.
    """
    started = time.perf_counter()
    if context is None:
        context = build_context(config, policy)
    elif context.config != config:
        raise ValueError("The 'context' given to run_study was built for another study config.")
    plan = plan_study(config)
    engine = config.resolved_engine()
    if engine == "vectorized":
        outcomes, tables = run_vectorized(context, plan, progress=progress, on_events=on_events)
        return StudyResult(
            config, engine, outcomes, time.perf_counter() - started, tables, on_events is None
        )
    store = _sql_store(config.db) if config.db is not None else None
    workers = config.workers if config.workers is not None else default_workers(config.n_students)
    outcomes, event_list = run_reference(
        context, plan, workers=workers, store=store, progress=progress
    )
    if on_events is not None:
        on_events(events_to_table(event_list))
        event_list = []
    return StudyResult(
        config, engine, outcomes, time.perf_counter() - started, event_list, on_events is None
    )


# --------------------------------------------------------------------------- writing
def write_students_csv(students: Iterable[StudentOutcome], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(STUDENT_COLUMNS)
        for s in students:
            row = asdict(s)
            writer.writerow(["" if row[c] is None else row[c] for c in STUDENT_COLUMNS])


def write_outputs(
    result: StudyResult, out_dir: Path, *, log_format: str | None = None
) -> dict[str, Path]:
    """The event log (``events.<format>``, one format: by default Parquet for a large study,
    else CSV), ``students.csv`` and ``study.json``; keyed ``events``, ``students``, ``study``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log_format = log_format or default_log_format(result.config.n_students)
    events = log_path(out_dir, log_format)
    with EventLogWriter(events, log_format) as log:
        for piece in result.log_pieces():
            log.write(piece)
    return {
        "events": events,
        **write_study_files(result, out_dir, log_seconds=log.seconds, events=log.rows),
    }


def write_study_files(
    result: StudyResult, out_dir: Path, *, log_seconds: float, events: int | None = None
) -> dict[str, Path]:
    """``students.csv`` and ``study.json`` (the config, the engine and the seconds spent
    simulating and writing the log); keyed ``students`` and ``study``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"students": out_dir / "students.csv", "study": out_dir / "study.json"}
    write_students_csv(result.students, paths["students"])
    meta = {
        "config": result.config.to_dict(),
        "engine": result.engine,
        "seconds": round(result.seconds, 3),
        "log_seconds": round(log_seconds, 3),
        "events": events,
        "students": len(result.students),
    }
    paths["study"].write_text(json.dumps(meta, indent=2) + "\n")
    return paths


@dataclass(frozen=True)
class ArmSummary:
    """Per-arm means over the analysis sample, for the CLI's table: ``n`` children in the
    sample, ``excluded`` left out for a perfect pretest (the report's sample, see
    :func:`atpomdp.tutoring.rules.in_sample`)."""

    condition: str
    n: int
    excluded: int
    mean_pretest: float
    mean_posttest: float
    mean_nlg: float
    actions_per_session: float


def _mean(values: Sequence[float | None]) -> float:
    """The mean, NaN for no values; an undefined value (None) makes it NaN."""
    return float(np.mean(np.asarray(values, dtype=float))) if values else math.nan


def summarize(students: Sequence[StudentOutcome], conditions: Sequence[str]) -> list[ArmSummary]:
    """n, mean pre, mean post, mean nlg and help actions per student-session, for each arm,
    over the analysis sample (the report's numbers)."""
    out = []
    for condition in conditions:
        everyone = [s for s in students if s.condition == condition]
        keep = rules.in_sample(np.array([s.pretest_score for s in everyone], dtype=float))
        arm = [s for s, kept in zip(everyone, keep, strict=True) if kept]
        sessions = sum(s.sessions for s in arm)
        out.append(
            ArmSummary(
                condition=condition,
                n=len(arm),
                excluded=len(everyone) - len(arm),
                mean_pretest=_mean([s.pretest_score for s in arm]),
                mean_posttest=_mean([s.posttest_score for s in arm]),
                mean_nlg=_mean([s.nlg for s in arm]),
                actions_per_session=sum(s.help_actions for s in arm) / sessions
                if sessions
                else math.nan,
            )
        )
    return out

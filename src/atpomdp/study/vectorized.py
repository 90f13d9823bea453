"""The simulated study for many children at once: the engine's rules on numpy arrays.

This is the fast path of :mod:`atpomdp.study.simulate` for large studies. It applies the same
rules as the tutoring engine, on arrays with the children on axis 0, instead of driving one
:class:`~atpomdp.tutoring.session.TutorSession` per child:

- the POMDP condition's choice: the action with the highest one-step lookahead value on the
  same alpha vectors (``AlphaVectorPolicy.lookahead_values``), first maximum on ties;
- the fixed condition's progression and its one break after the session's halfway point;
- the belief update after every attempt, its carry-over between sessions, the deployed
  initial belief from the pretest level;
- the speed rule (10 warm-up attempts, trimmed z-score against the child's earlier times,
  kept across sessions);
- the session logic: help before attempts 2 and 3, moving on after a right answer or a third
  wrong one, the time limit checked after each attempt and before the next one, the clock in
  whole milliseconds, an unfinished problem skipped at the next session.

The children are the same as the reference path's (:mod:`atpomdp.study.student`): the same
trait, state, time and test distributions, the transition sampled in its factored form. The
two paths agree in distribution, not draw for draw (their random streams differ), which the
tests check.

Children are simulated in fixed blocks of :data:`BLOCK_SIZE`, each with its own seed spawned
from the study seed, so a run gives the same result whatever the number of worker processes.

The event log is compact: the engine's event types and schema, without the bulky fields
(beliefs, action values, help views, answer texts) and without the inside of the help
activities (``help_input``, ``help_finished``, ``break_result``).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from threadpoolctl import threadpool_limits

from atpomdp.domain.model import A0R, A1, A2, NEXT_ATTEMPT_AFTER_WRONG, StateLayout
from atpomdp.domain.solved import cache_dir, model_digest
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.study.design import (
    StudentOutcome,
    StudyContext,
    StudyPlan,
    available_cores,
    session_start_ms,
    single_threaded_children,
)
from atpomdp.study.student import (
    ChildTraits,
    draw_initial_states,
    draw_test_points,
    draw_traits,
    sample_next_states,
)
from atpomdp.study.timing import draw_attempt_seconds, draw_help_seconds
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.event_table import OTHER_INFO, SCHEMA
from atpomdp.tutoring.events import EventType

#: Children per block; each block has its own random stream.
BLOCK_SIZE = 2048
_SPEED_LABELS = ("slow", "med", "fast")
#: The version of :meth:`LookaheadTable.build`'s result, part of its cache key: bump it when
#: the build changes what it keeps.
_TABLE_FORMAT = 1
#: Beliefs per product in :meth:`LookaheadTable.values`.
_LOOKAHEAD_ROWS = 64


# --------------------------------------------------------------------------- the POMDP policy
@dataclass(frozen=True)
class LookaheadTable:
    """The one-step lookahead values of a policy, for beliefs on one attempt component.

    A belief before attempt 2 (3) lies on the 2K states of attempt component A1 (A2); after
    one step it lies on the A0r states (a right answer) or on the next-after-wrong states.
    So ``Q(b, a) = R_as[a] @ b + discount * sum_o max_i alpha_i . (b T_a O_a,o)`` needs only
    the alpha vectors restricted to those faces, with dominated restrictions dropped, and then
    the columns of each product dominated componentwise dropped again (about half of them):
    neither changes a maximum. ``gain[c]`` lists one array per ``(a, o)`` in that order,
    shape (2K, n_kept): the kept columns of ``TO[a, o][face_c, face'] @ alphas[:, face'].T``.
    :meth:`values` takes :data:`_LOOKAHEAD_ROWS` beliefs at a time, so each product and its
    maximum stay in cache (the products are memory-bound otherwise), and a belief's values do
    not depend on the others in the batch.
    """

    attempt_kinds: tuple[int, ...]
    faces: dict[int, np.ndarray]
    reward: dict[int, np.ndarray]  # (2K, A): R_as restricted to the face, transposed
    gain: dict[int, list[np.ndarray]]
    n_actions: int
    n_observations: int
    discount: float

    @classmethod
    def build(
        cls,
        model: TabularPOMDP,
        policy: AlphaVectorPolicy,
        layout: StateLayout,
        correct_observations: int,
    ) -> LookaheadTable:
        # numba, for pruning thousands of vectors (imported here: only the process that builds
        # the table needs it, not the workers it is sent to).
        from atpomdp.pomdp.solvers.kernels import undominated_rows

        def kept(vectors: np.ndarray) -> np.ndarray:
            """The rows of ``vectors`` (N, d) that no other row dominates componentwise."""
            return vectors[undominated_rows(vectors)]

        policy.check_model(model)
        TO = model.TO  # (A, O, S, S')
        n_a, n_o = model.n_actions, model.n_observations
        restricted: dict[int, np.ndarray] = {}
        faces, reward, gain = {}, {}, {}
        for kind in (A1, A2):
            face = layout.attempt_states(kind)
            blocks = []
            for a in range(n_a):
                for o in range(n_o):
                    target = A0R if o < correct_observations else NEXT_ATTEMPT_AFTER_WRONG[kind]
                    to_face = layout.attempt_states(target)
                    if target not in restricted:
                        restricted[target] = kept(policy.alphas[:, to_face])
                    step = TO[a, o][np.ix_(face, to_face)]  # (2K, 2K)
                    blocks.append(np.ascontiguousarray(kept(restricted[target] @ step.T).T))
            faces[kind] = face
            reward[kind] = np.ascontiguousarray(model.R_as[:, face].T)
            gain[kind] = blocks
        return cls((A1, A2), faces, reward, gain, n_a, n_o, model.discount)

    @classmethod
    def cached(
        cls,
        model: TabularPOMDP,
        policy: AlphaVectorPolicy,
        layout: StateLayout,
        correct_observations: int,
        *,
        directory: Path | None = None,
    ) -> LookaheadTable:
        """:meth:`build`, kept on disk beside the solved policies (the domain's
        :func:`~atpomdp.domain.solved.cache_dir`, keyed by the model's and the policy's
        content and :data:`_TABLE_FORMAT`): the pruning takes seconds, a study starting with
        a cached policy should not pay it every time. An unreadable file is built again."""
        key = hashlib.sha256()
        key.update(model_digest(model).encode())
        key.update(np.ascontiguousarray(policy.alphas, dtype=np.float64).tobytes())
        key.update(repr((_TABLE_FORMAT, layout, correct_observations)).encode())
        path = (directory or cache_dir()) / f"lookahead-{key.hexdigest()[:16]}.npz"
        if path.is_file():
            try:
                with np.load(path) as stored:
                    return cls._from_arrays(dict(stored))
            except (OSError, ValueError, KeyError):
                path.unlink(missing_ok=True)
        table = cls.build(model, policy, layout, correct_observations)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
        arrays: dict[str, Any] = table._arrays()
        np.savez(tmp, **arrays)
        tmp.replace(path)
        return table

    def _arrays(self) -> dict[str, np.ndarray]:
        out = {
            "shape": np.array([self.n_actions, self.n_observations]),
            "discount": np.array(self.discount),
        }
        for kind in self.attempt_kinds:
            out[f"face_{kind}"], out[f"reward_{kind}"] = self.faces[kind], self.reward[kind]
            out.update({f"gain_{kind}_{i}": g for i, g in enumerate(self.gain[kind])})
        return out

    @classmethod
    def _from_arrays(cls, arrays: dict[str, np.ndarray]) -> LookaheadTable:
        n_actions, n_observations = (int(x) for x in arrays["shape"])
        kinds = (A1, A2)
        return cls(
            kinds,
            {kind: arrays[f"face_{kind}"] for kind in kinds},
            {kind: arrays[f"reward_{kind}"] for kind in kinds},
            {
                kind: [arrays[f"gain_{kind}_{i}"] for i in range(n_actions * n_observations)]
                for kind in kinds
            },
            n_actions,
            n_observations,
            float(arrays["discount"]),
        )

    def values(self, belief: np.ndarray, attempt_kind: int) -> np.ndarray:
        """Lookahead values, shape (n, A), for beliefs (n, S) on ``attempt_kind``."""
        on_face = belief[:, self.faces[attempt_kind]]  # (n, 2K)
        best = np.empty((on_face.shape[0], len(self.gain[attempt_kind])))  # (n, A*O)
        for start in range(0, on_face.shape[0], _LOOKAHEAD_ROWS):
            rows = on_face[start : start + _LOOKAHEAD_ROWS]
            for i, block in enumerate(self.gain[attempt_kind]):
                np.max(rows @ block, axis=1, out=best[start : start + _LOOKAHEAD_ROWS, i])
        future = best.reshape(-1, self.n_actions, self.n_observations).sum(axis=2)
        return on_face @ self.reward[attempt_kind] + self.discount * future


# --------------------------------------------------------------------------- problems
class _ProblemSequence:
    """The bank's problems of each difficulty group by index, with their levels, grown on demand."""

    def __init__(self, bank: ProblemBank) -> None:
        self.bank = bank
        self.problems: dict[str, list[DivisionProblem]] = {"easy": [], "hard": []}
        self.levels = np.zeros((2, 0), dtype=np.int64)  # (group, index): 0 easy, 1 hard

    def ensure(self, n: int) -> None:
        if n <= self.levels.shape[1]:
            return
        size = max(n, 2 * self.levels.shape[1], 64)
        for group in ("easy", "hard"):
            have = self.problems[group]
            have.extend(self.bank.problem_for(group, i) for i in range(len(have), size))
        self.levels = np.array(
            [[p.level for p in self.problems[g]] for g in ("easy", "hard")], dtype=np.int64
        )

    def level(self, hard: np.ndarray, index: np.ndarray) -> np.ndarray:
        self.ensure(int(index.max()) + 1 if index.size else 0)
        return self.levels[hard.astype(np.int64), index]


# --------------------------------------------------------------------------- the event records
# Record kinds (also their order within one step of one child).
_PROBLEM, _ATTEMPT, _OBSERVATION, _DECISION, _HELP, _END, _START, _PRE, _POST = range(9)


class _Recorder:
    """Event facts as arrays, one batch per call; ``seq`` orders the batches in time."""

    def __init__(self) -> None:
        self.batches: list[dict[str, np.ndarray]] = []
        self.seq = 0

    def add(
        self,
        kind: int,
        students: np.ndarray,
        session: int,
        timestamp: np.ndarray,
        **columns: np.ndarray,
    ) -> None:
        if students.size == 0:
            return
        self.seq += 1
        batch = {
            "kind": np.full(students.size, kind, dtype=np.int64),
            "student": students,
            "session": np.full(students.size, session, dtype=np.int64),
            "timestamp": np.asarray(timestamp, dtype=np.int64),
            "seq": np.full(students.size, self.seq, dtype=np.int64),
        }
        for name, values in columns.items():
            batch[name] = np.broadcast_to(np.asarray(values), (students.size,)).copy()
        self.batches.append(batch)

    def table(self) -> dict[str, np.ndarray]:
        """All records as columns, sorted by student then time (absent columns are -1)."""
        names = sorted({name for batch in self.batches for name in batch})
        n = sum(batch["student"].size for batch in self.batches)
        table = {
            name: np.full(n, -1, dtype=np.int64 if name != "seconds" else float) for name in names
        }
        at = 0
        for batch in self.batches:
            size = batch["student"].size
            for name, values in batch.items():
                table[name][at : at + size] = values
            at += size
        order = np.lexsort((table["seq"], table["student"]))
        return {name: values[order] for name, values in table.items()}


@dataclass
class BlockResult:
    """One block's children: per-child outcome columns and the event record table."""

    student_ids: list[str]
    conditions: list[str]
    columns: dict[str, np.ndarray]  # per child, shape (n,) or (n, 8) for the test points
    records: dict[str, np.ndarray]
    problems: dict[str, list[DivisionProblem]]


# --------------------------------------------------------------------------- one block
@dataclass
class _Block:
    """One block's children while they are simulated; every array has the children on axis 0.

    The child's hidden state (``knowledge``, ``engagement``, ``attempt_kind``) drives the
    simulation; what the tutor knows (``belief`` (n, S), the sorted attempt ``history``
    (n, W) and its ``counts``, the fixed progression's ``next_help``) drives its choices.
    The per-session arrays are set by :func:`_start_session`.
    """

    traits: ChildTraits
    pomdp_arm: np.ndarray
    hard: np.ndarray
    knowledge: np.ndarray
    engagement: np.ndarray
    attempt_kind: np.ndarray
    belief: np.ndarray
    history: np.ndarray
    counts: np.ndarray
    next_help: np.ndarray
    problem_index: np.ndarray
    attempts: np.ndarray
    right_attempts: np.ndarray
    help_actions: np.ndarray
    # this session's: the clock (whole ms since its start), the attempt number 1-3 at the
    # current problem, the help given before it, the fixed break, who is still in it
    elapsed: np.ndarray
    attempt: np.ndarray
    last_action: np.ndarray
    break_given: np.ndarray
    active: np.ndarray


@dataclass(frozen=True)
class _Session:
    """What one session's steps share."""

    context: StudyContext
    table: LookaheadTable
    rng: np.random.Generator
    recorder: _Recorder
    sequence: _ProblemSequence
    layout: StateLayout
    number: int
    start_ms: int


def _draw_children(
    context: StudyContext, conditions: list[str], rng: np.random.Generator
) -> tuple[_Block, dict[str, np.ndarray]]:
    """The block's children before the first session, and their pretest columns."""
    config, population, settings = context.config, context.population, context.settings
    n = len(conditions)
    traits = draw_traits(population, rng, n)
    knowledge, engagement = draw_initial_states(population, rng, n)
    pre_accuracy, pre_strategy = draw_test_points(rng, knowledge, population)
    pre_score = rules.scores_from_points(pre_accuracy, pre_strategy)
    pre_level = rules.knowledge_levels(pre_score)
    if config.difficulty == "by-pretest":
        hard = pre_level >= 2
    else:
        hard = np.full(n, config.difficulty == "hard")
    zeros = np.zeros(n, dtype=np.int64)
    block = _Block(
        traits=traits,
        pomdp_arm=np.array([c == "pomdp" for c in conditions]),
        hard=hard,
        knowledge=knowledge,
        engagement=engagement,
        attempt_kind=np.full(n, A0R, dtype=np.int64),
        belief=rules.initial_beliefs(
            context.planner_params, pre_level, settings.initial_confidence
        ),
        history=np.full((n, 64), np.inf),
        counts=zeros.copy(),
        next_help=zeros.copy(),
        problem_index=zeros.copy(),
        attempts=zeros.copy(),
        right_attempts=zeros.copy(),
        help_actions=zeros.copy(),
        elapsed=zeros.copy(),
        attempt=np.ones(n, dtype=np.int64),
        last_action=zeros.copy(),
        break_given=np.zeros(n, dtype=bool),
        active=np.zeros(n, dtype=bool),
    )
    columns = {
        "hard": hard,
        "pre_level": pre_level,
        "pre_score": pre_score,
        "pre_accuracy": pre_accuracy,
        "pre_strategy": pre_strategy,
        "initial_knowledge": knowledge.copy(),
        "initial_engagement": engagement.copy(),
    }
    return block, columns


def _start_session(b: _Block, s: _Session) -> None:
    """The belief and the child's attempt state carry over; the session's arrays start afresh."""
    n = b.belief.shape[0]
    everyone = np.arange(n)
    b.belief = rules.carry_over_beliefs(b.belief, s.layout)
    b.attempt_kind = rules.carry_over_attempts(b.attempt_kind)
    b.break_given = np.zeros(n, dtype=bool)
    b.elapsed = np.zeros(n, dtype=np.int64)
    b.attempt = np.ones(n, dtype=np.int64)
    b.last_action = np.zeros(n, dtype=np.int64)
    b.active = np.ones(n, dtype=bool)
    s.recorder.add(_START, everyone, s.number, np.full(n, s.start_ms))
    s.recorder.add(
        _PROBLEM, everyone, s.number, np.full(n, s.start_ms), index=b.problem_index.copy()
    )


def _end(b: _Block, s: _Session, stop: np.ndarray, mid_problem: np.ndarray) -> None:
    """End the session of children ``stop``; a problem left mid-way is skipped next session."""
    b.problem_index[stop] += mid_problem.astype(np.int64)
    s.recorder.add(_END, stop, s.number, s.start_ms + b.elapsed[stop], mid_problem=mid_problem)
    b.active[stop] = False


def _attempt(b: _Block, s: _Session, rows: np.ndarray) -> np.ndarray:
    """Children ``rows`` make an attempt after the last help: the child's transition, its time
    and the speed the tutor sees; returns whether each was right."""
    population = s.context.population
    k2, e2, kind2 = sample_next_states(
        s.rng,
        b.traits.subset(rows),
        b.knowledge[rows],
        b.engagement[rows],
        b.attempt_kind[rows],
        b.last_action[rows],
    )
    b.knowledge[rows], b.engagement[rows], b.attempt_kind[rows] = k2, e2, kind2
    correct = kind2 == A0R
    level = s.sequence.level(b.hard[rows], b.problem_index[rows])
    seconds = draw_attempt_seconds(
        s.rng, b.traits.pace[rows], level, b.attempt[rows] > 1, e2 == 1, population.timing
    )
    b.elapsed[rows] += np.round(seconds * 1000.0).astype(np.int64)
    # Only the columns in use: the times so far, the new one and a spare +inf (the rest of
    # each row is +inf padding, which neither rule reads).
    width = int(b.counts[rows].max()) + 2
    if width > b.history.shape[1]:
        b.history = np.concatenate([b.history, np.full(b.history.shape, np.inf)], axis=1)
    history = b.history[rows, :width]
    speed = rules.classify_speeds(history, b.counts[rows], seconds, s.context.settings.speed)
    b.history[rows, :width] = rules.insert_times(history, seconds)
    b.counts[rows] += 1
    b.attempts[rows] += 1
    b.right_attempts[rows] += correct
    now = s.start_ms + b.elapsed[rows]
    s.recorder.add(
        _ATTEMPT,
        rows,
        s.number,
        now,
        correct=correct,
        seconds=seconds,
        attempt=b.attempt[rows].copy(),
        speed=speed,
    )
    observation = rules.observation_indices(correct, speed, len(s.context.planner_params.speed_obs))
    b.belief[rows] = rules.update_beliefs(
        s.context.planner_model, b.belief[rows], b.last_action[rows], observation
    )
    s.recorder.add(
        _OBSERVATION,
        rows,
        s.number,
        now,
        observation=observation,
        action=b.last_action[rows].copy(),
    )
    b.next_help[rows] = rules.fixed_after_attempt(b.next_help[rows], correct)
    return correct


def _move_on(b: _Block, s: _Session, rows: np.ndarray, correct: np.ndarray) -> np.ndarray:
    """After the answers of ``rows``: the next problem, the next attempt or the session's end.
    Returns the children who get help before their next attempt."""
    session_ms = s.context.settings.session_ms
    done = rules.problem_done(correct, b.attempt[rows])
    finished = rows[done]
    b.problem_index[finished] += 1
    over = rules.time_up(b.elapsed[finished], session_ms)
    _end(b, s, finished[over], np.zeros(int(over.sum()), dtype=bool))
    moving = finished[~over]
    b.attempt[moving] = 1
    b.last_action[moving] = HelpAction.NO_ACTION
    s.recorder.add(
        _PROBLEM,
        moving,
        s.number,
        s.start_ms + b.elapsed[moving],
        index=b.problem_index[moving].copy(),
    )
    again = rows[~done]
    b.attempt[again] += 1
    over = rules.time_up(b.elapsed[again], session_ms)
    _end(b, s, again[over], rules.ends_mid_problem(b.attempt[again[over]]))
    return again[~over]


def _give_help(b: _Block, s: _Session, deciding: np.ndarray) -> None:
    """Both conditions' choices before the next attempt of ``deciding``; each child gets its
    own condition's, and the help takes its time."""
    settings = s.context.settings
    pomdp_choice = np.zeros(deciding.size, dtype=np.int64)
    for number, kind in rules.RETRY_KIND.items():
        which = b.attempt[deciding] == number
        if which.any():
            values = s.table.values(b.belief[deciding[which]], kind)
            pomdp_choice[which] = rules.greedy_actions(values)
    fixed_choice, _ = rules.fixed_choices(
        b.next_help[deciding],
        b.break_given[deciding],
        b.elapsed[deciding],
        settings.session_ms,
        settings.break_halfway_fraction,
    )
    b.next_help[deciding], b.break_given[deciding] = rules.fixed_after_help(
        b.next_help[deciding], b.break_given[deciding], fixed_choice
    )
    in_pomdp = b.pomdp_arm[deciding]
    action = np.where(in_pomdp, pomdp_choice, fixed_choice)
    alternative = np.where(in_pomdp, fixed_choice, pomdp_choice)
    now = s.start_ms + b.elapsed[deciding]
    s.recorder.add(
        _DECISION,
        deciding,
        s.number,
        now,
        action=action,
        alternative=alternative,
        attempt=b.attempt[deciding].copy(),
    )
    s.recorder.add(_HELP, deciding, s.number, now, action=action)
    b.help_actions[deciding] += 1
    b.last_action[deciding] = action
    b.elapsed[deciding] += np.round(
        draw_help_seconds(s.rng, action, s.context.population.timing) * 1000.0
    ).astype(np.int64)


def _run_session(b: _Block, s: _Session) -> None:
    """One session of every child of the block, attempt by attempt until each one's time is up."""
    _start_session(b, s)
    session_ms = s.context.settings.session_ms
    while b.active.any():
        # The runner ends the session before an attempt once the time is up (after help).
        late = np.flatnonzero(b.active & rules.time_up(b.elapsed, session_ms))
        if late.size:
            _end(b, s, late, rules.ends_mid_problem(b.attempt[late]))
        rows = np.flatnonzero(b.active)
        if rows.size == 0:
            break
        correct = _attempt(b, s, rows)
        deciding = _move_on(b, s, rows, correct)
        if deciding.size:
            _give_help(b, s, deciding)
    # knowledge and engagement carry over; the attempt component is reset at the next start


def simulate_block(
    context: StudyContext,
    student_ids: list[str],
    conditions: list[str],
    seed: np.random.SeedSequence,
    table: LookaheadTable,
) -> BlockResult:
    """Simulate the whole study for one block of children (see the module docstring)."""
    config = context.config
    rng = np.random.default_rng(seed)
    n = len(student_ids)
    everyone = np.arange(n)
    block, columns = _draw_children(context, conditions, rng)
    layout = StateLayout.of(context.planner_params)
    recorder = _Recorder()
    sequence = _ProblemSequence(context.bank)
    recorder.add(_PRE, everyone, 0, np.full(n, session_start_ms(0)))
    for number in range(1, config.sessions + 1):
        session = _Session(
            context, table, rng, recorder, sequence, layout, number, session_start_ms(number)
        )
        _run_session(block, session)
    post_accuracy, post_strategy = draw_test_points(rng, block.knowledge, context.population)
    recorder.add(
        _POST, everyone, config.sessions + 1, np.full(n, session_start_ms(config.sessions + 1))
    )
    columns.update(
        post_score=rules.scores_from_points(post_accuracy, post_strategy),
        post_accuracy=post_accuracy,
        post_strategy=post_strategy,
        final_knowledge=block.knowledge,
        final_engagement=block.engagement,
        attempts=block.attempts,
        right_attempts=block.right_attempts,
        help_actions=block.help_actions,
    )
    sequence.ensure(int(block.problem_index.max()) + 1)
    return BlockResult(student_ids, conditions, columns, recorder.table(), sequence.problems)


# --------------------------------------------------------------------------- the whole study
def block_seeds(plan: StudyPlan, n_blocks: int) -> list[np.random.SeedSequence]:
    """Block ``i``'s seed: a child of the plan's block seed, the same however often asked."""
    root = plan.block_seed
    return [
        np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, i))
        for i in range(n_blocks)
    ]


_WORKER: tuple[StudyContext, LookaheadTable] | None = None


def _init_worker(context: StudyContext, table: LookaheadTable) -> None:
    global _WORKER
    _WORKER = (context, table)


def _table_for(context: StudyContext) -> LookaheadTable:
    params = context.planner_params
    return LookaheadTable.cached(
        context.planner_model, context.policy, StateLayout.of(params), len(params.speed_obs)
    )


@dataclass
class BlockOutput:
    """One block as the study keeps it: per-child outcomes and the block's event table (the
    record arrays are dropped as soon as the table is built)."""

    outcomes: list[StudentOutcome]
    events: pa.Table

    def __getstate__(self) -> dict[str, object]:
        """Sent from a worker process as an LZ4-compressed Arrow stream (an eighth of the
        table's size, and half the time of zstd to compress and read back; pickling the table
        itself would copy it twice)."""
        sink = pa.BufferOutputStream()
        options = pa.ipc.IpcWriteOptions(compression="lz4")
        with pa.ipc.new_stream(sink, self.events.schema, options=options) as writer:
            writer.write_table(self.events)
        return {"outcomes": self.outcomes, "events": sink.getvalue()}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.outcomes = state["outcomes"]  # type: ignore[assignment]
        self.events = pa.ipc.open_stream(state["events"]).read_all()


def _finish_block(context: StudyContext, block: BlockResult) -> BlockOutput:
    params = context.planner_params
    events = block_table(block, (params.correctness_obs, params.speed_obs))
    return BlockOutput(_outcomes(block, context.config.sessions), events)


def _simulate_and_finish(
    context: StudyContext,
    job: tuple[list[str], list[str], np.random.SeedSequence],
    table: LookaheadTable,
) -> BlockOutput:
    return _finish_block(context, simulate_block(context, *job, table=table))


def _run_block(job: tuple[list[str], list[str], np.random.SeedSequence]) -> BlockOutput:
    if _WORKER is None:
        raise RuntimeError("a vectorised study worker was started without its context")
    context, table = _WORKER
    return _simulate_and_finish(context, job, table)


def default_workers(n_blocks: int) -> int:
    """One process per core, at most one per block."""
    return max(1, min(available_cores(), n_blocks))


def run_vectorized(
    context: StudyContext,
    plan: StudyPlan,
    *,
    progress: Callable[[int], None] | None = None,
    workers: int | None = None,
    block_size: int = BLOCK_SIZE,
    on_events: Callable[[pa.Table], None] | None = None,
) -> tuple[list[StudentOutcome], list[pa.Table]]:
    """Simulate every child of ``plan``; returns ``(outcomes, event tables)``.

    Each block's event table (students in order) is handed to ``on_events`` as soon as the
    blocks before it are done, and then not kept (the returned list is empty); without
    ``on_events`` the tables are returned, one per block.
    """
    ids, conditions = list(plan.student_ids), list(plan.conditions)
    starts = list(range(0, len(ids), block_size))
    seeds = block_seeds(plan, len(starts))
    jobs = [
        (ids[s : s + block_size], conditions[s : s + block_size], seed)
        for s, seed in zip(starts, seeds, strict=True)
    ]
    workers = (
        workers if workers is not None else (context.config.workers or default_workers(len(jobs)))
    )
    advance = progress or (lambda n: None)
    outcomes: list[StudentOutcome] = []
    tables: list[pa.Table] = []
    waiting: dict[int, BlockOutput] = {}

    table = _table_for(context)
    done = 0

    def release() -> None:
        nonlocal done
        while done in waiting:
            output = waiting.pop(done)
            outcomes.extend(output.outcomes)
            if on_events is not None:
                on_events(output.events)
            else:
                tables.append(output.events)
            done += 1

    if workers <= 1 or len(jobs) == 1:
        # One BLAS thread, as in the workers: the products are small, and a second thread
        # spinning for a shared core made a block four times slower on a loaded machine.
        with threadpool_limits(limits=1, user_api="blas"):
            for i, job in enumerate(jobs):
                waiting[i] = _simulate_and_finish(context, job, table)
                release()
                advance(len(job[0]))
    else:
        with (
            single_threaded_children(),
            ProcessPoolExecutor(
                workers,
                mp_context=get_context("spawn"),
                initializer=_init_worker,
                initargs=(context, table),
            ) as pool,
        ):
            futures = {pool.submit(_run_block, job): i for i, job in enumerate(jobs)}
            for future in as_completed(futures):
                # Popped, so a released block's table is not kept alive by its future.
                i = futures.pop(future)
                waiting[i] = future.result()
                del future
                release()
                advance(len(jobs[i][0]))
    return outcomes, tables


def _outcomes(block: BlockResult, sessions: int) -> list[StudentOutcome]:
    c = block.columns
    gains = rules.learning_gains(c["pre_score"], c["post_score"])
    outcomes = []
    for i, (sid, condition) in enumerate(zip(block.student_ids, block.conditions, strict=True)):
        outcomes.append(
            StudentOutcome(
                student_id=sid,
                condition=condition,
                difficulty_group="hard" if c["hard"][i] else "easy",
                pretest_score=float(c["pre_score"][i]),
                pretest_level=int(c["pre_level"][i]),
                posttest_score=float(c["post_score"][i]),
                nlg=None if np.isnan(gains[i]) else float(gains[i]),
                initial_knowledge=int(c["initial_knowledge"][i]),
                initial_engagement=int(c["initial_engagement"][i]),
                final_knowledge=int(c["final_knowledge"][i]),
                final_engagement=int(c["final_engagement"][i]),
                sessions=sessions,
                attempts=int(c["attempts"][i]),
                right_attempts=int(c["right_attempts"][i]),
                help_actions=int(c["help_actions"][i]),
            )
        )
    return outcomes


def block_table(block: BlockResult, labels: tuple[list[str], list[str]]) -> pa.Table:
    """One block's compact event log as an event table (:mod:`atpomdp.tutoring.event_table`),
    built from the record columns without a Python object per event; students in order."""
    correctness, speeds = labels
    r, c = block.records, block.columns
    kind, student = r["kind"], r["student"]
    n = kind.shape[0]
    rows = np.arange(n)
    hard = c["hard"].astype(bool)
    problems = block.problems["easy"] + block.problems["hard"]
    n_easy = len(block.problems["easy"])
    # The problem on screen: the last problem_shown record of the same student (rows are
    # sorted by student, then time); the session start and the tests have none.
    shown = kind == _PROBLEM
    problem_code = np.where(shown, r["index"] + np.where(hard[student], n_easy, 0), -1)
    last_shown = np.maximum.accumulate(np.where(shown, rows, -1))
    has_problem = (last_shown >= 0) & ~np.isin(kind, (_PRE, _POST, _START))
    question = np.where(has_problem, problem_code[np.maximum(last_shown, 0)], -1)

    attempt_row = kind == _ATTEMPT
    test_row = (kind == _PRE) | (kind == _POST)
    type_code = np.select(
        [
            kind == _PRE,
            kind == _POST,
            kind == _START,
            shown,
            attempt_row & (r.get("correct", -1) == 1),
            attempt_row,
            kind == _OBSERVATION,
            kind == _DECISION,
            kind == _HELP,
            kind == _END,
        ],
        list(range(10)),
    )
    type_names = [
        str(t)
        for t in (
            EventType.PRETEST,
            EventType.POSTTEST,
            EventType.SESSION_START,
            EventType.PROBLEM_SHOWN,
            EventType.ATTEMPT_RIGHT,
            EventType.ATTEMPT_WRONG,
            EventType.OBSERVATION,
            EventType.DECISION,
            EventType.HELP_STARTED,
            EventType.SESSION_END,
        )
    ]

    def column(name: str, where: np.ndarray, kind_: pa.DataType) -> pa.Array:
        values = r[name] if name in r else np.zeros(n, dtype=np.int64)
        return pa.array(np.where(where, values, 0), kind_, mask=~where)

    def label(codes: np.ndarray, where: np.ndarray, names: list[str]) -> pa.Array:
        return pa.array(names, pa.string()).take(pa.array(np.where(where, codes, 0), mask=~where))

    fields: dict[str, pa.Array] = {}
    # Test points: the accuracy and strategy lists of the pre- and posttest rows.
    for name in ("accuracy", "strategy"):
        points = np.where(
            (kind == _PRE)[test_row, None],
            c[f"pre_{name}"][student[test_row]],
            c[f"post_{name}"][student[test_row]],
        )
        width = points.shape[1]
        offsets = np.concatenate([[0], np.cumsum(np.where(test_row, width, 0))]).astype(np.int32)
        fields[name] = pa.ListArray.from_arrays(
            pa.array(offsets),
            pa.array(points.reshape(-1).astype(np.int64)),
            mask=pa.array(~test_row),
        )
    score = np.where(kind == _PRE, c["pre_score"][student], c["post_score"][student])
    fields["score"] = pa.array(np.where(test_row, score, 0.0), pa.float64(), mask=~test_row)
    start = kind == _START
    fields["pretest_level"] = pa.array(
        np.where(start, c["pre_level"][student], 0), pa.int64(), mask=~start
    )
    level = np.array([p.level for p in problems], dtype=np.int64)
    dividend = np.array([p.dividend for p in problems], dtype=np.int64)
    divisor = np.array([p.divisor for p in problems], dtype=np.int64)
    code = np.maximum(problem_code, 0)
    fields["index"] = column("index", shown, pa.int64())
    fields["dividend"] = pa.array(np.where(shown, dividend[code], 0), pa.int64(), mask=~shown)
    fields["divisor"] = pa.array(np.where(shown, divisor[code], 0), pa.int64(), mask=~shown)
    fields["level"] = pa.array(np.where(shown, level[code], 0), pa.int64(), mask=~shown)
    decision = kind == _DECISION
    fields["attempt"] = column("attempt", attempt_row | decision, pa.int64())
    seconds = r["seconds"] if "seconds" in r else np.zeros(n)
    fields["seconds"] = pa.array(
        np.where(attempt_row, seconds, 0.0), pa.float64(), mask=~attempt_row
    )
    fields["speed"] = label(
        r.get("speed", np.zeros(n, dtype=np.int64)), attempt_row, list(_SPEED_LABELS)
    )
    observation = kind == _OBSERVATION
    observation_names = [f"{right}-{speed}" for right in correctness for speed in speeds]
    fields["observation"] = label(
        r.get("observation", np.zeros(n, dtype=np.int64)), observation, observation_names
    )
    action_names = [a.label for a in HelpAction]
    acted = observation | decision | (kind == _HELP)
    fields["action"] = label(r.get("action", np.zeros(n, dtype=np.int64)), acted, action_names)
    fields["alternative_action"] = label(
        r.get("alternative", np.zeros(n, dtype=np.int64)), decision, action_names
    )
    end = kind == _END
    fields["reason"] = label(np.zeros(n, dtype=np.int64), end, ["time limit"])
    fields["mid_problem"] = pa.array(
        np.where(end, r.get("mid_problem", 0), 0).astype(bool), mask=~end
    )
    info = pa.StructArray.from_arrays(
        [fields.get(f.name, pa.nulls(n, f.type)) for f in OTHER_INFO], fields=list(OTHER_INFO)
    )
    conditions = sorted(set(block.conditions))
    condition_code = np.array([conditions.index(x) for x in block.conditions], dtype=np.int32)
    return pa.Table.from_arrays(
        [
            pa.DictionaryArray.from_arrays(
                pa.array(student.astype(np.int32)), pa.array(block.student_ids)
            ),
            pa.DictionaryArray.from_arrays(pa.array(condition_code[student]), pa.array(conditions)),
            pa.array(r["session"].astype(np.int32)),
            pa.array(r["timestamp"]),
            pa.DictionaryArray.from_arrays(
                pa.array(np.where(question >= 0, question, 0).astype(np.int32), mask=question < 0),
                pa.array([p.problem_id for p in problems], pa.string()),
            ),
            pa.DictionaryArray.from_arrays(
                pa.array(type_code.astype(np.int32)), pa.array(type_names)
            ),
            info,
        ],
        schema=SCHEMA,
    )

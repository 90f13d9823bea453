"""The simulated study's design, shared by both ways of running it.

The settings (:class:`StudyConfig`, validated once), who is in the study and their seeds
(:func:`plan_study`), what every child shares (:func:`build_context`), one child's outcome
(:class:`StudentOutcome`), the study's calendar, and the worker-process helpers. Both the
reference path (:mod:`atpomdp.study.simulate`, which chooses between the paths) and the
vectorised one (:mod:`atpomdp.study.vectorized`) build on this module, so neither imports
the other's module for its shared parts.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from atpomdp.domain import ATPOMDPParams, ParamsError, build_model, load_params
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT, solve_cached
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.study.population import PopulationError, load_population
from atpomdp.study.student import StudentPopulation
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.params_fit import check_tutor_params
from atpomdp.tutoring.session import SessionSettings
from atpomdp.tutoring.vocabulary import CONDITIONS

if TYPE_CHECKING:
    from atpomdp.pomdp.solvers import BoundsSnapshot

DIFFICULTIES = ("by-pretest", "easy", "hard")
ENGINES = ("reference", "vectorized", "auto")
#: ``engine="auto"`` runs the reference path up to this many children per arm.
AUTO_REFERENCE_MAX_PER_ARM = 200
#: The pretest's moment: 2019-01-07 09:00 UTC (ms); session n is ``n * SESSION_SPACING_DAYS`` later.
STUDY_START_MS = 1_546_851_600_000
DAY_MS = 86_400_000
#: Five sessions over about three weeks, as in the study; the posttest on a day of its own.
SESSION_SPACING_DAYS = 4


class StudyConfigError(ValueError):
    """A study setting is not valid; ``field`` names it."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(message)


def _integer(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise StudyConfigError(
            name,
            f"The '{name}' study setting must be an integer >= {minimum}. Got {value!r} instead.",
        )


@dataclass(frozen=True)
class StudyConfig:
    """One simulated study's settings, validated once.

    Attributes
    ----------
    per_arm : int
        Children per condition.
    sessions : int
        Tutoring sessions per child (5 in the study).
    minutes : float
        Length of a session (15).
    conditions : tuple of str
        The arms, from ``pomdp`` and ``fixed``; children are assigned at random, ``per_arm`` each.
    planner_params : str
        The tutor's model: a preset name (``paper``, ``variant``) or a parameter file.
    student_params : str
        The children: a parameter preset or file, a population preset (``paper-calibrated``)
        or a population file (:mod:`atpomdp.study.population`).
    seed : int
        Everything random follows from it.
    variation : float or None
        In [0, 1): how much each child's probabilities vary around ``student_params``;
        ``None``: the population's own (0.15 for a parameter preset or file).
    difficulty : str
        ``by-pretest`` (pretest level 0-1 get the easy sequence, 2-3 the hard one), ``easy`` or
        ``hard``.
    solver_time_limit : float
        Seconds for solving the planner's model when no policy is given (cached on disk).
    engine : str
        ``reference`` (through TutorSession), ``vectorized`` or ``auto``.
    workers : int or None
        Processes for the reference path (``None``: one per core when it pays).
    db : str or None
        A database (SQLite path or URL) to run the reference path against instead of memory.
    """

    per_arm: int
    sessions: int = 5
    minutes: float = 15.0
    conditions: tuple[str, ...] = CONDITIONS
    planner_params: str = "paper"
    student_params: str = "variant"
    seed: int = 0
    variation: float | None = None
    difficulty: str = "by-pretest"
    solver_time_limit: float = DEFAULT_TIME_LIMIT
    engine: str = "auto"
    workers: int | None = None
    db: str | None = None

    def __post_init__(self) -> None:
        _integer("per_arm", self.per_arm, 1)
        _integer("sessions", self.sessions, 1)
        _integer("seed", self.seed, 0)
        if self.workers is not None:
            _integer("workers", self.workers, 1)
        for name in ("minutes", "solver_time_limit"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value <= 0
            ):
                raise StudyConfigError(
                    name,
                    f"The '{name}' study setting must be a positive number. Got {value!r} instead.",
                )
        conditions = tuple(self.conditions)
        if (
            not conditions
            or any(c not in CONDITIONS for c in conditions)
            or len(set(conditions)) != len(conditions)
        ):
            raise StudyConfigError(
                "conditions",
                "The 'conditions' study setting must list distinct conditions from "
                f"{', '.join(CONDITIONS)}. Got {list(conditions)} instead.",
            )
        object.__setattr__(self, "conditions", conditions)
        v = self.variation
        if v is not None and (
            isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0
        ):
            raise StudyConfigError(
                "variation",
                f"The 'variation' study setting must be a number in [0, 1). Got {v!r} instead.",
            )
        if self.difficulty not in DIFFICULTIES:
            raise StudyConfigError(
                "difficulty",
                f"The 'difficulty' study setting must be one of {', '.join(DIFFICULTIES)}. Got "
                f"{self.difficulty!r} instead.",
            )
        if self.engine not in ENGINES:
            raise StudyConfigError(
                "engine",
                f"The 'engine' study setting must be one of {', '.join(ENGINES)}. Got "
                f"{self.engine!r} instead.",
            )
        if self.db is not None and self.engine == "vectorized":
            raise StudyConfigError(
                "db",
                "The 'db' study setting needs the reference engine: the vectorised one does not "
                "use the tutor's store.",
            )

    @property
    def n_students(self) -> int:
        return self.per_arm * len(self.conditions)

    def resolved_engine(self) -> Literal["reference", "vectorized"]:
        """The engine ``auto`` stands for: the reference path for small studies or with a
        database."""
        if self.engine != "auto":
            return self.engine  # type: ignore[return-value]
        if self.db is not None or self.per_arm <= AUTO_REFERENCE_MAX_PER_ARM:
            return "reference"
        return "vectorized"

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["conditions"] = list(self.conditions)
        return out


@dataclass(frozen=True)
class StudentOutcome:
    """One simulated child's study in numbers (``initial_*``/``final_*`` are the hidden truth)."""

    student_id: str
    condition: str
    difficulty_group: str
    pretest_score: float
    pretest_level: int
    posttest_score: float
    nlg: float | None
    initial_knowledge: int
    initial_engagement: int
    final_knowledge: int
    final_engagement: int
    sessions: int
    attempts: int
    right_attempts: int
    help_actions: int


STUDENT_COLUMNS = tuple(StudentOutcome.__dataclass_fields__)


@dataclass(frozen=True)
class StudyPlan:
    """Who is in the study: ids, conditions (balanced, in random order) and per-child seeds."""

    student_ids: tuple[str, ...]
    conditions: tuple[str, ...]
    student_seeds: tuple[np.random.SeedSequence, ...]
    block_seed: np.random.SeedSequence


def plan_study(config: StudyConfig) -> StudyPlan:
    """Random balanced assignment and the seeds, all from ``config.seed``."""
    assignment, students, blocks = np.random.SeedSequence(config.seed).spawn(3)
    arms = np.repeat(np.array(config.conditions), config.per_arm)
    order = np.random.default_rng(assignment).permutation(arms.shape[0])
    width = max(3, len(str(config.n_students)))
    ids = tuple(f"S{i + 1:0{width}d}" for i in range(config.n_students))
    return StudyPlan(
        ids, tuple(str(c) for c in arms[order]), tuple(students.spawn(config.n_students)), blocks
    )


def difficulty_group_for(difficulty: str, pretest_level: int) -> Literal["easy", "hard"]:
    """The problem sequence a child gets (see :attr:`StudyConfig.difficulty`)."""
    if difficulty == "by-pretest":
        return "easy" if pretest_level <= 1 else "hard"
    return difficulty  # type: ignore[return-value]


def session_start_ms(number: int) -> int:
    """When session ``number`` starts (0: the pretest; sessions + 1: the posttest)."""
    return STUDY_START_MS + number * SESSION_SPACING_DAYS * DAY_MS


# --------------------------------------------------------------------------- the shared set-up
@dataclass(frozen=True)
class StudyContext:
    """What every simulated child of a study shares (built once per process)."""

    config: StudyConfig
    planner_params: ATPOMDPParams
    planner_model: TabularPOMDP
    policy: AlphaVectorPolicy
    population: StudentPopulation
    settings: SessionSettings
    bank: ProblemBank


def _load(name: str, field_name: str, *, tutor: bool = False) -> ATPOMDPParams:
    """The parameters ``name``; with ``tutor``, also checked for what the tutor needs."""
    try:
        params = load_params(name)
        if tutor:
            check_tutor_params(params, name)
        return params
    except ParamsError as exc:
        raise StudyConfigError(field_name, f"The '{field_name}' study setting: {exc}") from None


def build_context(
    config: StudyConfig,
    policy: AlphaVectorPolicy | None = None,
    *,
    solver_progress: Callable[[BoundsSnapshot], None] | None = None,
) -> StudyContext:
    """Load both parameter sets, build the planner's model and solve it (cached) unless given."""
    planner_params = _load(config.planner_params, "planner_params", tutor=True)
    try:
        population = load_population(config.student_params, variation=config.variation)
    except (ParamsError, PopulationError) as exc:
        raise StudyConfigError(
            "student_params", f"The 'student_params' study setting: {exc}"
        ) from None
    for name, params in (
        ("planner_params", planner_params),
        ("student_params", population.params),
    ):
        if len(params.knowledge_states) != 4:
            raise StudyConfigError(
                name,
                f"The '{name}' must have 4 knowledge levels (pretest levels are 0-3). Got "
                f"{len(params.knowledge_states)} instead.",
            )
    planner_model = build_model(planner_params)
    if policy is None:
        policy = solve_cached(
            planner_model, time_limit=config.solver_time_limit, progress=solver_progress
        )[0]
    try:
        policy.check_model(planner_model)
    except ValueError as exc:
        raise StudyConfigError(
            "policy", f"The policy does not fit the planner's model: {exc}"
        ) from None
    return StudyContext(
        config=config,
        planner_params=planner_params,
        planner_model=planner_model,
        policy=policy,
        population=population,
        settings=SessionSettings(session_minutes=config.minutes),
        bank=ProblemBank.default(),
    )


def available_cores() -> int:
    return (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    )


@contextmanager
def single_threaded_children() -> Iterator[None]:
    """Worker processes started inside get one BLAS thread each (the cores are shared out
    by processes already, and oversubscribed BLAS threads slow small products badly)."""
    names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {name: os.environ.get(name) for name in names}
    for name in names:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value

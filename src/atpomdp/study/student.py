"""Simulated students whose hidden state is the AT-POMDP's (knowledge, engagement, attempt).

A population is a parameter preset (or file) plus settings for how children differ. Each
child gets probabilities of their own, drawn around the preset's, and a model of their own
(``build_model`` of the child's parameters): the child answers by sampling that model's
transition, while the tutor plans with another (the planner's) model. That gap is the honest
test of a tutoring policy.

**Per-child variation.** Every probability field of the parameter file that the transition
uses (``prob_knowledge_gain``, ``prob_engagement_gain``, ``prob_engagement_loss``,
``prob_correct_answer``, ``prob_correct_answer_after_1_attempt``,
``prob_drop_for_low_engagement``) is drawn per child and entry from a scaled Beta
distribution: a probability ``p`` with upper bound ``c`` becomes ``c * Beta`` with mean
``p / c`` and variance ``variation**2 * (p / c) * (1 - p / c)``, i.e. Beta concentration
``1 / variation**2 - 1``. The bound ``c`` is 1, except for the two gains that the action
multipliers scale (``c = 1 / max multiplier``), so every child's rows stay valid
probabilities and the preset's mean is kept exactly. ``variation = 0`` (or below
:data:`MIN_VARIATION`) gives every child the preset itself; values of 0 or ``c`` stay
fixed. The action multipliers are not varied.

**Answers.** One :meth:`SimulatedStudent.step` is one transition ``s' ~ T_child[a, s, :]``
with ``a`` the help just given (no-action before a first attempt): the attempt component of
``s'`` says whether the answer is right (``A0r``). A wrong answer is a plausible slip
(:func:`plausible_wrong_answer`). The seconds come from :mod:`atpomdp.study.timing`, by the
engagement of ``s'`` (the model's speed observation also depends on ``s'``).

**Tests.** Each of the 8 pretest/posttest questions is scored for accuracy and strategy,
each 1 with a probability set by the child's true knowledge level
(:data:`TEST_ACCURACY`, :data:`TEST_STRATEGY`; the four levels' mean scores are the midpoints
of the engine's pretest bands, so the pretest level is right more often than not).

Between sessions the child's knowledge and engagement carry over unchanged (as the tutor's
belief assumes); a session that ended mid-problem leaves the child on a new problem
(``A1``/``A2`` become ``A0w``: :func:`~atpomdp.tutoring.rules.carry_over_attempts`, the rule
the tutor's belief follows).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from atpomdp.domain import ATPOMDPParams, build_model, load_params
from atpomdp.domain.model import A0R, A0W, A1, A2, LAYOUT
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.study.timing import (
    DEFAULT_TIMING,
    TimingSettings,
    draw_attempt_seconds,
    draw_help_seconds,
    draw_paces,
)
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import TestScore
from atpomdp.tutoring.content.division import DivisionProblem, LongDivisionLayout
from atpomdp.tutoring.content.test_questions import TEST_QUESTIONS
from atpomdp.tutoring.help.tictactoe import CHILD_MARK, ROBOT_MARK, completing_cells

#: P(a test question is answered right), by true knowledge level K0..K3.
TEST_ACCURACY: tuple[float, ...] = (0.15, 0.40, 0.65, 0.90)
#: P(a test question shows the right long-division strategy), by true knowledge level K0..K3.
TEST_STRATEGY: tuple[float, ...] = (0.10, 0.35, 0.60, 0.85)
#: P(a tutorial box is filled right at a try), by true knowledge level K0..K3.
TUTORIAL_STEP_ACCURACY: tuple[float, ...] = (0.50, 0.65, 0.80, 0.95)
#: Share of children at each knowledge level K0..K3 before the first session.
INITIAL_KNOWLEDGE: tuple[float, ...] = (0.40, 0.25, 0.20, 0.15)

#: A variation below this counts as none (the Beta's concentration would overflow).
MIN_VARIATION = 1e-6

SeedLike = int | np.random.SeedSequence | np.random.Generator


def _probabilities(name: str, values: tuple[float, ...], n: int) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != n or not all(np.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        raise ValueError(
            f"The '{name}' of a student population must be {n} probabilities (one per knowledge "
            "level). "
            f"Got {list(values)} instead."
        )
    return values


@dataclass(frozen=True)
class StudentPopulation:
    """How simulated children are drawn (see the module docstring for the distributions).

    Attributes
    ----------
    params : ATPOMDPParams
        The preset the children's probabilities are drawn around.
    variation : float
        In [0, 1): spread of each child's probabilities around the preset's (0: none).
    initial_knowledge : tuple of float
        Share of children at each knowledge level before the first session (sums to 1).
    initial_engagement : float
        Probability that a child is engaged (E1) at the start of the first session.
    test_accuracy, test_strategy : tuple of float
        Per-question probabilities of an accuracy / strategy point, by knowledge level.
    tutorial_step_accuracy : tuple of float
        Probability of filling a tutorial box right at a try, by knowledge level.
    tictactoe_skill : float
        Probability that the child takes a winning or blocking square when there is one.
    timing : TimingSettings
        Attempt and help time distributions.
    """

    params: ATPOMDPParams
    variation: float = 0.15
    initial_knowledge: tuple[float, ...] = INITIAL_KNOWLEDGE
    initial_engagement: float = 0.8
    test_accuracy: tuple[float, ...] = TEST_ACCURACY
    test_strategy: tuple[float, ...] = TEST_STRATEGY
    tutorial_step_accuracy: tuple[float, ...] = TUTORIAL_STEP_ACCURACY
    tictactoe_skill: float = 0.7
    timing: TimingSettings = field(default=DEFAULT_TIMING)

    def __post_init__(self) -> None:
        if not isinstance(self.params, ATPOMDPParams):
            raise TypeError(
                "The 'params' of a student population must be ATPOMDPParams. Got "
                f"{type(self.params).__name__} instead."
            )
        v = self.variation
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
            raise ValueError(
                f"The 'variation' of a student population must be a number in [0, 1). Got {v!r} "
                "instead."
            )
        n_k = self.n_knowledge
        initial = _probabilities("initial_knowledge", self.initial_knowledge, n_k)
        if abs(sum(initial) - 1.0) > 1e-9:
            raise ValueError(
                "The 'initial_knowledge' of a student population must sum to 1. Got "
                f"{list(initial)} instead."
            )
        for name in ("test_accuracy", "test_strategy", "tutorial_step_accuracy"):
            object.__setattr__(self, name, _probabilities(name, getattr(self, name), n_k))
        object.__setattr__(self, "initial_knowledge", initial)
        for name in ("initial_engagement", "tictactoe_skill"):
            p = getattr(self, name)
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
                raise ValueError(
                    f"The '{name}' of a student population must be a probability in [0, 1]. Got "
                    f"{p!r} instead."
                )
        if not isinstance(self.timing, TimingSettings):
            raise TypeError(
                "The 'timing' of a student population must be TimingSettings. Got "
                f"{type(self.timing).__name__} instead."
            )

    @classmethod
    def from_preset(cls, source: str | Path, **settings: Any) -> StudentPopulation:
        """A population around a preset name (``paper``, ``variant``) or a parameter file."""
        return cls(load_params(source), **settings)

    @property
    def n_knowledge(self) -> int:
        return len(self.params.knowledge_states)


# --------------------------------------------------------------------------- child traits
@dataclass(frozen=True)
class ChildTraits:
    """The probabilities and pace of ``n`` children, each array with the children on axis 0.

    Attributes
    ----------
    knowledge_gain : ndarray, shape (n, 2)
        ``prob_knowledge_gain`` by engagement (E0, E1).
    engagement_gain, engagement_loss : ndarray, shape (n, K)
        ``prob_engagement_gain`` / ``prob_engagement_loss`` by knowledge level.
    correct_first, correct_retry : ndarray, shape (n, K)
        ``prob_correct_answer`` / ``prob_correct_answer_after_1_attempt`` by knowledge level.
    drop_low : ndarray, shape (n,)
        ``prob_drop_for_low_engagement``.
    pace : ndarray, shape (n,)
        Time factor (median 1) on every engaged attempt time.
    knowledge_gain_mult, engagement_gain_mult : ndarray, shape (A,)
        The preset's action multipliers (the same for every child).
    """

    knowledge_gain: np.ndarray
    engagement_gain: np.ndarray
    engagement_loss: np.ndarray
    correct_first: np.ndarray
    correct_retry: np.ndarray
    drop_low: np.ndarray
    pace: np.ndarray
    knowledge_gain_mult: np.ndarray
    engagement_gain_mult: np.ndarray

    def __len__(self) -> int:
        return int(self.pace.shape[0])

    def subset(self, index: np.ndarray | slice | int) -> ChildTraits:
        """The traits of some children (an int keeps a length-1 axis)."""
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1)
        per_child = {
            name: getattr(self, name)[index]
            for name in (
                "knowledge_gain",
                "engagement_gain",
                "engagement_loss",
                "correct_first",
                "correct_retry",
                "drop_low",
                "pace",
            )
        }
        return ChildTraits(
            **per_child,
            knowledge_gain_mult=self.knowledge_gain_mult,
            engagement_gain_mult=self.engagement_gain_mult,
        )

    def params_of(self, i: int, base: ATPOMDPParams) -> ATPOMDPParams:
        """Child ``i``'s own parameter set: ``base`` with the child's probabilities, validated."""
        data = base.model_dump()
        data.update(
            prob_knowledge_gain=[float(x) for x in self.knowledge_gain[i]],
            prob_engagement_gain=[float(x) for x in self.engagement_gain[i]],
            prob_engagement_loss=[float(x) for x in self.engagement_loss[i]],
            prob_correct_answer=[float(x) for x in self.correct_first[i]],
            prob_correct_answer_after_1_attempt=[float(x) for x in self.correct_retry[i]],
            prob_drop_for_low_engagement=float(self.drop_low[i]),
        )
        return ATPOMDPParams.model_validate(data)


def _draw_around(
    rng: np.random.Generator, p: np.ndarray, cap: float, variation: float, n: int
) -> np.ndarray:
    """``n`` draws of each entry of ``p`` from ``cap * Beta`` with mean ``p`` (shape (n,
    *p.shape))."""
    p = np.asarray(p, dtype=float)
    out = np.broadcast_to(p, (n, *p.shape)).copy()
    if variation < MIN_VARIATION:
        return out
    q = p / cap
    free = (q > 0.0) & (q < 1.0)
    concentration = 1.0 / variation**2 - 1.0
    a = np.where(free, q * concentration, 1.0)
    b = np.where(free, (1.0 - q) * concentration, 1.0)
    draws = cap * rng.beta(a, b, size=(n, *p.shape))
    return np.where(free, draws, out)


def _cap(multipliers: list[float]) -> float:
    """The largest probability that no multiplier pushes past 1."""
    top = max(multipliers)
    return 1.0 if top <= 1.0 else 1.0 / top


def draw_traits(population: StudentPopulation, rng: np.random.Generator, n: int) -> ChildTraits:
    """``n`` children's probabilities and paces, drawn around the population's preset."""
    p, v = population.params, float(population.variation)
    k_cap = _cap(p.action_prob_knowledge_gain_mult)
    e_cap = _cap(p.action_prob_engagement_gain_mult)
    return ChildTraits(
        knowledge_gain=_draw_around(rng, np.array(p.prob_knowledge_gain), k_cap, v, n),
        engagement_gain=_draw_around(rng, np.array(p.prob_engagement_gain), e_cap, v, n),
        engagement_loss=_draw_around(rng, np.array(p.prob_engagement_loss), 1.0, v, n),
        correct_first=_draw_around(rng, np.array(p.prob_correct_answer), 1.0, v, n),
        correct_retry=_draw_around(rng, np.array(p.prob_correct_answer_after_1_attempt), 1.0, v, n),
        drop_low=_draw_around(rng, np.array(p.prob_drop_for_low_engagement), 1.0, v, n),
        pace=draw_paces(rng, n, population.timing),
        knowledge_gain_mult=np.array(p.action_prob_knowledge_gain_mult, dtype=float),
        engagement_gain_mult=np.array(p.action_prob_engagement_gain_mult, dtype=float),
    )


def draw_initial_states(
    population: StudentPopulation, rng: np.random.Generator, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Knowledge (0..K-1) and engagement (0/1) of ``n`` children before the first session."""
    knowledge = rng.choice(
        population.n_knowledge, size=n, p=np.asarray(population.initial_knowledge)
    )
    engagement = (rng.random(n) < population.initial_engagement).astype(np.int64)
    return knowledge.astype(np.int64), engagement


# --------------------------------------------------------------------------- the transition
def next_state_probabilities(
    traits: ChildTraits,
    knowledge: np.ndarray,
    engagement: np.ndarray,
    attempt: np.ndarray,
    action: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The child's transition in factored form, for children ``0..n-1`` of ``traits``.

    ``build_model``'s ``T[a, s, :]`` is a product of a knowledge, an engagement and an
    attempt factor normalised together, which equals the product of the three factors each
    normalised on its own. Returns ``(p_knowledge (n, K), p_engaged (n,), p_right (n,))``:
    the distribution of the next knowledge level, the probability that the next engagement
    is E1 and the probability that the attempt is right (the next attempt component A0r).
    """
    n = len(traits)
    rows = np.arange(n)
    knowledge = np.asarray(knowledge, dtype=np.int64)
    engagement = np.asarray(engagement, dtype=np.int64)
    attempt = np.asarray(attempt, dtype=np.int64)
    action = np.asarray(action, dtype=np.int64)
    n_k = traits.engagement_gain.shape[1]
    gain = traits.knowledge_gain[rows, engagement] * traits.knowledge_gain_mult[action]  # (n,)
    jump = np.arange(n_k)[None, :] - knowledge[:, None]  # (n, K): levels gained
    stay = np.where(knowledge == n_k - 1, 1.0, 1.0 - gain)
    weights = np.where(
        jump > 0, gain[:, None] ** np.maximum(jump, 1), np.where(jump == 0, stay[:, None], 0.0)
    )
    p_knowledge = weights / weights.sum(axis=1, keepdims=True)
    up = traits.engagement_gain[rows, knowledge] * traits.engagement_gain_mult[action]
    down = traits.engagement_loss[rows, knowledge]
    p_engaged = np.where(engagement == 0, up, 1.0 - down)
    first = (attempt == A0R) | (attempt == A0W)
    p_right = np.where(
        first, traits.correct_first[rows, knowledge], traits.correct_retry[rows, knowledge]
    )
    p_right = p_right * np.where(engagement == 0, traits.drop_low, 1.0)
    return p_knowledge, p_engaged, p_right


def sample_next_states(
    rng: np.random.Generator,
    traits: ChildTraits,
    knowledge: np.ndarray,
    engagement: np.ndarray,
    attempt: np.ndarray,
    action: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One transition for each of the ``n`` children of ``traits``: ``(k', e', attempt')``."""
    p_knowledge, p_engaged, p_right = next_state_probabilities(
        traits, knowledge, engagement, attempt, action
    )
    u = rng.random((3, len(traits)))
    cumulative = np.cumsum(p_knowledge, axis=1)
    new_knowledge = np.minimum((u[0][:, None] >= cumulative).sum(axis=1), p_knowledge.shape[1] - 1)
    new_engagement = (u[1] < p_engaged).astype(np.int64)
    right = u[2] < p_right
    return new_knowledge.astype(np.int64), new_engagement, rules.next_attempts(attempt, right)


# --------------------------------------------------------------------------- answers and tests
def plausible_wrong_answer(problem: DivisionProblem, rng: np.random.Generator) -> tuple[str, str]:
    """A wrong answer a child might give, and its kind.

    Kinds: ``quotient-digit`` (one quotient digit off by one), ``remainder`` (a wrong
    remainder), ``forgot-remainder`` (the quotient alone when there is a remainder) and
    ``quotient`` (the quotient off by one, remainder kept). The answer always parses and is
    always wrong.
    """
    q, r, d = problem.quotient, problem.remainder, problem.divisor
    options: list[tuple[str, int, int]] = []
    for power in range(len(str(q))):
        for delta in (-1, 1):
            digit = (q // 10**power) % 10
            if 0 <= digit + delta <= 9 and q + delta * 10**power >= 0:
                options.append(("quotient-digit", q + delta * 10**power, r))
    if d >= 2:
        options.extend(("remainder", q, other) for other in range(d) if other != r)
    if r > 0:
        options.append(("forgot-remainder", q, 0))
    options.extend(("quotient", q + delta, r) for delta in (-1, 1) if q + delta >= 0)
    kinds = sorted({kind for kind, _, _ in options})
    kind = kinds[int(rng.integers(len(kinds)))]
    of_kind = [(a, b) for k, a, b in options if k == kind and (a, b) != (q, r)]
    quotient, remainder = of_kind[int(rng.integers(len(of_kind)))]
    return (f"{quotient} R {remainder}" if remainder else str(quotient)), kind


def draw_test_points(
    rng: np.random.Generator,
    knowledge: np.ndarray,
    population: StudentPopulation,
    n_questions: int = len(TEST_QUESTIONS),
) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy and strategy points (0/1), each shape (n, n_questions), for children at
    ``knowledge``."""
    knowledge = np.asarray(knowledge, dtype=np.int64)
    u = rng.random((2, knowledge.shape[0], n_questions))
    accuracy = u[0] < np.asarray(population.test_accuracy)[knowledge][:, None]
    strategy = u[1] < np.asarray(population.test_strategy)[knowledge][:, None]
    return accuracy.astype(np.int64), strategy.astype(np.int64)


@lru_cache(maxsize=256)
def _layout(dividend: int, divisor: int) -> LongDivisionLayout:
    return DivisionProblem("example", dividend, divisor, 1).layout()


def _generator(seed: SeedLike) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer, np.random.SeedSequence)):
        raise ValueError(
            "A student's 'seed' must be an int, a SeedSequence or a numpy Generator. Got "
            f"{seed!r} instead."
        )
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------- one student
class SimulatedStudent:
    """One simulated child, with a Gymnasium-like interface for driving a real tutor session.

    - :meth:`reset` draws a new child (own probabilities, pace, initial knowledge and
      engagement, own model) and returns ``(observation, info)``: the observation is what a
      study sees of a new child, ``{"pretest": TestScore}``; ``info`` is the hidden truth.
    - :meth:`begin_session` at the start of each tutoring session.
    - :meth:`step` ``(tutor_action, problem) -> (answer_text, seconds, info)``: one attempt at
      ``problem`` after the help ``tutor_action`` (no-action before a first attempt).
    - :meth:`help_seconds`, :meth:`tutorial_entry`, :meth:`tictactoe_move`: the time a help
      action takes and the child's inputs to the interactive ones (read from the help's view).
    - :meth:`take_test` for the posttest.

    All randomness comes from the generator given by ``seed`` (here or at :meth:`reset`).

    Examples
    --------
    >>> from atpomdp.tutoring.content.division import DivisionProblem
    >>> child = SimulatedStudent(StudentPopulation.from_preset("variant"), seed=7)
    >>> observation, info = child.reset()
    >>> sorted(observation), info["attempt"]
    (['pretest'], 0)
    >>> answer, seconds, info = child.step(HelpAction.NO_ACTION, DivisionProblem("p", 84, 4, 2))
    >>> info["correct"] == (answer == "21"), seconds > 0
    (True, True)
    """

    def __init__(self, population: StudentPopulation, *, seed: SeedLike | None = None) -> None:
        if not isinstance(population, StudentPopulation):
            raise TypeError(
                f"A SimulatedStudent needs a StudentPopulation. Got {type(population).__name__} "
                "instead."
            )
        self.population = population
        self._rng: np.random.Generator | None = None if seed is None else _generator(seed)
        self.traits: ChildTraits | None = None
        self.model: TabularPOMDP | None = None
        self.knowledge = self.engagement = self.attempt = 0

    # ------------------------------------------------------------------ reading
    @property
    def rng(self) -> np.random.Generator:
        if self._rng is None:
            raise ValueError(
                "A SimulatedStudent needs a seed: pass seed= to the constructor or to reset()."
            )
        return self._rng

    @property
    def state(self) -> int:
        """The hidden state's index in the model (:data:`~atpomdp.domain.model.LAYOUT`)."""
        return int(LAYOUT.index(self.knowledge, self.engagement, self.attempt))

    def _info(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "knowledge": self.knowledge,
            "engagement": self.engagement,
            "attempt": self.attempt,
        }

    def _require_child(self) -> tuple[ChildTraits, TabularPOMDP]:
        if self.traits is None or self.model is None:
            raise RuntimeError("Call reset() before using a SimulatedStudent.")
        return self.traits, self.model

    # ------------------------------------------------------------------ the interface
    def reset(
        self,
        seed: SeedLike | None = None,
        *,
        traits: ChildTraits | None = None,
        knowledge: int | None = None,
        engagement: int | None = None,
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """A new child; ``traits`` (one child), ``knowledge`` and ``engagement`` override the
        draws."""
        if seed is not None:
            self._rng = _generator(seed)
        rng = self.rng
        drawn = draw_traits(self.population, rng, 1) if traits is None else traits.subset(0)
        k0, e0 = draw_initial_states(self.population, rng, 1)
        child_params = drawn.params_of(0, self.population.params)
        self.traits = drawn
        self.model = build_model(child_params)
        self.knowledge = int(k0[0]) if knowledge is None else int(knowledge)
        self.engagement = int(e0[0]) if engagement is None else int(engagement)
        if not 0 <= self.knowledge < self.population.n_knowledge or self.engagement not in (0, 1):
            raise ValueError(
                f"A child's 'knowledge' must be in 0..{self.population.n_knowledge - 1} and "
                "'engagement' 0 or 1. "
                f"Got {self.knowledge!r} and {self.engagement!r} instead."
            )
        self.attempt = A0R
        pretest = self.take_test()
        return {"pretest": pretest}, {**self._info(), "params": child_params}

    def begin_session(self) -> None:
        """A new session starts on a new problem (an unfinished one is not resumed)."""
        self.attempt = int(rules.carry_over_attempts(np.array([self.attempt]))[0])

    def step(
        self, tutor_action: HelpAction, problem: DivisionProblem
    ) -> tuple[str, float, dict[str, Any]]:
        """One attempt at ``problem`` after the help ``tutor_action``.

        Returns the typed answer, the seconds it took and ``info`` (``correct``, the new
        hidden state and, for a wrong answer, the kind of slip).
        """
        traits, model = self._require_child()
        action = HelpAction(tutor_action)
        retry = self.attempt in (A1, A2)
        row = model.T[int(action), self.state]
        next_state = int(self.rng.choice(row.shape[0], p=row))
        self.knowledge, self.engagement, self.attempt = LAYOUT.parts(next_state)
        correct = self.attempt == A0R
        seconds = float(
            draw_attempt_seconds(
                self.rng,
                traits.pace,
                np.array([problem.level]),
                np.array([retry]),
                np.array([self.engagement == 1]),
                self.population.timing,
            )[0]
        )
        if correct:
            answer, kind = problem.answer_text, None
        else:
            answer, kind = plausible_wrong_answer(problem, self.rng)
        return answer, seconds, {**self._info(), "correct": correct, "slip": kind, "action": action}

    def help_seconds(self, action: HelpAction) -> float:
        """How long the help ``action`` takes this time (seconds)."""
        return float(
            draw_help_seconds(self.rng, np.array([int(action)]), self.population.timing)[0]
        )

    def tutorial_entry(self, view: dict[str, Any]) -> str:
        """The child's entry for the current box of a running interactive tutorial.

        ``view`` is the tutorial's view (``session.view()["help"]["view"]``); the child fills
        the box right with :attr:`StudentPopulation.tutorial_step_accuracy` of their level,
        else enters a number one off.
        """
        example = view["example"]
        value = (
            _layout(int(example["dividend"]), int(example["divisor"]))
            .box(view["current_box"])
            .value
        )
        if self.rng.random() < self.population.tutorial_step_accuracy[self.knowledge]:
            return str(value)
        return str(value + 1 if value == 0 or self.rng.random() < 0.5 else value - 1)

    def tictactoe_move(self, view: dict[str, Any]) -> str:
        """The child's square (``"0"``..``"8"``) in a running tic-tac-toe break (its view)."""
        cells = tuple(view["cells"])
        legal = list(view["legal_moves"])
        if self.rng.random() < self.population.tictactoe_skill:
            for mark in (CHILD_MARK, ROBOT_MARK):  # win if possible, else block
                wins = completing_cells(cells, mark)
                if wins:
                    return str(wins[0])
        return str(legal[int(self.rng.integers(len(legal)))])

    def take_test(self) -> TestScore:
        """The 8-question test at the child's current knowledge level."""
        accuracy, strategy = draw_test_points(self.rng, np.array([self.knowledge]), self.population)
        return TestScore(tuple(int(x) for x in accuracy[0]), tuple(int(x) for x in strategy[0]))

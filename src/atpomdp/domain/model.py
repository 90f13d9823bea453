"""Build the 32-state AT-POMDP exactly as the original parameters define it.

State index = knowledge * 8 + engagement * 4 + attempt, with knowledge K0..K3, engagement
E0 (low) / E1 (high) and attempt A0r (first attempt, previous problem right), A0w (first
attempt, previous problem wrong), A1 (second attempt), A2 (third attempt). Observation index
= correctness * 3 + speed (R-slow, R-med, R-fast, W-slow, W-med, W-fast).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from atpomdp.domain.params import ATPOMDPParams
from atpomdp.pomdp.model import TabularPOMDP

ATTEMPT_NAMES = ("A0r", "A0w", "A1", "A2")
A0R, A0W, A1, A2 = range(4)
#: After a wrong answer the attempt moves on: A0r/A0w -> A1 -> A2 -> A0w (next problem).
NEXT_ATTEMPT_AFTER_WRONG = (A1, A1, A2, A0W)
ACTION_NAMES = (
    "no-action",
    "interactive-tutorial",
    "worked-example",
    "hint",
    "think-aloud",
    "break",
)
OBSERVATION_NAMES = ("R-slow", "R-med", "R-fast", "W-slow", "W-med", "W-fast")


@dataclass(frozen=True)
class StateLayout:
    """The order of the AT-POMDP's states: the one place the index arithmetic is written.

    ``state = (knowledge * n_engagement + engagement) * n_attempt + attempt``; with the paper's
    4 knowledge levels, 2 engagement levels and 4 attempt kinds, ``knowledge * 8 + engagement
    * 4 + attempt``. Every method takes ints or integer arrays of any (broadcastable) shape.
    A belief array has the states on its last axis: shape ``(..., n_states)``.
    """

    n_knowledge: int = 4
    n_engagement: int = 2
    n_attempt: int = len(ATTEMPT_NAMES)

    @classmethod
    def of(cls, params: ATPOMDPParams) -> StateLayout:
        """The layout of the model ``build_model(params)`` builds."""
        return cls(
            len(params.knowledge_states), len(params.engagement_states), len(params.attempt_states)
        )

    @property
    def n_states(self) -> int:
        return self.n_knowledge * self.n_engagement * self.n_attempt

    def index(self, knowledge: Any, engagement: Any, attempt: Any) -> Any:
        """The state index of (knowledge, engagement, attempt)."""
        return (knowledge * self.n_engagement + engagement) * self.n_attempt + attempt

    def parts(self, state: Any) -> tuple[Any, Any, Any]:
        """``(knowledge, engagement, attempt)`` of a state index."""
        knowledge, rest = divmod(state, self.n_engagement * self.n_attempt)
        engagement, attempt = divmod(rest, self.n_attempt)
        return knowledge, engagement, attempt

    def states(self) -> list[tuple[int, int, int]]:
        """Every state's ``(knowledge, engagement, attempt)``, in index order."""
        return list(
            itertools.product(
                range(self.n_knowledge), range(self.n_engagement), range(self.n_attempt)
            )
        )

    def grid(self, beliefs: np.ndarray) -> np.ndarray:
        """``beliefs`` (..., S) viewed as (..., knowledge, engagement, attempt)."""
        return beliefs.reshape(
            *beliefs.shape[:-1], self.n_knowledge, self.n_engagement, self.n_attempt
        )

    def attempt_states(self, attempt: int) -> np.ndarray:
        """The states on attempt kind ``attempt``, shape (K * E,), knowledge-major."""
        k, e = np.divmod(np.arange(self.n_knowledge * self.n_engagement), self.n_engagement)
        return np.asarray(self.index(k, e, attempt), dtype=np.int64)

    def knowledge_marginal(self, beliefs: np.ndarray) -> np.ndarray:
        """P(knowledge level), shape (..., K), for beliefs (..., S)."""
        marginal: np.ndarray = self.grid(np.asarray(beliefs, dtype=float)).sum(axis=(-2, -1))
        return marginal

    def engagement_marginal(self, beliefs: np.ndarray) -> np.ndarray:
        """P(engagement level), shape (..., E), for beliefs (..., S)."""
        marginal: np.ndarray = self.grid(np.asarray(beliefs, dtype=float)).sum(axis=(-3, -1))
        return marginal

    def attempt_marginal(self, beliefs: np.ndarray) -> np.ndarray:
        """P(attempt kind), shape (..., n_attempt), for beliefs (..., S)."""
        marginal: np.ndarray = self.grid(np.asarray(beliefs, dtype=float)).sum(axis=(-3, -2))
        return marginal


#: The paper's layout: 4 knowledge levels, 2 engagement levels, 4 attempt kinds (32 states).
LAYOUT = StateLayout()


def state_index(
    knowledge: int, engagement: int, attempt: int, n_engagement: int = 2, n_attempt: int = 4
) -> int:
    """The state index in a layout with ``n_engagement`` x ``n_attempt`` (the paper's by
    default)."""
    return int(StateLayout(1, n_engagement, n_attempt).index(knowledge, engagement, attempt))


def state_name(params: ATPOMDPParams, s: int) -> str:
    k, e, att = StateLayout.of(params).parts(s)
    return (
        f"{params.knowledge_states[k]}-{params.engagement_states[e]}-{params.attempt_states[att]}"
    )


#: The parameter fields that define T and O, in the order :func:`transition_and_observation` takes
#: them.
PROBABILITY_FIELDS = (
    "prob_knowledge_gain",
    "action_prob_knowledge_gain_mult",
    "prob_engagement_gain",
    "action_prob_engagement_gain_mult",
    "prob_engagement_loss",
    "prob_correct_answer",
    "prob_correct_answer_after_1_attempt",
    "prob_drop_for_low_engagement",
    "prob_speeds_for_high_engagement",
    "prob_speeds_for_low_engagement",
    "action_speed_multipliers",
)


def probability_arrays(params: ATPOMDPParams) -> dict[str, np.ndarray]:
    """The fields of :data:`PROBABILITY_FIELDS` as float arrays (the drop probability a 0-d
    array)."""
    return {name: np.asarray(getattr(params, name), dtype=float) for name in PROBABILITY_FIELDS}


def transition_and_observation(p: Mapping[str, Any], xp: Any = np) -> tuple[Any, Any]:
    """``T[a, s, s']`` and ``O[a, s', o]`` from the arrays of :data:`PROBABILITY_FIELDS`.

    The one statement of how the parameters become the model (the semantics are in the module
    docstring of :mod:`atpomdp.domain` and the reference notes). ``xp`` is the array namespace:
    numpy, or a drop-in such as ``autograd.numpy`` when the fitting code differentiates the
    likelihood through this function; only broadcasting, ``where`` and ``stack`` are used, no
    assignment into arrays. Shapes: ``p["prob_knowledge_gain"]`` (2,), the action multipliers
    (A,), the per-knowledge fields (K,), the drop probability (), the speed lists (SP,),
    ``action_speed_multipliers`` (A, SP); T is (A, S, S) and O is (A, S, 2 * SP) with
    S = 8 K.
    """
    r = xp.reshape  # traced arrays get new axes by reshape only (autograd's indexing gradient
    # does not broadcast back through ``x[:, None]``)
    gain_mult = p["action_prob_knowledge_gain_mult"]
    n_a, n_k = gain_mult.shape[0], p["prob_correct_answer"].shape[0]
    n_s = n_k * 8
    top = n_k - 1
    # Knowledge factor W_k[a, k, e, k']: a jump of d > 0 levels has weight g**d, staying 1 - g.
    gain = r(p["prob_knowledge_gain"], (1, 1, 2, 1)) * r(gain_mult, (n_a, 1, 1, 1))  # (A, 1, E, 1)
    level = np.arange(n_k)
    jump = (level[None, :] - level[:, None])[None, :, None, :]  # (1, K, 1, K'): k' - k
    stay = xp.where(level[None, :, None, None] == top, 1.0, 1.0 - gain)  # (A, K, E, 1)
    w_knowledge = xp.where(
        jump > 0, _power(gain, np.maximum(jump, 1), xp), xp.where(jump == 0, stay, 0.0)
    )
    # Engagement factor W_e[a, k, e, e'] (knowledge of the start state).
    up = r(p["prob_engagement_gain"], (1, n_k)) * r(p["action_prob_engagement_gain_mult"], (n_a, 1))
    down = r(p["prob_engagement_loss"], (1, n_k)) * np.ones((n_a, 1))  # (A, K)
    from_low = xp.stack([1.0 - up, up], axis=-1)  # (A, K, E')
    from_high = xp.stack([down, 1.0 - down], axis=-1)
    w_engagement = xp.stack([from_low, from_high], axis=2)  # (A, K, E, E')
    # Attempt factor W_att[k, e, att, att']: right goes to A0r, wrong to the next attempt kind.
    first = np.array([1.0, 1.0, 0.0, 0.0])  # A0r, A0w are first attempts
    p_right = r(p["prob_correct_answer"], (n_k, 1)) * first + r(
        p["prob_correct_answer_after_1_attempt"], (n_k, 1)
    ) * (1.0 - first)  # (K, ATT)
    low = np.array([1.0, 0.0])  # E0
    drop = r(p["prob_drop_for_low_engagement"], (1,)) * low + (1.0 - low)  # (E,)
    p_right = r(p_right, (n_k, 1, 4)) * r(drop, (1, 2, 1))  # (K, E, ATT)
    to_right = (np.arange(4) == A0R).astype(float)  # (ATT',)
    to_wrong = (np.arange(4)[None, :] == np.array(NEXT_ATTEMPT_AFTER_WRONG)[:, None]).astype(float)
    p_right = r(p_right, (n_k, 2, 4, 1))
    w_attempt = p_right * to_right + (1.0 - p_right) * to_wrong  # (K, E, ATT, ATT')
    T = (
        r(w_knowledge, (n_a, n_k, 2, 1, n_k, 1, 1))
        * r(w_engagement, (n_a, n_k, 2, 1, 1, 2, 1))
        * r(w_attempt, (1, n_k, 2, 4, 1, 1, 4))
    )  # (A, K, E, ATT, K', E', ATT')
    T = r(T, (n_a, n_s, n_s))
    T = T / xp.sum(T, axis=2, keepdims=True)
    # O[a, (k', e', att'), (c, sp)]: correctness is certain from att', speed by e' and action.
    n_sp = p["prob_speeds_for_high_engagement"].shape[0]
    base = xp.stack(
        [p["prob_speeds_for_low_engagement"], p["prob_speeds_for_high_engagement"]]
    )  # (E', SP)
    speed = r(base, (1, 2, n_sp)) * r(p["action_speed_multipliers"], (n_a, 1, n_sp))  # (A, E', SP)
    speed = speed / xp.sum(speed, axis=2, keepdims=True)
    correctness = np.stack([to_right, 1.0 - to_right], axis=1)  # (ATT', C)
    O = r(speed, (n_a, 1, 2, 1, 1, n_sp)) * np.ones((1, n_k, 1, 1, 1, 1)) * correctness[:, :, None]
    O = r(O, (n_a, n_s, 2 * n_sp))
    return T, O


def _power(base: Any, exponent: np.ndarray, xp: Any) -> Any:
    """``base ** exponent``, broadcast. With numpy, C's ``pow`` elementwise: numpy's own
    vectorised power differs from it in the last bit for exponents above 2, and the model's
    numbers (and the cached policies keyed by them) must not depend on the CPU's vector unit."""
    if xp is np:
        base, exponent = np.broadcast_arrays(np.asarray(base, dtype=float), exponent)
        return np.frompyfunc(math.pow, 2, 1)(base, exponent).astype(float)
    return base**exponent


def build_model(params: ATPOMDPParams, b0: np.ndarray | None = None) -> TabularPOMDP:
    """The AT-POMDP for ``params``; ``b0`` defaults to uniform over the ``*-A0r`` states."""
    n_k, n_e, n_att = (
        len(params.knowledge_states),
        len(params.engagement_states),
        len(params.attempt_states),
    )
    n_a = len(params.actions)
    layout = StateLayout(n_k, n_e, n_att)
    n_s = layout.n_states
    top = n_k - 1
    states = layout.states()
    T, O = transition_and_observation(probability_arrays(params))

    R = np.zeros((n_a, n_s, n_s))
    for a in range(n_a):
        for s, (k, e, att) in enumerate(states):
            for s2, (k2, e2, att2) in enumerate(states):
                r = 0.0
                if k2 > k:
                    r += params.knowledge_reward * (k2 - k)
                r += params.engagement_reward * (e2 - e)
                if k == top and k2 == top and e == 1 and e2 == 1:
                    r += params.end_state_remain_reward
                r += params.action_rewards[a]
                if a != 0 and att in (A0R, A0W):
                    r += params.reward_for_first_attempt_actions
                R[a, s, s2] = r

    names = [state_name(params, s) for s in range(n_s)]
    observations = [f"{c}-{sp}" for c in params.correctness_obs for sp in params.speed_obs]
    if b0 is None:
        b0 = uniform_first_attempt_belief(params)
    return TabularPOMDP(
        T=T,
        O=O,
        R=R,
        b0=b0,
        discount=params.discount,
        states=tuple(names),
        actions=tuple(params.actions),
        observations=tuple(observations),
    )


def uniform_first_attempt_belief(params: ATPOMDPParams) -> np.ndarray:
    """Uniform over every knowledge and engagement level, on attempt A0r."""
    layout = StateLayout.of(params)
    b = np.zeros(layout.n_states)
    b[layout.attempt_states(A0R)] = 1.0
    uniform: np.ndarray = b / b.sum()
    return uniform


def deployed_initial_belief(
    params: ATPOMDPParams, pretest_level: int, confidence: float = 0.7
) -> np.ndarray:
    """The deployed rule: ``confidence`` on the pretest knowledge level (engaged, A0r), the
    rest spread evenly over the other knowledge levels (engaged, A0r)."""
    n_k = len(params.knowledge_states)
    if (
        isinstance(pretest_level, bool)
        or not isinstance(pretest_level, (int, np.integer))
        or not 0 <= pretest_level < n_k
    ):
        raise ValueError(
            f"The 'pretest_level' of deployed_initial_belief must be an integer in 0..{n_k - 1}. "
            f"Got {pretest_level!r} instead."
        )
    if not 0.0 <= confidence <= 1.0:
        raise ValueError(
            "The 'confidence' of deployed_initial_belief must be a float in [0, 1]. Got "
            f"{confidence!r} instead."
        )
    if n_k == 1 and confidence != 1.0:
        raise ValueError(
            "With a single knowledge level there is no other level to spread 1 - confidence over; "
            f"the 'confidence' must be 1.0. Got {confidence!r} instead."
        )
    layout = StateLayout.of(params)
    b = np.zeros(layout.n_states)
    for k in range(n_k):
        b[layout.index(k, 1, A0R)] = (
            confidence if k == pretest_level else (1.0 - confidence) / (n_k - 1)
        )
    return b

"""Simulating a policy in a POMDP, step by step or for Monte-Carlo evaluation.

Randomness comes only from the generator (or seed) passed in; the global numpy random state is
never used. One step: the policy picks a = action(b); then s' ~ T[a, s, :], o ~ O[a, s', :],
the reward is R[a, s, s', o] and the belief is updated with (a, o).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from atpomdp.pomdp.belief import ImpossibleObservationError, update_belief
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy, Policy

SimulationMethod = Literal["auto", "loop", "vectorised"]
#: Belief rows may sum to 1 within this much.
_BELIEF_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Step:
    """One simulated step.

    Attributes
    ----------
    state : int
        The true state s when the action was chosen.
    belief : ndarray, shape (S,)
        The belief the action was chosen at (read-only).
    action : int
        a = policy.action(belief).
    observation : int
        o ~ O[a, next_state, :].
    reward : float
        R[a, state, next_state, observation].
    next_state : int
        s' ~ T[a, state, :].
    """

    state: int
    belief: np.ndarray
    action: int
    observation: int
    reward: float
    next_state: int


def as_generator(rng: np.random.Generator | int) -> np.random.Generator:
    """A generator from a seed, or the generator itself; anything else is refused."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise TypeError(
        "The 'rng' argument must be a numpy.random.Generator or an integer seed."
        f" Got {rng!r} instead."
    )


def stepthrough(
    model: TabularPOMDP,
    policy: Policy,
    rng: np.random.Generator | int,
    *,
    belief: np.ndarray | None = None,
    state: int | None = None,
    max_steps: int = 100,
) -> Iterator[Step]:
    """Yield up to ``max_steps`` steps of ``policy`` acting in ``model``.

    The episode starts from ``belief`` (default ``model.b0``); the true start state is
    ``state`` if given, else drawn from that belief. The generator is consumed in a fixed order
    (start state, then per step next state and observation), so a seed fixes the trajectory.
    """
    generator = as_generator(rng)
    start_belief = _start_belief(model, belief)
    _check_max_steps(max_steps)
    start_state = None if state is None else model.index("state", state)
    # Arguments are checked above, when called; the steps run when iterated.
    return _steps(model, policy, generator, start_belief, start_state, max_steps)


def _steps(
    model: TabularPOMDP,
    policy: Policy,
    generator: np.random.Generator,
    current_belief: np.ndarray,
    start_state: int | None,
    max_steps: int,
) -> Iterator[Step]:
    current_state = _sample(generator, current_belief) if start_state is None else start_state
    for _ in range(max_steps):
        action = int(policy.action(current_belief))
        next_state = _sample(generator, model.T[action, current_state])
        observation = _sample(generator, model.O[action, next_state])
        reward = float(model.R[action, current_state, next_state, observation])
        shown = current_belief.copy()
        shown.setflags(write=False)
        yield Step(current_state, shown, action, observation, reward, next_state)
        current_belief = update_belief(model, current_belief, action, observation)
        current_state = next_state


def discounted_return(
    model: TabularPOMDP,
    policy: Policy,
    rng: np.random.Generator | int,
    n_episodes: int,
    max_steps: int,
    *,
    belief: np.ndarray | None = None,
    method: SimulationMethod = "auto",
) -> tuple[float, float]:
    """Monte-Carlo estimate of the policy's discounted return: (mean, standard error).

    See :func:`episode_returns` for the arguments; needs at least two episodes.
    """
    if (
        isinstance(n_episodes, (int, np.integer))
        and not isinstance(n_episodes, bool)
        and n_episodes < 2
    ):
        raise ValueError(
            "The 'n_episodes' argument of discounted_return must be an integer >= 2 (a standard "
            f"error needs two episodes). Got {n_episodes!r} instead."
        )
    returns = episode_returns(
        model, policy, rng, n_episodes, max_steps, belief=belief, method=method
    )
    return float(returns.mean()), float(returns.std(ddof=1) / np.sqrt(len(returns)))


def episode_returns(
    model: TabularPOMDP,
    policy: Policy,
    rng: np.random.Generator | int,
    n_episodes: int,
    max_steps: int,
    *,
    belief: np.ndarray | None = None,
    method: SimulationMethod = "auto",
) -> np.ndarray:
    """Discounted returns Σ_{t < max_steps} γ^t r_t of ``n_episodes`` episodes, shape (E,).

    Episodes are truncated after ``max_steps`` steps, so the mean estimates a value that
    differs from the infinite-horizon one by at most γ^max_steps · max|R| / (1 - γ).
    Every episode starts from ``belief`` (default ``model.b0``) with its state drawn from it.

    ``method="loop"`` runs :func:`stepthrough` per episode (any policy). ``"vectorised"``
    simulates all episodes at once and needs an :class:`AlphaVectorPolicy`; it draws its random
    numbers in another order, so it agrees with the loop in distribution, not draw by draw.
    ``"auto"`` picks the vectorised path whenever the policy allows it.
    """
    generator = as_generator(rng)
    if (
        isinstance(n_episodes, bool)
        or not isinstance(n_episodes, (int, np.integer))
        or n_episodes < 1
    ):
        raise ValueError(
            f"The 'n_episodes' argument must be an integer >= 1. Got {n_episodes!r} instead."
        )
    _check_max_steps(max_steps)
    if method not in ("auto", "loop", "vectorised"):
        raise ValueError(
            f"The 'method' argument must be 'auto', 'loop' or 'vectorised'. Got {method!r} instead."
        )
    vectorisable = isinstance(policy, AlphaVectorPolicy)
    if method == "vectorised" and not vectorisable:
        raise TypeError(
            "method='vectorised' needs an AlphaVectorPolicy;"
            f" got a {type(policy).__name__}. Use method='loop'."
        )
    if method == "vectorised" or (method == "auto" and vectorisable):
        return _vectorised_returns(model, policy, generator, int(n_episodes), max_steps, belief)  # type: ignore[arg-type]
    return np.array(
        [
            _episode_return(
                model, stepthrough(model, policy, generator, belief=belief, max_steps=max_steps)
            )
            for _ in range(int(n_episodes))
        ]
    )


def _episode_return(model: TabularPOMDP, steps: Iterator[Step]) -> float:
    total, weight = 0.0, 1.0
    for step in steps:
        total += weight * step.reward
        weight *= model.discount
    return total


def _vectorised_returns(
    model: TabularPOMDP,
    policy: AlphaVectorPolicy,
    generator: np.random.Generator,
    n_episodes: int,
    max_steps: int,
    belief: np.ndarray | None,
) -> np.ndarray:
    """Discounted returns of ``n_episodes`` episodes simulated together, shape (E,)."""
    policy.check_model(model)
    start = _start_belief(model, belief)
    beliefs = np.tile(start, (n_episodes, 1))  # (E, S)
    states = _sample_rows(generator, np.tile(start, (n_episodes, 1)))  # (E,)
    returns = np.zeros(n_episodes)
    weight = 1.0
    for _ in range(max_steps):
        actions = policy.alpha_actions[np.argmax(beliefs @ policy.alphas.T, axis=1)]  # (E,)
        next_states = _sample_rows(generator, model.T[actions, states])
        observations = _sample_rows(generator, model.O[actions, next_states])
        returns += weight * model.R[actions, states, next_states, observations]
        weight *= model.discount
        # b'(s') ∝ O[a, s', o] Σ_s T[a, s, s'] b(s): one matrix product per action taken.
        predicted = np.empty_like(beliefs)
        for a in np.unique(actions):
            taking = actions == a
            predicted[taking] = beliefs[taking] @ model.T[a]
        unnormalised = predicted * model.O[actions, :, observations]
        totals = unnormalised.sum(axis=1)
        impossible = np.flatnonzero(~(totals > 0.0))
        if impossible.size:
            e = int(impossible[0])
            raise ImpossibleObservationError(beliefs[e], int(actions[e]), int(observations[e]))
        beliefs = unnormalised / totals[:, None]
        states = next_states
    return returns


def _sample(generator: np.random.Generator, probabilities: np.ndarray) -> int:
    """An index drawn with the given probabilities (one uniform draw)."""
    cumulative = np.cumsum(probabilities)
    index = int(np.searchsorted(cumulative, generator.random() * cumulative[-1], side="right"))
    return min(index, len(probabilities) - 1)


def _sample_rows(generator: np.random.Generator, probabilities: np.ndarray) -> np.ndarray:
    """One index per row of ``probabilities`` (E, K), shape (E,)."""
    cumulative = np.cumsum(probabilities, axis=1)
    draws = generator.random(len(probabilities)) * cumulative[:, -1]
    index = (cumulative <= draws[:, None]).sum(axis=1)
    chosen: np.ndarray = np.minimum(index, probabilities.shape[1] - 1)
    return chosen


def _start_belief(model: TabularPOMDP, belief: np.ndarray | None) -> np.ndarray:
    if belief is None:
        return np.array(model.b0, dtype=float)
    b = np.array(belief, dtype=float)
    if (
        b.shape != (model.n_states,)
        or not np.isfinite(b).all()
        or (b < 0).any()
        or abs(b.sum() - 1.0) > _BELIEF_TOLERANCE
    ):
        raise ValueError(
            "The 'belief' argument must be a probability vector over the model's"
            f" {model.n_states} states. Got {belief!r} instead."
        )
    return b


def _check_max_steps(max_steps: int) -> None:
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 0:
        raise ValueError(
            f"The 'max_steps' argument must be an integer >= 0. Got {max_steps!r} instead."
        )

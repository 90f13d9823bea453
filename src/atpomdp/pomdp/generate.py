"""Random POMDPs for property tests and benchmarks."""

from __future__ import annotations

from typing import Literal

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP

RewardShape = Literal["as", "ass", "asso"]
#: Rewards are drawn uniformly from this interval.
REWARD_RANGE = (-10.0, 10.0)


def random_pomdp(
    rng: np.random.Generator,
    n_states: int,
    n_actions: int,
    n_observations: int,
    discount: float = 0.9,
    sparsity: float = 0.0,
    reward_shape: RewardShape = "asso",
) -> TabularPOMDP:
    """A POMDP with random dynamics, drawn only from ``rng``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness.
    n_states, n_actions, n_observations : int
        Sizes, each at least 1.
    discount : float
        In [0, 1).
    sparsity : float
        In [0, 1): each entry of T[a, s, :] and O[a, s', :] is zeroed with this probability
        before renormalising (one entry of every row always survives).
    reward_shape : {"asso", "ass", "as"}
        Which arguments the reward depends on: R[a, s, s', o], R[a, s, s'] or R[a, s].

    Returns
    -------
    TabularPOMDP
        Rows of T and O and the initial belief b0 drawn from flat Dirichlet distributions,
        rewards uniform in [-10, 10], default labels.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            "The 'rng' parameter of random_pomdp must be a numpy.random.Generator."
            f" Got {rng!r} instead."
        )
    for name, value in (
        ("n_states", n_states),
        ("n_actions", n_actions),
        ("n_observations", n_observations),
    ):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(
                f"The '{name}' parameter of random_pomdp must be an integer >= 1."
                f" Got {value!r} instead."
            )
    if not (0.0 <= float(discount) < 1.0):
        raise ValueError(
            "The 'discount' parameter of random_pomdp must be a float in [0, 1)."
            f" Got {discount!r} instead."
        )
    if not (0.0 <= float(sparsity) < 1.0):
        raise ValueError(
            "The 'sparsity' parameter of random_pomdp must be a float in [0, 1)."
            f" Got {sparsity!r} instead."
        )
    reward_axes = {
        "as": (n_actions, n_states),
        "ass": (n_actions, n_states, n_states),
        "asso": (n_actions, n_states, n_states, n_observations),
    }
    if reward_shape not in reward_axes:
        raise ValueError(
            "The 'reward_shape' parameter of random_pomdp must be one of 'asso', 'ass', 'as'."
            f" Got {reward_shape!r} instead."
        )
    T = _random_rows(rng, (n_actions, n_states), n_states, sparsity)
    O = _random_rows(rng, (n_actions, n_states), n_observations, sparsity)
    R = rng.uniform(*REWARD_RANGE, size=reward_axes[reward_shape])
    b0 = rng.dirichlet(np.ones(n_states))
    return TabularPOMDP(T=T, O=O, R=R, b0=b0, discount=float(discount))


def _random_rows(
    rng: np.random.Generator, leading: tuple[int, ...], width: int, sparsity: float
) -> np.ndarray:
    """Probability rows of shape leading + (width,), each Dirichlet(1) with entries dropped."""
    rows = rng.dirichlet(np.ones(width), size=leading)
    if sparsity > 0.0:
        keep = rng.random(rows.shape) >= sparsity
        survivor = rng.integers(width, size=leading)
        np.put_along_axis(keep, survivor[..., None], True, axis=-1)
        rows = np.where(keep, rows, 0.0)
        # A surviving entry can itself be 0.0 (an underflowed draw); make it carry the row.
        empty = rows.sum(axis=-1) == 0.0
        rows[empty, survivor[empty]] = 1.0
    normalised: np.ndarray = rows / rows.sum(axis=-1, keepdims=True)
    return normalised


def random_observed_factor_pomdp(
    rng: np.random.Generator,
    n_visible: int,
    n_hidden: int,
    n_actions: int,
    n_hidden_observations: int,
    discount: float = 0.9,
) -> TabularPOMDP:
    """A POMDP whose state is (visible, hidden) and whose observation reveals the visible part.

    State index = visible * n_hidden + hidden; observation index = visible' *
    n_hidden_observations + o, with o a noisy reading of the hidden part. T, the readings and
    b0 (over the hidden part, with visible = 0) are Dirichlet(1) draws from ``rng``; rewards
    R[a, s] are uniform in :data:`REWARD_RANGE`. The observable blocks of such a model are the
    visible values (mixed observability).
    """
    base = random_pomdp(rng, n_visible * n_hidden, n_actions, n_hidden_observations, discount)
    readings = base.O.reshape(n_actions, n_visible, n_hidden, n_hidden_observations)
    O = np.zeros((n_actions, n_visible, n_hidden, n_visible, n_hidden_observations))
    for v in range(n_visible):
        O[:, v, :, v, :] = readings[:, v]
    b0 = np.zeros(n_visible * n_hidden)
    b0[:n_hidden] = rng.dirichlet(np.ones(n_hidden))
    R = rng.uniform(*REWARD_RANGE, size=(n_actions, n_visible * n_hidden))
    return TabularPOMDP(
        T=base.T,
        O=O.reshape(n_actions, n_visible * n_hidden, n_visible * n_hidden_observations),
        R=R,
        b0=b0,
        discount=float(discount),
    )

"""Bounds from expanding a belief's tree: sound against exact value iteration, never looser."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.generate import random_observed_factor_pomdp
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.solvers import ExactValueIteration
from atpomdp.pomdp.solvers.point_based import build_search
from atpomdp.pomdp.solvers.structure import BlockedModel
from atpomdp.pomdp.solvers.tree_bounds import ActionBounds, BoundedSearch, TreeBounds
from atpomdp.pomdp.sparse import as_sparse


def exact_q(model: TabularPOMDP, belief: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Certified interval on Q*(belief, a) from exact value iteration, shapes (A,), (A,)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        policy = ExactValueIteration(epsilon=1e-5, time_limit=5).solve(model)
    gap = policy.metadata["max_gap"]
    low = np.empty(model.n_actions)
    for a in range(model.n_actions):
        predicted = belief @ model.T[a]
        low[a] = model.R_as[a] @ belief
        for o in range(model.n_observations):
            joint = predicted * model.O[a, :, o]
            if joint.sum() > 0:
                low[a] += model.discount * joint.sum() * policy.value(joint / joint.sum())
    return low, low + model.discount * gap


def some_reachable_belief(model: TabularPOMDP, rng: np.random.Generator) -> np.ndarray:
    b = model.b0
    for _ in range(3):
        a = int(rng.integers(model.n_actions))
        joint = (b @ model.T[a])[:, None] * model.O[a]
        o = int(rng.choice(model.n_observations, p=joint.sum(axis=0) / joint.sum()))
        b = joint[:, o] / joint[:, o].sum()
    return b


def initial_search(model: TabularPOMDP) -> BoundedSearch:
    """The solver's starting bounds, before any trial: loose, for the expansion to tighten."""
    return build_search(as_sparse(model), implementation="reference")


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_hidden=st.integers(2, 3))
def test_tree_bounds_hold_the_exact_q_values_of_models_with_an_observed_factor(
    seed: int, n_hidden: int
) -> None:
    rng = np.random.default_rng(seed)
    model = random_observed_factor_pomdp(rng, 2, n_hidden, 2, 2, discount=0.6)
    assert BlockedModel.from_model(model).n_blocks == 2  # the structure the solver exploits
    search = initial_search(model)
    for belief in (model.b0, some_reachable_belief(model, rng)):
        tree = TreeBounds(search, depth=3, tolerance=0.0)
        bounds = tree.actions(belief)
        low, high = exact_q(model, belief)
        assert np.all(bounds.lower <= high + 1e-7) and np.all(low <= bounds.upper + 1e-7)
        lower, upper = tree.value(belief)
        assert lower <= high.max() + 1e-7 and low.max() <= upper + 1e-7
        # the value's bounds are the best of the actions' (nothing lost at the root)
        assert lower >= bounds.lower.max() - 1e-7 and upper <= bounds.upper.max() + 1e-7


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_deeper_tree_never_loosens_a_bound_and_tightens_the_initial_ones(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = random_observed_factor_pomdp(rng, 3, 3, 3, 2, discount=0.8)
    search = initial_search(model)
    first = previous = search.bounds(model.b0)
    for depth in (1, 2, 4):
        now = TreeBounds(search, depth=depth, tolerance=0.0).value(model.b0)
        assert previous[0] - 1e-9 <= now[0] <= now[1] <= previous[1] + 1e-9
        previous = now
    assert previous[1] - previous[0] < first[1] - first[0]


def test_proven_best_needs_its_lower_bound_above_every_other_upper_bound() -> None:
    clear = ActionBounds(np.array([1.0, 3.0, 0.0]), np.array([2.0, 4.0, 2.5]), nodes=1)
    assert clear.proven_best == 1
    overlapping = ActionBounds(np.array([1.0, 3.0]), np.array([3.5, 4.0]), nodes=1)
    assert overlapping.proven_best is None

"""Tests for the MDP-based bounds: QMDP, the Fast Informed Bound and blind-policy vectors."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.solvers.exact import ExactValueIteration
from atpomdp.pomdp.solvers.mdp import (
    FIBSolver,
    QMDPSolver,
    blind_lower_bound_vectors,
    fib_vectors,
    mdp_value_iteration,
    qmdp_vectors,
)

LISTEN, OPEN_LEFT, OPEN_RIGHT = range(3)


def tiger(discount: float = 0.95) -> TabularPOMDP:
    """Tiger as shipped (its definition is checked in test_problems), at another discount."""
    return dataclasses.replace(load_problem("tiger"), discount=discount)


def exact_mdp_q(model: TabularPOMDP) -> np.ndarray:
    """Q* of the fully observable MDP by policy iteration with exact linear solves (A, S)."""
    n_s = model.n_states
    policy = model.R_as.argmax(axis=0)
    while True:
        T_pi = model.T[policy, np.arange(n_s)]
        values = np.linalg.solve(
            np.eye(n_s) - model.discount * T_pi, model.R_as[policy, np.arange(n_s)]
        )
        q = model.R_as + model.discount * model.T @ values
        improved = np.where(
            q.max(axis=0) > q[policy, np.arange(n_s)] + 1e-12, q.argmax(axis=0), policy
        )
        if np.array_equal(improved, policy):
            return q
        policy = improved


def reference_fib_backup(model: TabularPOMDP, alphas: np.ndarray) -> np.ndarray:
    """The FIB operator written out with loops, straight from its definition."""
    out = np.empty_like(alphas)
    for a in range(model.n_actions):
        for s in range(model.n_states):
            future = 0.0
            for o in range(model.n_observations):
                future += max(
                    sum(
                        model.T[a, s, t] * model.O[a, t, o] * alphas[b, t]
                        for t in range(model.n_states)
                    )
                    for b in range(model.n_actions)
                )
            out[a, s] = model.R_as[a, s] + model.discount * future
    return out


def random_beliefs(rng: np.random.Generator, n_states: int, n: int) -> np.ndarray:
    beliefs = rng.dirichlet(np.ones(n_states), size=n)
    return np.vstack([beliefs, np.eye(n_states)])


models = st.builds(
    lambda seed, s, a, o, discount, sparsity: random_pomdp(
        np.random.default_rng(seed), s, a, o, discount, sparsity
    ),
    seed=st.integers(0, 2**32 - 1),
    s=st.integers(1, 5),
    a=st.integers(1, 3),
    o=st.integers(1, 3),
    discount=st.floats(0.0, 0.95),
    sparsity=st.sampled_from([0.0, 0.4]),
)


# --------------------------------------------------------------------------- Tiger by hand
def test_tiger_qmdp_matches_the_hand_computed_mdp() -> None:
    # Seeing the tiger, the MDP always opens the other door: V(s) = 10 / (1 - γ) = 200, so
    # Q(listen) = -1 + γ 200 = 189, Q(open the tiger's door) = -100 + 190, Q(other) = 10 + 190.
    q = qmdp_vectors(tiger(0.95))
    np.testing.assert_allclose(q, [[189.0, 189.0], [90.0, 200.0], [200.0, 90.0]], atol=1e-9)


def test_tiger_blind_vectors_match_the_closed_form() -> None:
    # Listening forever: -1 / (1 - γ) = -20. Always opening the left door pays -45 a step
    # from the uniform reset: -45 γ / (1 - γ) = -855 after the first step's -100 or +10.
    blind = blind_lower_bound_vectors(tiger(0.95))
    np.testing.assert_allclose(
        blind, [[-20.0, -20.0], [-955.0, -845.0], [-845.0, -955.0]], atol=1e-9
    )


def test_tiger_fib_matches_the_hand_solved_fixed_point() -> None:
    # Listening keeps the state and its observation carries all of it, so
    # FIB(listen, s) = -1 + γ x with x = max_a FIB(a, s); opening resets and observes nothing,
    # so FIB(open, s) = R(open, s) + γ m with m = max_a mean_s FIB(a, s). Solving, x = 10 + γ m
    # and m = -1 + γ x, so m = (10 γ - 1) / (1 - γ^2).
    gamma = 0.95
    m = (10 * gamma - 1) / (1 - gamma**2)
    expected = np.array(
        [[m, m], [-100 + gamma * m, 10 + gamma * m], [10 + gamma * m, -100 + gamma * m]]
    )
    fib = fib_vectors(tiger(gamma))
    np.testing.assert_allclose(fib, expected, atol=1e-9)
    # GapMin's Tiger solution, as pinned by AI-Toolbox's FastInformedBoundTests.cpp (converged
    # only to its residual 0.001): listen 87.18847, the doors 92.82997 and -17.17003.
    np.testing.assert_allclose(fib[LISTEN], 87.1884724559168, atol=0.02)
    np.testing.assert_allclose(
        sorted(fib[OPEN_LEFT]), [-17.1700289937718, 92.8299710062282], atol=0.02
    )


def test_solvers_return_one_vector_per_action_with_the_bound_at_b0() -> None:
    model = tiger(0.95)
    qmdp = QMDPSolver().solve(model)
    fib = FIBSolver(tol=1e-8).solve(model)
    for policy, name, bound in (
        (qmdp, "qmdp", 189.0),
        (fib, "fib", (10 * 0.95 - 1) / (1 - 0.95**2)),
    ):
        assert policy.metadata["solver"] == name
        assert policy.metadata["upper_bound"] == pytest.approx(bound, abs=1e-7)
        assert policy.metadata["converged"] is True and policy.metadata["seconds"] >= 0.0
        assert policy.actions == model.actions and policy.states == model.states
        assert list(policy.alpha_actions) == [LISTEN, OPEN_LEFT, OPEN_RIGHT]
        assert policy.action(model.b0) == LISTEN
        assert policy.action(np.array([0.01, 0.99])) == OPEN_LEFT


# --------------------------------------------------------------------------- fixed points
@settings(max_examples=40, deadline=None)
@given(model=models)
def test_qmdp_and_blind_vectors_are_within_tol_of_exact_linear_solves(model: TabularPOMDP) -> None:
    tol = 1e-7
    np.testing.assert_allclose(
        qmdp_vectors(model, tol), exact_mdp_q(model), rtol=0, atol=tol + 1e-9
    )
    exact_blind = np.stack(
        [
            np.linalg.solve(np.eye(model.n_states) - model.discount * model.T[a], model.R_as[a])
            for a in range(model.n_actions)
        ]
    )
    np.testing.assert_allclose(
        blind_lower_bound_vectors(model, tol), exact_blind, rtol=0, atol=tol + 1e-9
    )


@settings(max_examples=40, deadline=None)
@given(model=models)
def test_fib_vectors_are_a_fixed_point_of_the_fib_operator(model: TabularPOMDP) -> None:
    tol = 1e-8
    fib = fib_vectors(model, tol)
    # Within tol of the fixed point F, so |H fib - fib| <= |H fib - F| + |F - fib| <= (1 + γ) tol.
    residual = np.abs(reference_fib_backup(model, fib) - fib).max()
    assert residual <= (1 + model.discount) * tol + 1e-9


@settings(max_examples=40, deadline=None)
@given(model=models, seed=st.integers(0, 2**32 - 1))
def test_bounds_are_ordered_qmdp_fib_blind_at_random_beliefs(
    model: TabularPOMDP, seed: int
) -> None:
    qmdp, fib, blind = qmdp_vectors(model), fib_vectors(model), blind_lower_bound_vectors(model)
    assert (fib <= qmdp + 1e-9).all()  # vector by vector, not only in the envelope
    beliefs = random_beliefs(np.random.default_rng(seed), model.n_states, 50)
    upper_qmdp = (beliefs @ qmdp.T).max(axis=1)
    upper_fib = (beliefs @ fib.T).max(axis=1)
    lower = (beliefs @ blind.T).max(axis=1)
    assert (upper_fib <= upper_qmdp + 1e-9).all()
    assert (lower <= upper_fib + 1e-9).all()


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(2, 3),
    discount=st.sampled_from([0.5, 0.7, 0.8]),
    belief_seed=st.integers(0, 2**32 - 1),
)
def test_exact_value_lies_between_blind_and_fib(
    seed: int, n_states: int, discount: float, belief_seed: int
) -> None:
    model = random_pomdp(np.random.default_rng(seed), n_states, 2, 2, discount)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a time-limited run still has valid bounds
        exact = ExactValueIteration(epsilon=1e-4, time_limit=20).solve(model)
    beliefs = random_beliefs(np.random.default_rng(belief_seed), n_states, 100)
    lower_exact = (beliefs @ exact.alphas.T).max(axis=1)
    upper_exact = lower_exact + exact.metadata["max_gap"]
    qmdp = (beliefs @ qmdp_vectors(model).T).max(axis=1)
    fib = (beliefs @ fib_vectors(model).T).max(axis=1)
    blind = (beliefs @ blind_lower_bound_vectors(model).T).max(axis=1)
    # QMDP >= FIB >= V* >= V_n >= blind, and V* <= V_n + gap.
    assert (fib <= qmdp + 1e-9).all()
    assert (lower_exact <= fib + 1e-9).all()
    assert (blind <= lower_exact + 1e-7).all()
    assert (upper_exact >= lower_exact).all()


def test_fib_is_strictly_tighter_than_qmdp_when_observations_matter() -> None:
    model = tiger(0.95)
    b = model.b0
    assert (fib_vectors(model) @ b).max() < (qmdp_vectors(model) @ b).max() - 100


# --------------------------------------------------------------------------- iteration limits
def test_stopping_early_warns_and_still_returns_an_upper_bound() -> None:
    model = random_pomdp(np.random.default_rng(4), 4, 3, 2, discount=0.95)
    with pytest.warns(RuntimeWarning, match="stopped after 3 iterations"):
        q = mdp_value_iteration(model, tol=1e-10, max_iter=3)
    # Iterates start above Q* and decrease, so a truncated run is still an upper bound.
    assert (q >= exact_mdp_q(model) - 1e-9).all()
    assert (q > exact_mdp_q(model) + 1.0).any()


def test_zero_discount_gives_the_immediate_rewards() -> None:
    model = random_pomdp(np.random.default_rng(2), 3, 2, 2, discount=0.0)
    for vectors in (qmdp_vectors(model), fib_vectors(model), blind_lower_bound_vectors(model)):
        np.testing.assert_allclose(vectors, model.R_as, atol=0)


@pytest.mark.parametrize("tol", [0.0, -1e-3, float("nan"), True])
def test_non_positive_tolerance_is_refused(tol: float) -> None:
    with pytest.raises(ValueError, match="'tol' parameter of QMDPSolver must be a positive float"):
        QMDPSolver(tol=tol)
    with pytest.raises(ValueError, match="'tol' parameter"):
        fib_vectors(tiger(), tol)

"""Tests for step-by-step simulation and Monte-Carlo policy evaluation."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from atpomdp.pomdp.belief import ImpossibleObservationError, update_belief
from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.simulate import Step, discounted_return, episode_returns, stepthrough
from atpomdp.pomdp.solvers.exact import ExactValueIteration
from atpomdp.pomdp.solvers.mdp import QMDPSolver, blind_lower_bound_vectors

LISTEN, OPEN_LEFT, OPEN_RIGHT = range(3)


def tiger(discount: float) -> TabularPOMDP:
    """Tiger as shipped (its definition is checked in test_problems), at another discount."""
    return dataclasses.replace(load_problem("tiger"), discount=discount)


class FixedAction:
    """A policy that is not an alpha-vector policy: always the same action."""

    def __init__(self, action: int) -> None:
        self.fixed = action

    def action(self, belief: np.ndarray) -> int:
        return self.fixed

    def value(self, belief: np.ndarray) -> float:
        return 0.0


def blind_policy(model: TabularPOMDP, action: int) -> AlphaVectorPolicy:
    """ "Always take ``action``" as a one-vector policy whose value is known exactly."""
    vector = blind_lower_bound_vectors(model, tol=1e-12)[action]
    return AlphaVectorPolicy(
        vector[None, :], np.array([action]), actions=model.actions, states=model.states
    )


def truncation_bound(model: TabularPOMDP, max_steps: int) -> float:
    return model.discount**max_steps * float(np.abs(model.R).max()) / (1 - model.discount)


def same_global_state(before: tuple, after: tuple) -> bool:
    return before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2:] == after[2:]


# --------------------------------------------------------------------------- stepping
def test_same_seed_gives_the_same_trajectory_and_leaves_global_state_alone() -> None:
    model = random_pomdp(np.random.default_rng(0), 4, 3, 3, sparsity=0.3)
    policy = QMDPSolver().solve(model)
    before = np.random.get_state()
    first = list(stepthrough(model, policy, 123, max_steps=40))
    second = list(stepthrough(model, policy, np.random.default_rng(123), max_steps=40))
    other = list(stepthrough(model, policy, 124, max_steps=40))
    assert same_global_state(before, np.random.get_state())
    key = [(s.state, s.action, s.observation, s.reward, s.next_state) for s in first]
    assert key == [(s.state, s.action, s.observation, s.reward, s.next_state) for s in second]
    assert key != [(s.state, s.action, s.observation, s.reward, s.next_state) for s in other]
    assert all(np.array_equal(a.belief, b.belief) for a, b in zip(first, second))


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(1, 4),
    n_actions=st.integers(1, 3),
    n_obs=st.integers(1, 3),
)
def test_steps_chain_states_beliefs_actions_and_rewards(
    seed: int, n_states: int, n_actions: int, n_obs: int
) -> None:
    model = random_pomdp(np.random.default_rng(seed), n_states, n_actions, n_obs, sparsity=0.3)
    policy = QMDPSolver().solve(model)
    steps = list(stepthrough(model, policy, seed, max_steps=15))
    assert len(steps) == 15
    np.testing.assert_array_equal(steps[0].belief, model.b0)
    for step, following in itertools.pairwise(steps):
        assert following.state == step.next_state
        np.testing.assert_allclose(
            following.belief, update_belief(model, step.belief, step.action, step.observation)
        )
    for step in steps:
        assert isinstance(step, Step)
        assert step.action == policy.action(step.belief)
        assert step.reward == model.R[step.action, step.state, step.next_state, step.observation]
        assert model.T[step.action, step.state, step.next_state] > 0
        assert model.O[step.action, step.next_state, step.observation] > 0
        assert not step.belief.flags.writeable


def test_start_state_and_belief_can_be_given() -> None:
    model = tiger(0.95)
    steps = list(
        stepthrough(
            model, FixedAction(LISTEN), 5, belief=np.array([0.9, 0.1]), state=1, max_steps=3
        )
    )
    assert [s.state for s in steps] == [1, 1, 1]  # listening never moves the tiger
    np.testing.assert_array_equal(steps[0].belief, [0.9, 0.1])
    labelled = next(stepthrough(model, FixedAction(LISTEN), 5, state="tiger-left"))
    assert labelled.state == 0


def test_sampled_transitions_and_observations_follow_the_model() -> None:
    model = random_pomdp(np.random.default_rng(7), 3, 2, 2)
    action = 1
    rng = np.random.default_rng(99)
    counts = np.zeros((3, 3, 2))
    n = 6000
    for _ in range(n):
        (step,) = stepthrough(model, FixedAction(action), rng, max_steps=1)
        counts[step.state, step.next_state, step.observation] += 1
    expected = (
        n * model.b0[:, None, None] * model.T[action][:, :, None] * model.O[action][None, :, :]
    )
    # scipy.stats.chisquare of the 18 joint (s, s', o) cells against b0(s) T(s, s') O(s', o).
    assert stats.chisquare(counts.ravel(), expected.ravel()).pvalue > 1e-3


def test_max_steps_zero_yields_nothing() -> None:
    assert list(stepthrough(tiger(0.95), FixedAction(LISTEN), 0, max_steps=0)) == []


def test_an_observation_the_belief_rules_out_is_an_error() -> None:
    # Observations reveal the state; a belief certain of state 0 cannot explain seeing state 1.
    T = np.stack([np.eye(2)])
    O = np.stack([np.eye(2)])
    model = TabularPOMDP(T, O, np.zeros((1, 2)), np.array([1.0, 0.0]), 0.9)
    steps = stepthrough(model, FixedAction(0), 0, state=1, max_steps=3)
    next(steps)
    with pytest.raises(ImpossibleObservationError):
        next(steps)


@pytest.mark.parametrize("rng", [None, 1.5, True, "seed"])
def test_randomness_must_be_a_generator_or_an_integer_seed(rng: object) -> None:
    with pytest.raises(TypeError, match="numpy.random.Generator or an integer seed"):
        stepthrough(tiger(0.95), FixedAction(LISTEN), rng)  # type: ignore[arg-type]


def test_invalid_arguments_are_refused_when_called() -> None:
    model = tiger(0.95)
    with pytest.raises(ValueError, match="'belief' argument must be a probability vector"):
        stepthrough(model, FixedAction(LISTEN), 0, belief=np.array([0.7, 0.7]))
    with pytest.raises(ValueError, match="'max_steps' argument must be an integer >= 0. Got -1"):
        stepthrough(model, FixedAction(LISTEN), 0, max_steps=-1)
    with pytest.raises(KeyError, match="unknown state"):
        stepthrough(model, FixedAction(LISTEN), 0, state="tiger-middle")
    with pytest.raises(
        ValueError, match="'n_episodes' argument of discounted_return must be an integer >= 2"
    ):
        discounted_return(model, FixedAction(LISTEN), 0, 1, 10)
    with pytest.raises(ValueError, match="'method' argument"):
        discounted_return(model, FixedAction(LISTEN), 0, 10, 10, method="parallel")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="needs an AlphaVectorPolicy"):
        discounted_return(model, FixedAction(LISTEN), 0, 10, 10, method="vectorised")


# --------------------------------------------------------------------------- Monte Carlo
@pytest.mark.parametrize("method", ["loop", "vectorised"])
def test_always_listening_returns_the_geometric_sum(method: str) -> None:
    model = tiger(0.95)
    policy = blind_policy(model, LISTEN) if method == "vectorised" else FixedAction(LISTEN)
    mean, se = discounted_return(model, policy, 3, 50, 30, method=method)  # type: ignore[arg-type]
    assert mean == pytest.approx(-(1 - 0.95**30) / (1 - 0.95), abs=1e-12)
    assert se == pytest.approx(0.0, abs=1e-12)


def test_monte_carlo_return_of_the_exact_policy_matches_its_value_on_tiger() -> None:
    model = tiger(0.75)
    policy = ExactValueIteration(epsilon=1e-8).solve(model)
    # The greedy policy of a value function within ε of V* loses at most 2γε / (1 - γ).
    value = policy.metadata["upper_bound"]
    max_steps = 60
    mean, se = discounted_return(model, policy, 2024, 1500, max_steps, method="loop")
    assert abs(mean - value) <= 4 * se + truncation_bound(model, max_steps)
    assert se > 0.1  # Tiger's returns do vary: the check above is not vacuous
    mean, se = discounted_return(model, policy, 2025, 20000, max_steps, method="vectorised")
    assert abs(mean - value) <= 4 * se + truncation_bound(model, max_steps)


def test_vectorised_monte_carlo_matches_the_exact_value_at_discount_095() -> None:
    model = tiger(0.95)
    policy = ExactValueIteration(epsilon=1e-7).solve(model)
    max_steps = 400
    mean, se = discounted_return(model, policy, 7, 20000, max_steps)
    assert abs(mean - policy.metadata["upper_bound"]) <= 4 * se + truncation_bound(model, max_steps)


@pytest.mark.parametrize("method", ["loop", "vectorised"])
def test_monte_carlo_return_of_a_blind_policy_matches_its_exact_value(method: str) -> None:
    model = random_pomdp(np.random.default_rng(21), 4, 3, 3, discount=0.8, sparsity=0.2)
    policy = blind_policy(model, 2)
    max_steps = 40
    mean, se = discounted_return(model, policy, 11, 1500, max_steps, method=method)  # type: ignore[arg-type]
    exact = float(policy.alphas[0] @ model.b0)
    assert abs(mean - exact) <= 4 * se + truncation_bound(model, max_steps)


def test_loop_and_vectorised_returns_agree_in_distribution() -> None:
    model = random_pomdp(np.random.default_rng(5), 4, 3, 2, discount=0.9, sparsity=0.3)
    policy = QMDPSolver().solve(model)
    loop = episode_returns(model, policy, 1, 2000, 25, method="loop")
    fast = episode_returns(model, policy, 2, 2000, 25, method="vectorised")
    # scipy.stats.ks_2samp: both samples come from one return distribution.
    assert stats.ks_2samp(loop, fast).pvalue > 1e-3
    # A vectorised path with a bug (say, rewards indexed by the wrong state) would be caught:
    # another model's returns are told apart.
    other = random_pomdp(np.random.default_rng(6), 4, 3, 2, discount=0.9, sparsity=0.3)
    shifted = episode_returns(other, QMDPSolver().solve(other), 3, 2000, 25, method="vectorised")
    assert stats.ks_2samp(loop, shifted).pvalue < 1e-6


def test_auto_picks_the_vectorised_path_for_alpha_vector_policies_only() -> None:
    model = tiger(0.95)
    policy = blind_policy(model, OPEN_LEFT)
    auto = episode_returns(model, policy, 9, 30, 10)
    assert np.array_equal(auto, episode_returns(model, policy, 9, 30, 10, method="vectorised"))
    assert not np.array_equal(auto, episode_returns(model, policy, 9, 30, 10, method="loop"))
    fixed = FixedAction(OPEN_LEFT)
    assert np.array_equal(
        episode_returns(model, fixed, 9, 30, 10),
        episode_returns(model, fixed, 9, 30, 10, method="loop"),
    )


def test_monte_carlo_leaves_global_numpy_random_state_alone() -> None:
    model = tiger(0.95)
    before = np.random.get_state()
    discounted_return(model, blind_policy(model, LISTEN), 0, 20, 20)
    discounted_return(model, FixedAction(LISTEN), 0, 20, 20)
    assert same_global_state(before, np.random.get_state())

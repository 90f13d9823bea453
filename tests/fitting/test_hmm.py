"""The blocked forward-backward against the tutor's own 32-state belief update."""

from __future__ import annotations

import numpy as np

from atpomdp.domain import build_model
from atpomdp.domain.model import StateLayout
from atpomdp.fitting.estimator import _Likelihood
from atpomdp.fitting.parameters import ParameterSpace
from atpomdp.fitting.sequences import ATTEMPT, NEW_SESSION
from atpomdp.tutoring import rules


def _loglik_by_belief_updates(params, seqs, initial_by_level) -> float:
    """Sum of log Pr(o | b, a) along each child's steps, with rules.update_beliefs and the
    carry-over rule on the full 32-state belief (warm-up attempts: correctness only)."""
    model = build_model(params)
    layout = StateLayout.of(params)
    n_sp = len(params.speed_obs)
    beliefs = initial_by_level[seqs.pretest_level]
    total = 0.0
    for t in range(seqs.step.shape[1]):
        step = seqs.step[:, t]
        carry = step == NEW_SESSION
        beliefs[carry] = rules.carry_over_beliefs(beliefs[carry], layout)
        rows = np.flatnonzero(step == ATTEMPT)
        a, o = seqs.action[rows, t], seqs.observation[rows, t]
        predicted = np.einsum("ns,nst,nto->no", beliefs[rows], model.T[a], model.O[a])
        right = o < n_sp
        by_correctness = np.where(right, predicted[:, :n_sp].sum(1), predicted[:, n_sp:].sum(1))
        total += np.log(
            np.where(seqs.speed_known[rows, t], predicted[np.arange(len(rows)), o], by_correctness)
        ).sum()
        # Bayes' rule on the observation; for a warm-up attempt, on its correctness alone
        # (the sum of the updates over that correctness' speeds).
        full = rules.update_beliefs(model, beliefs[rows], a, o)
        marginal = np.zeros_like(full)
        for speed in range(n_sp):
            obs = np.where(right, speed, n_sp + speed)
            weight = predicted[np.arange(len(rows)), obs][:, None]
            marginal += weight * rules.update_beliefs(model, beliefs[rows], a, obs)
        marginal /= marginal.sum(axis=1, keepdims=True)
        beliefs[rows] = np.where(seqs.speed_known[rows, t][:, None], full, marginal)
    return float(total)


def test_log_likelihood_matches_the_tutors_belief_updates(variant_sequences, paper_params) -> None:
    seqs = variant_sequences.subset(np.arange(25))
    space = ParameterSpace(paper_params)
    theta = space.theta0 + 0.1 * np.random.default_rng(0).standard_normal(space.size)
    problem = _Likelihood(space, seqs)
    expected = _loglik_by_belief_updates(
        space.params(theta), seqs, space.initial_distribution(theta)
    )
    assert np.isclose(problem.loglik(theta), expected, rtol=1e-9)


def test_gradient_is_the_derivative_of_the_log_likelihood(variant_sequences, paper_params) -> None:
    seqs = variant_sequences.subset(np.arange(40))
    space = ParameterSpace(paper_params)
    theta = space.theta0 + 0.1 * np.random.default_rng(1).standard_normal(space.size)
    problem = _Likelihood(space, seqs)
    _, gradient = problem.value_and_gradient(theta)
    for i in (0, 7, 20, space.size - 1):
        shift = np.zeros(space.size)
        shift[i] = 1e-5
        numeric = (problem.loglik(theta + shift) - problem.loglik(theta - shift)) / 2e-5
        assert np.isclose(gradient[i], numeric, rtol=1e-4, atol=1e-4)


def test_expected_counts_add_up_to_the_attempts(variant_sequences, paper_params) -> None:
    seqs = variant_sequences.subset(np.arange(30))
    space = ParameterSpace(paper_params)
    problem = _Likelihood(space, seqs)
    counts, by_level = problem.e_step(space.theta0)
    assert np.isclose(counts.table.sum(), seqs.n_attempts)
    assert np.isclose(by_level.sum(), len(seqs))
    per_kind = np.bincount(problem.kinds.ravel(), minlength=problem.steps.n_kinds + 1)[:-1]
    assert np.allclose(counts.table.sum(axis=(1, 2)), per_kind)

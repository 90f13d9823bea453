"""ATPOMDPEstimator: recovery of known parameters, its intervals, its two optimisers, and
scikit-learn's conventions."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from atpomdp.domain import load_params
from atpomdp.fitting.estimator import NEWTON_DECREMENT, ATPOMDPEstimator, _Likelihood
from atpomdp.fitting.recovery import compare_to_truth
from atpomdp.fitting.simulate import random_truth, simulate_model_children


def _truth(params, estimate) -> float:
    values = np.atleast_1d(np.asarray(getattr(params, estimate.field), dtype=float))
    if "speeds" in estimate.field:
        values = values / values.sum()
    return float(
        values[int(estimate.name.split("[")[1][:-1])] if "[" in estimate.name else values[0]
    )


@pytest.fixture(scope="module")
def fitted(variant_sequences) -> ATPOMDPEstimator:
    return ATPOMDPEstimator("paper").fit(variant_sequences)


def test_intervals_cover_the_true_values(fitted) -> None:
    variant = load_params("variant")
    covered = [e.low <= _truth(variant, e) <= e.high for e in fitted.estimates_]
    assert np.mean(covered) >= 0.8, [e.name for e, c in zip(fitted.estimates_, covered) if not c]
    assert all(e.low <= e.fitted <= e.high for e in fitted.estimates_)


def test_the_fit_ends_at_the_maximum_before_its_intervals_are_given(
    fitted, variant_sequences
) -> None:
    # The Newton steps leave a gradient that is small against the curvature: within a tenth of
    # a standard error of the maximum in every direction.
    assert fitted.information_trusted_
    assert fitted.newton_decrement_ < NEWTON_DECREMENT
    gradient = _Likelihood(fitted.space_, variant_sequences).value_and_gradient(fitted.theta_)[1]
    assert gradient @ fitted.covariance_ @ gradient == pytest.approx(
        fitted.newton_decrement_, rel=0.05, abs=1e-3
    )


def test_a_random_truth_is_recovered_within_its_intervals() -> None:
    truth = random_truth(load_params("variant"), np.random.default_rng(7))
    assert truth.prob_correct_answer != load_params("variant").prob_correct_answer
    events = simulate_model_children(truth, 300, np.random.default_rng(21))
    est = ATPOMDPEstimator("paper").fit(events)
    assert est.information_trusted_
    covered = [e.low <= _truth(truth, e) <= e.high for e in est.estimates_]
    assert np.mean(covered) >= 0.8, [e.name for e, c in zip(est.estimates_, covered) if not c]
    for e in est.estimates_:
        if e.field == "prob_correct_answer":
            assert abs(e.fitted - _truth(truth, e)) < 0.08, e


def test_well_informed_entries_are_recovered(fitted) -> None:
    variant = load_params("variant")
    for e in fitted.estimates_:
        if e.field in ("prob_correct_answer", "prob_speeds_for_high_engagement"):
            assert abs(e.fitted - _truth(variant, e)) < 0.05, e


def test_the_fit_beats_its_start_and_keeps_what_it_cannot_learn(fitted, variant_sequences) -> None:
    assert fitted.loglik_ > fitted.start_loglik_
    assert fitted.score(variant_sequences) == pytest.approx(
        fitted.loglik_ / variant_sequences.n_attempts
    )
    paper = load_params("paper")
    assert fitted.params_.action_rewards == paper.action_rewards
    assert fitted.params_.discount == paper.discount
    assert (
        fitted.params_.action_prob_knowledge_gain_mult[0]
        == paper.action_prob_knowledge_gain_mult[0]
    )
    assert fitted.aic_ == pytest.approx(2 * fitted.n_params_ - 2 * fitted.loglik_)


def test_paper_children_fitted_from_variant_move_towards_paper() -> None:
    # A wrong model must be detectable. variant differs from paper in 5 multipliers, by little:
    # freeing all 35 fittable entries, their sampling noise costs more held-out likelihood than
    # the start's error below about 1,500 children (the benchmark's wrong-start table), so the
    # knowledge-gain multipliers alone are freed here (3 of their 5 entries are wrong).
    paper = load_params("paper")
    train = simulate_model_children(paper, 1000, np.random.default_rng(5))
    held_out = simulate_model_children(paper, 2000, np.random.default_rng(6))
    est = ATPOMDPEstimator("variant", free=["action_prob_knowledge_gain_mult"]).fit(train)
    c = compare_to_truth(est, paper, train, held_out)
    assert (c.wrong_entries, c.right_entries, c.not_identified) == (3, 2, 0)
    # Fresh paper children are predicted better by the fit than by the start, and the fit makes
    # up a good part of the start's shortfall against the truth.
    assert c.held_out_start < c.held_out_fit
    assert c.gap_closed > 0.25
    # The identified entries the start had wrong come nearer paper.
    assert c.distance_after < c.distance_before
    assert c.moved_towards


def test_em_and_direct_reach_the_same_maximum(variant_sequences) -> None:
    seqs = variant_sequences.subset(np.arange(100))
    free = ["prob_correct_answer", "prob_drop_for_low_engagement"]
    direct = ATPOMDPEstimator("paper", free=free, initial="deployed", intervals=None).fit(seqs)
    em = ATPOMDPEstimator(
        "paper", free=free, initial="deployed", method="em", intervals=None, tol=1e-9
    ).fit(seqs)
    assert em.loglik_ == pytest.approx(direct.loglik_, abs=0.05)
    assert np.allclose(
        em.params_.prob_correct_answer, direct.params_.prob_correct_answer, atol=2e-3
    )


def test_follows_scikit_learn_conventions(variant_sequences) -> None:
    est = ATPOMDPEstimator(
        "paper", free=["prob_correct_answer"], intervals="bootstrap", n_bootstrap=5, random_state=3
    )
    assert set(est.get_params()) >= {"start", "free", "method", "intervals", "random_state"}
    twin = clone(est).set_params(intervals=None)
    assert twin.intervals is None and est.intervals == "bootstrap"
    with pytest.raises(ValueError, match="not fitted"):
        twin.score(variant_sequences)
    est.fit(variant_sequences.subset(np.arange(60)))
    assert all(e.low is not None and e.low <= e.high for e in est.estimates_)
    with pytest.raises(ValueError, match="The 'method' parameter of ATPOMDPEstimator"):
        ATPOMDPEstimator(method="newton").fit(variant_sequences)

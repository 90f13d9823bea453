"""How close a fit came to a known truth: parameter recovery, and whether a fit from a wrong
start moved towards the truth.

A distance between parameter files alone misleads here. The fit moves every free entry by its
sampling noise, so a start that is wrong in a few entries and right in all others (``variant``
against ``paper`` differ in 5 of 35) can be nearer the truth than any fit from a few thousand
children; and the entries the log informs least (break's knowledge multiplier) dominate a
plain distance. So :func:`compare_to_truth` gives:

- the log-likelihood of fresh children of the truth under the truth, the start and the fit:
  the honest criterion, because a model nearer the truth predicts the truth's children better
  whatever its raw values. The truth and the start are scored with their starting distribution
  of children (the nuisance) fitted on the same training children as the fit, so the three
  differ only in T and O;
- distances on the interval scale (logit, or log for multipliers:
  :meth:`~atpomdp.fitting.parameters.ParameterSpace.natural`) over the fitted entries the data
  identify, split into the entries where the start differs from the truth and those it already
  had right (any distance there is the fit's noise). Pinned entries (the multipliers' anchors)
  are not fitted entries; entries not identified are counted, not measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atpomdp.domain.params import ATPOMDPParams
from atpomdp.fitting.estimator import ATPOMDPEstimator, Logs


@dataclass(frozen=True)
class TruthComparison:
    """A fit against the truth its children were drawn from.

    The held-out log-likelihoods are totals over ``held_out_children``; the distances are
    Euclidean on the interval scale.
    """

    held_out_children: int
    held_out_truth: float
    held_out_start: float
    held_out_fit: float
    wrong_entries: int
    distance_before: float
    distance_after: float
    right_entries: int
    distance_right: float
    not_identified: int

    @property
    def gap_closed(self) -> float:
        """The share of the start's held-out shortfall against the truth that the fit made up
        (1: as good as the truth; below 0: worse than the start; nan if the start is the
        truth)."""
        gap = self.held_out_truth - self.held_out_start
        return (self.held_out_fit - self.held_out_start) / gap if gap else math.nan

    @property
    def moved_towards(self) -> bool:
        """The fit predicts held-out children better than the start did, and is nearer the
        truth on the identified entries the start had wrong."""
        return (
            self.held_out_fit > self.held_out_start
            and self.wrong_entries > 0
            and self.distance_after < self.distance_before
        )


def compare_to_truth(
    estimator: ATPOMDPEstimator, truth: ATPOMDPParams, train: Logs, held_out: Logs
) -> TruthComparison:
    """Compare ``estimator`` (fitted to ``train``, drawn from ``truth``) with the truth and its
    start on ``held_out`` children of the truth.

    The estimator must have been fitted with ``intervals="observed-information"``: the
    observed information is what tells which entries the data identify.
    """
    if not hasattr(estimator, "theta_"):
        raise ValueError("compare_to_truth needs a fitted ATPOMDPEstimator: call fit(logs) first.")
    if estimator.intervals != "observed-information":
        raise ValueError(
            "compare_to_truth needs an estimator fitted with "
            f"intervals='observed-information' (got {estimator.intervals!r}): its observed "
            "information tells which entries the data identify."
        )
    train_seqs, held_seqs = estimator.sequences(train), estimator.sequences(held_out)
    held_out_loglik = {
        name: _reference(params, estimator, train_seqs).score(held_seqs) * held_seqs.n_attempts
        for name, params in (("truth", truth), ("start", estimator.start_params_))
    }
    space = estimator.space_
    fitted = np.asarray(space.natural(estimator.theta_))
    at_truth = space.natural_of(truth)
    at_start = space.natural_of(estimator.start_params_)
    identified = np.array(
        [name not in estimator.not_identified_ for name, _ in space.entry_names()], dtype=bool
    )
    wrong = identified & ~np.isclose(at_start, at_truth, rtol=1e-9, atol=1e-12)
    right = identified & ~wrong
    return TruthComparison(
        held_out_children=len(held_seqs),
        held_out_truth=held_out_loglik["truth"],
        held_out_start=held_out_loglik["start"],
        held_out_fit=estimator.score(held_seqs) * held_seqs.n_attempts,
        wrong_entries=int(wrong.sum()),
        distance_before=float(np.linalg.norm((at_start - at_truth)[wrong])),
        distance_after=float(np.linalg.norm((fitted - at_truth)[wrong])),
        right_entries=int(right.sum()),
        distance_right=float(np.linalg.norm((fitted - at_truth)[right])),
        not_identified=int((~identified).sum()),
    )


def _reference(params: ATPOMDPParams, estimator: ATPOMDPEstimator, train: Logs) -> ATPOMDPEstimator:
    """``params`` as they are, with only where children start fitted to ``train`` (as the fit
    did), so that it is scored on held-out children on the same footing as the fit."""
    return ATPOMDPEstimator(
        params, free=[], initial=estimator.initial, intervals=None, max_iter=estimator.max_iter
    ).fit(train)

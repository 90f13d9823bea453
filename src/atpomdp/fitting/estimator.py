"""Maximum-likelihood fitting of the AT-POMDP's parameters from event logs.

:class:`ATPOMDPEstimator` follows scikit-learn's conventions: settings in ``__init__``,
``fit(logs) -> self``, learned attributes ending in ``_``, ``score`` (mean log-likelihood
per attempt, higher is better), ``get_params`` / ``set_params`` / ``clone`` from
``BaseEstimator``.

**Method.** The likelihood of a child's observations given their actions is the forward
algorithm's product of normalisers (:mod:`atpomdp.fitting.hmm`). Its gradient comes exactly
from one forward-backward pass by Fisher's identity: at the current parameters,
d log L / d theta = d Q(theta) / d theta, where Q is the expected complete-data
log-likelihood, sum N[a,s,s'] log T[a,s,s'] + sum M[a,s',o] log O[a,s',o] + the initial
states' term, whose derivative through the model's construction
(:func:`~atpomdp.domain.model.transition_and_observation`) autograd takes. Two optimisers
share this:

- ``method="direct"`` (the default): L-BFGS on log L with that gradient;
- ``method="em"``: expectation-maximisation, each M-step maximising Q with L-BFGS (Q has no
  closed-form maximum here: the products of base probabilities and multipliers, the g**d jump
  weights and the row normalisation couple the entries).

Both reach the same maximum; direct needs far fewer forward-backward passes because EM's
linear convergence is slow along the weakly identified directions (the knowledge gains).
``python -m benchmarks fit`` measures both.

**Intervals.** ``intervals="observed-information"``: a few Newton steps from where L-BFGS
stopped (:meth:`ATPOMDPEstimator._newton`), then the Hessian of log L by central
differences of the exact gradient at the maximum, inverted (given only when the Newton
decrement there is small: ``information_trusted_``), carried to each entry by the delta
method on the logit (probabilities) or log (multipliers) scale, so intervals stay inside the
valid range.
``intervals="bootstrap"``: refits on children resampled with replacement, percentile
intervals. ``intervals=None``: none (cross-validation folds use this).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Literal

import autograd
import autograd.numpy as anp
import numpy as np
from scipy.optimize import minimize
from scipy.stats import norm
from sklearn.base import BaseEstimator

from atpomdp.domain.model import A0R, StateLayout, transition_and_observation
from atpomdp.domain.params import ATPOMDPParams, load_params
from atpomdp.fitting.hmm import (
    ExpectedCounts,
    StepTable,
    expected_counts,
    predictive,
)
from atpomdp.fitting.parameters import (
    DEFAULT_FREE,
    Estimate,
    InitialMode,
    ParameterSpace,
    from_display,
)
from atpomdp.fitting.sequences import ATTEMPT, ChildSequences, sequences_from_events
from atpomdp.tutoring.events import Event

EstimationMethod = Literal["direct", "em"]
Intervals = Literal["observed-information", "bootstrap"] | None
Logs = ChildSequences | Iterable[Event] | str | Path


class ATPOMDPEstimator(BaseEstimator):
    """Fit the parameter file's child-side fields to event logs by maximum likelihood.

    Parameters
    ----------
    start : str or ATPOMDPParams
        The starting parameters (a preset name, a file, or parameters); the held fields
        (rewards, discount, labels, speed multipliers) are kept from it.
    free : sequence of str or None
        Fields to fit (default: every fittable field,
        :data:`~atpomdp.fitting.parameters.FITTABLE_FIELDS`).
    initial : {"fit", "deployed"}
        Fit where children start (P(knowledge | pretest level), P(engaged)), or hold the
        tutor's deployed initial belief.
    method : {"direct", "em"}
    max_iter : int
        Optimiser iterations (EM: outer iterations).
    tol : float
        Direct: stop when every gradient entry of the mean log-likelihood per attempt is below
        this. EM: stop when an iteration improves the mean log-likelihood by less than this.
    intervals : {"observed-information", "bootstrap"} or None
    confidence : float
        Interval coverage (0.95).
    n_bootstrap : int
        Refits for ``intervals="bootstrap"``.
    random_state : int or None
        Seeds the bootstrap.

    Examples
    --------
    >>> from atpomdp.study.design import StudyConfig
    >>> from atpomdp.study.simulate import run_study
    >>> events = run_study(StudyConfig(per_arm=10, engine="vectorized", seed=1)).events
    >>> est = ATPOMDPEstimator("paper", free=["prob_correct_answer"], intervals=None).fit(events)
    >>> est.params_.prob_correct_answer != est.start_params_.prob_correct_answer
    True
    """

    def __init__(
        self,
        start: str | ATPOMDPParams = "paper",
        free: Sequence[str] | None = None,
        initial: InitialMode = "fit",
        method: EstimationMethod = "direct",
        max_iter: int = 500,
        tol: float = 1e-5,
        intervals: Intervals = "observed-information",
        confidence: float = 0.95,
        n_bootstrap: int = 50,
        random_state: int | None = None,
    ) -> None:
        self.start = start
        self.free = free
        self.initial = initial
        self.method = method
        self.max_iter = max_iter
        self.tol = tol
        self.intervals = intervals
        self.confidence = confidence
        self.n_bootstrap = n_bootstrap
        self.random_state = random_state

    # ------------------------------------------------------------------ set-up
    def _start_params(self) -> ATPOMDPParams:
        return self.start if isinstance(self.start, ATPOMDPParams) else load_params(self.start)

    def _validate(self) -> None:
        if self.method not in ("direct", "em"):
            raise ValueError(
                "The 'method' parameter of ATPOMDPEstimator must be 'direct' or 'em'. Got "
                f"{self.method!r} instead."
            )
        if self.intervals not in ("observed-information", "bootstrap", None):
            raise ValueError(
                "The 'intervals' parameter of ATPOMDPEstimator must be 'observed-information', "
                f"'bootstrap' or None. Got {self.intervals!r} instead."
            )
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(
                "The 'confidence' parameter of ATPOMDPEstimator must be in (0, 1). Got "
                f"{self.confidence!r} instead."
            )
        for name in ("max_iter", "n_bootstrap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"The '{name}' parameter of ATPOMDPEstimator must be an integer >= 1. Got "
                    f"{value!r} instead."
                )

    def sequences(self, logs: Logs) -> ChildSequences:
        """``logs`` as model steps: ready sequences, events, or a log file / database to read."""
        if isinstance(logs, ChildSequences):
            return logs
        if isinstance(logs, (str, Path)):
            from atpomdp.study.analysis import load_events

            logs = load_events(logs)
        return sequences_from_events(logs, self._start_params())

    # ------------------------------------------------------------------ fitting
    def fit(self, logs: Logs, y: None = None) -> ATPOMDPEstimator:
        """Fit to ``logs`` (events, a log path or URL, or :class:`ChildSequences`)."""
        self._validate()
        started = time.perf_counter()
        seqs = self.sequences(logs)
        start = self._start_params()
        space = ParameterSpace(
            start, DEFAULT_FREE if self.free is None else tuple(self.free), self.initial
        )
        problem = _Likelihood(space, seqs)
        theta, n_iter, n_passes = _maximise(
            problem, space.theta0, self.method, self.max_iter, self.tol
        )
        self.space_ = space
        self.start_params_ = start
        self.n_iter_ = n_iter
        self.n_passes_ = n_passes
        self.n_children_ = len(seqs)
        self.n_attempts_ = seqs.n_attempts
        self.n_params_ = space.size
        self.start_loglik_ = problem.loglik(space.theta0)
        self._set_theta(problem, theta)
        self.covariance_: np.ndarray | None = None
        self.newton_steps_ = 0
        self.newton_decrement_: float | None = None
        self.not_identified_: list[str] = []
        self.estimates_ = self._estimates(problem, seqs)
        self.fit_seconds_ = time.perf_counter() - started
        return self

    def _set_theta(self, problem: _Likelihood, theta: np.ndarray) -> None:
        """Take ``theta`` as the fit, with everything that follows from it."""
        self.theta_ = theta
        self.params_ = self.space_.params(theta)
        self.loglik_ = problem.loglik(theta)
        self.aic_ = 2 * self.n_params_ - 2 * self.loglik_
        self.bic_ = self.n_params_ * np.log(self.n_attempts_) - 2 * self.loglik_
        self.initial_distribution_ = self.space_.initial_distribution(theta)

    def _newton(self, problem: _Likelihood) -> tuple[np.ndarray, np.ndarray]:
        """``(covariance, uninformed directions)`` at the maximum, after Newton steps from where
        the optimiser stopped.

        L-BFGS stops on a small mean gradient per attempt; with thousands of children the
        total gradient is then still large against the curvature, and the observed information
        where it stopped is not the one at the maximum. Each step solves with the observed
        information there (halved until the likelihood rises). The fit is at the maximum, and
        its information trusted, once the Newton decrement g' I^-1 g is below
        :data:`NEWTON_DECREMENT`: it is then within a tenth of a standard error of the maximum
        in every direction.
        """
        theta, loglik = self.theta_, self.loglik_
        steps = 0
        while True:
            information, gradient = problem.information(theta)
            covariance, uninformed = inverse_information(information)
            direction = covariance @ gradient
            decrement = float(gradient @ direction)
            if decrement < NEWTON_DECREMENT or steps == NEWTON_STEPS:
                break
            for _ in range(NEWTON_HALVINGS):
                value = problem.loglik(theta + direction)
                if value > loglik:
                    break
                direction = direction / 2
            else:
                break  # no step along the direction helps
            theta, loglik = theta + direction, value
            steps += 1
        self.newton_steps_ = steps
        self.newton_decrement_ = decrement
        if steps:
            self._set_theta(problem, theta)
        return covariance, uninformed

    def _estimates(self, problem: _Likelihood, seqs: ChildSequences) -> list[Estimate]:
        space, theta = self.space_, self.theta_
        names = space.entry_names()
        fitted = from_display_all(names, np.asarray(space.natural(theta)))
        starts = space.start_values()
        low = high = se = None
        z = float(norm.ppf(0.5 + self.confidence / 2))
        if self.intervals == "observed-information":
            covariance, uninformed = self._newton(problem)
            theta = self.theta_
            fitted = from_display_all(names, np.asarray(space.natural(theta)))
            self.covariance_ = covariance
            jac = autograd.jacobian(lambda th: space.natural(th, anp))(theta)
            display_cov = jac @ covariance @ jac.T
            se_display = np.sqrt(np.clip(np.diag(display_cov), 0.0, None))
            # An entry that moves along an uninformed direction is not identified: its interval
            # is the whole range (and no standard error).
            loading = np.abs(jac @ uninformed).max(axis=1, initial=0.0)
            not_identified = loading > NOT_IDENTIFIED_LOADING
            se_display = np.where(not_identified, np.inf, se_display)
            self.not_identified_ = [name for (name, _), flag in zip(names, not_identified) if flag]
            centre = np.asarray(space.natural(theta))
            low = from_display_all(names, centre - z * se_display)
            high = from_display_all(names, centre + z * se_display)
            se = np.where(
                not_identified, np.nan, se_display * np.abs(_display_derivative(names, fitted))
            )
            if not self.information_trusted_:
                warnings.warn(
                    f"The fit did not settle at the maximum after {NEWTON_STEPS} Newton steps "
                    f"(Newton decrement {self.newton_decrement_:.3g}, wanted below "
                    f"{NEWTON_DECREMENT}): its observed-information intervals are left out.",
                    stacklevel=3,
                )
                self.covariance_ = None
                low = high = se = None
        elif self.intervals == "bootstrap":
            draws = self._bootstrap(seqs)
            tail = (1 - self.confidence) / 2 * 100
            low, high = np.percentile(draws, [tail, 100 - tail], axis=0)
            se = draws.std(axis=0, ddof=1)
        return [
            Estimate(
                name,
                field,
                float(starts[i]),
                float(fitted[i]),
                None if se is None or not np.isfinite(se[i]) else float(se[i]),
                None if low is None else float(low[i]),
                None if high is None else float(high[i]),
            )
            for i, (name, field) in enumerate(names)
        ]

    def _bootstrap(self, seqs: ChildSequences) -> np.ndarray:
        rng = np.random.default_rng(self.random_state)
        names = self.space_.entry_names()
        draws = []
        for _ in range(self.n_bootstrap):
            sample = seqs.subset(rng.integers(len(seqs), size=len(seqs)))
            problem = _Likelihood(self.space_, sample)
            theta, _, _ = _maximise(problem, self.theta_, self.method, self.max_iter, self.tol)
            draws.append(from_display_all(names, np.asarray(self.space_.natural(theta))))
        return np.array(draws)

    @property
    def information_trusted_(self) -> bool:
        """Whether the fit ended where its gradient is small against the observed information
        (Newton decrement below :data:`NEWTON_DECREMENT`), so the intervals from it hold."""
        return self.newton_decrement_ is not None and self.newton_decrement_ < NEWTON_DECREMENT

    # ------------------------------------------------------------------ using the fit
    def _require_fit(self) -> None:
        if not hasattr(self, "theta_"):
            raise ValueError("This ATPOMDPEstimator is not fitted yet: call fit(logs) first.")

    def predict_proba(self, logs: Logs) -> tuple[np.ndarray, np.ndarray]:
        """One-step-ahead predictions: ``(probabilities (n_attempts, O), observed (n_attempts,))``,
        each attempt's observation distribution given the child's earlier steps."""
        self._require_fit()
        return _predictions(self.space_, self.theta_, self.sequences(logs))

    def score(self, logs: Logs, y: None = None) -> float:
        """Mean log-likelihood per attempt of ``logs`` under the fitted parameters."""
        self._require_fit()
        seqs = self.sequences(logs)
        return _Likelihood(self.space_, seqs).loglik(self.theta_) / max(seqs.n_attempts, 1)


def from_display_all(names: list[tuple[str, str]], values: np.ndarray) -> np.ndarray:
    return np.array(
        [float(from_display(field, np.array(v))) for (_, field), v in zip(names, values)]
    )


def _display_derivative(names: list[tuple[str, str]], values: np.ndarray) -> np.ndarray:
    """d value / d display: value for a log scale, p (1 - p) for a logit scale."""
    return np.array(
        [v if field.startswith("action_") else v * (1 - v) for (_, field), v in zip(names, values)]
    )


def _predictions(
    space: ParameterSpace, theta: np.ndarray, seqs: ChildSequences
) -> tuple[np.ndarray, np.ndarray]:
    problem = _Likelihood(space, seqs)
    table, initial = problem.model(theta)
    out = predictive(problem.steps, table, initial, problem.kinds, problem.before, seqs.action)
    mask = seqs.step == ATTEMPT
    return out[mask], seqs.observation[mask]


class _Likelihood:
    """log L(theta) of one set of sequences, its exact gradient and observed information."""

    def __init__(self, space: ParameterSpace, seqs: ChildSequences) -> None:
        self.space = space
        self.seqs = seqs
        start = space.start
        self.n_levels = space.n_knowledge
        self.layout = StateLayout.of(start)
        self.steps = StepTable(len(start.actions), self.layout, len(start.speed_obs))
        self.kinds, self.before = self.steps.index(seqs)
        self.passes = 0

    def model(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(step table with identity, initial hidden distribution per child (N, H))``."""
        fields, initial = self.space.arrays(theta)
        T, O = transition_and_observation(fields)
        table = self.steps.with_identity(self.steps.table(T, O))
        return table, initial[self.seqs.pretest_level][:, self.layout.attempt_states(A0R)]

    def e_step(self, theta: np.ndarray) -> tuple[ExpectedCounts, np.ndarray]:
        table, initial = self.model(theta)
        counts = expected_counts(table, initial, self.kinds)
        by_level = np.zeros((self.n_levels, initial.shape[1]))
        np.add.at(by_level, self.seqs.pretest_level, counts.initial)
        self.passes += 1
        return counts, by_level

    def loglik(self, theta: np.ndarray) -> float:
        return float(self.e_step(theta)[0].loglik.sum())

    def q_function(self, counts: ExpectedCounts, by_level: np.ndarray) -> Any:
        """Q(theta) for fixed expected counts, as an autograd-differentiable function."""
        space, steps = self.space, self.steps
        zero_t, zero_i = counts.table <= 0, by_level <= 0
        on_first = self.layout.attempt_states(A0R)

        def q(theta: Any) -> Any:
            fields, initial = space.arrays(theta, anp)
            T, O = transition_and_observation(fields, anp)
            table = steps.table(T, O, anp)
            hidden_initial = initial[:, on_first]
            return anp.sum(counts.table * anp.log(table + zero_t)) + anp.sum(
                by_level * anp.log(hidden_initial + zero_i)
            )

        return q

    def value_and_gradient(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """log L and its gradient (Fisher's identity: the gradient of Q at theta)."""
        counts, by_level = self.e_step(theta)
        gradient = autograd.grad(self.q_function(counts, by_level))(theta)
        return float(counts.loglik.sum()), np.asarray(gradient)

    def information(self, theta: np.ndarray, step: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """``(observed information, gradient)`` at ``theta``: minus the Hessian of log L by
        central differences of the exact gradient (two passes per parameter). Forward
        differences cost half but their error swamps the weakly informed directions at
        5,000 children, which then look uninformed."""
        n = theta.shape[0]
        hessian = np.empty((n, n))
        for i in range(n):
            shift = np.zeros(n)
            shift[i] = step
            hessian[:, i] = (
                self.value_and_gradient(theta + shift)[1]
                - self.value_and_gradient(theta - shift)[1]
            ) / (2 * step)
        return -(hessian + hessian.T) / 2, self.value_and_gradient(theta)[1]


#: Newton steps at most after the optimiser, before the observed information is given up.
NEWTON_STEPS = 6
#: Halvings of a Newton step before the direction is given up.
NEWTON_HALVINGS = 6
#: The Newton decrement g' I^-1 g (log-likelihood units) below which the fit counts as at the
#: maximum: every direction is then within sqrt(0.01) = 0.1 standard errors of it.
NEWTON_DECREMENT = 1e-2
#: An entry moving by more than this (logit or log) per unit step along an uninformed direction
#: of theta is not identified. Even 5,000 children leave a ridge (a direction of near-zero or
#: slightly negative curvature, ``python -m benchmarks fit``); entries it barely moves
#: (loadings of 1e-3..1e-2: a shift of a few hundredths along the whole ridge) keep their
#: intervals from the informed directions.
NOT_IDENTIFIED_LOADING = 0.05
#: An information eigenvalue below this share of the largest marks a direction the data do
#: not inform (a flat or numerically non-concave likelihood there).
UNINFORMED = 1e-8


def inverse_information(information: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(covariance, uninformed directions (P, m))``: the inverse of the information on the
    directions the data inform, 0 on the others, which are returned so that every entry
    depending on them can be reported as not identified rather than given a made-up interval."""
    values, vectors = np.linalg.eigh(information)
    informed = values > UNINFORMED * max(float(values.max()), 1e-300)
    covariance = (vectors[:, informed] / values[informed]) @ vectors[:, informed].T
    return covariance, vectors[:, ~informed]


def _maximise(
    problem: _Likelihood, theta0: np.ndarray, method: EstimationMethod, max_iter: int, tol: float
) -> tuple[np.ndarray, int, int]:
    """``(theta, iterations, forward-backward passes)`` at the maximum of log L."""
    n_obs = max(problem.seqs.n_attempts, 1)
    passes_before = problem.passes
    if method == "direct":

        def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
            value, gradient = problem.value_and_gradient(theta)
            return -value / n_obs, -gradient / n_obs

        # Converged when no gradient entry of the mean log-likelihood per attempt exceeds tol
        # (a relative-change test alone stops far too early: the mean moves in its 7th digit).
        result = minimize(
            objective,
            theta0,
            jac=True,
            method="L-BFGS-B",
            options={"maxiter": max_iter, "ftol": 1e-15, "gtol": tol},
        )
        return result.x, int(result.nit), problem.passes - passes_before
    theta = theta0.copy()
    previous = -np.inf
    for iteration in range(1, max_iter + 1):
        counts, by_level = problem.e_step(theta)
        current = float(counts.loglik.sum()) / n_obs
        if current - previous < tol:
            return theta, iteration, problem.passes - passes_before
        previous = current
        q = autograd.value_and_grad(problem.q_function(counts, by_level))

        def negative_q(th: np.ndarray) -> tuple[float, np.ndarray]:
            value, gradient = q(th)
            return -float(value) / n_obs, -np.asarray(gradient) / n_obs

        theta = minimize(
            negative_q,
            theta,
            jac=True,
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": tol * 1e-2},
        ).x
    return theta, max_iter, problem.passes - passes_before

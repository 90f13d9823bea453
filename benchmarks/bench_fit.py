"""Parameter recovery and fitting speed: ``python -m benchmarks fit`` (``--quick``: 200 and 1,000
children).

Children are drawn from known parameters with the model's own T and O
(:func:`~atpomdp.fitting.simulate.simulate_model_children`: 5 sessions of 20 attempts, help
drawn at random), logged as the tutor logs, and fitted from the ``paper`` start with
observed-information intervals. Tables:

- recovery, for the ``variant`` preset and a random draw around it, at 200 / 1,000 / 5,000
  children: the mean and largest error of the identified entries on the interval scale (logit
  or log), the share of 95% intervals covering the truth (nominal 95%), how many entries the
  data did not identify, the fit's time, and the Newton steps taken after L-BFGS with the
  Newton decrement they end at (intervals are given only below 0.01);
- the two optimisers on the same 1,000 children: forward-backward passes, time, log-likelihood
  (the ratio is EM's time over direct's, measured in the same run);
- wrong start: ``paper`` children fitted from ``variant`` (which differs from ``paper`` in 5
  multipliers), freeing the multipliers (10 entries) or every fittable field (35), with
  observed-information intervals (so the fit is at the maximum and the identified entries are
  known). What the verdict is based on is printed beside it
  (:func:`~atpomdp.fitting.recovery.compare_to_truth`): the held-out log-likelihood of 2,000
  fresh ``paper`` children under the start and the fit, relative to the truth's, and the
  distance to ``paper`` over the identified entries the start had wrong, before and after
  (with the fit's distance over the entries the start had right: its noise).
"""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

from atpomdp.domain import ATPOMDPParams, load_params
from atpomdp.fitting.estimator import ATPOMDPEstimator
from atpomdp.fitting.parameters import from_display
from atpomdp.fitting.recovery import compare_to_truth
from atpomdp.fitting.sequences import sequences_from_events
from atpomdp.fitting.simulate import random_truth, simulate_model_children

SIZES = (200, 1_000, 5_000)
QUICK_SIZES = (200, 1_000)
SPEED_TARGET_S = 60.0
#: The fields a wrong-start fit frees: the multipliers (where ``variant`` differs from
#: ``paper``), or every fittable field.
WRONG_START_FREE = {
    "multipliers": ["action_prob_knowledge_gain_mult", "action_prob_engagement_gain_mult"],
    "all": None,
}
HELD_OUT_CHILDREN = 2_000


def recovery_row(truth: ATPOMDPParams, n: int, seed: int) -> tuple[list[str], ATPOMDPEstimator]:
    events = simulate_model_children(truth, n, np.random.default_rng(seed))
    seqs = sequences_from_events(events, truth)
    est = ATPOMDPEstimator("paper").fit(seqs)
    errors, covered = [], []
    fitted, at_truth = np.asarray(est.space_.natural(est.theta_)), est.space_.natural_of(truth)
    for e, display, true_display in zip(est.estimates_, fitted, at_truth):
        if e.name in est.not_identified_ or e.low is None or e.high is None:
            continue  # no interval: not identified, or the fit did not settle (see the decrement)
        errors.append(abs(display - true_display))
        covered.append(e.low <= float(from_display(e.field, np.array(true_display))) <= e.high)
    row = [
        f"{n:,}",
        f"{seqs.n_attempts:,}",
        f"{np.mean(errors):.3f}",
        f"{np.max(errors):.3f}",
        f"{100 * np.mean(covered):.0f}% of {len(covered)}",
        str(len(est.not_identified_)),
        f"{est.fit_seconds_:.1f}",
        str(est.n_passes_),
        f"{est.newton_steps_} ({est.newton_decrement_:.1e})",
    ]
    return row, est


def main(quick: bool = False, console: Console | None = None) -> None:
    console = console or Console()
    sizes = QUICK_SIZES if quick else SIZES
    variant = load_params("variant")
    truths = {"variant": variant, "random draw": random_truth(variant, np.random.default_rng(7))}
    speed_seconds = None
    for label, truth in truths.items():
        table = Table(
            title=f"recovery of '{label}' from the paper start (95% observed-information intervals)"
        )
        for column in (
            "children",
            "attempts",
            "mean |error|",
            "max |error|",
            "intervals covering",
            "not identified",
            "fit s",
            "passes",
            "Newton steps (decrement)",
        ):
            table.add_column(column, justify="right")
        for i, n in enumerate(sizes):
            row, est = recovery_row(truth, n, seed=100 + i)
            table.add_row(*row)
            if label == "variant" and n == 1_000:
                speed_seconds = est.fit_seconds_
        console.print(table)
    if speed_seconds is not None:
        verdict = "within" if speed_seconds < SPEED_TARGET_S else "OVER"
        console.print(
            f"1,000 children x 5 sessions fitted (with intervals) in {speed_seconds:.1f} s: "
            f"{verdict} the {SPEED_TARGET_S:.0f} s target"
        )

    events = simulate_model_children(variant, 1_000, np.random.default_rng(3))
    seqs = sequences_from_events(events, variant)
    table = Table(title="optimisers on the same 1,000 children (no intervals)")
    for column in (
        "method",
        "iterations",
        "forward-backward passes",
        "seconds",
        "log-likelihood",
        "time / direct",
    ):
        table.add_column(column, justify="right")
    results = {}
    for method in ("direct", "em"):
        started = time.perf_counter()
        est = ATPOMDPEstimator("paper", method=method, intervals=None, max_iter=300).fit(seqs)
        results[method] = (est, time.perf_counter() - started)
    for method, (est, seconds) in results.items():
        table.add_row(
            method,
            str(est.n_iter_),
            str(est.n_passes_),
            f"{seconds:.1f}",
            f"{est.loglik_:.1f}",
            f"{seconds / results['direct'][1]:.2f}",
        )
    console.print(table)

    wrong_start_table(sizes[1:], console)


def wrong_start_table(sizes: tuple[int, ...], console: Console) -> None:
    """``paper`` children fitted from the ``variant`` start, and what says whether the fit moved
    towards ``paper``."""
    variant, paper = load_params("variant"), load_params("paper")
    held_out = sequences_from_events(
        simulate_model_children(paper, HELD_OUT_CHILDREN, np.random.default_rng(12)), variant
    )
    table = Table(
        title="wrong start: paper children fitted from the variant start. Held-out: log-lik of "
        f"{HELD_OUT_CHILDREN:,} fresh paper children minus the truth's (nats). Distance to "
        "paper: logit / log scale, identified entries"
    )
    for column in (
        "free",
        "children",
        "held-out: start",
        "held-out: fit",
        "gap closed",
        "entries start had wrong",
        "distance before",
        "distance after",
        "entries start had right: distance after",
        "not identified",
        "moved towards paper",
    ):
        table.add_column(column, justify="right")
    for n in sizes:
        train = sequences_from_events(
            simulate_model_children(paper, n, np.random.default_rng(11)), variant
        )
        for label, free in WRONG_START_FREE.items():
            est = ATPOMDPEstimator("variant", free=free).fit(train)
            c = compare_to_truth(est, paper, train, held_out)
            table.add_row(
                f"{label} ({est.space_.n_file_parameters})",
                f"{n:,}",
                f"{c.held_out_start - c.held_out_truth:+.1f}",
                f"{c.held_out_fit - c.held_out_truth:+.1f}",
                f"{c.gap_closed:.2f}",
                str(c.wrong_entries),
                f"{c.distance_before:.3f}",
                f"{c.distance_after:.3f}",
                f"{c.distance_right:.3f} ({c.right_entries})",
                str(c.not_identified),
                "yes" if c.moved_towards else "no",
            )
    console.print(table)
    console.print(
        "moved towards paper: the fit's held-out log-lik beats the start's and its distance over "
        "the entries the start had wrong shrank (both columns above)"
    )


if __name__ == "__main__":
    main()

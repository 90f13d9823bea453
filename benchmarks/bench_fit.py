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
- wrong start: ``paper`` children fitted from ``variant``; the knowledge-gain multipliers'
  distance (log scale) to ``paper`` before and after.
"""

from __future__ import annotations

import time

import numpy as np
from rich.console import Console
from rich.table import Table

from atpomdp.domain import ATPOMDPParams, load_params
from atpomdp.fitting.estimator import ATPOMDPEstimator
from atpomdp.fitting.parameters import from_display
from atpomdp.fitting.sequences import sequences_from_events
from atpomdp.fitting.simulate import random_truth, simulate_model_children

SIZES = (200, 1_000, 5_000)
QUICK_SIZES = (200, 1_000)
SPEED_TARGET_S = 60.0


def _truth_on_display(truth: ATPOMDPParams, name: str, field: str) -> float:
    values = np.atleast_1d(np.asarray(getattr(truth, field), dtype=float))
    if "speeds" in field:
        values = values / values.sum()
    value = values[int(name.split("[")[1][:-1])] if "[" in name else values[0]
    return float(np.log(value) if field.startswith("action_") else np.log(value / (1 - value)))


def recovery_row(truth: ATPOMDPParams, n: int, seed: int) -> tuple[list[str], ATPOMDPEstimator]:
    events = simulate_model_children(truth, n, np.random.default_rng(seed))
    seqs = sequences_from_events(events, truth)
    est = ATPOMDPEstimator("paper").fit(seqs)
    errors, covered = [], []
    for e in est.estimates_:
        if e.name in est.not_identified_ or e.low is None or e.high is None:
            continue  # no interval: not identified, or the fit did not settle (see the decrement)
        display = float(
            np.log(e.fitted) if e.field.startswith("action_") else np.log(e.fitted / (1 - e.fitted))
        )
        errors.append(abs(display - _truth_on_display(truth, e.name, e.field)))
        true_value = float(
            from_display(e.field, np.array(_truth_on_display(truth, e.name, e.field)))
        )
        covered.append(e.low <= true_value <= e.high)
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
    variant, paper = load_params("variant"), load_params("paper")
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

    table = Table(title="wrong start: paper children fitted from the variant start")
    for column in ("children", "distance before", "distance after", "moved towards paper"):
        table.add_column(column, justify="right")
    target = np.log(paper.action_prob_knowledge_gain_mult)
    before = np.log(variant.action_prob_knowledge_gain_mult)
    for n in sizes[1:]:
        events = simulate_model_children(paper, n, np.random.default_rng(11))
        est = ATPOMDPEstimator("variant", intervals=None).fit(events)
        after = np.log(est.params_.action_prob_knowledge_gain_mult)
        table.add_row(
            f"{n:,}",
            f"{np.linalg.norm(before - target):.3f}",
            f"{np.linalg.norm(after - target):.3f}",
            "yes" if (after - before) @ (target - before) > 0 else "no",
        )
    console.print(table)


if __name__ == "__main__":
    main()

"""``atpomdp fit``: learn the parameter file's child-side fields from an event log."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer
from rich.table import Table

from atpomdp.cli.common import console, err_console, fail
from atpomdp.domain import ParamsError, load_params
from atpomdp.fitting.parameters import FITTABLE_FIELDS


class FitMethod(StrEnum):
    direct = "direct"
    em = "em"


class IntervalKind(StrEnum):
    observed_information = "observed-information"
    bootstrap = "bootstrap"
    none = "none"


def fit(
    events: str = typer.Argument(
        ...,
        help="Event log: .csv/.jsonl, a directory with events.jsonl/csv, a SQLite file or a "
        "database URL (as `study analyze` reads).",
    ),
    out: Path = typer.Option(
        ..., "--out", help="Parameter JSON to write (the original format; --params accepts it)."
    ),
    from_preset: str = typer.Option(
        None, "--from-preset", help="Start from a preset (paper, variant)."
    ),
    init: Path = typer.Option(None, "--init", help="Start from a parameter JSON file."),
    free: str = typer.Option(
        None,
        "--free",
        help="Comma-separated fields to fit (default: all fittable: "
        + ", ".join(FITTABLE_FIELDS)
        + ").",
    ),
    folds: int = typer.Option(
        5, "--folds", help="K for the held-out comparison, K-fold over children (0: skip it)."
    ),
    seed: int = typer.Option(0, "--seed", help="Seeds the folds, the bootstrap and pyBKT."),
    method: FitMethod = typer.Option(
        FitMethod.direct, "--method", help="direct (L-BFGS on the likelihood) or em."
    ),
    intervals: IntervalKind = typer.Option(
        IntervalKind.observed_information,
        "--intervals",
        help="observed-information, bootstrap or none.",
    ),
    initial: str = typer.Option(
        "fit",
        "--initial",
        help="fit (where children start is estimated) or deployed (the tutor's initial belief, "
        "held).",
    ),
    report: Path = typer.Option(
        None, "--report", help="Directory for fit-report.md/.json (default: beside --out)."
    ),
) -> None:
    """Fit the AT-POMDP's parameters to an event log by maximum likelihood.

    Each child's (help action, observation) steps are rebuilt with the deployed speed and
    carry-over rules; rewards and the discount are kept from the start file. Writes the fitted
    parameter file and a report (log-likelihood, AIC/BIC, every value with its interval, what
    moved most, what was held, and the K-fold comparison against the start, pyBKT (with the
    optional extra atpomdp[bkt]) and a majority baseline).
    """
    from atpomdp.fitting.estimator import ATPOMDPEstimator
    from atpomdp.fitting.evaluate import BKT_MISSING, bkt_available, cross_validate
    from atpomdp.fitting.report import FitReport
    from atpomdp.fitting.sequences import FitDataError
    from atpomdp.study.analysis import AnalysisError

    if (from_preset is None) == (init is None):
        raise fail("give exactly one of --from-preset PRESET or --init FILE")
    start_name = from_preset if from_preset is not None else str(init)
    try:
        start = load_params(start_name)
    except ParamsError as exc:
        raise fail(f"{'--from-preset' if from_preset else '--init'}: {exc}") from None
    free_fields = None if free is None else tuple(f.strip() for f in free.split(",") if f.strip())
    if free_fields is not None:
        unknown = [f for f in free_fields if f not in FITTABLE_FIELDS]
        if unknown or not free_fields:
            raise fail(
                f"--free: fields must be among {', '.join(FITTABLE_FIELDS)}; got "
                f"{', '.join(unknown) or 'none'}"
            )
    if initial not in ("fit", "deployed"):
        raise fail(f"--initial: must be 'fit' or 'deployed'; got {initial!r}")
    if folds != 0 and folds < 2:
        raise fail(f"--folds: must be 0 (no comparison) or at least 2; got {folds}")
    estimator = ATPOMDPEstimator(
        start,
        free=free_fields,
        initial=initial,  # type: ignore[arg-type]
        method=method.value,
        intervals=None if intervals is IntervalKind.none else intervals.value,  # type: ignore[arg-type]
        random_state=seed,
    )
    try:
        with err_console.status("reading the event log"):
            seqs = estimator.sequences(events)
        if folds > len(seqs):
            raise fail(
                f"--folds: {folds} folds need at least {folds} children; the log has {len(seqs)}"
            )
        with err_console.status(f"fitting {len(seqs)} children ({seqs.n_attempts} attempts)"):
            estimator.fit(seqs)
        held_out = []
        if folds:
            with_bkt = bkt_available()
            if not with_bkt:
                err_console.print(BKT_MISSING, style="yellow", markup=False)
            with err_console.status(
                f"held-out comparison, {folds}-fold over children "
                f"({'pyBKT included' if with_bkt else 'without pyBKT'})"
            ):
                held_out = cross_validate(
                    seqs,
                    start,
                    folds=folds,
                    seed=seed,
                    free=free_fields,
                    initial=initial,  # type: ignore[arg-type]
                    method=method.value,
                )
    except (FitDataError, AnalysisError) as exc:
        raise fail(str(exc)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(estimator.params_.to_json() + "\n", encoding="utf-8")
    fit_report = FitReport.from_estimator(estimator, start_name, held_out, folds or None)
    md, js = fit_report.write(report if report is not None else out.parent)
    table = Table(
        title=f"fit: log-likelihood {fit_report.start_loglik:.1f} -> {fit_report.loglik:.1f}"
    )
    for column in ("entry", "start", "fitted", "interval"):
        table.add_column(column)
    for e in fit_report.movers():
        interval = "" if e.low is None or e.high is None else f"[{e.low:.4g}, {e.high:.4g}]"
        table.add_row(e.name, f"{e.start:.4g}", f"{e.fitted:.4g}", interval)
    console.print(table)
    console.print(f"wrote {out}, {md} and {js}")

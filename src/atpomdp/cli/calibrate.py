"""``atpomdp study calibrate``: a simulated population fitted to a study's published figures."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from atpomdp.cli.common import (
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    err_console,
    fail,
    positive,
)
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT


def calibrate_command(
    targets_file: str = typer.Option(
        ...,
        "--targets",
        help="The published figures: a targets YAML/JSON file, or 'paper' for the paper's "
        "(paper-targets.yaml, shipped).",
    ),
    start: str = typer.Option(
        "paper",
        "--from",
        help="The start: a parameter preset (paper, variant) or file, a population preset "
        "(paper-calibrated) or a population file.",
    ),
    out: Path = typer.Option(
        Path("calibration"),
        "--out",
        help="Directory for population.yaml (use it as --students FILE), calibration.md and "
        "calibration.png.",
    ),
    per_arm: int = typer.Option(
        120, "--per-arm", help="Simulated children per arm at each point, for each seed."
    ),
    seed: int = typer.Option(
        0,
        "--seed",
        help="First of the seeds every point is simulated with (common random numbers).",
    ),
    seeds: int = typer.Option(2, "--seeds", help="How many seeds (seed, seed + 1, ...)."),
    evaluations: int = typer.Option(
        160, "--evaluations", help="Most simulations the optimiser may run (both stages)."
    ),
    free: str = typer.Option(
        None,
        "--free",
        help="Comma-separated parameters to fit (default: all; an unknown name is refused "
        "with the list).",
    ),
    time_limit: float = typer.Option(
        DEFAULT_TIME_LIMIT,
        "--time-limit",
        help="Solver time limit for the planner's policy (solved once, cached).",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
) -> None:
    """Fit a simulated population's parameters to published figures by simulated moments.

    Moves the start's distribution of starting knowledge, the scales on its knowledge gain and
    engagement gain and loss, the per-child variation, the attempt and help time scales, the
    pace spread and how knowledge shows on the test, so that the simulated study's statistics
    (pretest and posttest means and SDs, help actions per child, attempt accuracy and its
    spread over children...) come as close as they can to the targets, each weighed by its
    standard error at the published study's size. Writes the fitted population and a report
    with each target, the simulated value and its spread over the seeds, the distance, and the
    optimiser's path.
    """
    # The calibration's modules (scipy's optimiser, the simulator, the plots) load when it runs.
    from atpomdp.domain import ParamsError
    from atpomdp.study.calibration import (
        PARAMETERS,
        Simulation,
        TargetsError,
        calibrate,
        load_targets,
        start_spec,
        write_calibration,
    )
    from atpomdp.study.design import StudyConfigError
    from atpomdp.study.plots import ReportUnavailableError
    from atpomdp.study.population import PopulationError

    if per_arm < 2 or seeds < 1 or evaluations < 4 or seed < 0:
        raise fail(
            "--per-arm must be at least 2, --seeds at least 1, --evaluations at least 4 and "
            f"--seed at least 0. Got {per_arm}, {seeds}, {evaluations} and {seed} instead."
        )
    names = PARAMETERS if free is None else tuple(n.strip() for n in free.split(",") if n.strip())
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise fail(f"--free: must list some of {', '.join(PARAMETERS)}. Got {free!r} instead.")
    if out.exists() and not out.is_dir():
        raise fail(f"--out: {out} exists and is not a directory")
    try:
        targets = load_targets(targets_file)
    except TargetsError as exc:
        raise fail(f"--targets: {exc}") from None
    try:
        spec = start_spec(start)
    except (PopulationError, ParamsError) as exc:
        raise fail(f"--from: {exc}") from None
    bar = Progress(
        TextColumn("[bold]calibrating"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("J {task.fields[current]:>9.2f}  best {task.fields[best]:>9.2f}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
    )
    try:
        with SolveProgress(time_limit) as solver_progress:
            simulation = Simulation.build(
                targets,
                per_arm,
                tuple(range(seed, seed + seeds)),
                solver_time_limit=time_limit,
                solver_progress=solver_progress,
            )
        with bar:
            task = bar.add_task("evaluations", total=evaluations + 1, current=0.0, best=0.0)
            result = calibrate(
                targets,
                spec,
                per_arm=per_arm,
                seeds=tuple(range(seed, seed + seeds)),
                free=names,
                max_evaluations=evaluations,
                simulation=simulation,
                on_evaluation=lambda n, j, best: bar.update(
                    task, completed=n, current=j, best=best
                ),
            )
    except StudyConfigError as exc:
        raise fail(f"--targets: the study design: {exc}") from None
    try:
        paths = write_calibration(result, out)
    except ReportUnavailableError as exc:
        raise fail(str(exc)) from None
    table = Table(title=f"J = {result.best.objective:.2f} (start {result.start.objective:.2f})")
    for column in ("target", "published", "simulated", "spread", "distance"):
        table.add_column(column, justify="left" if column == "target" else "right")
    for r in result.rows():
        table.add_row(
            escape(r["target"]),
            f"{r['value']:g}",
            f"{r['simulated']:.3f}",
            f"{r['spread']:.3f}",
            f"{r['distance']:+.2f}",
        )
    console.print(table)
    console.print(f"population: {paths['population']}  report: {paths['report']}")

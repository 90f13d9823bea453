"""``atpomdp study sweep``: a design sweep over a grid of study settings, on one machine or a
cluster."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from atpomdp.cli.common import console, err_console, fail


def sweep(
    grid_file: Path = typer.Option(
        ..., "--grid", help="The grid: YAML with seeds, base settings and the axes to sweep."
    ),
    out: Path = typer.Option(
        ...,
        "--out",
        help="Directory for the results (one file per cell and seed), policies and the report.",
    ),
    executor_spec: str = typer.Option(
        "local",
        "--executor",
        help="Where the tasks run: local (this process) or dask://HOST:PORT (a Dask distributed "
        "scheduler, the supported cluster; ray:// is refused, with the reason).",
    ),
) -> None:
    """Run a design sweep: every cell of the grid simulated with every seed; then sweep.md, a
    table per cell (nlg per arm, Cohen's d with its CI, power at 14 per arm, n per arm for 80%
    power) and plots of d and n against each swept factor.

    Finished cells are kept in OUT/results as they arrive: run the same command again after an
    interruption (Ctrl-C, a killed process) and it goes on where it was.
    """
    # Imported when the command runs (the sweep brings the study, the statistics and the plots).
    from atpomdp.study.design import StudyConfigError
    from atpomdp.study.sweep import (
        GridError,
        cell_text,
        finished_results,
        load_grid,
        make_executor,
        run_sweep,
        summarize_cells,
        write_sweep_report,
    )

    try:
        grid = load_grid(grid_file)
        executor = make_executor(executor_spec)
    except (GridError, ValueError, OSError) as exc:
        raise fail(f"--grid/--executor: {exc}") from None
    bar = Progress(
        TextColumn(f"[bold]sweep ({executor.name})"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
    )
    task = bar.add_task("tasks", total=None)

    def started(total: int, done: int) -> None:
        bar.update(task, total=total, completed=done)
        if done:
            err_console.print(
                f"resuming: {done} of {total} task(s) already done in {out / 'results'}"
            )

    try:
        with bar:
            results = run_sweep(
                grid, out, executor, on_start=started, on_result=lambda row: bar.advance(task)
            )
    except KeyboardInterrupt:
        done = len(finished_results(out))
        err_console.print(
            f"interrupted: {done} task(s) done are kept in {out / 'results'}; run the same "
            "command to resume"
        )
        raise typer.Exit(130) from None
    except (StudyConfigError, ValueError) as exc:
        raise fail(str(exc)) from None
    finally:
        executor.close()
    report = write_sweep_report(grid, results, out)
    table = Table(title=f"sweep: {len(grid.cells)} cell(s) x {len(grid.seeds)} seed(s)")
    columns = [
        *grid.factors,
        "per_arm",
        "nlg_pomdp",
        "nlg_fixed",
        "d",
        "d_ci_low",
        "d_ci_high",
        "power_at_14",
        "n_for_80",
    ]
    for column in dict.fromkeys(columns):
        table.add_column(column, justify="right")
    for row in summarize_cells(grid, results):
        table.add_row(*(cell_text(row.get(c)) for c in dict.fromkeys(columns)))
    console.print(table)
    console.print(f"report: {report}")

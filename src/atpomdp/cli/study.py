"""``atpomdp study``: simulated studies (``simulate``) and the analysis of study logs."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from atpomdp.cli.common import (
    MAX_SESSION_MINUTES,
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    err_console,
    fail,
    positive,
)
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.pomdp.policy import AlphaVectorPolicy, PolicyFileError
from atpomdp.study.report import ReportUnavailableError, write_report
from atpomdp.study.simulate import (
    DIFFICULTIES,
    ENGINES,
    StudyConfig,
    StudyConfigError,
    build_context,
    run_study,
    summarize,
    write_outputs,
)

app = typer.Typer(help="Simulated studies and the analysis of study logs.", no_args_is_help=True, add_completion=False)

#: The command-line option of each study setting, for error messages.
OPTION_OF_FIELD = {
    "per_arm": "--per-arm",
    "sessions": "--sessions",
    "minutes": "--minutes",
    "conditions": "--conditions",
    "planner_params": "--planner-params",
    "student_params": "--student-params",
    "seed": "--seed",
    "variation": "--variation",
    "difficulty": "--difficulty",
    "solver_time_limit": "--time-limit",
    "engine": "--engine",
    "workers": "--workers",
    "db": "--db",
    "policy": "--policy",
}


def _option_error(exc: StudyConfigError) -> typer.Exit:
    return fail(f"{OPTION_OF_FIELD.get(exc.field, exc.field)}: {exc}")


def _number(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3f}"


@app.command("simulate")
def simulate(
    per_arm: int = typer.Option(..., "--per-arm", help="Simulated children per condition."),
    seed: int = typer.Option(..., "--seed", help="Seed of everything random (same seed, same logs)."),
    out: Path = typer.Option(..., "--out", help="Directory for events.csv, events.jsonl, students.csv and the report."),
    sessions: int = typer.Option(5, "--sessions", help="Tutoring sessions per child."),
    minutes: float = typer.Option(15.0, "--minutes", help="Length of a session in minutes.", callback=positive(MAX_SESSION_MINUTES)),
    conditions: str = typer.Option("pomdp,fixed", "--conditions", help="Comma-separated conditions: pomdp, fixed."),
    planner_params: str = typer.Option("paper", "--planner-params", help="The tutor's model: preset (paper, variant) or JSON file."),
    student_params: str = typer.Option("variant", "--student-params", help="The children's model: preset or JSON file."),
    variation: float = typer.Option(0.15, "--variation", help="Spread of each child's probabilities around the preset, in [0, 1)."),
    difficulty: str = typer.Option("by-pretest", "--difficulty", help=f"Problem sequence: {', '.join(DIFFICULTIES)}."),
    engine: str = typer.Option("auto", "--engine", help=f"{', '.join(ENGINES)}: auto runs the reference path up to 200 per arm."),
    workers: int = typer.Option(None, "--workers", help="Worker processes (default: one per core when it pays)."),
    db: str = typer.Option(None, "--db", help="Run the reference path against this database (SQLite path or URL)."),
    policy_file: Path = typer.Option(None, "--policy", help="The planner's saved policy (.json or .alpha); solved if omitted."),
    time_limit: float = typer.Option(DEFAULT_TIME_LIMIT, "--time-limit", help="Solver time limit when solving the planner's model.", callback=positive(MAX_TIME_LIMIT_S)),
    report: bool = typer.Option(True, "--report/--no-report", help="Write the analysis report after the logs."),
) -> None:
    """Simulate the paper's study: balanced random assignment, pretest, sessions, posttest.

    Writes the event log in the engine's schema (events.csv with the deployed tutor's columns,
    events.jsonl), students.csv (scores, nlg and each child's true knowledge) and study.json,
    then the analysis report when it is available; prints a summary per arm.
    """
    if out.exists() and not out.is_dir():
        raise fail(f"--out: {out} exists and is not a directory")
    try:
        config = StudyConfig(
            per_arm=per_arm, sessions=sessions, minutes=minutes,
            conditions=tuple(c.strip() for c in conditions.split(",") if c.strip()),
            planner_params=planner_params, student_params=student_params, seed=seed, variation=variation,
            difficulty=difficulty, solver_time_limit=time_limit, engine=engine, workers=workers, db=db,
        )
        if policy_file is not None:
            try:
                policy = AlphaVectorPolicy.load(policy_file)
            except PolicyFileError as exc:
                raise StudyConfigError("policy", str(exc)) from None
            context = build_context(config, policy)
        else:
            with SolveProgress(time_limit) as solver_progress:
                context = build_context(config, solver_progress=solver_progress)
    except StudyConfigError as exc:
        raise _option_error(exc) from None
    engine_used = config.resolved_engine()
    bar = Progress(
        TextColumn(f"[bold]simulating ({engine_used})"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=err_console, transient=True,
    )
    try:
        with bar:
            task = bar.add_task("children", total=config.n_students)
            result = run_study(config, context=context, progress=lambda n: bar.advance(task, n))
    except StudyConfigError as exc:
        raise _option_error(exc) from None
    paths = write_outputs(result, out)

    table = Table(title=f"{config.n_students} simulated children, {config.sessions} sessions of {config.minutes:g} min ({engine_used}, {result.seconds:.1f} s)")
    for column in ("arm", "n", "mean pre", "mean post", "mean nlg", "nlg n", "actions / student-session"):
        table.add_column(column, justify="left" if column == "arm" else "right")
    for arm in summarize(result.students, config.conditions):
        table.add_row(
            arm.condition, str(arm.n), _number(arm.mean_pretest), _number(arm.mean_posttest),
            _number(arm.mean_nlg), str(arm.n_nlg), _number(arm.actions_per_session),
        )
    console.print(table)
    if any(arm.n_nlg < arm.n for arm in summarize(result.students, config.conditions)):
        console.print("[dim]nlg excludes children with a perfect pretest (it is undefined for them)[/]")
    console.print(f"logs: {paths['events.csv']}, {paths['events.jsonl']}, {paths['students.csv']}")

    if not report:
        return
    try:
        report_path = write_report(result.iter_events(), out)
    except ReportUnavailableError as exc:
        raise fail(str(exc)) from None
    console.print(f"report: {report_path}")


# --- `atpomdp study analyze` (the analysis of real or simulated logs) goes below this line ---
from atpomdp.cli.analyze import analyze

app.command("analyze")(analyze)

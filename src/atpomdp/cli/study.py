"""``atpomdp study``: simulated studies (``simulate``) and the analysis of study logs."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from atpomdp.cli.analyze import analyze
from atpomdp.cli.calibrate import calibrate_command
from atpomdp.cli.common import (
    MAX_SESSION_MINUTES,
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    err_console,
    fail,
    positive,
)
from atpomdp.cli.sweep import sweep
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.pomdp.policy import AlphaVectorPolicy, PolicyFileError
from atpomdp.study.design import DIFFICULTIES, ENGINES, StudyConfig, StudyConfigError, build_context
from atpomdp.study.simulate import run_study, summarize, write_study_files
from atpomdp.tutoring.event_table import (
    LOG_FORMATS,
    PARQUET_ABOVE_STUDENTS,
    EventLogWriter,
    default_log_format,
    log_path,
)

app = typer.Typer(
    help="Simulated studies and the analysis of study logs.",
    no_args_is_help=True,
    add_completion=False,
)

#: The command-line option of each study setting, for error messages.
OPTION_OF_FIELD = {
    "per_arm": "--per-arm",
    "sessions": "--sessions",
    "minutes": "--minutes",
    "conditions": "--conditions",
    "planner_params": "--planner-params",
    "student_params": "--students",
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
    seed: int = typer.Option(
        ..., "--seed", help="Seed of everything random (same seed, same logs)."
    ),
    out: Path = typer.Option(
        ..., "--out", help="Directory for the event log, students.csv, study.json and the report."
    ),
    sessions: int = typer.Option(5, "--sessions", help="Tutoring sessions per child."),
    minutes: float = typer.Option(
        15.0,
        "--minutes",
        help="Length of a session in minutes.",
        callback=positive(MAX_SESSION_MINUTES),
    ),
    conditions: str = typer.Option(
        "pomdp,fixed", "--conditions", help="Comma-separated conditions: pomdp, fixed."
    ),
    planner_params: str = typer.Option(
        "paper", "--planner-params", help="The tutor's model: preset (paper, variant) or JSON file."
    ),
    student_params: str = typer.Option(
        "variant",
        "--students",
        "--student-params",
        help="The children: a parameter preset (paper, variant) or JSON file, a population "
        "preset (paper-calibrated) or a population file (as study calibrate writes).",
    ),
    variation: float = typer.Option(
        None,
        "--variation",
        help="Spread of each child's probabilities around the preset, in [0, 1) (default: the "
        "population's own; 0.15 for a parameter preset or file).",
    ),
    difficulty: str = typer.Option(
        "by-pretest", "--difficulty", help=f"Problem sequence: {', '.join(DIFFICULTIES)}."
    ),
    engine: str = typer.Option(
        "auto",
        "--engine",
        help=f"{', '.join(ENGINES)}: auto runs the reference path up to 200 per arm.",
    ),
    workers: int = typer.Option(
        None, "--workers", help="Worker processes (default: one per core when it pays)."
    ),
    db: str = typer.Option(
        None, "--db", help="Run the reference path against this database (SQLite path or URL)."
    ),
    policy_file: Path = typer.Option(
        None, "--policy", help="The planner's saved policy (.json or .alpha); solved if omitted."
    ),
    time_limit: float = typer.Option(
        DEFAULT_TIME_LIMIT,
        "--time-limit",
        help="Solver time limit when solving the planner's model.",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
    report: bool = typer.Option(
        True, "--report/--no-report", help="Write the analysis report after the logs."
    ),
    log_format: str = typer.Option(
        None,
        "--log-format",
        help=f"The event log's format, one of {', '.join(LOG_FORMATS)} (default: csv up to "
        f"{PARQUET_ABOVE_STUDENTS:,} children, parquet above).",
    ),
) -> None:
    """Simulate the paper's study: balanced random assignment, pretest, sessions, posttest.

    Writes the event log in the engine's schema in one format (events.parquet, events.csv with
    the deployed tutor's columns, or events.jsonl), written block by block as the study runs;
    students.csv (scores, nlg and each child's true knowledge) and study.json; then the
    analysis report. Prints a summary per arm over the analysis sample (children with a
    perfect pretest are left out, as in the report).
    """
    if log_format is not None and log_format not in LOG_FORMATS:
        raise fail(
            f"--log-format: must be one of {', '.join(LOG_FORMATS)}. Got {log_format!r} instead."
        )
    if out.exists() and not out.is_dir():
        raise fail(f"--out: {out} exists and is not a directory")
    try:
        config = StudyConfig(
            per_arm=per_arm,
            sessions=sessions,
            minutes=minutes,
            conditions=tuple(c.strip() for c in conditions.split(",") if c.strip()),
            planner_params=planner_params,
            student_params=student_params,
            seed=seed,
            variation=variation,
            difficulty=difficulty,
            solver_time_limit=time_limit,
            engine=engine,
            workers=workers,
            db=db,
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
        TextColumn(f"[bold]simulating ({engine_used})"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )
    log_format = log_format or default_log_format(config.n_students)
    out.mkdir(parents=True, exist_ok=True)
    try:
        with bar, EventLogWriter(log_path(out, log_format), log_format) as log:
            task = bar.add_task("children", total=config.n_students)
            result = run_study(
                config,
                context=context,
                progress=lambda n: bar.advance(task, n),
                on_events=log.write,
            )
    except StudyConfigError as exc:
        raise _option_error(exc) from None
    paths = {
        "events": log.path,
        **write_study_files(result, out, log_seconds=log.seconds, events=log.rows),
    }

    table = Table(
        title=f"{config.n_students} simulated children, {config.sessions} sessions of "
        f"{config.minutes:g} min "
        f"({engine_used}: {result.seconds - log.seconds:.1f} s simulating, {log.seconds:.1f} s "
        "writing the log)"
    )
    for column in ("arm", "n", "mean pre", "mean post", "mean nlg", "actions / student-session"):
        table.add_column(column, justify="left" if column == "arm" else "right")
    arms = summarize(result.students, config.conditions)
    for arm in arms:
        table.add_row(
            arm.condition,
            str(arm.n),
            _number(arm.mean_pretest),
            _number(arm.mean_posttest),
            _number(arm.mean_nlg),
            _number(arm.actions_per_session),
        )
    console.print(table)
    excluded = sum(arm.excluded for arm in arms)
    if excluded:
        console.print(
            f"[dim]{excluded} children with a perfect pretest are left out of the sample (nlg is "
            "undefined for them), as in the report[/]"
        )
    console.print(f"logs: {paths['events']} ({log.rows:,} events), {paths['students']}")

    if not report:
        return
    # The report's modules (the analysis, its statistics and figures) only when it is written.
    from atpomdp.study.analysis import analyze_log
    from atpomdp.study.report import ReportUnavailableError, write_analysis

    try:
        report_path = write_analysis(analyze_log(log.path), out)
    except ReportUnavailableError as exc:
        raise fail(str(exc)) from None
    console.print(f"report: {report_path}")


# `atpomdp study analyze` (the analysis of real or simulated logs), `study sweep` and
# `study calibrate`.
app.command("analyze")(analyze)
app.command("sweep")(sweep)
app.command("calibrate")(calibrate_command)

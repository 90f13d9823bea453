"""``atpomdp study analyze LOGS_OR_DB --out DIR``: the paper's analysis of a study's event log."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from atpomdp.cli.common import console, fail

if TYPE_CHECKING:
    from atpomdp.study.analysis import StudyAnalysis


def analyze(
    source: Annotated[
        str,
        typer.Argument(
            metavar="LOGS_OR_DB",
            help="events.parquet / events.csv / events.jsonl, a folder holding one, a SQLite file "
            "(.db, .sqlite) or a database URL.",
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Folder for report.md, the figures and the tables as CSV.")
    ],
) -> None:
    """Analyse a study (simulated or real) and write the report: Markdown, PNG figures, CSV tables.

    Prints nlg per arm, the between-arm t-test, the action chi-square and the share of POMDP-arm
    actions that differ from the fixed policy's choice.
    """
    # Imported when the command runs, so the other commands start without them.
    from atpomdp.study.analysis import AnalysisError, analyze_log
    from atpomdp.study.report import write_analysis

    try:
        analysis = analyze_log(source)
    except (AnalysisError, ValueError, OSError) as exc:  # ValueError: a malformed line of a log
        raise fail(str(exc)) from None
    path = write_analysis(analysis, out)
    console.print(summary_table(analysis))
    console.print(f"report -> {path}")


def summary_table(analysis: StudyAnalysis) -> Table:
    """The headline numbers of an analysis, one row per arm."""
    from atpomdp.study.stats import ChiSquareResult, TTestResult, format_unit

    table = Table(title="study")
    for column in (
        "condition",
        "students",
        "nlg M (SD)",
        "help actions",
        "differ from other policy",
    ):
        table.add_column(column, justify="right")
    nlg = {s.condition: s for s in analysis.score_summaries if s.measure == "nlg"}
    totals = {r.condition: r.total for r in analysis.action_rates if r.action == "all"}
    agreement = {p.condition: p for p in analysis.policy_agreement}
    for arm in analysis.conditions:
        summary = nlg.get(arm)
        share = agreement[arm].share_differing if arm in agreement else None
        table.add_row(
            arm,
            str(sum(s.condition == arm for s in analysis.sample)),
            "—"
            if summary is None
            else f"{format_unit(summary.mean)} "
            f"({'—' if summary.sd is None else format_unit(summary.sd)})",
            str(totals.get(arm, 0)),
            "—" if share is None else f"{100 * share:.1f}%",
        )
    caption = []
    if analysis.arms is not None:
        student = analysis.comparison("nlg", "student").result
        caption.append(
            f"nlg: {student.apa()}"
            if isinstance(student, TTestResult)
            else f"nlg: not computed ({student.reason})"
        )
    chi = analysis.action_distribution
    if isinstance(chi, ChiSquareResult):
        caption.append(f"actions: {chi.apa()}")
    excluded = analysis.excluded_count()
    if excluded:
        caption.append(f"{excluded} excluded for a perfect pretest")
    table.caption = "; ".join(caption)
    return table

"""The study report: Markdown with the paper's tables, tests and figures, plus each table as CSV.

:func:`write_report` is the one call a study runner or the ``analyze`` command needs; it
analyses the events (:func:`analyze_events`) and writes into ``out_dir``:

- ``report.md``: the tables, the tests written as the paper writes them
  (``t(26) = -2.326, p = .028``; ``χ²(5, N = 28) = 168.78, p < .001``), the figures embedded;
- ``fig3a_help_actions.png``, ``fig3b_pre_post.png``, ``fig3c_nlg.png``;
- ``tables/``: ``students.csv``, ``help_counts.csv``, ``action_rates.csv``, ``scores.csv``,
  ``tests.csv``, ``chi_square.csv``, ``policy_agreement.csv``, ``cases.csv``, ``power.csv``
  (in a sub-folder, so the report can share a folder with the study's own ``students.csv``).
"""

from __future__ import annotations

import csv
import importlib.util
from collections.abc import Iterable, Sequence
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.csv

from atpomdp.study import plots
from atpomdp.study.analysis import (
    ACTIONS,
    ALL_ACTIONS,
    FIXED,
    PERFECT_PRETEST,
    POMDP,
    CaseAction,
    Rows,
    StudentMeasures,
    StudyAnalysis,
    analyze_events,
)
from atpomdp.study.plots import ReportUnavailableError
from atpomdp.study.stats import (
    ChiSquareResult,
    NotComputed,
    PowerResult,
    TTestResult,
    format_unit,
)
from atpomdp.tutoring.events import Event

__all__ = [
    "FIGURES",
    "analyze_events",
    "render_markdown",
    "write_analysis",
    "write_report",
    "write_tables",
]

REPORT_NAME = "report.md"
#: The CSV tables go in this sub-folder, clear of an event log or study files in the same folder.
TABLES_DIR = "tables"
#: The CSV tables, by name (``tables/<name>.csv``).
TABLE_NAMES = (
    "students",
    "help_counts",
    "action_rates",
    "scores",
    "tests",
    "chi_square",
    "policy_agreement",
    "cases",
    "power",
)
#: Figure file names, keyed by the paper's panel.
FIGURES = {"3a": "fig3a_help_actions.png", "3b": "fig3b_pre_post.png", "3c": "fig3c_nlg.png"}
DASH = "—"


__all__ = ["ReportUnavailableError", "report_available", "write_report"]


def report_available() -> bool:
    """Whether the report's figures can be drawn here (matplotlib, the ``report`` extra)."""
    return importlib.util.find_spec("matplotlib") is not None


def write_report(events: Iterable[Event], out_dir: Path) -> Path:
    """Analyse ``events`` and write the report, figures and CSV tables into ``out_dir``.

    Returns the path of ``report.md``.
    """
    return write_analysis(analyze_events(events), Path(out_dir))


def write_analysis(analysis: StudyAnalysis, out_dir: Path) -> Path:
    """Write the report of an analysis already made; returns the path of ``report.md``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_figures(analysis, out_dir)
    write_tables(analysis, out_dir)
    path = out_dir / REPORT_NAME
    path.write_text(render_markdown(analysis), encoding="utf-8")
    return path


def write_figures(analysis: StudyAnalysis, out_dir: Path) -> dict[str, Path]:
    conditions = analysis.conditions
    return {
        "3a": plots.plot_help_actions(analysis.action_rates, conditions, out_dir / FIGURES["3a"]),
        "3b": plots.plot_pre_post(analysis.score_summaries, conditions, out_dir / FIGURES["3b"]),
        "3c": plots.plot_nlg(
            analysis.score_summaries, analysis.students, conditions, out_dir / FIGURES["3c"]
        ),
    }


# --------------------------------------------------------------------------- CSV


def write_tables(analysis: StudyAnalysis, out_dir: Path) -> dict[str, Path]:
    """Each table of the analysis as ``out_dir/tables/<name>.csv``; returns the paths by name."""
    tables: dict[str, tuple[list[str], Iterable[dict[str, Any]]]] = {
        "students": _dataclass_table(StudentMeasures, analysis.students),
        "action_rates": _dataclass_table(None, analysis.action_rates),
        "scores": _dataclass_table(None, analysis.score_summaries),
        "tests": _tests_table(analysis),
        "chi_square": _chi_square_table(analysis),
        "policy_agreement": _dataclass_table(None, analysis.policy_agreement),
        "power": _power_table(analysis.power),
    }
    folder = out_dir / TABLES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, (columns, rows) in tables.items():
        paths[name] = folder / f"{name}.csv"
        _write_csv(paths[name], columns, rows)
    for name, table in (("help_counts", analysis.help_counts), ("cases", analysis.cases)):
        paths[name] = folder / f"{name}.csv"
        _write_columns_csv(paths[name], table)
    return {name: paths[name] for name in TABLE_NAMES}


def _dataclass_table(
    kind: type | None, rows: Sequence[Any]
) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows of a table of flat dataclass rows (read field by field: the rows hold
    plain values only, and a study can have hundreds of thousands of them)."""
    if kind is None and rows:
        kind = type(rows[0])
    columns = [f.name for f in fields(kind)] if kind is not None and is_dataclass(kind) else []
    return columns, [{name: getattr(row, name) for name in columns} for row in rows]


_TTEST_COLUMNS = [f.name for f in fields(TTestResult)]


def _tests_table(analysis: StudyAnalysis) -> tuple[list[str], list[dict[str, Any]]]:
    columns = ["measure", "a", "b", "within", "kind", *_TTEST_COLUMNS, "apa", "not_computed"]
    rows = []
    for c in analysis.comparisons:
        row: dict[str, Any] = {
            "measure": c.measure,
            "a": c.a,
            "b": c.b,
            "within": c.within,
            "kind": c.kind,
        }
        if isinstance(c.result, TTestResult):
            row.update(c.result.as_row(), apa=c.result.apa())
        else:
            row["not_computed"] = c.result.reason
        rows.append(row)
    return columns, rows


def _chi_square_table(analysis: StudyAnalysis) -> tuple[list[str], list[dict[str, Any]]]:
    columns = [
        "table",
        "statistic",
        "dof",
        "p_value",
        "n_observations",
        "n_reported",
        "cramers_v",
        "min_expected",
        "dropped_columns",
        "apa",
        "not_computed",
    ]
    rows = []
    for name, result in (
        ("arm x action", analysis.action_distribution),
        ("pomdp received vs fixed policy", analysis.alternative_distribution),
    ):
        if isinstance(result, ChiSquareResult):
            rows.append({"table": name, **result.as_row(), "apa": result.apa()})
        else:
            rows.append({"table": name, "not_computed": result.reason})
    return columns, rows


def _power_table(power: PowerResult | NotComputed) -> tuple[list[str], list[dict[str, Any]]]:
    columns = ["effect_size", "alpha", "power", "n_per_arm", "achieved_power", "not_computed"]
    if isinstance(power, PowerResult):
        return columns, [power.as_row()]
    return columns, [{"not_computed": power.reason}]


def _write_csv(path: Path, columns: list[str], rows: Iterable[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow(["" if row.get(c) is None else _csv_value(row[c]) for c in columns])


def _write_columns_csv(path: Path, table: Rows[Any]) -> None:
    """A column table as CSV, written by Arrow (hundreds of thousands of rows in a large study)."""
    columns = {
        name: pa.array(values, from_pandas=True) for name, values in table.columns.items()
    }  # NaN: empty
    pyarrow.csv.write_csv(pa.table(columns), path, pyarrow.csv.WriteOptions(quoting_style="needed"))


def _csv_value(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return ";".join(str(v) for v in value)
    return value


# --------------------------------------------------------------------------- Markdown


def _unit(x: float | None, digits: int = 2) -> str:
    return DASH if x is None else format_unit(x, digits)


def _num(x: float | None, digits: int = 2) -> str:
    return DASH if x is None else f"{x:.{digits}f}"


def _pct(x: float | None) -> str:
    return DASH if x is None else f"{100 * x:.1f}%"


def _m_sd(mean: float | None, sd: float | None, unit: bool = True) -> str:
    f = _unit if unit else _num
    return f"M = {f(mean)}, SD = {f(sd)}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + [""]


def _ttest_sentence(result: TTestResult | NotComputed) -> str:
    if isinstance(result, NotComputed):
        return f"not computed: {result.reason}"
    return result.apa()


def render_markdown(analysis: StudyAnalysis) -> str:
    """The report's Markdown (figures referenced by their file names in the same folder)."""
    lines = ["# Study report", ""]
    lines += _sample_section(analysis)
    lines += _actions_section(analysis)
    lines += _learning_section(analysis)
    lines += _power_section(analysis)
    lines += _cases_section(analysis)
    lines += [
        "## Files",
        "",
        f"Tables as CSV in `{TABLES_DIR}/`: " + ", ".join(f"`{n}.csv`" for n in TABLE_NAMES) + ".",
        "",
    ]
    return "\n".join(lines)


def _sample_section(analysis: StudyAnalysis) -> list[str]:
    lines = ["## Sample", ""]
    rows = []
    for arm in analysis.conditions:
        everyone = [s for s in analysis.students if s.condition == arm]
        sample = [s for s in everyone if s.excluded is None]
        attempts = sum(s.attempts for s in sample)
        right = sum(s.attempts_right for s in sample)
        sessions = [s.sessions for s in sample]
        rows.append(
            [
                arm,
                str(len(everyone)),
                str(sum(s.excluded == PERFECT_PRETEST for s in everyone)),
                str(len(sample)),
                _num(sum(sessions) / len(sessions), 1) if sessions else DASH,
                str(attempts),
                _pct(right / attempts if attempts else None),
            ]
        )
    lines += _table(
        [
            "condition",
            "students in log",
            "perfect pretest (excluded)",
            "in sample",
            "sessions per student",
            "attempts",
            "attempt accuracy",
        ],
        rows,
    )
    excluded = analysis.excluded_count(PERFECT_PRETEST)
    lines.append(
        f"Normalised learning gain nlg = (post - pre) / (1 - pre). Students with a perfect pretest "
        f"are excluded from the whole analysis, as in the paper (nlg is undefined for them): "
        f"{excluded} excluded."
    )
    lines.append("")
    lines += [f"- {note}" for note in analysis.notes]
    if analysis.notes:
        lines.append("")
    return lines


def _actions_section(analysis: StudyAnalysis) -> list[str]:
    lines = [
        "## Help actions (Figure 3a)",
        "",
        f"![Figure 3a]({FIGURES['3a']})",
        "",
        "Bars in the figures are means over students; error bars are standard errors.",
        "",
    ]
    rates = {(r.condition, r.action): r for r in analysis.action_rates}
    header = (
        ["action"]
        + [f"{arm}: per student per session (SD)" for arm in analysis.conditions]
        + [f"{arm}: total" for arm in analysis.conditions]
    )
    rows = []
    for action in (*ACTIONS, ALL_ACTIONS):
        cells = [action]
        for arm in analysis.conditions:
            r = rates.get((arm, action))
            cells.append(DASH if r is None else f"{r.mean:.2f} ({_num(r.sd)})")
        for arm in analysis.conditions:
            r = rates.get((arm, action))
            cells.append(DASH if r is None else str(r.total))
        rows.append(cells)
    lines += _table(header, rows)

    if analysis.arms is not None:
        a, b = analysis.arms
        totals = analysis.comparison("help actions", "student").result
        if isinstance(totals, TTestResult):
            lines.append(
                f"Help actions per student over all sessions: {a} "
                f"{_m_sd(totals.mean_a, totals.sd_a, unit=False)}; "
                f"{b} {_m_sd(totals.mean_b, totals.sd_b, unit=False)}; {totals.apa()}."
            )
        else:
            lines.append(f"Help actions per student, {a} vs {b}: {_ttest_sentence(totals)}.")
        lines.append("")

    chi = analysis.action_distribution
    if isinstance(chi, ChiSquareResult):
        lines.append(
            f"Distribution of help actions between conditions: {chi.apa()} "
            f"({chi.n_observations:,} help actions; Cramér's V = {chi.cramers_v:.2f}; "
            f"smallest expected count {chi.min_expected:.1f})."
        )
        if chi.dropped_columns:
            lines.append(
                "Actions never given in any arm, left out of the table: "
                f"{', '.join(chi.dropped_columns)}."
            )
    else:
        lines.append(
            f"Distribution of help actions between conditions: not computed: {chi.reason}."
        )
    lines.append("")

    lines.append("Decisions that differ from what the other condition's policy would have chosen:")
    lines.append("")
    lines += _table(
        ["condition", "decisions", "differing", "share"],
        [
            [p.condition, str(p.decisions), str(p.differing), _pct(p.share_differing)]
            for p in analysis.policy_agreement
        ],
    )
    pomdp = next((p for p in analysis.policy_agreement if p.condition == POMDP), None)
    if pomdp is not None and pomdp.share_differing is not None:
        lines.append(
            f"{_pct(pomdp.share_differing)} of the {pomdp.decisions:,} actions the {POMDP} arm "
            "received "
            f"differed from the action the {FIXED} policy would have chosen."
        )
    alt = analysis.alternative_distribution
    if isinstance(alt, ChiSquareResult):
        lines.append(
            f"Actions received in the {POMDP} arm vs the {FIXED} policy's choices at the same "
            f"decisions: {alt.apa()}."
        )
    else:
        lines.append(
            f"Actions received in the {POMDP} arm vs the {FIXED} policy's choices: not computed: "
            f"{alt.reason}."
        )
    lines.append("")
    return lines


def _learning_section(analysis: StudyAnalysis) -> list[str]:
    lines = [
        "## Learning gains (Figures 3b and 3c)",
        "",
        f"![Figure 3b]({FIGURES['3b']})",
        "",
        f"![Figure 3c]({FIGURES['3c']})",
        "",
    ]
    summaries = {(s.condition, s.measure): s for s in analysis.score_summaries}
    rows = []
    for arm in analysis.conditions:
        cells = [arm]
        for measure in ("pretest", "posttest", "nlg"):
            s = summaries.get((arm, measure))
            cells.append(DASH if s is None else f"{_unit(s.mean)} ({_unit(s.sd)}), n = {s.n}")
        rows.append(cells)
    lines += _table(["condition", "pretest M (SD)", "posttest M (SD)", "nlg M (SD)"], rows)

    lines.append("Pretest vs posttest within each condition (paired t-tests):")
    lines.append("")
    for arm in analysis.conditions:
        result = analysis.comparison("test score", "paired", within=arm).result
        if isinstance(result, TTestResult):
            lines.append(
                f"- {arm}: posttest ({_m_sd(result.mean_b, result.sd_b)}) vs pretest "
                f"({_m_sd(result.mean_a, result.sd_a)}), {result.apa()}; d_z = "
                f"{result.cohen_d:.2f}, "
                f"95% CI [{result.d_ci_low:.2f}, {result.d_ci_high:.2f}]."
            )
        else:
            lines.append(f"- {arm}: {_ttest_sentence(result)}.")
    lines.append("")

    if analysis.arms is None:
        lines.append(
            "Between-arm tests: not computed: "
            f"{analysis.comparison('nlg', 'student').result.reason}."  # type: ignore[union-attr]
        )
        lines.append("")
        return lines
    a, b = analysis.arms
    student = analysis.comparison("nlg", "student").result
    welch = analysis.comparison("nlg", "welch").result
    lines.append(f"nlg between conditions ({a} - {b}):")
    lines.append("")
    if isinstance(student, TTestResult):
        lines.append(
            f"- {a} ({_m_sd(student.mean_a, student.sd_a)}) vs {b} "
            f"({_m_sd(student.mean_b, student.sd_b)}): Student {student.apa()}; "
            f"mean difference {student.mean_difference:.3f}, 95% CI [{student.ci_low:.3f}, "
            f"{student.ci_high:.3f}]."
        )
    else:
        lines.append(f"- Student: {_ttest_sentence(student)}.")
    if isinstance(welch, TTestResult):
        lines.append(
            f"- Welch {welch.apa()}; 95% CI of the difference [{welch.ci_low:.3f}, "
            f"{welch.ci_high:.3f}]."
        )
    else:
        lines.append(f"- Welch: {_ttest_sentence(welch)}.")
    if isinstance(student, TTestResult):
        g = DASH if student.hedges_g is None else f"{student.hedges_g:.2f}"
        lines.append(
            f"- Effect size: Cohen's d = {student.cohen_d:.2f}, 95% CI [{student.d_ci_low:.2f}, "
            f"{student.d_ci_high:.2f}] ({student.d_ci_method}); Hedges' g = {g}."
        )
    pretest = analysis.comparison("pretest", "student").result
    lines.append(f"- Baseline check, pretest {a} vs {b}: {_ttest_sentence(pretest)}.")
    lines.append("")
    return lines


def _power_section(analysis: StudyAnalysis) -> list[str]:
    lines = ["## Power", ""]
    power = analysis.power
    if isinstance(power, PowerResult):
        lines.append(
            f"To detect the observed nlg effect (|d| = {power.effect_size:.3f}) at α = "
            f"{format_unit(power.alpha)} "
            f"with {power.power:.0%} power (two-sided two-sample t-test, equal arms), "
            f"**{power.n_per_arm:,} children per arm** are needed (power at that size: "
            f"{power.achieved_power:.3f})."
        )
    else:
        lines.append(f"Power analysis not computed: {power.reason}.")
    lines.append("")
    return lines


def _cases_section(analysis: StudyAnalysis) -> list[str]:
    lines = ["## Case summaries", ""]
    sample = analysis.sample
    attempts = sum(s.attempts for s in sample)
    right = sum(s.attempts_right for s in sample)
    lines.append(
        f"Attempt accuracy of the whole sample: {_pct(right / attempts if attempts else None)} "
        f"({right:,} of {attempts:,} attempts). Every student is in `tables/students.csv` and "
        "`tables/cases.csv`; "
        "shown here, per condition: the most and least accurate student and the one given the "
        "most breaks."
    )
    lines.append("")
    break_counts = _received(analysis.cases, "break")
    for arm in analysis.conditions:
        chosen = _case_picks([s for s in sample if s.condition == arm and s.attempts], break_counts)
        for label, student in chosen:
            lines += _case(label, student, analysis.cases.where("student_id", student.student_id))
    return lines


def _received(cases: Rows[CaseAction], action: str) -> dict[str, int]:
    """How often each student received ``action`` (from the case table's columns)."""
    rows = cases.columns["action"] == action
    return dict(
        zip(
            cases.columns["student_id"][rows].tolist(),
            cases.columns["received"][rows].tolist(),
            strict=True,
        )
    )


def _case_picks(
    students: list[StudentMeasures], break_counts: dict[str, int]
) -> list[tuple[str, StudentMeasures]]:
    if not students:
        return []
    picks: list[tuple[str, StudentMeasures]] = []
    best = max(students, key=lambda s: (s.attempt_accuracy or 0.0, s.student_id))
    worst = min(students, key=lambda s: (s.attempt_accuracy or 0.0, s.student_id))
    most_breaks = max(students, key=lambda s: (break_counts.get(s.student_id, 0), s.student_id))
    for label, student in (
        ("highest attempt accuracy", best),
        ("lowest attempt accuracy", worst),
        ("most breaks", most_breaks),
    ):
        if all(student.student_id != p.student_id for _, p in picks):
            picks.append((label, student))
    return picks


def _case(label: str, student: StudentMeasures, rows: list[CaseAction]) -> list[str]:
    received = ", ".join(f"{r.received} {r.action}" for r in rows if r.received) or "none"
    other = "fixed policy" if student.condition == POMDP else "POMDP policy"
    alternative = ", ".join(f"{r.alternative} {r.action}" for r in rows if r.alternative)
    lines = [
        f"### {student.student_id} ({student.condition}; {label})",
        "",
        (
            f"Attempt accuracy {_pct(student.attempt_accuracy)}: {student.attempts_right} of "
            f"{student.attempts} attempts, {_num(student.right_per_session, 1)} right of "
            f"{_num(student.attempts_per_session, 1)} per session; attempt time "
            f"M = {_num(student.mean_seconds, 1)} s, SD = {_num(student.sd_seconds, 1)} s. "
            f"Pretest {_unit(student.pretest)}, posttest {_unit(student.posttest)}, nlg "
            f"{_unit(student.nlg)}."
        ),
        "",
        f"Received {student.help_actions} help actions: {received}."
        + (f" The {other} would have chosen: {alternative}." if alternative else ""),
        "",
    ]
    if student.help_actions:
        lines += _table(
            [
                "help",
                "received",
                "next attempts",
                "right after",
                "accuracy after",
                "attempt time before (s)",
            ],
            [
                [
                    r.action,
                    str(r.received),
                    str(r.next_attempts),
                    str(r.next_right),
                    _pct(r.next_accuracy),
                    _num(r.mean_seconds_before, 1),
                ]
                for r in rows
                if r.received
            ],
        )
    return lines

"""The written report: Markdown, figures and CSV tables, checked against scipy and read back."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import scipy.stats
import typer
from typer.testing import CliRunner

from atpomdp.cli.analyze import analyze
from atpomdp.study.analysis import ACTIONS, analyze_events
from atpomdp.study.report import (
    FIGURES,
    REPORT_NAME,
    TABLE_NAMES,
    TABLES_DIR,
    render_markdown,
    write_report,
)
from atpomdp.study.stats import TTestResult
from atpomdp.tutoring.assessment import TestScore as Score
from atpomdp.tutoring.events import Event, EventType, write_jsonl


def score_data(points: int) -> dict:
    accuracy = [1] * min(points, 8) + [0] * (8 - min(points, 8))
    strategy = [1] * max(0, points - 8) + [0] * (8 - max(0, points - 8))
    return Score(tuple(accuracy), tuple(strategy)).to_dict()


def student(
    sid: str, arm: str, pre: int, post: int, script: str, alternative: str = "think-aloud"
) -> list[Event]:
    """One student, one session. ``script``: R = right attempt, W = wrong attempt, and a digit
    k = help action ACTIONS[k] (decision + help_started)."""
    events = [Event(sid, arm, 0, 0, EventType.PRETEST, None, score_data(pre))]
    t = 0
    for ch in script:
        t += 10_000
        if ch in "RW":
            kind = EventType.ATTEMPT_RIGHT if ch == "R" else EventType.ATTEMPT_WRONG
            events.append(
                Event(sid, arm, 1, t, kind, "Q", {"seconds": 10.0 + len(events), "attempt": 1})
            )
        else:
            action = ACTIONS[int(ch)]
            events.append(
                Event(
                    sid,
                    arm,
                    1,
                    t,
                    EventType.DECISION,
                    "Q",
                    {"action": action, "alternative_action": alternative},
                )
            )
            events.append(Event(sid, arm, 1, t, EventType.HELP_STARTED, "Q", {"action": action}))
    events.append(Event(sid, arm, 2, t + 1, EventType.POSTTEST, None, score_data(post)))
    return events


STUDY = [
    *student("F1", "fixed", 4, 6, "W4RW4W3R"),
    *student("F2", "fixed", 8, 9, "W4W3W2R"),
    *student("F3", "fixed", 2, 7, "RW4RW4W3"),
    *student("P1", "pomdp", 3, 12, "W1RW2R", "hint"),
    *student("P2", "pomdp", 10, 14, "W0RW5R"),
    *student("P3", "pomdp", 0, 9, "W1W1WW5R"),
    *student("P4", "pomdp", 16, 16, "W0R"),  # perfect pretest
]


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_report(STUDY, tmp_path_factory.mktemp("report"))


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_report_files_exist(written: Path):
    assert written.name == REPORT_NAME and written.is_file()
    assert set(TABLE_NAMES) == {
        "students",
        "help_counts",
        "action_rates",
        "scores",
        "tests",
        "chi_square",
        "policy_agreement",
        "cases",
        "power",
    }
    for name in TABLE_NAMES:
        assert (written.parent / TABLES_DIR / f"{name}.csv").is_file()
    for name in FIGURES.values():
        assert (written.parent / name).is_file()


@pytest.mark.parametrize("panel", sorted(FIGURES))
def test_figures_are_valid_pngs(written: Path, panel: str):
    image = matplotlib.image.imread(written.parent / FIGURES[panel])
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert image.shape[0] > 200 and image.shape[1] > 200
    assert np.ptp(image[..., :3]) > 0.5  # something was drawn
    assert f"]({FIGURES[panel]})" in written.read_text()


def test_report_writes_the_tests_like_the_paper(written: Path):
    text = written.read_text()
    fixed_nlg = [(6 - 4) / (16 - 4), (9 - 8) / (16 - 8), (7 - 2) / (16 - 2)]
    pomdp_nlg = [(12 - 3) / (16 - 3), (14 - 10) / (16 - 10), (9 - 0) / 16]
    student = scipy.stats.ttest_ind(fixed_nlg, pomdp_nlg)  # scipy.stats.ttest_ind(fixed, pomdp)
    welch = scipy.stats.ttest_ind(fixed_nlg, pomdp_nlg, equal_var=False)
    assert (
        f"Student t(4) = {student.statistic:.3f}, p = {f'{student.pvalue:.3f}'.lstrip('0')}" in text
    )
    assert f"Welch t({welch.df:.2f}) = {welch.statistic:.3f}" in text
    paired = scipy.stats.ttest_rel([4 / 16, 8 / 16, 2 / 16], [6 / 16, 9 / 16, 7 / 16])
    assert f"t(2) = {paired.statistic:.3f}" in text
    table = [[0, 0, 1, 3, 5, 0], [1, 3, 1, 0, 0, 2]]  # fixed, pomdp (P4 excluded)
    chi = scipy.stats.chi2_contingency(
        table, correction=False
    )  # scipy.stats.chi2_contingency(table, correction=False)
    assert f"χ²(5, N = 6) = {chi.statistic:.2f}" in text
    assert "Cohen's d = " in text and "Hedges' g = " in text and "95% CI [" in text
    assert "children per arm** are needed" in text


def test_report_states_the_perfect_pretest_exclusion(written: Path):
    text = written.read_text()
    assert "perfect pretest are excluded from the whole analysis, as in the paper" in text
    assert ": 1 excluded." in text
    assert "1 student(s) with a perfect pretest excluded" in text
    rows = {r["student_id"]: r for r in read_csv(written.parent / TABLES_DIR / "students.csv")}
    assert rows["P4"]["excluded"] == "perfect pretest" and rows["P4"]["nlg"] == ""
    assert rows["P1"]["excluded"] == ""


def test_report_gives_the_share_of_differing_pomdp_actions(written: Path):
    text = written.read_text()
    # P1: tutorial, worked example vs hint (both differ); P2: no-action, break vs think-aloud;
    # P3: tutorial, tutorial, break vs think-aloud: all 7 differ.
    assert "100.0% of the 7 actions the pomdp arm received differed" in text
    rows = {
        r["condition"]: r for r in read_csv(written.parent / TABLES_DIR / "policy_agreement.csv")
    }
    assert (rows["fixed"]["decisions"], rows["fixed"]["differing"]) == (
        "9",
        "4",
    )  # 5 think-alouds agree
    assert float(rows["fixed"]["share_differing"]) == pytest.approx(4 / 9)


def test_csv_tables_read_back_as_the_analysis(written: Path):
    analysis = analyze_events(STUDY)
    out = written.parent / TABLES_DIR
    students = read_csv(out / "students.csv")
    assert [r["student_id"] for r in students] == [s.student_id for s in analysis.students]
    for row, s in zip(students, analysis.students):
        assert float(row["pretest"]) == s.pretest
        assert int(row["help_actions"]) == s.help_actions
        assert (row["nlg"] == "") == (s.nlg is None)
        if s.nlg is not None:
            assert float(row["nlg"]) == s.nlg  # full precision
    assert len(read_csv(out / "help_counts.csv")) == 6 * len(ACTIONS)
    assert len(read_csv(out / "cases.csv")) == 7 * len(ACTIONS)
    tests = read_csv(out / "tests.csv")
    nlg = next(r for r in tests if r["measure"] == "nlg" and r["kind"] == "welch")
    result = analysis.comparison("nlg", "welch").result
    assert isinstance(result, TTestResult)
    assert float(nlg["statistic"]) == result.statistic and float(nlg["dof"]) == result.dof
    assert nlg["apa"] == result.apa() and nlg["not_computed"] == ""
    assert {r["within"] for r in tests if r["kind"] == "paired"} == {"fixed", "pomdp"}
    chi = read_csv(out / "chi_square.csv")
    assert [r["table"] for r in chi] == ["arm x action", "pomdp received vs fixed policy"]
    assert int(chi[0]["dof"]) == 5 and int(chi[0]["n_reported"]) == 6
    power = read_csv(out / "power.csv")
    assert int(power[0]["n_per_arm"]) == analysis.power.n_per_arm  # type: ignore[union-attr]
    rates = read_csv(out / "action_rates.csv")
    assert {(r["condition"], r["action"]) for r in rates} >= {("fixed", a) for a in ACTIONS}


def test_case_summaries_in_the_report(written: Path):
    text = written.read_text()
    assert "### P3 (pomdp; lowest attempt accuracy)" in text
    assert "### P2 (pomdp; highest attempt accuracy)" in text
    assert "Attempt accuracy of the whole sample:" in text
    assert (
        "Received 3 help actions: 2 interactive-tutorial, 1 break. The fixed policy would have "
        "chosen: 3 think-aloud." in text
    )


def test_a_report_with_an_arm_of_one_says_what_was_not_computed(tmp_path: Path):
    events = [
        *student("F1", "fixed", 4, 6, "W4R"),
        *student("P1", "pomdp", 3, 12, "W1R"),
        *student("P2", "pomdp", 5, 11, "W0W5R"),
    ]
    path = write_report(events, tmp_path)
    text = path.read_text()
    assert (
        "not computed: fixed n = 1, pomdp n = 2: The first sample of the Student t-test needs at "
        "least 2 values" in text
    )
    assert "Power analysis not computed" in text
    assert "nan" not in text.lower()
    for name in FIGURES.values():
        assert matplotlib.image.imread(tmp_path / name).shape[2] in (3, 4)
    tests = read_csv(tmp_path / TABLES_DIR / "tests.csv")
    nlg = next(r for r in tests if r["measure"] == "nlg" and r["kind"] == "student")
    assert nlg["statistic"] == "" and "at least 2 values" in nlg["not_computed"]


def test_a_report_of_one_condition(tmp_path: Path):
    events = [*student("P1", "pomdp", 3, 12, "W1R"), *student("P2", "pomdp", 5, 11, "W0W5R")]
    text = write_report(events, tmp_path).read_text()
    assert "Between-arm tests: not computed" in text
    assert "exactly two conditions" in text
    assert "nan" not in text.lower()


def test_a_large_study_draws_no_dots_but_still_plots(tmp_path: Path):
    rng = np.random.default_rng(3)
    events: list[Event] = []
    for i in range(70):
        for arm in ("fixed", "pomdp"):
            pre = int(rng.integers(0, 12))
            script = "".join(rng.choice(["R", "W4", "W1", "W3R"], size=3))
            events += student(f"{arm}{i}", arm, pre, min(16, pre + int(rng.integers(0, 5))), script)
    events += student("idle", "fixed", 16 - 1, 16, "RRR")  # a student given no help at all
    path = write_report(events, tmp_path)
    assert matplotlib.image.imread(tmp_path / FIGURES["3c"]).ndim == 3
    assert (
        "Received 0 help actions: none.\n\n## " in path.read_text()
        or "Received 0 help actions: none.\n\n### " in path.read_text()
    )
    analysis = analyze_events(events)
    assert math.isfinite(analysis.comparison("nlg", "student").result.statistic)  # type: ignore[union-attr]
    assert render_markdown(analysis) == path.read_text()


# --------------------------------------------------------------------------- the analyze command


def cli_app() -> typer.Typer:
    app = typer.Typer()
    app.command("analyze")(analyze)
    app.command("noop")(lambda: None)  # two commands, so "analyze" is addressed by name
    return app


def test_analyze_command_writes_the_report_from_a_log(tmp_path: Path):
    log = tmp_path / "run"
    log.mkdir()
    with (log / "events.jsonl").open("w") as f:
        write_jsonl(STUDY, f)
    result = CliRunner().invoke(cli_app(), ["analyze", str(log), "--out", str(tmp_path / "report")])
    assert result.exit_code == 0, result.output
    output = " ".join(result.output.split())  # the console wraps long lines
    assert "report ->" in output and "1 excluded for a perfect pretest" in output
    assert "χ²(5, N = 6)" in output
    expected = render_markdown(analyze_events(STUDY))
    assert (tmp_path / "report" / REPORT_NAME).read_text() == expected
    assert matplotlib.image.imread(tmp_path / "report" / FIGURES["3a"]).ndim == 3


def test_analyze_command_explains_a_bad_source(tmp_path: Path):
    result = CliRunner().invoke(
        cli_app(), ["analyze", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert "does not exist" in " ".join(result.output.split())
    assert not (tmp_path / "r").exists()


def test_the_report_can_share_a_folder_with_the_study_files(tmp_path: Path):
    with (tmp_path / "events.jsonl").open("w") as f:
        write_jsonl(STUDY, f)
    (tmp_path / "students.csv").write_text("the study's own table\n")
    result = CliRunner().invoke(cli_app(), ["analyze", str(tmp_path), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "students.csv").read_text() == "the study's own table\n"
    assert len(read_csv(tmp_path / TABLES_DIR / "students.csv")) == 7


def test_without_matplotlib_the_report_says_which_extra_it_needs(monkeypatch, tmp_path) -> None:
    import sys

    from atpomdp.study.report import ReportUnavailableError

    # a module set to None in sys.modules cannot be imported: as if matplotlib were not installed
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ReportUnavailableError, match=r"atpomdp\[report\]"):
        write_report(STUDY, tmp_path)

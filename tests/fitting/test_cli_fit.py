"""``atpomdp fit``: a log file in, a parameter file and a report out; errors name the option."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from atpomdp.cli.main import app
from atpomdp.domain import load_params
from atpomdp.fitting.estimator import ATPOMDPEstimator
from atpomdp.tutoring.events import write_csv


@pytest.fixture(scope="module")
def log_file(tmp_path_factory, variant_events) -> Path:
    ids = sorted({e.student_id for e in variant_events})[:30]
    path = tmp_path_factory.mktemp("fit-cli") / "log.csv"
    with path.open("w", newline="") as f:
        write_csv([e for e in variant_events if e.student_id in ids], f)
    return path


def test_fit_writes_a_parameter_file_and_a_report(log_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "fitted.json"
    result = CliRunner().invoke(
        app,
        [
            "fit",
            str(log_file),
            "--from-preset",
            "paper",
            "--out",
            str(out),
            "--folds",
            "2",
            "--free",
            "prob_correct_answer,prob_speeds_for_high_engagement",
        ],
    )
    assert result.exit_code == 0, result.output
    fitted = load_params(out)  # what every --params accepts
    paper = load_params("paper")
    assert fitted.prob_correct_answer != paper.prob_correct_answer
    assert fitted.prob_knowledge_gain == paper.prob_knowledge_gain  # not freed, so held
    report = json.loads((tmp_path / "fit-report.json").read_text())
    assert {s["model"] for s in report["held_out"]} == {"fitted", "start", "pyBKT", "majority"}
    assert report["loglik"] > report["start_loglik"]
    assert "discount" in report["held"] and "prob_knowledge_gain" in report["held"]
    assert len(report["estimates"]) == 4 + 3
    majority = next(s for s in report["held_out"] if s["model"] == "majority")
    # constant within each fold, so no better than chance (the folds' rates differ a little)
    assert abs(majority["correct_auc"] - 0.5) < 0.1
    markdown = (tmp_path / "fit-report.md").read_text()
    assert "| pyBKT |" in markdown and "Moved most:" in markdown
    assert np.isfinite(report["aic"]) and report["bic"] > report["aic"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "x.json"], "exactly one of --from-preset"),
        (["--from-preset", "paper", "--out", "x.json", "--free", "discount"], "--free"),
        (["--from-preset", "paper", "--out", "x.json", "--folds", "1"], "--folds"),
        (["--init", "missing.json", "--out", "x.json"], "--init"),
    ],
)
def test_bad_options_are_named(log_file: Path, args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["fit", str(log_file), *args])
    assert result.exit_code == 2
    assert message in result.output


def test_without_pybkt_the_comparison_says_so_and_keeps_the_others(
    log_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # pyBKT is the optional extra atpomdp[bkt]: a None entry makes its import fail as if the
    # package were not installed.
    for name in ("pyBKT", "pyBKT.models"):
        monkeypatch.setitem(sys.modules, name, None)
    out = tmp_path / "fitted.json"
    result = CliRunner().invoke(
        app,
        ["fit", str(log_file), "--from-preset", "paper", "--out", str(out), "--folds", "2"]
        + ["--free", "prob_correct_answer", "--intervals", "none"],
    )
    assert result.exit_code == 0, result.output
    assert "pip install 'atpomdp[bkt]'" in " ".join(result.output.split())  # lines wrapped
    report = json.loads((tmp_path / "fit-report.json").read_text())
    assert {s["model"] for s in report["held_out"]} == {"fitted", "start", "majority"}
    assert "pyBKT is not installed" in (tmp_path / "fit-report.md").read_text()
    from atpomdp.fitting.evaluate import _bkt_predictions

    seqs = ATPOMDPEstimator("paper").sequences(str(log_file))
    with pytest.raises(ModuleNotFoundError, match=r"atpomdp\[bkt\]"):
        _bkt_predictions(seqs, seqs, load_params("paper"), 0)

"""Calibrating a simulated population by simulated moments, and its targets files."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from atpomdp.study.calibration import (
    MOMENTS,
    Parametrisation,
    Simulation,
    Target,
    TargetsError,
    TargetSet,
    calibrate,
    load_targets,
    moments,
    parse_targets,
    start_spec,
)
from atpomdp.study.population import load_population, load_population_spec

TIME_LIMIT = "3"  # the tests' solver setting, under which conftest caches the paper's policy


# --------------------------------------------------------------------------- targets files
def test_the_papers_targets_load_with_the_studys_design() -> None:
    targets = load_targets("paper")
    assert (targets.per_arm, targets.sessions, targets.minutes, targets.planner) == (
        14,
        5,
        15.0,
        "paper",
    )
    by_label = {t.label: t.value for t in targets.targets}
    assert by_label["attempt_accuracy [all]"] == pytest.approx(0.412)
    assert by_label["pretest_sd [pomdp]"] == pytest.approx(0.36)
    assert all(t.moment in MOMENTS for t in targets.targets)


GOOD = """study: {per_arm: 14, sessions: 5}
targets:
  - {moment: pretest_mean, arm: fixed, value: 0.44}
  - moment: share_accuracy_below
    threshold: 0.2
    value: 0.1
"""


@pytest.mark.parametrize(
    ("text", "line", "field"),
    [
        (GOOD.replace("pretest_mean", "pretest_median"), 3, "targets[0].moment"),
        (GOOD.replace("arm: fixed", "arm: both"), 3, "targets[0].arm"),
        (GOOD.replace("value: 0.44", "value: high"), 3, "targets[0].value"),
        (GOOD.replace("    threshold: 0.2\n", ""), 4, "targets[1].threshold"),
        (GOOD.replace("    threshold: 0.2", "    threshold: 2"), 5, "targets[1].threshold"),
        (GOOD.replace("arm: fixed,", "arm: fixed, threshold: 0.5,"), 3, "targets[0].threshold"),
        (GOOD.replace("    value: 0.1", "    value: 0.1\n    weight: 3"), 7, "targets[1].weight"),
        (GOOD.replace("sessions: 5", "sessions: 0"), 1, "study.sessions"),
        (GOOD.replace("sessions: 5", "session: 5"), 1, "study.session"),
        (GOOD + "extra: 1\n", 7, "'extra'"),
        (
            GOOD.replace("pretest_mean, arm: fixed", "share_accuracy_below, threshold: 0.2"),
            4,
            "repeats targets[0]",
        ),
    ],
)
def test_a_bad_targets_file_is_refused_naming_the_file_line_and_field(
    tmp_path: Path, text: str, line: int, field: str
) -> None:
    path = tmp_path / "targets.yaml"
    path.write_text(text)
    with pytest.raises(TargetsError) as caught:
        load_targets(path)
    message = str(caught.value)
    assert message.startswith(f"{path}, line {line}"), message
    assert field in message


@pytest.mark.parametrize("text", ["[1, 2]", "targets: [", "study: {}\ntargets: []\n"])
def test_a_targets_file_that_is_no_list_of_targets_is_refused(text: str) -> None:
    with pytest.raises(TargetsError, match="^here"):
        parse_targets(text, "here")


def test_a_json_targets_file_reads_like_the_yaml_one(tmp_path: Path) -> None:
    path = tmp_path / "targets.json"
    path.write_text(
        '{"study": {"per_arm": 20}, "targets": [{"moment": "posttest_sd", "arm": "pomdp", '
        '"value": 0.3, "se": 0.05}]}'
    )
    targets = load_targets(path)
    assert targets.per_arm == 20 and targets.sessions == 5
    assert targets.targets == (Target("posttest_sd", 0.3, "pomdp", None, 0.05),)


def test_a_missing_targets_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(TargetsError, match="nosuch.yaml"):
        load_targets(tmp_path / "nosuch.yaml")


# --------------------------------------------------------------------------- the fit
@pytest.fixture(scope="module")
def simulation_of(paper_policy):
    def build(targets: TargetSet, per_arm: int, seeds: tuple[int, ...]) -> Simulation:
        return Simulation.build(targets, per_arm, seeds, policy=paper_policy)

    return build


RECOVERY_MOMENTS = (
    "posttest_mean",
    "attempt_accuracy",
    "attempts_per_session_mean",
    "help_per_child_mean",
)


def test_calibration_from_a_perturbed_start_gets_back_a_known_populations_moments(
    simulation_of,
) -> None:
    # Targets: the moments of a known population (slower learners with longer attempts than
    # the paper preset), simulated with other seeds than the calibration's own.
    start = start_spec("paper")
    free = ("knowledge_gain", "attempt_seconds")
    truth = Parametrisation(start, free).spec(np.array([math.log(0.4), math.log(1.6)]))
    design = TargetSet(
        tuple(Target(m, 0.0) for m in RECOVERY_MOMENTS), per_arm=10, sessions=3, minutes=10.0
    )
    known = moments(simulation_of(design, 40, (11, 12)).run(truth), design.targets).mean(axis=0)
    targets = replace(
        design,
        targets=tuple(replace(t, value=float(v)) for t, v in zip(design.targets, known)),
    )
    sim = simulation_of(targets, 40, (0, 1))
    result = calibrate(targets, start, free=free, max_evaluations=36, simulation=sim)
    rows = result.rows()
    assert result.best.objective < result.start.objective / 10
    for row in rows:
        assert abs(row["distance"]) < 2.0, row
    # The start was far from the truth on the moments that the two parameters move.
    assert max(abs(r["start_distance"]) for r in rows) > 3.0


def test_the_shipped_preset_reproduces_its_targets_within_its_reported_spread(
    simulation_of,
) -> None:
    spec = load_population_spec("paper-calibrated")
    assert spec.calibration is not None
    fit = {row["target"]: row for row in spec.calibration["fit"]}
    targets = load_targets("paper")
    per_arm, seeds = 40, (5,)  # seeds the calibration did not use
    values = moments(simulation_of(targets, per_arm, seeds).run(spec), targets.targets)[0]
    # The statistic's spread at this size: its standard error at the published size, scaled.
    scale = math.sqrt(targets.per_arm / per_arm)
    for target, value in zip(targets.targets, values, strict=True):
        row = fit[target.label]
        assert row["value"] == target.value
        tolerance = 4 * row["se"] * scale + (row["spread"] or 0.0)
        assert abs(value - row["simulated"]) <= tolerance, (target.label, value, row)
        assert abs(value - target.value) <= abs(row["distance"]) * row["se"] + tolerance


def test_the_calibrated_preset_is_a_students_preset_with_its_own_variation() -> None:
    calibrated = load_population("paper-calibrated")
    spec = load_population_spec("paper-calibrated")
    assert calibrated.variation == pytest.approx(spec.settings["variation"])
    assert load_population("paper-calibrated", variation=0.05).variation == 0.05
    assert load_population("paper").variation == 0.15
    assert calibrated.params != load_population("paper").params  # the scales are applied


# --------------------------------------------------------------------------- the command
def test_calibrate_command_end_to_end_writes_a_loadable_population_and_a_report(
    tmp_path: Path, paper_policy
) -> None:
    targets = tmp_path / "targets.yaml"
    targets.write_text(
        "study: {per_arm: 4, sessions: 1, minutes: 5, planner: paper}\n"
        "targets:\n"
        "  - {moment: attempt_accuracy, value: 0.4}\n"
        "  - {moment: attempts_per_session_mean, value: 6}\n"
    )
    out = tmp_path / "calibration"
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    done = subprocess.run(
        [
            *(sys.executable, "-m", "atpomdp.cli.main", "study", "calibrate"),
            *("--targets", str(targets), "--from", "paper", "--out", str(out)),
            *("--per-arm", "8", "--seeds", "1", "--evaluations", "6"),
            *("--free", "attempt_seconds", "--time-limit", TIME_LIMIT),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "attempt_accuracy [all]" in done.stdout
    report = (out / "calibration.md").read_text()
    assert "| attempts_per_session_mean [all] | 6 |" in report
    assert (out / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    population = load_population(out / "population.yaml")
    fitted = yaml.safe_load((out / "population.yaml").read_text())
    assert fitted["calibration"]["evaluations"] >= 6
    assert population.timing.level_seconds == pytest.approx(
        tuple(fitted["timing"]["level_seconds"])
    )
    bad = subprocess.run(
        [
            *(sys.executable, "-m", "atpomdp.cli.main", "study", "calibrate"),
            *("--targets", str(tmp_path / "nosuch.yaml"), "--out", str(out)),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert bad.returncode != 0
    assert "--targets" in bad.stderr and "nosuch.yaml" in bad.stderr

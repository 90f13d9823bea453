"""Student population files: presets and files as a study's children, validated on reading."""

from __future__ import annotations

from pathlib import Path

import pytest

from atpomdp.domain import load_params
from atpomdp.study.design import StudyConfig, StudyConfigError, build_context
from atpomdp.study.population import (
    PopulationError,
    load_population,
    parse_population,
    scaled_params,
)
from atpomdp.study.timing import TimingSettings

FILE = """params: paper
scales: {knowledge_gain: 0.5, engagement_loss: 3.0}
variation: 0.3
initial_knowledge: [0.5, 0.3, 0.1, 0.1]
timing: {level_seconds: [30, 40, 50, 60, 70], pace_sigma: 0.5}
"""


def test_a_population_file_scales_the_preset_and_sets_the_population() -> None:
    population = parse_population(FILE, "here").population()
    paper = load_params("paper")
    assert population.params.prob_knowledge_gain == pytest.approx(
        [p * 0.5 for p in paper.prob_knowledge_gain]
    )
    # Scaled losses are capped at 1; the fields left out keep the preset's values.
    assert population.params.prob_engagement_loss == pytest.approx(
        [min(1.0, p * 3.0) for p in paper.prob_engagement_loss]
    )
    assert population.params.prob_engagement_gain == paper.prob_engagement_gain
    assert population.variation == 0.3
    assert population.initial_knowledge == (0.5, 0.3, 0.1, 0.1)
    assert population.timing.level_seconds == (30, 40, 50, 60, 70)
    assert population.timing.help_seconds == TimingSettings().help_seconds


def test_a_scaled_gain_is_capped_where_the_largest_multiplier_reaches_one() -> None:
    paper = load_params("paper")
    scaled = scaled_params(paper, {"knowledge_gain": 1000.0})
    top = max(paper.action_prob_knowledge_gain_mult)
    assert scaled.prob_knowledge_gain == pytest.approx([1.0 / top] * 2)


def test_a_population_written_and_read_back_is_the_same_population(tmp_path: Path) -> None:
    spec = parse_population(FILE, "here")
    path = tmp_path / "population.yaml"
    path.write_text(spec.to_yaml("a comment\nover two lines"))
    assert path.read_text().startswith("# a comment\n# over two lines\n")
    assert load_population(path) == spec.population()


def test_a_relative_params_file_is_found_next_to_the_population_file(tmp_path: Path) -> None:
    (tmp_path / "mine.json").write_text(load_params("variant").to_json())
    path = tmp_path / "population.yaml"
    path.write_text("params: mine.json\nvariation: 0.1\n")
    assert load_population(path).params == load_params("variant")


@pytest.mark.parametrize(
    ("text", "line", "field"),
    [
        (FILE.replace("variation: 0.3", "variatio: 0.3"), 3, "'variatio'"),
        (FILE.replace("variation: 0.3", "variation: lots"), 3, "'variation'"),
        (FILE.replace("variation: 0.3", "variation: 1.5"), None, "variation"),
        (FILE.replace("knowledge_gain: 0.5", "knowledge_gain: -1"), 2, "scales.knowledge_gain"),
        (FILE.replace("knowledge_gain: 0.5", "learning: 2"), 2, "'learning'"),
        (FILE.replace("params: paper", "params: nosuch.json"), 1, "'params'"),
        (FILE.replace("pace_sigma: 0.5", "pace: 0.5"), 5, "'timing.pace'"),
        (FILE.replace("[0.5, 0.3, 0.1, 0.1]", "[0.5, 0.3]"), None, "initial_knowledge"),
    ],
)
def test_a_bad_population_file_is_refused_naming_the_file_line_and_field(
    tmp_path: Path, text: str, line: int | None, field: str
) -> None:
    path = tmp_path / "population.yaml"
    path.write_text(text)
    with pytest.raises(PopulationError) as caught:
        load_population(path)
    message = str(caught.value)
    assert message.startswith(f"{path}, line {line}" if line else str(path)), message
    assert field in message


def test_a_study_takes_a_population_preset_or_file_as_its_children(
    tmp_path: Path, paper_policy
) -> None:
    path = tmp_path / "population.yaml"
    path.write_text(FILE)
    context = build_context(StudyConfig(per_arm=1, student_params=str(path)), paper_policy)
    assert context.population == load_population(path)
    assert context.population.variation == 0.3
    override = build_context(
        StudyConfig(per_arm=1, student_params=str(path), variation=0.05), paper_policy
    )
    assert override.population.variation == 0.05
    calibrated = build_context(
        StudyConfig(per_arm=1, student_params="paper-calibrated"), paper_policy
    )
    assert calibrated.population == load_population("paper-calibrated")
    with pytest.raises(StudyConfigError, match="population.yaml") as caught:
        path.write_text(FILE.replace("variation: 0.3", "variation: x"))
        build_context(StudyConfig(per_arm=1, student_params=str(path)), paper_policy)
    assert caught.value.field == "student_params"

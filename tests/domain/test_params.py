"""The original AT-POMDP parameter files: read unchanged, and every kind of bad file named."""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.domain.params import PRESETS, ATPOMDPParams, ParamsError, load_params, parse_params

# The parameter file published with the paper, transcribed value for value and in the file's own
# key order (the file was written by a json.dumps with indent=4 and ", " separators, which
# ``original_text`` reproduces byte for byte).
PAPER = {
    "prob_drop_for_low_engagement": 0.2,
    "correctness_obs": ["R", "W"],
    "prob_correct_answer_after_1_attempt": [0.15, 0.33, 0.6, 0.9],
    "prob_speeds_for_high_engagement": [0.05, 0.9, 0.05],
    "prob_speeds_for_low_engagement": [0.25, 0.5, 0.25],
    "action_prob_engagement_gain_mult": [1.0, 1.0, 1.0, 1.0, 2.6, 2.9],
    "prob_engagement_gain": [0.33, 0.33, 0.33, 0.33],
    "prob_knowledge_gain": [0.001, 0.02],
    "reward_for_first_attempt_actions": -1000,
    "knowledge_states": ["K0", "K1", "K2", "K3"],
    "engagement_reward": 20,
    "discount": 0.85,
    "actions": [
        "no-action",
        "interactive-tutorial",
        "worked-example",
        "hint",
        "think-aloud",
        "break",
    ],
    "knowledge_reward": 80,
    "action_speed_multipliers": [[1.0, 1.0, 1.0]] * 6,
    "prob_correct_answer": [0.25, 0.5, 0.8, 0.95],
    "action_prob_knowledge_gain_mult": [1.0, 9.9, 7.5, 6.0, 2.5, 1.0],
    "end_state_remain_reward": 0,
    "attempt_states": ["A0r", "A0w", "A1", "A2"],
    "speed_obs": ["slow", "med", "fast"],
    "prob_engagement_loss": [0.1, 0.05, 0.02, 0.01],
    "engagement_states": ["E0", "E1"],
    "action_rewards": [0, -8, -3, -1, -1, -2],
}
# The earlier set differs only in two multiplier lists (values as documented with the files).
VARIANT_CHANGES = {
    "action_prob_knowledge_gain_mult": [1.0, 8.4, 6.0, 4.5, 2.5, 1.0],
    "action_prob_engagement_gain_mult": [1.0, 1.0, 1.0, 1.0, 2.7, 3.0],
}
VARIANT = {**PAPER, **VARIANT_CHANGES}


def original_text(values: dict) -> str:
    """The original files' exact layout: 4-space indent, ``", "`` separators, no final newline."""
    return json.dumps(values, indent=4, separators=(", ", ": "))


def as_floats(values: dict) -> dict:
    """What the schema holds for ``values``: ints in number fields become floats."""
    return json.loads(json.dumps(ATPOMDPParams.model_validate(values).model_dump()))


def write(tmp_path: Path, values: dict | str, name: str = "params.json") -> Path:
    path = tmp_path / name
    path.write_text(values if isinstance(values, str) else original_text(values))
    return path


# ------------------------------------------------------------------ the original files
@pytest.mark.parametrize(("preset", "values"), [("paper", PAPER), ("variant", VARIANT)])
def test_packaged_presets_are_the_original_files_byte_for_byte(preset: str, values: dict) -> None:
    text = resources.files("atpomdp.domain").joinpath("presets", PRESETS[preset]).read_text()
    assert text == original_text(values)


@pytest.mark.parametrize(("preset", "values"), [("paper", PAPER), ("variant", VARIANT)])
def test_original_files_load_with_every_value_unchanged(
    tmp_path: Path, preset: str, values: dict
) -> None:
    from_file = load_params(write(tmp_path, values, f"{preset}_original.json"))
    from_preset = load_params(preset)
    assert from_file == from_preset
    dumped = from_preset.model_dump()
    assert set(dumped) == set(values)  # every field of the file is in the schema and vice versa
    for field, value in values.items():
        assert dumped[field] == value, field  # 20 == 20.0, so ints in the file compare equal


def test_variant_differs_from_paper_only_in_the_two_multiplier_lists() -> None:
    paper, variant = load_params("paper").model_dump(), load_params("variant").model_dump()
    differing = {field for field in paper if paper[field] != variant[field]}
    assert differing == set(VARIANT_CHANGES)
    for field, value in VARIANT_CHANGES.items():
        assert variant[field] == value
    assert paper["action_prob_knowledge_gain_mult"] == [1.0, 9.9, 7.5, 6.0, 2.5, 1.0]
    assert paper["action_prob_engagement_gain_mult"] == [1.0, 1.0, 1.0, 1.0, 2.6, 2.9]


def test_paper_values_the_model_relies_on() -> None:
    params = load_params("paper")
    assert params.discount == 0.85
    assert params.reward_for_first_attempt_actions == -1000
    assert params.actions == [
        "no-action",
        "interactive-tutorial",
        "worked-example",
        "hint",
        "think-aloud",
        "break",
    ]
    assert params.knowledge_states == ["K0", "K1", "K2", "K3"]
    assert params.engagement_states == ["E0", "E1"]
    assert params.attempt_states == ["A0r", "A0w", "A1", "A2"]
    assert (params.correctness_obs, params.speed_obs) == (["R", "W"], ["slow", "med", "fast"])
    assert all(row == [1.0, 1.0, 1.0] for row in params.action_speed_multipliers)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_to_json_round_trips(preset: str) -> None:
    params = load_params(preset)
    assert parse_params(params.to_json()) == params


def test_params_are_frozen() -> None:
    params = load_params("paper")
    with pytest.raises(Exception, match="frozen"):
        params.discount = 0.5  # type: ignore[misc]


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    st.floats(0.0, 0.99),
)
def test_any_in_range_probabilities_load_unchanged(
    correct: list[float], loss: list[float], discount: float
) -> None:
    values = {
        **PAPER,
        "prob_correct_answer": correct,
        "prob_engagement_loss": loss,
        "discount": discount,
    }
    params = parse_params(original_text(values))
    assert params.prob_correct_answer == correct
    assert params.prob_engagement_loss == loss
    assert params.discount == discount


# ------------------------------------------------------------------ bad files
def error_for(tmp_path: Path, values: dict | str) -> tuple[str, Path]:
    path = write(tmp_path, values, "bad_params.json")
    with pytest.raises(ParamsError) as info:
        load_params(path)
    message = str(info.value)
    assert message.startswith((f"{path}: ", f"{path}, line "))
    return message, path


@pytest.mark.parametrize("field", list(PAPER))
def test_missing_field_is_named(tmp_path: Path, field: str) -> None:
    values = {k: v for k, v in PAPER.items() if k != field}
    message, _ = error_for(tmp_path, values)
    assert f"field '{field}': Field required" in message


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("discount", "0.85", "discount"),
        ("discount", True, "discount"),
        ("discount", None, "discount"),
        ("knowledge_reward", [80], "knowledge_reward"),
        ("prob_drop_for_low_engagement", False, "prob_drop_for_low_engagement"),
        ("knowledge_states", "K0 K1 K2 K3", "knowledge_states"),
        ("actions", [0, 1, 2, 3, 4, 5], "actions.0"),
        ("action_rewards", [0, "-8", -3, -1, -1, -2], "action_rewards.1"),
        ("action_speed_multipliers", [1.0] * 6, "action_speed_multipliers.0"),
        ("prob_knowledge_gain", {"E0": 0.001, "E1": 0.02}, "prob_knowledge_gain"),
    ],
)
def test_wrong_type_is_named(tmp_path: Path, field: str, value: object, named: str) -> None:
    message, _ = error_for(tmp_path, {**PAPER, field: value})
    assert f"field '{named}'" in message


@pytest.mark.parametrize(
    ("field", "value", "named", "shown"),
    [
        ("prob_correct_answer", [0.25, 0.5, 1.5, 0.95], "prob_correct_answer.2", "1.5"),
        ("prob_engagement_loss", [0.1, -0.05, 0.02, 0.01], "prob_engagement_loss.1", "-0.05"),
        ("prob_drop_for_low_engagement", 1.2, "prob_drop_for_low_engagement", "1.2"),
        ("discount", 1.0, "discount", "1.0"),
        ("discount", -0.1, "discount", "-0.1"),
        (
            "action_prob_knowledge_gain_mult",
            [1.0, -9.9, 7.5, 6.0, 2.5, 1.0],
            "action_prob_knowledge_gain_mult.1",
            "-9.9",
        ),
        (
            "prob_speeds_for_low_engagement",
            [0.25, -0.5, 0.25],
            "prob_speeds_for_low_engagement.1",
            "-0.5",
        ),
    ],
)
def test_out_of_range_value_is_named_with_the_value(
    tmp_path: Path, field: str, value: object, named: str, shown: str
) -> None:
    message, _ = error_for(tmp_path, {**PAPER, field: value})
    assert f"field '{named}'" in message
    assert f"(got {shown})" in message


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        # a gain probability times its action multiplier must stay a probability
        ({"prob_knowledge_gain": [0.001, 0.2]}, "prob_knowledge_gain.1"),
        ({"prob_engagement_gain": [0.33, 0.4, 0.33, 0.33]}, "prob_engagement_gain.1"),
        # no speed could ever be observed after action 5
        (
            {"action_speed_multipliers": [[1.0, 1.0, 1.0]] * 5 + [[0.0, 0.0, 0.0]]},
            "action_speed_multipliers.5",
        ),
        ({"prob_speeds_for_high_engagement": [0.0, 0.0, 0.0]}, "prob_speeds_for_high_engagement"),
    ],
)
def test_inconsistent_values_are_named(tmp_path: Path, changes: dict, named: str) -> None:
    message, _ = error_for(tmp_path, {**PAPER, **changes})
    assert f"field '{named}'" in message


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("knowledge_reward", float("nan"), "knowledge_reward"),
        ("action_rewards", [0, -8, float("inf"), -1, -1, -2], "action_rewards.2"),
        ("engagement_reward", float("-inf"), "engagement_reward"),
    ],
)
def test_non_finite_numbers_are_rejected(
    tmp_path: Path, field: str, value: object, named: str
) -> None:
    text = original_text({**PAPER, field: value})  # Python's json writes NaN / Infinity / -Infinity
    assert "NaN" in text or "Infinity" in text
    message, _ = error_for(tmp_path, text)
    assert f"field '{named}': Input should be a finite number" in message


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("prob_correct_answer", [0.25, 0.5, 0.8], "prob_correct_answer"),
        ("prob_engagement_gain", [0.33] * 5, "prob_engagement_gain"),
        ("action_rewards", [0, -8, -3, -1, -1], "action_rewards"),
        ("action_prob_engagement_gain_mult", [1.0] * 7, "action_prob_engagement_gain_mult"),
        ("action_speed_multipliers", [[1.0, 1.0, 1.0]] * 5, "action_speed_multipliers"),
        (
            "action_speed_multipliers",
            [[1.0, 1.0, 1.0]] * 5 + [[1.0, 1.0]],
            "action_speed_multipliers.5",
        ),
        ("prob_speeds_for_high_engagement", [0.1, 0.9], "prob_speeds_for_high_engagement"),
        ("prob_knowledge_gain", [0.001, 0.02, 0.03], "prob_knowledge_gain"),
        ("engagement_states", ["E0", "E1", "E2"], "engagement_states"),
        ("attempt_states", ["A0r", "A1", "A2"], "attempt_states"),
        ("correctness_obs", ["R"], "correctness_obs"),
        ("knowledge_states", [], "knowledge_states"),
    ],
)
def test_wrong_list_length_is_named(tmp_path: Path, field: str, value: list, named: str) -> None:
    message, _ = error_for(tmp_path, {**PAPER, field: value})
    assert f"field '{named}'" in message


def test_unknown_extra_field_is_named(tmp_path: Path) -> None:
    message, _ = error_for(tmp_path, {**PAPER, "prob_forgetting": 0.01})
    assert "field 'prob_forgetting': Extra inputs are not permitted" in message


def test_invalid_json_names_the_line(tmp_path: Path) -> None:
    lines = original_text(PAPER).split("\n")
    broken_line = next(i for i, line in enumerate(lines) if line.startswith('    "discount"'))
    lines[broken_line] = lines[broken_line].replace("0.85", "0.85.")
    message, _ = error_for(tmp_path, "\n".join(lines))
    assert f"line {broken_line + 1}," in message
    assert "not valid JSON" in message


def test_json_that_is_not_an_object_is_rejected(tmp_path: Path) -> None:
    message, _ = error_for(tmp_path, "[1, 2, 3]")
    assert "one JSON object" in message


def test_several_problems_are_all_reported(tmp_path: Path) -> None:
    values = {k: v for k, v in PAPER.items() if k != "discount"}
    values["prob_drop_for_low_engagement"] = 2.0
    message, _ = error_for(tmp_path, values)
    assert "field 'discount'" in message and "field 'prob_drop_for_low_engagement'" in message


def test_missing_file_names_it_and_the_presets(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.json"
    with pytest.raises(
        ParamsError,
        match="^" + re.escape(f"{path}: no such parameter file (presets: paper, variant)"),
    ):
        load_params(path)
    with pytest.raises(ParamsError, match="^papers: no such parameter file"):
        load_params("papers")
    with pytest.raises(ParamsError, match="no such parameter file"):
        load_params(tmp_path)  # a directory is not a parameter file


def test_unreadable_bytes_are_a_params_error(tmp_path: Path) -> None:
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"discount": 0.85, "name": "\xe9l\xe8ve"}')
    with pytest.raises(
        ParamsError, match="^" + re.escape(f"{path}, line 1: the parameter file is not UTF-8 text")
    ):
        load_params(path)


def test_parse_params_names_its_origin() -> None:
    with pytest.raises(ParamsError, match="^settings panel: field 'discount'"):
        parse_params(original_text({**PAPER, "discount": 3}), origin="settings panel")


def test_params_error_is_a_value_error() -> None:
    assert issubclass(ParamsError, ValueError)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('{"discount": ' + "9" * 4301 + "}", "line 1: a number with 4301 digits"),
        ("[" * 100_000, "JSON nested too deeply"),
    ],
    ids=["4301-digit int", "deep nesting"],
)
def test_hostile_json_is_a_params_error(tmp_path: Path, text: str, fragment: str) -> None:
    message, _ = error_for(tmp_path, text)
    assert fragment in message


@pytest.mark.parametrize(
    ("field", "labels", "fragment"),
    [
        ("knowledge_states", ["K 0", "K1", "K2", "K3"], "field 'knowledge_states.0' is 'K 0'"),
        (
            "actions",
            ["no-action", "", "worked-example", "hint", "think-aloud", "break"],
            "field 'actions.1' is ''",
        ),
        (
            "actions",
            ["no-action", "hint", "worked-example", "hint", "think-aloud", "break"],
            "field 'actions.3' repeats 'hint' (already actions.1)",
        ),
        ("speed_obs", ["slow", "med", "slow"], "field 'speed_obs.2' repeats 'slow'"),
    ],
)
def test_labels_must_be_distinct_names(
    tmp_path: Path, field: str, labels: list[str], fragment: str
) -> None:
    message, _ = error_for(tmp_path, {**PAPER, field: labels})
    assert fragment in message

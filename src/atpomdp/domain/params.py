"""The original AT-POMDP parameter JSON, read unchanged and validated once."""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from atpomdp.pomdp.cassandra import is_name
from atpomdp.readers import parse_json, read_text, shown

Probability = Annotated[float, Field(ge=0.0, le=1.0)]
NonNegative = Annotated[float, Field(ge=0.0)]

#: Names of the parameter sets shipped inside the package.
PRESETS = {"paper": "paper.json", "variant": "variant.json"}


_LABEL = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")
#: The fields that label states, actions and observations.
_LABEL_FIELDS = (
    "knowledge_states",
    "engagement_states",
    "attempt_states",
    "actions",
    "correctness_obs",
    "speed_obs",
)


class ParamsError(ValueError):
    """A parameter file cannot be used; the message names the file and field."""


class ATPOMDPParams(BaseModel):
    """Every field of the original parameter file (all of them are used)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    knowledge_states: list[str] = Field(min_length=1)
    engagement_states: list[str] = Field(min_length=2, max_length=2)
    attempt_states: list[str] = Field(min_length=4, max_length=4)
    actions: list[str] = Field(min_length=1)
    correctness_obs: list[str] = Field(min_length=2, max_length=2)
    speed_obs: list[str] = Field(min_length=1)
    discount: Annotated[float, Field(ge=0.0, lt=1.0)]

    prob_knowledge_gain: list[Probability] = Field(min_length=2, max_length=2)
    action_prob_knowledge_gain_mult: list[NonNegative]
    prob_engagement_gain: list[Probability]
    action_prob_engagement_gain_mult: list[NonNegative]
    prob_engagement_loss: list[Probability]
    prob_correct_answer: list[Probability]
    prob_correct_answer_after_1_attempt: list[Probability]
    prob_drop_for_low_engagement: Probability
    prob_speeds_for_high_engagement: list[NonNegative]
    prob_speeds_for_low_engagement: list[NonNegative]
    action_speed_multipliers: list[list[NonNegative]]

    knowledge_reward: float
    engagement_reward: float
    end_state_remain_reward: float
    action_rewards: list[float]
    reward_for_first_attempt_actions: float

    @model_validator(mode="after")
    def _usable_labels(self) -> ATPOMDPParams:
        # States (K0-E1-A0r), actions and observations (R-slow) are named by these labels in the
        # model, its .pomdp file and the event log: each must be a name there, none may repeat.
        for name in _LABEL_FIELDS:
            seen: dict[str, int] = {}
            for i, label in enumerate(getattr(self, name)):
                if not _LABEL.fullmatch(label) or (name == "actions" and not is_name(label)):
                    raise ValueError(
                        f"field '{name}.{i}' is {shown(label)}: a label must start with a letter "
                        "and hold "
                        "only letters, digits, '-' and '_'"
                        + (" (and not be a .pomdp keyword)" if name == "actions" else "")
                    )
                if label in seen:
                    raise ValueError(
                        f"field '{name}.{i}' repeats {label!r} (already {name}.{seen[label]})"
                    )
                seen[label] = i
        return self

    @model_validator(mode="after")
    def _consistent_lengths(self) -> ATPOMDPParams:
        n_k, n_a, n_sp = len(self.knowledge_states), len(self.actions), len(self.speed_obs)
        per_knowledge = (
            "prob_engagement_gain",
            "prob_engagement_loss",
            "prob_correct_answer",
            "prob_correct_answer_after_1_attempt",
        )
        for name in per_knowledge:
            if len(getattr(self, name)) != n_k:
                raise ValueError(
                    f"field '{name}' has {len(getattr(self, name))} entries; knowledge_states has "
                    f"{n_k}"
                )
        for name in (
            "action_prob_knowledge_gain_mult",
            "action_prob_engagement_gain_mult",
            "action_rewards",
            "action_speed_multipliers",
        ):
            if len(getattr(self, name)) != n_a:
                raise ValueError(
                    f"field '{name}' has {len(getattr(self, name))} entries; actions has {n_a}"
                )
        for name in ("prob_speeds_for_high_engagement", "prob_speeds_for_low_engagement"):
            if len(getattr(self, name)) != n_sp:
                raise ValueError(
                    f"field '{name}' has {len(getattr(self, name))} entries; speed_obs has {n_sp}"
                )
            if sum(getattr(self, name)) <= 0:
                raise ValueError(f"field '{name}' must have a positive sum")
        for i, row in enumerate(self.action_speed_multipliers):
            if len(row) != n_sp:
                raise ValueError(
                    f"field 'action_speed_multipliers.{i}' has {len(row)} entries; speed_obs has "
                    f"{n_sp}"
                )
            for name in ("prob_speeds_for_high_engagement", "prob_speeds_for_low_engagement"):
                # The observation model normalises these products, so each needs a positive sum.
                if sum(p * m for p, m in zip(getattr(self, name), row)) <= 0:
                    raise ValueError(
                        f"field 'action_speed_multipliers.{i}' times {name} has sum 0; "
                        "no speed could be observed after that action"
                    )
        for name in ("prob_engagement_gain",):
            for k, p in enumerate(getattr(self, name)):
                for a, m in enumerate(self.action_prob_engagement_gain_mult):
                    if p * m > 1.0:
                        raise ValueError(
                            f"field '{name}.{k}' * action_prob_engagement_gain_mult.{a} = "
                            f"{p * m:.4g} exceeds 1"
                        )
        for e, p in enumerate(self.prob_knowledge_gain):
            for a, m in enumerate(self.action_prob_knowledge_gain_mult):
                if p * m > 1.0:
                    raise ValueError(
                        f"field 'prob_knowledge_gain.{e}' * action_prob_knowledge_gain_mult.{a} = "
                        f"{p * m:.4g} exceeds 1"
                    )
        return self

    def to_json(self) -> str:
        """The parameters in the original file layout."""
        return json.dumps(self.model_dump(), indent=4)


def load_params(source: str | Path) -> ATPOMDPParams:
    """Load a preset name (``paper``, ``variant``) or a parameter JSON file."""
    if isinstance(source, str) and source in PRESETS:
        text = resources.files("atpomdp.domain").joinpath("presets", PRESETS[source]).read_text()
        origin = f"preset {source!r}"
    else:
        path = Path(source)
        try:
            is_file = path.is_file()
        except OSError:  # a name no file can have (too long)
            is_file = False
        if not is_file:
            raise ParamsError(
                f"{str(source)[:200]}: no such parameter file (presets: {', '.join(PRESETS)})"
            )
        text = read_text(path, ParamsError, "parameter file")
        origin = str(path)
    return parse_params(text, origin)


def parse_params(text: str, origin: str = "<string>") -> ATPOMDPParams:
    """Parse and validate parameter JSON; ``origin`` names the source in error messages.

    Validation is strict: a number written as a string or a boolean is a wrong type, not a
    value to convert (JSON integers are accepted where a float is expected).
    """
    data = parse_json(text, origin, ParamsError)
    try:
        return ATPOMDPParams.model_validate(data, strict=True)
    except ValidationError as exc:
        problems = "; ".join(_describe(err) for err in exc.errors())
        raise ParamsError(f"{origin}: {problems}") from None


def _describe(err: ErrorDetails) -> str:
    if not err["loc"]:
        # Whole-file checks: the consistency validator already names its field; anything else
        # (say, a list where an object belongs) is about the file as a whole.
        if err["type"] == "value_error":
            return str(err["ctx"]["error"])
        return (
            f"the file must hold one JSON object with the parameter fields: {err['msg']} (got "
            f"{type(err.get('input')).__name__})"
        )
    field = ".".join(str(p) for p in err["loc"])
    got = "" if err["type"] in ("missing", "value_error") else f" (got {shown(err.get('input'))})"
    return f"field '{field}': {err['msg']}{got}"

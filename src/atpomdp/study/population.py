"""Student population files: a parameter preset plus how the simulated children differ from it.

A study's children (``--students``) are named by one of:

- a parameter preset (``paper``, ``variant``) or a parameter JSON file: children drawn around
  those probabilities with the default population settings (:class:`StudentPopulation`);
- a population preset shipped in the package (:data:`POPULATION_PRESETS`: ``paper-calibrated``,
  fitted to the paper's published figures by :mod:`atpomdp.study.calibration`);
- a population file: YAML (or JSON) mapping with a ``params`` key::

      params: paper              # the preset or parameter file the children are drawn around
      scales:                    # factors on its probabilities (1 when left out)
        knowledge_gain: 0.5      #   prob_knowledge_gain (capped so no multiplier passes 1)
        engagement_gain: 1.0     #   prob_engagement_gain (capped the same way)
        engagement_loss: 2.0     #   prob_engagement_loss (capped at 1)
      variation: 0.3             # any StudentPopulation setting; the rest keep their defaults
      initial_knowledge: [0.4, 0.3, 0.2, 0.1]
      timing: {level_seconds: [30, 45, 60, 90, 120], pace_sigma: 0.4}

  A relative ``params`` file is found next to the population file. Other top-level keys are
  refused, except ``calibration`` (what the file was fitted to: kept, not read).

The scales stay in the file rather than scaled probabilities, so a population says how its
children differ from the preset they are drawn around.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from atpomdp.domain import ATPOMDPParams, ParamsError, load_params
from atpomdp.domain.params import PRESETS
from atpomdp.readers import read_text, shown
from atpomdp.study.student import StudentPopulation
from atpomdp.study.timing import TimingSettings

#: Population presets shipped in ``atpomdp/study/presets``.
POPULATION_PRESETS = {"paper-calibrated": "paper-calibrated.yaml"}
#: The probability fields a population may scale, by their key under ``scales``.
SCALED_FIELDS = {
    "knowledge_gain": ("prob_knowledge_gain", "action_prob_knowledge_gain_mult"),
    "engagement_gain": ("prob_engagement_gain", "action_prob_engagement_gain_mult"),
    "engagement_loss": ("prob_engagement_loss", None),
}
_TUPLE_SETTINGS = ("initial_knowledge", "test_accuracy", "test_strategy", "tutorial_step_accuracy")
_NUMBER_SETTINGS = ("variation", "initial_engagement", "tictactoe_skill")
_TIMING_TUPLES = ("level_seconds", "help_seconds")
#: The longest population file (a few hundred bytes; YAML is parsed in Python).
MAX_POPULATION_CHARS = 64 * 1024


class PopulationError(ValueError):
    """A population file cannot be used; the message names the file, line and field."""


@dataclass(frozen=True)
class PopulationSpec:
    """What a population file says: the base parameters, the scales and the settings.

    Attributes
    ----------
    params : str
        The preset name or parameter file the children are drawn around.
    scales : dict of str to float
        Factors on the probability fields of :data:`SCALED_FIELDS` (missing keys are 1).
    settings : dict of str to Any
        :class:`StudentPopulation` settings other than ``params`` (``timing`` a
        :class:`TimingSettings`); missing ones keep their defaults.
    calibration : dict or None
        What the population was fitted to, as the calibration wrote it (informational).
    """

    params: str
    scales: dict[str, float] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    calibration: dict[str, Any] | None = None

    def base_params(self) -> ATPOMDPParams:
        return load_params(self.params)

    def population(self, base: ATPOMDPParams | None = None) -> StudentPopulation:
        """The population (``base``: the already loaded ``params``, to skip reading it)."""
        params = scaled_params(self.base_params() if base is None else base, self.scales)
        return StudentPopulation(params, **self.settings)

    def to_yaml(self, comment: str = "") -> str:
        """The spec as a population file (``comment`` lines go first)."""
        data: dict[str, Any] = {"params": self.params}
        if self.scales:
            data["scales"] = {k: _plain(v) for k, v in self.scales.items()}
        for name, value in self.settings.items():
            if isinstance(value, TimingSettings):
                data[name] = {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
            else:
                data[name] = _plain(value)
        if self.calibration is not None:
            data["calibration"] = self.calibration
        head = "".join(f"# {line}\n" for line in comment.splitlines())
        return head + yaml.safe_dump(data, sort_keys=False, width=100)


def _plain(value: Any) -> Any:
    """Numbers rounded to 6 significant digits, tuples as lists (for a readable file)."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, float):
        return float(f"{value:.6g}")
    return value


def scaled_params(params: ATPOMDPParams, scales: dict[str, float]) -> ATPOMDPParams:
    """``params`` with the probability fields of :data:`SCALED_FIELDS` times their scales,
    each capped where the largest action multiplier would push it past 1."""
    data = params.model_dump()
    for key, factor in scales.items():
        name, multipliers = SCALED_FIELDS[key]
        top = max(data[multipliers]) if multipliers else 1.0
        cap = 1.0 if top <= 1.0 else 1.0 / top
        data[name] = [min(cap, p * factor) for p in data[name]]
    return ATPOMDPParams.model_validate(data)


# --------------------------------------------------------------------------- reading
def is_population_source(source: str) -> bool:
    """Whether ``source`` names a population (a population preset, or a file with ``params``)
    rather than a parameter set."""
    if source in POPULATION_PRESETS:
        return True
    if source in PRESETS:
        return False
    path = Path(source)
    try:
        if not path.is_file() or path.stat().st_size > MAX_POPULATION_CHARS:
            return False
        text = read_text(path, PopulationError, "population file")
        data = yaml.safe_load(text)
    except (OSError, PopulationError, yaml.YAMLError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and "params" in data


def load_population_spec(source: str | Path) -> PopulationSpec:
    """A population preset name or a population file, read and validated."""
    if isinstance(source, str) and source in POPULATION_PRESETS:
        name = POPULATION_PRESETS[source]
        text = resources.files("atpomdp.study").joinpath("presets", name).read_text()
        return parse_population(text, f"preset {source!r}")
    path = Path(source)
    text = read_text(path, PopulationError, "population file")
    return parse_population(text, str(path), base_dir=path.parent)


def load_population(source: str | Path, *, variation: float | None = None) -> StudentPopulation:
    """The children of ``source`` (see the module docstring); ``variation`` overrides the
    population's own. Raises :class:`PopulationError` or :class:`ParamsError`."""
    if isinstance(source, Path) or is_population_source(source):
        population = load_population_spec(source).population()
    else:
        population = StudentPopulation(load_params(source))
    return population if variation is None else dataclasses.replace(population, variation=variation)


def parse_population(
    text: str, origin: str = "<population>", *, base_dir: Path | None = None
) -> PopulationSpec:
    """Parse and validate a population file's text (``origin`` names it in errors)."""
    if len(text) > MAX_POPULATION_CHARS:
        raise PopulationError(f"{origin}: longer than {MAX_POPULATION_CHARS} characters.")
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise PopulationError(f"{origin}: not valid YAML: {exc}") from None
    except (RecursionError, ValueError) as exc:
        raise PopulationError(f"{origin}: not a usable YAML value: {str(exc)[:120]}") from None
    if not isinstance(root, yaml.MappingNode) or not isinstance(data, dict):
        raise PopulationError(f"{origin}: a population file is a mapping with a 'params' key.")
    lines = {
        str(key.value): key.start_mark.line + 1
        for key, _ in root.value
        if isinstance(key, yaml.ScalarNode)
    }

    def where(name: str) -> str:
        """``name`` is a top-level key, or ``key.inner`` for a setting inside one."""
        return f"{origin}, line {lines.get(name.split('.')[0], 1)}, field {name!r}"

    known = {"params", "scales", "timing", "calibration", *_TUPLE_SETTINGS, *_NUMBER_SETTINGS}
    for key in data:
        if key not in known:
            raise PopulationError(
                f"{where(str(key))}: unknown field (expected {', '.join(sorted(known))})."
            )
    params = data.get("params")
    if not isinstance(params, str) or not params:
        raise PopulationError(
            f"{where('params')}: must name a parameter preset ({', '.join(PRESETS)}) or file. "
            f"Got {shown(params)} instead."
        )
    if params not in PRESETS and base_dir is not None and not Path(params).is_absolute():
        params = str((base_dir / params).resolve())
    try:
        base = load_params(params)
    except ParamsError as exc:
        raise PopulationError(f"{where('params')}: {exc}") from None

    scales_data = data.get("scales") or {}
    if not isinstance(scales_data, dict):
        raise PopulationError(f"{where('scales')}: must be a mapping of factors.")
    scales: dict[str, float] = {}
    for key, value in scales_data.items():
        if key not in SCALED_FIELDS:
            raise PopulationError(
                f"{where('scales')}: unknown scale {shown(key)} (scales: "
                f"{', '.join(SCALED_FIELDS)})."
            )
        scales[str(key)] = _number(value, where(f"scales.{key}"), positive=True)

    settings: dict[str, Any] = {}
    for name in _NUMBER_SETTINGS:
        if name in data:
            settings[name] = _number(data[name], where(name))
    for name in _TUPLE_SETTINGS:
        if name in data:
            settings[name] = _numbers(data[name], where(name))
    if "timing" in data:
        settings["timing"] = _timing(data["timing"], where)
    try:
        spec = PopulationSpec(params, scales, settings, data.get("calibration"))
        spec.population(base)
    except (ValueError, TypeError) as exc:
        raise PopulationError(f"{origin}: {exc}") from None
    return spec


def _number(value: Any, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PopulationError(f"{where}: must be a number. Got {shown(value)} instead.")
    if positive and value <= 0:
        raise PopulationError(f"{where}: must be a positive number. Got {value!r} instead.")
    return float(value)


def _numbers(value: Any, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise PopulationError(f"{where}: must be a list of numbers. Got {shown(value)} instead.")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _timing(value: Any, where: Callable[[str], str]) -> TimingSettings:
    if not isinstance(value, dict):
        raise PopulationError(f"{where('timing')}: must be a mapping of timing settings.")
    names = [f.name for f in dataclasses.fields(TimingSettings)]
    settings: dict[str, Any] = {}
    for key, item in value.items():
        if key not in names:
            raise PopulationError(
                f"{where(f'timing.{key}')}: unknown timing setting (settings: {', '.join(names)})."
            )
        if key in _TIMING_TUPLES:
            settings[key] = _numbers(item, where(f"timing.{key}"))
        else:
            settings[key] = _number(item, where(f"timing.{key}"))
    try:
        return TimingSettings(**settings)
    except ValueError as exc:
        raise PopulationError(f"{where('timing')}: {exc}") from None

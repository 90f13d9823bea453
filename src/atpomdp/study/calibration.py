"""A simulated population calibrated to a study's published figures, by simulated moments.

**Targets.** A targets file (YAML or JSON) names the published study's design and the
figures to match::

    study: {per_arm: 14, sessions: 5, minutes: 15, planner: paper}
    targets:
      - {moment: pretest_mean, arm: fixed, value: 0.44, note: "pretest M = .44 (SD .31)"}
      - {moment: share_accuracy_below, threshold: 0.2, arm: pomdp, value: 0.143}

Each target is one :data:`MOMENTS` statistic of the children of one arm (``pomdp``,
``fixed``) or of both (``all``, the default), over the analysis sample (a perfect pretest is
left out, as in the paper). ``se`` optionally gives the figure's standard error; otherwise it
is the statistic's spread over simulated studies of the published size (``study.per_arm``
per arm), measured at the start and again at the first stage's best point.

**The fit.** The population's free parameters (:data:`PARAMETERS`: the distribution of
starting knowledge, scales on the preset's knowledge gain and engagement gain and loss, the
per-child variation, the attempt and help time scales, the spread of the children's pace and
a shift of how each knowledge level scores on the test) are moved, in an unconstrained
parametrisation, to minimise ``J = sum_j ((m_j - t_j) / se_j) ** 2`` with Nelder-Mead:
``m_j`` the simulated statistic (the mean over the seeds), ``t_j`` the target. The simulation
uses common random numbers: the same seeds at every point, with children simulated in blocks
of :data:`CRN_BLOCK`, so that a change of one child's path reshuffles the random numbers of
that block only, and ``J`` changes little when the parameters do. The simulation is the
study's own (the vectorised path's blocks, without their event logs).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.optimize import minimize

from atpomdp.domain.model import StateLayout
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.solvers import BoundsSnapshot
from atpomdp.readers import read_text, shown
from atpomdp.study.design import StudyConfig, StudyContext, build_context, plan_study
from atpomdp.study.plots import plot_calibration
from atpomdp.study.population import (
    SCALED_FIELDS,
    PopulationError,
    PopulationSpec,
    is_population_source,
    load_population_spec,
)
from atpomdp.study.timing import DEFAULT_TIMING, TimingSettings
from atpomdp.study.vectorized import LookaheadTable, block_seeds, simulate_block
from atpomdp.tutoring import rules
from atpomdp.tutoring.vocabulary import CONDITIONS

#: Children per random-number block in the calibration's simulations (see the module docstring;
#: smaller blocks keep the random numbers more common, larger ones simulate faster).
CRN_BLOCK = 64
#: Contribution to ``J`` of a statistic that the simulation cannot compute (no child in a group).
UNDEFINED_PENALTY = 100.0
#: The largest per-child variation the fit may reach (the Beta degenerates towards 1).
MAX_VARIATION = 0.9
ARMS = (*CONDITIONS, "all")
#: Simulated studies of the published size drawn to measure each statistic's spread.
SPREAD_REPLICATES = 400
#: The longest targets file.
MAX_TARGETS_CHARS = 64 * 1024


class TargetsError(ValueError):
    """A targets file cannot be used; the message names the file, line and field."""


# --------------------------------------------------------------------------- the statistics
@dataclass(frozen=True)
class Children:
    """One arm's children in the analysis sample; every array has shape (n,)."""

    pretest: np.ndarray
    posttest: np.ndarray
    attempts: np.ndarray
    right: np.ndarray
    help: np.ndarray
    sessions: int

    @classmethod
    def of_columns(
        cls, columns: dict[str, np.ndarray], rows: np.ndarray, sessions: int
    ) -> Children:
        """The children ``rows`` (a mask) of a simulated study's per-child columns, those in
        the analysis sample."""
        keep = rows & rules.in_sample(columns["pre_score"])
        pre, post, attempts, right, help_ = (columns[name][keep] for name in _BLOCK_COLUMNS)
        return cls(pre, post, attempts, right, help_, sessions)

    def __len__(self) -> int:
        return int(self.pretest.shape[0])

    def subset(self, index: np.ndarray) -> Children:
        return Children(
            self.pretest[index],
            self.posttest[index],
            self.attempts[index],
            self.right[index],
            self.help[index],
            self.sessions,
        )

    @staticmethod
    def joined(parts: Sequence[Children]) -> Children:
        columns = {n: np.concatenate([getattr(p, n) for p in parts]) for n in _COLUMNS}
        return Children(**columns, sessions=parts[0].sessions)

    @property
    def accuracy(self) -> np.ndarray:
        """Each child's share of right attempts (NaN for a child with none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.attempts > 0, self.right / self.attempts, np.nan)

    @property
    def attempts_per_session(self) -> np.ndarray:
        return self.attempts / self.sessions


_COLUMNS = ("pretest", "posttest", "attempts", "right", "help")


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else math.nan


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if x.size > 1 else math.nan


def _pooled_accuracy(c: Children, _: float | None) -> float:
    total = float(c.attempts.sum())
    return float(c.right.sum()) / total if total > 0 else math.nan


def _share(c: Children, threshold: float | None, above: bool) -> float:
    acc = c.accuracy[~np.isnan(c.accuracy)]
    assert threshold is not None
    return _mean((acc > threshold if above else acc < threshold).astype(float))


def _attempts_where(c: Children, threshold: float | None, above: bool) -> float:
    assert threshold is not None
    with np.errstate(invalid="ignore"):
        group = c.accuracy > threshold if above else c.accuracy < threshold
    return _mean(c.attempts_per_session[group])


@dataclass(frozen=True)
class Moment:
    """One statistic of an arm's children; ``threshold`` moments need a threshold."""

    compute: Callable[[Children, float | None], float]
    description: str
    threshold: bool = False


#: The statistics a target can name.
MOMENTS: dict[str, Moment] = {
    "pretest_mean": Moment(lambda c, _: _mean(c.pretest), "mean pretest score"),
    "pretest_sd": Moment(lambda c, _: _sd(c.pretest), "SD of the pretest scores"),
    "posttest_mean": Moment(lambda c, _: _mean(c.posttest), "mean posttest score"),
    "posttest_sd": Moment(lambda c, _: _sd(c.posttest), "SD of the posttest scores"),
    "help_per_child_mean": Moment(lambda c, _: _mean(c.help), "help actions per child"),
    "help_per_child_sd": Moment(lambda c, _: _sd(c.help), "SD of help actions per child"),
    "help_per_session_mean": Moment(
        lambda c, _: _mean(c.help / c.sessions), "help actions per child and session"
    ),
    "attempts_per_session_mean": Moment(
        lambda c, _: _mean(c.attempts_per_session), "attempts per child and session"
    ),
    "attempt_accuracy": Moment(_pooled_accuracy, "share of all attempts answered right"),
    "share_accuracy_below": Moment(
        lambda c, t: _share(c, t, False), "share of children with attempt accuracy < t", True
    ),
    "share_accuracy_above": Moment(
        lambda c, t: _share(c, t, True), "share of children with attempt accuracy > t", True
    ),
    "attempts_per_session_accuracy_below": Moment(
        lambda c, t: _attempts_where(c, t, False),
        "attempts per session of children with accuracy < t",
        True,
    ),
    "attempts_per_session_accuracy_above": Moment(
        lambda c, t: _attempts_where(c, t, True),
        "attempts per session of children with accuracy > t",
        True,
    ),
}


# --------------------------------------------------------------------------- targets
@dataclass(frozen=True)
class Target:
    """One published figure: ``moment`` of the children of ``arm`` was ``value``."""

    moment: str
    value: float
    arm: str = "all"
    threshold: float | None = None
    se: float | None = None
    note: str = ""

    @property
    def label(self) -> str:
        t = "" if self.threshold is None else f" (t={self.threshold:g})"
        return f"{self.moment}{t} [{self.arm}]"

    def of(self, arms: dict[str, Children]) -> float:
        return MOMENTS[self.moment].compute(arms[self.arm], self.threshold)


@dataclass(frozen=True)
class TargetSet:
    """A study's design and its published figures."""

    targets: tuple[Target, ...]
    per_arm: int = 14
    sessions: int = 5
    minutes: float = 15.0
    planner: str = "paper"
    origin: str = "<targets>"


_STUDY_FIELDS: dict[str, type] = {"per_arm": int, "sessions": int, "minutes": float, "planner": str}
_TARGET_FIELDS = ("moment", "value", "arm", "threshold", "se", "note")


def _line(node: yaml.Node | None) -> int:
    return node.start_mark.line + 1 if node is not None and node.start_mark else 1


def _keys(node: yaml.Node) -> dict[str, yaml.Node]:
    """The key nodes of a mapping node, by key (for line numbers)."""
    if not isinstance(node, yaml.MappingNode):
        return {}
    return {str(k.value): k for k, _ in node.value if isinstance(k, yaml.ScalarNode)}


def _values(node: yaml.Node) -> dict[str, yaml.Node]:
    if not isinstance(node, yaml.MappingNode):
        return {}
    return {str(k.value): v for k, v in node.value if isinstance(k, yaml.ScalarNode)}


def parse_targets(text: str, origin: str = "<targets>") -> TargetSet:
    """Read and validate a targets file's text (see the module docstring)."""
    if len(text) > MAX_TARGETS_CHARS:
        raise TargetsError(f"{origin}: longer than {MAX_TARGETS_CHARS} characters.")
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise TargetsError(f"{origin}: not valid YAML: {exc}") from None
    except (RecursionError, ValueError) as exc:
        raise TargetsError(f"{origin}: not a usable YAML value: {str(exc)[:120]}") from None
    if root is None or not isinstance(data, dict):
        raise TargetsError(f"{origin}: a targets file is a mapping with 'study' and 'targets'.")
    keys, values = _keys(root), _values(root)
    for key in data:
        if key not in ("study", "targets"):
            raise TargetsError(
                f"{origin}, line {_line(keys.get(str(key)))}: unknown field {shown(key)} "
                "(expected study, targets)."
            )
    study = data.get("study") or {}
    study_keys = _keys(values["study"]) if "study" in values else {}
    if not isinstance(study, dict):
        raise TargetsError(f"{origin}, line {_line(keys.get('study'))}: 'study' must be a mapping.")
    design: dict[str, Any] = {}
    for key, value in study.items():
        where = f"{origin}, line {_line(study_keys.get(str(key)))}, field 'study.{key}'"
        if key not in _STUDY_FIELDS:
            raise TargetsError(f"{where}: unknown field (expected {', '.join(_STUDY_FIELDS)}).")
        kind = _STUDY_FIELDS[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        ok = type(value) is kind and (
            bool(value) if isinstance(value, str) else isinstance(value, (int, float)) and value > 0
        )
        if not ok:
            what = "a non-empty name" if kind is str else f"a positive {kind.__name__}"
            raise TargetsError(f"{where}: must be {what}. Got {shown(value)} instead.")
        design[key] = value
    items = data.get("targets")
    if not isinstance(items, list) or not items:
        raise TargetsError(
            f"{origin}, line {_line(keys.get('targets'))}, field 'targets': must be a non-empty "
            f"list of targets. Got {shown(items)} instead."
        )
    nodes = values["targets"].value if isinstance(values["targets"], yaml.SequenceNode) else []
    targets = tuple(
        _target(item, node, origin, i)
        for i, (item, node) in enumerate(zip(items, nodes, strict=True))
    )
    seen: dict[tuple[str, str, float | None], int] = {}
    for i, t in enumerate(targets):
        key = (t.moment, t.arm, t.threshold)
        if key in seen:
            raise TargetsError(
                f"{origin}, line {_line(nodes[i])}, targets[{i}]: repeats targets[{seen[key]}] "
                f"({t.label})."
            )
        seen[key] = i
    return TargetSet(targets, origin=origin, **design)


def _target(item: Any, node: yaml.Node, origin: str, i: int) -> Target:
    if not isinstance(item, dict):
        raise TargetsError(
            f"{origin}, line {_line(node)}, targets[{i}]: a target must be a mapping. Got "
            f"{shown(item)} instead."
        )
    lines = _keys(node)

    def at(name: str) -> str:
        return f"{origin}, line {_line(lines.get(name, node))}, field 'targets[{i}].{name}'"

    for key in item:
        if key not in _TARGET_FIELDS:
            raise TargetsError(
                f"{at(str(key))}: unknown field (expected {', '.join(_TARGET_FIELDS)})."
            )
    moment = item.get("moment")
    if moment not in MOMENTS:
        raise TargetsError(
            f"{at('moment')}: must be one of {', '.join(MOMENTS)}. Got {shown(moment)} instead."
        )
    value = _finite(item.get("value"), at("value"))
    arm = item.get("arm", "all")
    if arm not in ARMS:
        raise TargetsError(f"{at('arm')}: must be one of {', '.join(ARMS)}. Got {shown(arm)}.")
    threshold = item.get("threshold")
    if MOMENTS[moment].threshold:
        threshold = _finite(threshold, at("threshold"))
        if not 0.0 <= threshold <= 1.0:
            raise TargetsError(f"{at('threshold')}: must be in [0, 1]. Got {threshold!r}.")
    elif threshold is not None:
        raise TargetsError(f"{at('threshold')}: {moment} takes no threshold.")
    se = item.get("se")
    if se is not None:
        se = _finite(se, at("se"))
        if se <= 0:
            raise TargetsError(f"{at('se')}: must be positive. Got {se!r}.")
    note = item.get("note", "")
    if not isinstance(note, str):
        raise TargetsError(f"{at('note')}: must be text. Got {shown(note)}.")
    return Target(moment, value, arm, threshold, se, note)


def _finite(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TargetsError(f"{where}: must be a number. Got {shown(value)} instead.")
    return float(value)


def load_targets(path: Path | str) -> TargetSet:
    """A targets file, or the shipped ``paper`` targets (``paper-targets.yaml``) by name."""
    if str(path) == "paper":
        from importlib import resources

        text = resources.files("atpomdp.study").joinpath("presets", PAPER_TARGETS).read_text()
        return parse_targets(text, f"targets {PAPER_TARGETS!r}")
    path = Path(path)
    return parse_targets(read_text(path, TargetsError, "targets file"), str(path))


PAPER_TARGETS = "paper-targets.yaml"


# --------------------------------------------------------------------------- the parameters
#: The free parameters, in the order of the unconstrained vector (knowledge takes K - 1 slots).
PARAMETERS = (
    "initial_knowledge",
    "knowledge_gain",
    "engagement_gain",
    "engagement_loss",
    "variation",
    "attempt_seconds",
    "help_seconds",
    "pace_sigma",
    "test_scores",
)


def _logit(p: float) -> float:
    p = min(max(p, 1e-6), 1 - 1e-6)
    return math.log(p / (1 - p))


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


@dataclass(frozen=True)
class Parametrisation:
    """The map between an unconstrained vector and a population spec, around ``start``.

    Slots: the log-odds of knowledge levels K1.. against K0 (softmax); the logs of the scales
    on the preset's knowledge gain, engagement gain and engagement loss; the logit of
    ``variation / MAX_VARIATION``; the logs of the factors on the start's attempt and help
    medians; the log of ``pace_sigma``; a shift of the log-odds of the start's test accuracy
    and strategy probabilities at every knowledge level (how a level shows on the 8-question
    test). ``free`` lists the parameters that move; the others keep the start's values.
    """

    start: PopulationSpec
    free: tuple[str, ...] = PARAMETERS
    n_knowledge: int = 4

    def __post_init__(self) -> None:
        unknown = [name for name in self.free if name not in PARAMETERS]
        if unknown or not self.free:
            raise ValueError(
                f"The 'free' parameters of a calibration must be some of {', '.join(PARAMETERS)}. "
                f"Got {list(self.free)} instead."
            )

    def _full_names(self) -> list[str]:
        names = []
        for name in PARAMETERS:
            if name == "initial_knowledge":
                names += [f"initial_knowledge[K{k}]" for k in range(1, self.n_knowledge)]
            else:
                names.append(name)
        return names

    @property
    def names(self) -> list[str]:
        return [n for n in self._full_names() if n.split("[")[0] in self.free]

    def _settings(self) -> dict[str, Any]:
        population = self.start.population()
        return {
            "initial_knowledge": population.initial_knowledge,
            "variation": population.variation,
            "timing": population.timing,
            "test_accuracy": population.test_accuracy,
            "test_strategy": population.test_strategy,
        }

    def _full_start(self) -> np.ndarray:
        s = self._settings()
        shares = np.maximum(np.asarray(s["initial_knowledge"], dtype=float), 1e-3)
        x = list(np.log(shares[1:] / shares[0]))
        x += [0.0, 0.0, 0.0]  # the scales, relative to the start's
        x.append(_logit(s["variation"] / MAX_VARIATION))
        x += [0.0, 0.0]  # the time factors, relative to the start's
        x.append(math.log(max(s["timing"].pace_sigma, 1e-3)))
        x.append(0.0)  # the test scores' shift, relative to the start's
        return np.array(x)

    def _mask(self) -> np.ndarray:
        return np.array([n.split("[")[0] in self.free for n in self._full_names()])

    def initial(self) -> np.ndarray:
        """The start's vector (free slots only)."""
        return self._full_start()[self._mask()]

    def spec(self, x: np.ndarray) -> PopulationSpec:
        """The population at ``x`` (free slots only)."""
        full = self._full_start()
        full[self._mask()] = np.asarray(x, dtype=float)
        k = self.n_knowledge - 1
        logits = np.concatenate([[0.0], full[:k]])
        shares = np.exp(logits - logits.max())
        shares /= shares.sum()
        gain, e_gain, e_loss, variation, attempt, help_, pace, test = full[k:]
        scales = {key: self.start.scales.get(key, 1.0) for key in SCALED_FIELDS}
        for key, value in zip(SCALED_FIELDS, (gain, e_gain, e_loss), strict=True):
            scales[key] *= math.exp(value)
        start = self._settings()
        timing: TimingSettings = start["timing"]
        timing = replace(
            timing,
            level_seconds=tuple(t * math.exp(attempt) for t in timing.level_seconds),
            help_seconds=tuple(t * math.exp(help_) for t in timing.help_seconds),
            pace_sigma=math.exp(pace),
        )
        settings = {
            **self.start.settings,
            "initial_knowledge": tuple(float(p) for p in shares),
            "variation": MAX_VARIATION * _sigmoid(variation),
            "timing": timing,
            **{
                name: tuple(_sigmoid(_logit(p) + test) for p in start[name])
                for name in ("test_accuracy", "test_strategy")
            },
        }
        return PopulationSpec(self.start.params, scales, settings)


def start_spec(source: str) -> PopulationSpec:
    """The calibration's start: a population preset or file as it is, or a parameter preset or
    file with the default population settings."""
    if is_population_source(source):
        return load_population_spec(source)
    spec = PopulationSpec(source, {}, {"timing": DEFAULT_TIMING})
    try:
        spec.population()
    except ValueError as exc:
        raise PopulationError(str(exc)) from None
    return spec


# --------------------------------------------------------------------------- simulating
@dataclass(frozen=True)
class Simulation:
    """The simulated studies a calibration compares: ``per_arm`` children per arm for each
    seed, the study's design from the targets, the planner's policy solved once."""

    targets: TargetSet
    per_arm: int
    seeds: tuple[int, ...]
    context: StudyContext
    table: LookaheadTable

    @classmethod
    def build(
        cls,
        targets: TargetSet,
        per_arm: int,
        seeds: Sequence[int],
        *,
        policy: AlphaVectorPolicy | None = None,
        solver_time_limit: float = DEFAULT_TIME_LIMIT,
        solver_progress: Callable[[BoundsSnapshot], None] | None = None,
    ) -> Simulation:
        """The planner's model solved (cached, within ``solver_time_limit``) unless ``policy``
        is given."""
        config = StudyConfig(
            per_arm=per_arm,
            sessions=targets.sessions,
            minutes=targets.minutes,
            planner_params=targets.planner,
            student_params=targets.planner,
            engine="vectorized",
            workers=1,
            solver_time_limit=solver_time_limit,
        )
        context = build_context(config, policy, solver_progress=solver_progress)
        params = context.planner_params
        table = LookaheadTable.build(
            context.planner_model, context.policy, StateLayout.of(params), len(params.speed_obs)
        )
        return cls(targets, per_arm, tuple(seeds), context, table)

    def run(self, spec: PopulationSpec) -> list[dict[str, Children]]:
        """Each seed's children by arm (and ``all``), for the population ``spec``: the
        vectorised study's blocks, without their event logs."""
        population = spec.population()
        out = []
        for seed in self.seeds:
            config = replace(self.context.config, seed=seed)
            context = replace(self.context, config=config, population=population)
            plan = plan_study(config)
            ids, conditions = list(plan.student_ids), list(plan.conditions)
            starts = range(0, len(ids), CRN_BLOCK)
            columns: dict[str, list[np.ndarray]] = {name: [] for name in _BLOCK_COLUMNS}
            for start, block_seed in zip(starts, block_seeds(plan, len(starts)), strict=True):
                block = simulate_block(
                    context,
                    ids[start : start + CRN_BLOCK],
                    conditions[start : start + CRN_BLOCK],
                    block_seed,
                    self.table,
                )
                for name in _BLOCK_COLUMNS:
                    columns[name].append(np.asarray(block.columns[name], dtype=float))
            table = {name: np.concatenate(parts) for name, parts in columns.items()}
            arm_of = np.array(conditions)
            arms = {
                arm: Children.of_columns(table, arm_of == arm, config.sessions)
                for arm in config.conditions
            }
            arms["all"] = Children.joined(list(arms.values()))
            out.append(arms)
        return out


#: The per-child columns of a simulated block that the statistics read.
_BLOCK_COLUMNS = ("pre_score", "post_score", "attempts", "right_attempts", "help_actions")


def moments(runs: list[dict[str, Children]], targets: Sequence[Target]) -> np.ndarray:
    """Each target's statistic in each run, shape (runs, targets)."""
    return np.array([[t.of(arms) for t in targets] for arms in runs])


def study_spread(
    runs: list[dict[str, Children]],
    targets: Sequence[Target],
    per_arm: int,
    replicates: int = SPREAD_REPLICATES,
) -> np.ndarray:
    """Each statistic's SD over simulated studies of ``per_arm`` children per arm, shape
    (targets,): ``replicates`` studies drawn with replacement from the runs' children of each
    arm (a fixed seed, so the same runs give the same spread); NaN where fewer than two of
    them could compute it."""
    rng = np.random.default_rng(0)
    pools = {arm: Children.joined([arms[arm] for arms in runs]) for arm in runs[0] if arm != "all"}
    values = []
    for _ in range(replicates):
        part = {
            arm: pool.subset(rng.integers(len(pool), size=per_arm)) for arm, pool in pools.items()
        }
        part["all"] = Children.joined(list(part.values()))
        values.append([t.of(part) for t in targets])
    return _column_sds(np.array(values, dtype=float).reshape(-1, len(targets)))


# --------------------------------------------------------------------------- the fit
@dataclass(frozen=True)
class Evaluation:
    """One point of the fit: the vector, ``J`` and each run's statistics (runs, targets)."""

    x: np.ndarray
    objective: float
    values: np.ndarray

    @property
    def simulated(self) -> np.ndarray:
        """Each statistic's mean over the runs (NaN where no run could compute it)."""
        return _column_means(self.values)

    @property
    def spread(self) -> np.ndarray:
        """Each statistic's SD over the runs (the seeds; NaN with fewer than two values)."""
        return _column_sds(self.values)


def _column_means(table: np.ndarray) -> np.ndarray:
    """Column means over the non-NaN rows (NaN for a column with none)."""
    ok = ~np.isnan(table)
    count = ok.sum(axis=0)
    total = np.where(ok, table, 0.0).sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _column_sds(table: np.ndarray) -> np.ndarray:
    """Column SDs (ddof 1) over the non-NaN rows (NaN for a column with fewer than two)."""
    ok = ~np.isnan(table)
    count = ok.sum(axis=0)
    mean = _column_means(table)
    squares = np.where(ok, (table - mean) ** 2, 0.0).sum(axis=0)
    return np.where(count > 1, np.sqrt(squares / np.maximum(count - 1, 1)), np.nan)


def objective(values: np.ndarray, targets: Sequence[Target], se: np.ndarray) -> float:
    """``J``: the sum of squared distances ``(simulated - target) / se``; a statistic no run
    could compute adds :data:`UNDEFINED_PENALTY`."""
    simulated = _column_means(values)
    t = np.array([x.value for x in targets])
    z2 = ((simulated - t) / se) ** 2
    return float(np.where(np.isnan(z2), UNDEFINED_PENALTY, z2).sum())


def target_se(targets: TargetSet, runs: list[dict[str, Children]]) -> np.ndarray:
    """Each target's standard error: its own ``se``, else the statistic's spread over simulated
    studies of the published size; a share's is at least the binomial one at the target's value
    (a spread of 0, no simulated child in the group, would weigh it infinitely)."""
    spread = study_spread(runs, targets.targets, targets.per_arm)
    out = []
    for t, s in zip(targets.targets, spread, strict=True):
        arms = 2 if t.arm == "all" else 1
        floor = 0.0
        if t.moment.startswith("share_"):
            p = min(
                max(t.value, 0.5 / (arms * targets.per_arm)), 1.0 - 0.5 / (arms * targets.per_arm)
            )
            floor = math.sqrt(p * (1 - p) / (arms * targets.per_arm))
        if t.se is not None:
            out.append(t.se)
        elif math.isnan(s) or s <= floor:
            out.append(floor if floor > 0 else 0.25 * abs(t.value) + 1e-3)
        else:
            out.append(float(s))
    return np.array(out)


@dataclass
class CalibrationResult:
    """A finished calibration: its targets, the standard errors it weighed them by, the start
    and the best point, and every evaluation's ``J`` in order (the optimiser's path)."""

    targets: TargetSet
    parametrisation: Parametrisation
    per_arm: int
    seeds: tuple[int, ...]
    se: np.ndarray
    start: Evaluation
    best: Evaluation
    path: list[float] = field(default_factory=list)

    @property
    def spec(self) -> PopulationSpec:
        """The fitted population, with what it was fitted to under ``calibration``."""
        spec = self.parametrisation.spec(self.best.x)
        return replace(spec, calibration=self.summary())

    def rows(self) -> list[dict[str, Any]]:
        """Per target: the figure, the simulated value with its spread over seeds, the standard
        error used, and the distance (simulated - target) / se, at the start and the end."""
        rows = []
        for j, t in enumerate(self.targets.targets):
            sim, start = float(self.best.simulated[j]), float(self.start.simulated[j])
            rows.append(
                {
                    "target": t.label,
                    "value": t.value,
                    "simulated": sim,
                    "spread": float(self.best.spread[j]),
                    "se": float(self.se[j]),
                    "distance": (sim - t.value) / float(self.se[j]),
                    "start": start,
                    "start_distance": (start - t.value) / float(self.se[j]),
                    "note": t.note,
                }
            )
        return rows

    def summary(self) -> dict[str, Any]:
        """What goes under ``calibration`` in the population file."""
        return {
            "targets": self.targets.origin,
            "per_arm": self.per_arm,
            "seeds": list(self.seeds),
            "objective": round(self.best.objective, 4),
            "start_objective": round(self.start.objective, 4),
            "evaluations": len(self.path),
            "fit": [
                {
                    "target": r["target"],
                    "value": r["value"],
                    "simulated": round(r["simulated"], 4),
                    "spread": None if math.isnan(r["spread"]) else round(r["spread"], 4),
                    "se": round(r["se"], 4),
                    "distance": round(r["distance"], 3),
                }
                for r in self.rows()
            ],
        }


def calibrate(
    targets: TargetSet,
    start: PopulationSpec,
    *,
    per_arm: int = 200,
    seeds: Sequence[int] = (0, 1),
    free: Sequence[str] = PARAMETERS,
    max_evaluations: int = 200,
    simulation: Simulation | None = None,
    on_evaluation: Callable[[int, float, float], None] | None = None,
) -> CalibrationResult:
    """Fit ``start``'s free parameters to ``targets`` (see the module docstring).

    Two Nelder-Mead stages of ``max_evaluations / 2`` evaluations each: the first weighs the
    targets by their standard errors at the start, the second by those at the first stage's
    best point (the two-step estimator of simulated moments). ``on_evaluation(count, J,
    best J)`` is called after each evaluation.
    """
    if per_arm < 2 or not seeds or max_evaluations < 4:
        raise ValueError(
            "A calibration needs per_arm >= 2, at least one seed and max_evaluations >= 4. Got "
            f"{per_arm}, {list(seeds)} and {max_evaluations} instead."
        )
    sim = simulation or Simulation.build(targets, per_arm, seeds)
    param = Parametrisation(start, tuple(free), len(start.base_params().knowledge_states))
    path: list[float] = []
    best_box: list[Evaluation] = []

    def evaluate(x: np.ndarray, se: np.ndarray) -> Evaluation:
        values = moments(sim.run(param.spec(x)), targets.targets)
        point = Evaluation(np.array(x, dtype=float), objective(values, targets.targets, se), values)
        path.append(point.objective)
        if not best_box or point.objective < best_box[0].objective:
            best_box[:] = [point]
        if on_evaluation is not None:
            on_evaluation(len(path), point.objective, best_box[0].objective)
        return point

    x0 = param.initial()
    se = target_se(targets, sim.run(param.spec(x0)))
    start_point = evaluate(x0, se)
    x = x0
    budget = max(2, (max_evaluations - 1) // 2)
    for stage in range(2):
        if stage == 1:
            se = target_se(targets, sim.run(param.spec(x)))
            best_box[:] = [evaluate(x, se)]
        step = 0.5 if stage == 0 else 0.2
        simplex = np.vstack([x, x + step * np.eye(x.size)])
        options: Any = {
            "maxfev": budget,
            "initial_simplex": simplex,
            "xatol": 1e-2,
            "fatol": 1e-2,
            "adaptive": x.size > 4,
        }
        minimize(  # type: ignore[call-overload]
            lambda v: evaluate(v, se).objective, x, method="Nelder-Mead", options=options
        )
        x = best_box[0].x
    best = best_box[0]
    start_point = replace(start_point, objective=objective(start_point.values, targets.targets, se))
    return CalibrationResult(targets, param, per_arm, tuple(seeds), se, start_point, best, path)


# --------------------------------------------------------------------------- the report
def _cell(value: float, digits: int = 3) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def report_markdown(result: CalibrationResult, population_file: str, plot_file: str) -> str:
    """The calibration report: each target against its simulated value, the parameters, the
    optimiser's path."""
    t = result.targets
    lines = [
        "# Calibration of a simulated population",
        "",
        f"Targets: `{t.origin}` (a study of {t.per_arm} per arm, {t.sessions} sessions of "
        f"{t.minutes:g} min, planner `{t.planner}`). Simulated: {result.per_arm} children per "
        f"arm for each of the seeds {', '.join(map(str, result.seeds))} (common random numbers: "
        f"the same seeds at every point). Fitted population: `{population_file}`.",
        "",
        f"Objective J = sum of squared distances: {result.start.objective:.2f} at the start, "
        f"{result.best.objective:.2f} fitted, after {len(result.path)} evaluations "
        f"({len(t.targets)} targets, {result.best.x.size} free parameters).",
        "",
        "Distance = (simulated - target) / se, where se is the target's standard error: the "
        f"statistic's spread over simulated studies of {t.per_arm} per arm (or the file's `se`). "
        "Spread = SD of the simulated value over the seeds.",
        "",
        "| target | published | simulated | spread | se | distance | start (distance) | source |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in result.rows():
        lines.append(
            f"| {r['target']} | {r['value']:g} | {_cell(r['simulated'])} | {_cell(r['spread'])} "
            f"| {_cell(r['se'])} | {_cell(r['distance'], 2)} | {_cell(r['start'])} "
            f"({_cell(r['start_distance'], 1)}) | {r['note']} |"
        )
    start = result.parametrisation.spec(result.parametrisation.initial())
    fitted = result.parametrisation.spec(result.best.x)
    lines += [
        "",
        "## Parameters",
        "",
        "| parameter | start | fitted |",
        "|---|---|---|",
    ]
    for name, a, b in _parameter_rows(start, fitted):
        lines.append(f"| {name} | {a} | {b} |")
    lines += [
        "",
        "## Optimiser",
        "",
        "Nelder-Mead in two stages (the second re-weighs the targets at the first's best "
        "point). Best J after each tenth of the evaluations: "
        + ", ".join(f"{j:.1f}" for j in _best_so_far(result.path, 10))
        + ".",
        "",
        f"![targets and path]({plot_file})",
        "",
    ]
    return "\n".join(lines)


def _parameter_rows(a: PopulationSpec, b: PopulationSpec) -> list[tuple[str, str, str]]:
    pa_, pb = a.population(), b.population()

    def fmt(v: Any) -> str:
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
        return f"{v:.3g}"

    rows = [("initial_knowledge", fmt(pa_.initial_knowledge), fmt(pb.initial_knowledge))]
    for key in SCALED_FIELDS:
        rows.append((f"scale on {key}", fmt(a.scales.get(key, 1.0)), fmt(b.scales.get(key, 1.0))))
    rows.append(("variation", fmt(pa_.variation), fmt(pb.variation)))
    for name in ("test_accuracy", "test_strategy"):
        rows.append((name, fmt(getattr(pa_, name)), fmt(getattr(pb, name))))
    for name in ("level_seconds", "help_seconds", "pace_sigma"):
        rows.append(
            (f"timing.{name}", fmt(getattr(pa_.timing, name)), fmt(getattr(pb.timing, name)))
        )
    return rows


def _best_so_far(path: Sequence[float], points: int) -> list[float]:
    best = np.minimum.accumulate(np.asarray(path, dtype=float))
    picks = np.linspace(0, best.size - 1, min(points, best.size)).round().astype(int)
    return [float(best[i]) for i in picks]


def write_calibration(result: CalibrationResult, out: Path) -> dict[str, Path]:
    """``population.yaml`` (loadable as ``--students FILE``), ``calibration.md`` and
    ``calibration.png`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "population": out / "population.yaml",
        "report": out / "calibration.md",
        "plot": out / "calibration.png",
    }
    comment = (
        f"A simulated population calibrated to {result.targets.origin} by simulated moments\n"
        f"(J = {result.best.objective:.2f} over {len(result.targets.targets)} targets); "
        "see calibration.md."
    )
    paths["population"].write_text(result.spec.to_yaml(comment))
    rows = result.rows()
    plot_calibration(
        [r["target"] for r in rows],
        [r["start_distance"] for r in rows],
        [r["distance"] for r in rows],
        result.path,
        paths["plot"],
    )
    paths["report"].write_text(
        report_markdown(result, paths["population"].name, paths["plot"].name)
    )
    return paths

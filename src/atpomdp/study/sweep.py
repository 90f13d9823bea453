"""Design sweeps: how many children a study needs, and how robust the POMDP's advantage is.

A grid file (YAML) names the settings every cell shares (``base``) and the factors to sweep
(``axes``, crossed); ``seeds`` lists the study seeds each cell is simulated with::

    seeds: [1, 2, 3, 4, 5]
    base: {per_arm: 1000, sessions: 5, minutes: 15, planner: paper, students: paper}
    axes:
      learning_rate: [1.0, 0.875, 0.75, 0.625, 0.5]

A cell's settings (:data:`SETTINGS`): ``planner`` (a parameter preset or file) and
``students`` (that, or a population preset or file: :mod:`atpomdp.study.population`),
``learning_rate`` (the children's
``prob_knowledge_gain`` scaled by it: 0.5 means they learn half as fast as their preset says,
so half as fast as a planner with the same preset assumes), ``variation`` (the spread of
the children's probabilities; unset, the population's own: 0.15 for a parameter preset or
file), ``per_arm``,
``sessions``, ``minutes``, ``difficulty``.

Each planner is solved once (the domain's policy cache, keyed by the model's content) and the
policy kept in ``DIR/policies/``; every (cell, seed) is one task: the study simulated on the
vectorised path, its nlg per arm, Cohen's d (POMDP minus fixed, so an advantage is positive)
with its 95% CI, the power of a study with the paper's 14 per arm at that d and the n per
arm for 80% power. A task's result is written to ``DIR/results/<task>.json`` by the process
that runs the sweep as soon as it arrives, so an interrupted or killed sweep resumes where it
was, and a task computed twice (a worker lost after finishing it) is still recorded once.

Tasks run on an executor: ``local`` (this process, in order) or a Dask distributed scheduler
(``dask://HOST:PORT``). A task depends only on its cell, seed and policy, so the results are
the same whatever the executor.

Dask is the distributed executor, and Ray is not offered (``ray://`` is refused with the
reason, :data:`RAY_REFUSED`): Dask distributed is pure Python and installed with the package,
its scheduler and workers are ordinary processes (``dask scheduler``, ``dask worker``) that a
test starts on 127.0.0.1, and its scheduler reruns a task lost with its worker, which is what
a sweep needs. Ray would be a second, much larger runtime (its own object store and node
daemons) for the same map over independent tasks.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from atpomdp.domain import ParamsError, build_model, load_params
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT, model_digest, solve_cached
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.readers import read_text, shown
from atpomdp.study.design import DIFFICULTIES, StudyConfig, StudyConfigError, build_context
from atpomdp.study.plots import plot_sweep_factor
from atpomdp.study.population import PopulationError, load_population
from atpomdp.study.simulate import run_study
from atpomdp.study.stats import StatsError, independent_ttest, n_per_arm_for_power, two_sample_power
from atpomdp.tutoring import rules

#: A cell's settings and their defaults.
SETTINGS: dict[str, Any] = {
    "planner": "paper",
    "students": "paper",
    "learning_rate": 1.0,
    "variation": None,  # the population's own
    "per_arm": 1000,
    "sessions": 5,
    "minutes": 15.0,
    "difficulty": "by-pretest",
}
#: The type of each setting's values, where its default (``None``) does not tell.
SETTING_TYPES: dict[str, type] = {"variation": float}
#: The paper's children per arm, at which the sweep reports a study's power.
PAPER_PER_ARM = 14
POWER = 0.8
ALPHA = 0.05


class GridError(ValueError):
    """A grid file cannot be used (the message names the file, line and field)."""


@dataclass(frozen=True)
class Grid:
    """A sweep's design: the cells (each a full dict of :data:`SETTINGS`), the swept factors
    in the file's order, the seeds and the solver's time limit."""

    cells: tuple[dict[str, Any], ...]
    factors: tuple[str, ...]
    seeds: tuple[int, ...]
    solver_time_limit: float = DEFAULT_TIME_LIMIT


def _check_setting(name: str, value: Any, where: str) -> Any:
    expected: type[Any] = SETTING_TYPES.get(name) or type(SETTINGS[name])
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        if abs(value) > 2**53:
            raise GridError(f"{where}: '{name}' is too large. Got {shown(value)} instead.")
        value = float(value)
    if type(value) is not expected:
        raise GridError(
            f"{where}: '{name}' must be a {expected.__name__}. Got {shown(value)} instead."
        )
    if name in ("per_arm", "sessions") and value < (2 if name == "per_arm" else 1):
        raise GridError(
            f"{where}: '{name}' must be at least {2 if name == 'per_arm' else 1}. Got {value!r} "
            "instead."
        )
    if name in ("learning_rate", "minutes") and not (math.isfinite(value) and value > 0):
        raise GridError(f"{where}: '{name}' must be a positive number. Got {value!r} instead.")
    if name == "variation" and not 0.0 <= value < 1.0:
        raise GridError(f"{where}: 'variation' must be in [0, 1). Got {value!r} instead.")
    if name == "difficulty" and value not in DIFFICULTIES:
        raise GridError(
            f"{where}: 'difficulty' must be one of {', '.join(DIFFICULTIES)}. Got {value!r} "
            "instead."
        )
    return value


#: The most seeds and cells a grid may ask for (each cell runs a study per seed).
MAX_SEEDS = 10_000
MAX_CELLS = 10_000
#: The deepest nesting of a grid's lists and mappings (a grid nests three).
MAX_GRID_DEPTH = 16
#: The longest grid text (a grid is a few hundred bytes; YAML is parsed in Python, slowly).
MAX_GRID_CHARS = 16 * 1024


def _yaml_data(text: str, origin: str) -> tuple[yaml.MappingNode, Any]:
    """The grid's root node (for line numbers) and its data; aliases are refused (a grid needs
    none, and nested aliases expand exponentially), as is any malformed YAML."""
    if len(text) > MAX_GRID_CHARS:
        raise GridError(
            f"{origin}: longer than {MAX_GRID_CHARS} characters; a grid is a few lines."
        )
    try:
        depth = 0
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            depth += isinstance(event, yaml.CollectionStartEvent) - isinstance(
                event, yaml.CollectionEndEvent
            )
            if depth > MAX_GRID_DEPTH:
                line = event.start_mark.line + 1 if event.start_mark else 1
                raise GridError(
                    f"{origin}, line {line}: nested more than {MAX_GRID_DEPTH} levels deep."
                )
            if isinstance(event, yaml.AliasEvent):
                line = event.start_mark.line + 1 if event.start_mark else 1
                raise GridError(
                    f"{origin}, line {line}: YAML aliases (*name) are not allowed in a grid."
                )
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text) if isinstance(root, yaml.MappingNode) else None
    except GridError:
        raise
    except yaml.YAMLError as exc:
        raise GridError(f"{origin}: not valid YAML: {exc}") from None
    except RecursionError:
        raise GridError(f"{origin}: YAML nested too deeply.") from None
    except ValueError as exc:  # an integer longer than Python converts
        raise GridError(f"{origin}: not a usable YAML value: {str(exc)[:120]}") from None
    if not isinstance(root, yaml.MappingNode) or not isinstance(data, dict):
        raise GridError(f"{origin}: a grid must be a mapping with 'seeds', 'base' and 'axes'.")
    return root, data


def parse_grid(text: str, origin: str = "<grid>", *, base_dir: Path | None = None) -> Grid:
    """Read and validate a grid (see the module docstring); parameter files are resolved
    against ``base_dir`` (the grid file's folder)."""
    root, data = _yaml_data(text, origin)
    lines = {
        key.value: key.start_mark.line + 1
        for key, _ in root.value
        if isinstance(key, yaml.ScalarNode)
    }
    unknown = sorted(str(key) for key in set(data) - {"seeds", "base", "axes", "solver_time_limit"})
    if unknown:
        raise GridError(
            f"{origin}, line {lines.get(unknown[0], 1)}: unknown field {shown(unknown[0])} "
            "(expected seeds, base, axes, solver_time_limit)."
        )

    def where(field: str) -> str:
        return f"{origin}, line {lines.get(field, 1)}, field {field!r}"

    seeds = data.get("seeds", [0])
    if isinstance(seeds, int) and not isinstance(seeds, bool) and 0 < seeds <= MAX_SEEDS:
        seeds = list(range(seeds))
    if (
        not isinstance(seeds, list)
        or not 0 < len(seeds) <= MAX_SEEDS
        or any(type(s) is not int or s < 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise GridError(
            f"{where('seeds')}: must be a count or a list of distinct integers >= 0 (at most "
            f"{MAX_SEEDS}). "
            f"Got {shown(seeds)} instead."
        )
    base = data.get("base") or {}
    axes = data.get("axes") or {}
    for field, mapping in (("base", base), ("axes", axes)):
        if not isinstance(mapping, dict):
            raise GridError(
                f"{where(field)}: must be a mapping of settings. Got {shown(mapping)} instead."
            )
        for name in mapping:
            if name not in SETTINGS:
                raise GridError(
                    f"{where(field)}: unknown setting {shown(name)} (settings: "
                    f"{', '.join(SETTINGS)})."
                )
    settings = dict(SETTINGS)
    for name, value in base.items():
        settings[name] = _check_setting(name, value, where("base"))
    levels: dict[str, list[Any]] = {}
    for name, values in axes.items():
        if not isinstance(values, list) or not values:
            raise GridError(
                f"{where('axes')}: '{name}' must be a non-empty list of values. Got "
                f"{shown(values)} instead."
            )
        levels[name] = [_check_setting(name, v, where("axes")) for v in values]
    if math.prod(len(values) for values in levels.values()) > MAX_CELLS:
        raise GridError(f"{where('axes')}: the axes make more than {MAX_CELLS} cells.")
    time_limit = data.get("solver_time_limit", DEFAULT_TIME_LIMIT)
    if (
        isinstance(time_limit, bool)
        or not isinstance(time_limit, (int, float))
        or not 0 < time_limit < 2**53
    ):
        raise GridError(
            f"{where('solver_time_limit')}: must be a positive number. Got {shown(time_limit)} "
            "instead."
        )
    sources: dict[tuple[str, str], str] = {}  # each parameter file is checked once
    cells = []
    for combination in itertools.product(*levels.values()):
        cell = {**settings, **dict(zip(levels, combination, strict=True))}
        for name in ("planner", "students"):
            if (name, cell[name]) not in sources:
                field = f"{where('axes' if name in levels else 'base')}, '{name}'"
                sources[name, cell[name]] = _params_source(
                    cell[name], base_dir, field, students=name == "students"
                )
            cell[name] = sources[name, cell[name]]
        cells.append(cell)
    return Grid(tuple(cells), tuple(levels), tuple(seeds), float(time_limit))


def _params_source(name: str, base_dir: Path | None, where: str, *, students: bool) -> str:
    """A preset name as it is; a file as an absolute path (checked to load: the children's
    may also be a population preset or file)."""
    try:
        is_file = base_dir is not None and (base_dir / name).is_file()
    except OSError:  # a name no file can have (too long): a preset name, or nothing
        is_file = False
    source = str((base_dir / name).resolve()) if is_file and base_dir is not None else name
    try:
        load_population(source) if students else load_params(source)
    except (ParamsError, PopulationError) as exc:
        raise GridError(f"{where}: {exc}") from None
    return source


def load_grid(path: Path) -> Grid:
    return parse_grid(read_text(path, GridError, "grid file"), str(path), base_dir=path.parent)


# --------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class Task:
    """One (cell, seed): its settings, the seed and its name (a digest of both)."""

    cell_index: int
    cell: dict[str, Any]
    seed: int
    solver_time_limit: float

    @property
    def key(self) -> str:
        text = json.dumps({"cell": self.cell, "seed": self.seed}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def tasks_of(grid: Grid) -> list[Task]:
    return [
        Task(i, cell, seed, grid.solver_time_limit)
        for i, cell in enumerate(grid.cells)
        for seed in grid.seeds
    ]


def solve_planner(planner: str, time_limit: float) -> AlphaVectorPolicy:
    """The planner's policy, solved once per model content (the domain's cache)."""
    return solve_cached(build_model(load_params(planner)), time_limit=time_limit)[0]


def study_config(task: Task) -> StudyConfig:
    """The study one (cell, seed) simulates: on the vectorised path, in the calling process."""
    cell = task.cell
    return StudyConfig(
        per_arm=cell["per_arm"],
        sessions=cell["sessions"],
        minutes=cell["minutes"],
        planner_params=cell["planner"],
        student_params=cell["students"],
        seed=task.seed,
        variation=cell["variation"],
        difficulty=cell["difficulty"],
        engine="vectorized",
        workers=1,
        solver_time_limit=task.solver_time_limit,
    )


def run_task(task: Task, policy: AlphaVectorPolicy) -> dict[str, Any]:
    """Simulate one (cell, seed) and summarise it (the numbers of one row of the results)."""
    cell = task.cell
    config = study_config(task)
    context = build_context(config, policy)
    students = context.population.params
    if cell["learning_rate"] != 1.0:
        scaled = [min(1.0, p * cell["learning_rate"]) for p in students.prob_knowledge_gain]
        try:
            students = type(students).model_validate(
                {**students.model_dump(), "prob_knowledge_gain": scaled}
            )
        except ValueError as exc:
            raise StudyConfigError(
                "learning_rate", f"scaling the children's learning rate: {exc}"
            ) from None
    context = replace(context, population=replace(context.population, params=students))
    result = run_study(config, context=context, on_events=lambda table: None)
    row: dict[str, Any] = {"task": task.key, "cell": task.cell_index, "seed": task.seed, **cell}
    nlg: dict[str, np.ndarray] = {}
    for arm in config.conditions:
        everyone = [s for s in result.students if s.condition == arm]
        keep = rules.in_sample(np.array([s.pretest_score for s in everyone], dtype=float))
        nlg[arm] = np.array([s.nlg for s, k in zip(everyone, keep, strict=True) if k], dtype=float)
        row[f"nlg_{arm}"] = float(nlg[arm].mean()) if nlg[arm].size else math.nan
        row[f"n_{arm}"] = int(nlg[arm].size)
    try:
        test = independent_ttest(nlg["pomdp"], nlg["fixed"], equal_var=True)
        row.update(
            d=test.cohen_d, d_ci_low=test.d_ci_low, d_ci_high=test.d_ci_high, p_value=test.p_value
        )
    except StatsError:
        row.update(d=math.nan, d_ci_low=math.nan, d_ci_high=math.nan, p_value=math.nan)
    row.update(effect_summary(row["d"]))
    row["policy"] = model_digest(context.planner_model)
    return row


def effect_summary(d: float) -> dict[str, Any]:
    """Power of the paper's 14-per-arm study at effect ``d``, and the n per arm for 80% power
    (``None`` when ``d`` is 0 or beyond what a study could detect)."""
    if not math.isfinite(d) or d == 0.0:
        return {"power_at_14": math.nan, "n_for_80": None}
    try:
        needed: int | None = n_per_arm_for_power(d, alpha=ALPHA, power=POWER).n_per_arm
    except StatsError:
        needed = None
    return {"power_at_14": two_sample_power(d, PAPER_PER_ARM, alpha=ALPHA), "n_for_80": needed}


# --------------------------------------------------------------------------- executors


class Executor:
    """Runs the sweep's functions here, in order; ``map_unordered`` calls ``on_result(i, value)`` as
    each
    ``fn(*args[i])`` finishes, in any order."""

    name = "local"

    def map_unordered(
        self,
        fn: Callable[..., Any],
        args: Sequence[tuple[Any, ...]],
        on_result: Callable[[int, Any], None],
    ) -> None:
        for i, item in enumerate(args):
            on_result(i, fn(*item))

    def close(self) -> None:
        pass


class DaskExecutor(Executor):
    """Dask distributed: tasks go to the scheduler at ``address``; a task lost with a worker is
    run again by the scheduler, and each result arrives here once."""

    def __init__(self, address: str) -> None:
        from distributed import Client

        self.name = f"dask://{address}"
        self.client = Client(address, set_as_default=False, timeout="30s")

    def map_unordered(
        self,
        fn: Callable[..., Any],
        args: Sequence[tuple[Any, ...]],
        on_result: Callable[[int, Any], None],
    ) -> None:
        from distributed import as_completed

        if not args:
            return
        shared: dict[int, Any] = {}
        submitted = []
        for item in args:
            # Large arguments (a policy) go to the cluster once, not with every task.
            scattered = []
            for value in item:
                if isinstance(value, AlphaVectorPolicy):
                    if id(value) not in shared:
                        shared[id(value)] = self.client.scatter(value, broadcast=True)
                    scattered.append(shared[id(value)])
                else:
                    scattered.append(value)
            submitted.append(self.client.submit(fn, *scattered, pure=False))
        index = {future.key: i for i, future in enumerate(submitted)}
        with (
            self.client.as_current()
        ):  # as_completed finds its client here, not as the process default
            for future in as_completed(submitted):
                on_result(index[future.key], future.result())

    def close(self) -> None:
        self.client.close()


#: Why ``ray://`` executors are refused (see the module docstring).
RAY_REFUSED = (
    "Ray is not supported: Dask distributed is the sweep's distributed executor (pure Python, "
    "installed with atpomdp, with a scheduler that reruns a task lost with its worker). Start "
    "a scheduler and workers ('dask scheduler', 'dask worker tcp://HOST:8786') and pass "
    "--executor dask://HOST:8786."
)


def make_executor(spec: str) -> Executor:
    """``local`` or ``dask://HOST:PORT``; ``ray://...`` is refused with :data:`RAY_REFUSED`."""
    if spec == "local":
        return Executor()
    if spec.startswith("dask://"):
        return DaskExecutor(spec[len("dask://") :])
    if spec.startswith("ray://"):
        raise ValueError(f"The executor {spec!r}: {RAY_REFUSED}")
    raise ValueError(f"The executor must be 'local' or 'dask://HOST:PORT'. Got {spec!r} instead.")


# --------------------------------------------------------------------------- the sweep


def _write_json(path: Path, value: Any) -> None:
    """Written whole or not at all (a sweep killed mid-write leaves no half file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(value, indent=1, sort_keys=True, allow_nan=True) + "\n")
    tmp.replace(path)


def finished_results(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The results already in ``out_dir/results``, by task key."""
    folder = out_dir / "results"
    if not folder.is_dir():
        return {}
    return {path.stem: json.loads(path.read_text()) for path in sorted(folder.glob("*.json"))}


def _policies(grid: Grid, out_dir: Path, executor: Executor) -> dict[str, AlphaVectorPolicy]:
    """Each planner's policy: the one kept in ``out_dir/policies`` (a resumed sweep uses the
    same), else solved on the executor."""
    folder = out_dir / "policies"
    folder.mkdir(parents=True, exist_ok=True)
    planners = sorted({cell["planner"] for cell in grid.cells})
    policies: dict[str, AlphaVectorPolicy] = {}
    missing = []
    for planner in planners:
        path = folder / f"{model_digest(build_model(load_params(planner)))}.json"
        if path.is_file():
            policies[planner] = AlphaVectorPolicy.load(path)
        else:
            missing.append((planner, path))

    def keep(i: int, policy: AlphaVectorPolicy) -> None:
        planner, path = missing[i]
        tmp = path.with_name(f".{path.name}.tmp")
        policy.save(tmp)
        tmp.replace(path)
        policies[planner] = policy

    executor.map_unordered(
        solve_planner, [(planner, grid.solver_time_limit) for planner, _ in missing], keep
    )
    return policies


def run_sweep(
    grid: Grid,
    out_dir: Path,
    executor: Executor,
    *,
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every task of ``grid`` not already finished in ``out_dir``; returns all results,
    in task order. ``on_start(total, done)`` is told the size of the sweep, ``on_result``
    each new result."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = tasks_of(grid)
    done = finished_results(out_dir)
    todo = [task for task in tasks if task.key not in done]
    if on_start is not None:
        on_start(len(tasks), len(tasks) - len(todo))
    policies = _policies(grid, out_dir, executor) if todo else {}

    def record(i: int, row: dict[str, Any]) -> None:
        task = todo[i]
        if task.key in done:
            return
        _write_json(out_dir / "results" / f"{task.key}.json", row)
        done[task.key] = row
        if on_result is not None:
            on_result(row)

    executor.map_unordered(
        run_task, [(task, policies[task.cell["planner"]]) for task in todo], record
    )
    return [done[task.key] for task in tasks]


def summarize_cells(grid: Grid, results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell: its swept factors, nlg per arm and d (means over the seeds), the
    seeds' spread of d, the mean of the per-study 95% CI of d, power at 14 per arm and the n
    per arm for 80% power at the mean d."""
    by_cell: dict[int, list[dict[str, Any]]] = {}
    for row in results:
        by_cell.setdefault(row["cell"], []).append(row)
    out = []
    for i, cell in enumerate(grid.cells):
        rows = by_cell.get(i, [])
        d = np.array([r["d"] for r in rows], dtype=float)
        summary: dict[str, Any] = {name: cell[name] for name in grid.factors}
        summary.update(
            seeds=len(rows),
            per_arm=cell["per_arm"],
            nlg_pomdp=float(np.mean([r["nlg_pomdp"] for r in rows])) if rows else math.nan,
            nlg_fixed=float(np.mean([r["nlg_fixed"] for r in rows])) if rows else math.nan,
            d=float(d.mean()) if rows else math.nan,
            d_sd=float(d.std(ddof=1)) if len(rows) > 1 else math.nan,
            d_ci_low=float(np.mean([r["d_ci_low"] for r in rows])) if rows else math.nan,
            d_ci_high=float(np.mean([r["d_ci_high"] for r in rows])) if rows else math.nan,
        )
        summary.update(effect_summary(summary["d"]))
        out.append(summary)
    return out


# --------------------------------------------------------------------------- the report

#: The per-cell table's columns (after the swept factors).
CELL_COLUMNS = (
    "seeds",
    "per_arm",
    "nlg_pomdp",
    "nlg_fixed",
    "d",
    "d_sd",
    "d_ci_low",
    "d_ci_high",
    "power_at_14",
    "n_for_80",
)


def cell_text(value: Any) -> str:
    """A table cell: 3 decimals for a float, thousands separators for an int, a dash for none."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def write_sweep_report(grid: Grid, results: list[dict[str, Any]], out_dir: Path) -> Path:
    """``sweep.csv`` (one row per cell), ``results.csv`` (one per cell and seed), a plot of d
    and of the n per arm for 80% power against each swept factor, and ``sweep.md``."""
    cells = summarize_cells(grid, results)
    columns = [*grid.factors, *(c for c in CELL_COLUMNS if c not in grid.factors)]
    with (out_dir / "sweep.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in row.items()} for row in cells)
    if results:
        with (out_dir / "results.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, list(results[0]))
            writer.writeheader()
            writer.writerows(
                {k: ("" if v is None else v) for k, v in row.items()} for row in results
            )
    figures = []
    for factor in grid.factors:
        if len({repr(cell[factor]) for cell in grid.cells}) > 1:
            figures.append(
                plot_sweep_factor(
                    cells,
                    factor,
                    [f for f in grid.factors if f != factor],
                    out_dir / f"sweep_{factor}.png",
                )
            )
    lines = [
        "# Design sweep",
        "",
        (
            f"{len(grid.cells)} cell(s) x {len(grid.seeds)} seed(s) (seeds "
            f"{', '.join(map(str, grid.seeds))}); "
            "d is Cohen's d of nlg, POMDP minus fixed (positive: the POMDP arm learned more), "
            "averaged over the seeds; 95% CI: the mean of the seeds' per-study intervals; "
            f"power at the paper's {PAPER_PER_ARM} per arm and the n per arm for {POWER:.0%} power "
            f"(two-sided, alpha {ALPHA}) to detect that |d|, in either direction."
        ),
        "",
        "Shared settings: "
        + ", ".join(f"{k} = {v}" for k, v in grid.cells[0].items() if k not in grid.factors)
        if grid.cells
        else "",
        "",
    ]
    header = [*columns]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "|".join("---" for _ in header) + "|")
    for row in cells:
        lines.append("| " + " | ".join(cell_text(row.get(c)) for c in header) + " |")
    lines.append("")
    lines += [f"![{path.stem}]({path.name})" for path in figures]
    path = out_dir / "sweep.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path

"""The paper's Figure 3 as PNG files, drawn from the analysis tables.

(a) help actions per student per session by arm, (b) pretest and posttest scores by arm,
(c) normalised learning gain by arm. Bars are means with standard-error bars. Figures are
drawn on their own Agg canvas (no pyplot, no display, no global figure state).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from atpomdp.study.analysis import ACTIONS, ActionRate, ScoreSummary, StudentMeasures

if TYPE_CHECKING:
    from matplotlib.figure import Figure

ARM_COLOURS = {"fixed": "#8c8c8c", "pomdp": "#1f77b4"}
OTHER_COLOURS = ("#ff7f0e", "#2ca02c", "#d62728", "#9467bd")
#: Individual students are drawn over the nlg bars only up to this many per arm.
MAX_POINTS_PER_ARM = 60
DPI = 120


def _colour(arm: str, index: int) -> str:
    return ARM_COLOURS.get(arm, OTHER_COLOURS[index % len(OTHER_COLOURS)])


class ReportUnavailableError(RuntimeError):
    """The figures need matplotlib, an optional dependency (the ``report`` extra)."""


def _figure(figsize: tuple[float, float]) -> Figure:
    """A new figure on its own Agg canvas; matplotlib is imported here, not at start-up, so
    the tutor runs without it."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ReportUnavailableError(
            "The study report's figures need matplotlib: pip install 'atpomdp[report]'."
        ) from None
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI)
    return path


def _err(values: Sequence[float | None]) -> list[float]:
    return [0.0 if v is None else v for v in values]


def plot_help_actions(rates: Sequence[ActionRate], conditions: Sequence[str], path: Path) -> Path:
    """Figure 3a: mean help actions of each kind per student per session, one bar per arm."""
    fig = _figure((8, 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(ACTIONS))
    width = 0.8 / max(1, len(conditions))
    for i, arm in enumerate(conditions):
        by_action = {r.action: r for r in rates if r.condition == arm}
        means = [by_action[a].mean if a in by_action else 0.0 for a in ACTIONS]
        sems = _err([by_action[a].sem if a in by_action else None for a in ACTIONS])
        ax.bar(
            x + (i - (len(conditions) - 1) / 2) * width,
            means,
            width,
            yerr=sems,
            capsize=3,
            label=arm,
            color=_colour(arm, i),
        )
    ax.set_xticks(x, list(ACTIONS), rotation=20, ha="right")
    ax.set_ylabel("actions per student per session")
    ax.set_title("(a) Help actions by condition")
    ax.legend(title="condition")
    return _save(fig, path)


def plot_pre_post(summaries: Sequence[ScoreSummary], conditions: Sequence[str], path: Path) -> Path:
    """Figure 3b: mean pretest and posttest scores, grouped by arm."""
    fig = _figure((5.5, 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(conditions))
    width = 0.38
    for j, (measure, shade, hatch) in enumerate((("pretest", 0.45, "//"), ("posttest", 1.0, None))):
        rows = {s.condition: s for s in summaries if s.measure == measure}
        means = [rows[a].mean if a in rows else 0.0 for a in conditions]
        sems = _err([rows[a].sem if a in rows else None for a in conditions])
        colours = [_colour(a, i) for i, a in enumerate(conditions)]
        ax.bar(
            x + (j - 0.5) * width,
            means,
            width,
            yerr=sems,
            capsize=3,
            color=colours,
            alpha=shade,
            edgecolor="black",
            linewidth=0.6,
            hatch=hatch,
            label=measure,
        )
    ax.set_xticks(x, list(conditions))
    ax.set_ylim(0, 1)
    ax.set_ylabel("test score")
    ax.set_title("(b) Pretest and posttest by condition")
    ax.legend()
    return _save(fig, path)


def plot_nlg(
    summaries: Sequence[ScoreSummary],
    students: Sequence[StudentMeasures],
    conditions: Sequence[str],
    path: Path,
) -> Path:
    """Figure 3c: mean normalised learning gain by arm, with each student as a dot (small arms)."""
    fig = _figure((4.5, 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(conditions))
    rows = {s.condition: s for s in summaries if s.measure == "nlg"}
    means = [rows[a].mean if a in rows else 0.0 for a in conditions]
    sems = _err([rows[a].sem if a in rows else None for a in conditions])
    ax.bar(
        x,
        means,
        0.6,
        yerr=sems,
        capsize=4,
        color=[_colour(a, i) for i, a in enumerate(conditions)],
        alpha=0.8,
    )
    low, high = min([0.0, *means]), max([0.0, *means])
    for i, arm in enumerate(conditions):
        values = [
            s.nlg
            for s in students
            if s.condition == arm and s.excluded is None and s.nlg is not None
        ]
        if values:
            low, high = min(low, means[i] - sems[i]), max(high, means[i] + sems[i])
        if 0 < len(values) <= MAX_POINTS_PER_ARM:
            low, high = min(low, *values), max(high, *values)
            # Evenly spread dots across the bar (deterministic, no jitter).
            offsets = np.linspace(-0.2, 0.2, len(values)) if len(values) > 1 else np.zeros(1)
            ax.scatter(i + offsets, values, s=12, color="black", zorder=3)
    pad = 0.05 * max(high - low, 1.0)
    ax.set_ylim(low - pad, high + pad)
    ax.axhline(0, color="black", linewidth=0.8)
    ax.set_xticks(x, list(conditions))
    ax.set_ylabel("normalised learning gain")
    ax.set_title("(c) Learning gain by condition")
    return _save(fig, path)


def plot_sweep_factor(
    cells: Sequence[dict[str, Any]], factor: str, others: Sequence[str], path: Path
) -> Path:
    """A design sweep against one factor: Cohen's d with its 95% CI (left) and the children
    per arm for 80% power (right, log scale); one line per combination of the other factors."""
    fig = _figure((10, 4.2))
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for cell in cells:
        groups.setdefault(tuple(cell[o] for o in others), []).append(cell)
    numeric = all(
        isinstance(c[factor], (int, float)) and not isinstance(c[factor], bool) for c in cells
    )
    order = sorted({c[factor] for c in cells}, key=lambda v: v if numeric else str(v))
    for i, (key, rows) in enumerate(groups.items()):
        rows = sorted(rows, key=lambda c: order.index(c[factor]))
        x = [c[factor] if numeric else order.index(c[factor]) for c in rows]
        d = np.array([c["d"] for c in rows], dtype=float)
        low = np.array([c["d_ci_low"] for c in rows], dtype=float)
        high = np.array([c["d_ci_high"] for c in rows], dtype=float)
        label = ", ".join(f"{o} = {v}" for o, v in zip(others, key, strict=True)) or None
        colour = OTHER_COLOURS[i % len(OTHER_COLOURS)] if len(groups) > 1 else ARM_COLOURS["pomdp"]
        left.errorbar(
            x, d, yerr=[d - low, high - d], marker="o", capsize=3, color=colour, label=label
        )
        needed = [np.nan if c["n_for_80"] is None else c["n_for_80"] for c in rows]
        right.plot(x, needed, marker="o", color=colour, label=label)
    left.axhline(0, color="black", linewidth=0.8)
    left.set_xlabel(factor)
    left.set_ylabel("Cohen's d of nlg (POMDP - fixed)")
    left.set_title("Effect size (95% CI)")
    right.axhline(14, color="grey", linestyle="--", linewidth=0.8, label="the paper's 14 per arm")
    right.set_yscale("log")
    right.set_xlabel(factor)
    right.set_ylabel("children per arm for 80% power")
    right.set_title("Required sample size")
    if not numeric:
        for ax in (left, right):
            ax.set_xticks(range(len(order)), [str(v) for v in order])
    right.legend(fontsize=8)
    if len(groups) > 1:
        left.legend(fontsize=8)
    return _save(fig, path)


def plot_calibration(
    targets: Sequence[str],
    start: Sequence[float],
    fitted: Sequence[float],
    path_values: Sequence[float],
    path: Path,
) -> Path:
    """A calibration at a glance. Left: each target's distance ((simulated - published) / se)
    at the start and fitted, clipped at ±10, with the ±2 band; right: the objective at each
    evaluation and the best so far (the optimiser's path)."""
    fig = _figure((11.0, 0.32 * len(targets) + 2.0))
    ax, path_ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1.0]})
    y = np.arange(len(targets))[::-1]
    clip = 10.0
    ax.axvspan(-2, 2, color="#e8f0e8", zorder=0)
    ax.axvline(0, color="#555555", lw=0.8)
    ax.scatter(
        np.clip(start, -clip, clip),
        y,
        marker="o",
        facecolors="none",
        edgecolors="#8c8c8c",
        label="start",
    )
    ax.scatter(np.clip(fitted, -clip, clip), y, marker="o", color="#1f77b4", label="fitted")
    ax.set_yticks(y, list(targets), fontsize=7)
    ax.set_xlim(-clip - 0.5, clip + 0.5)
    ax.set_xlabel("(simulated - published) / se   (clipped at ±10; band ±2)")
    ax.legend(loc="lower right", fontsize=8)
    j = np.asarray(path_values, dtype=float)
    steps = np.arange(1, j.size + 1)
    path_ax.plot(steps, j, ".", color="#bbbbbb", ms=3, label="evaluation")
    path_ax.plot(steps, np.minimum.accumulate(j), color="#1f77b4", label="best so far")
    path_ax.set_yscale("log")
    path_ax.set_xlabel("evaluation")
    path_ax.set_ylabel("J (sum of squared distances)")
    path_ax.legend(fontsize=8)
    return _save(fig, path)

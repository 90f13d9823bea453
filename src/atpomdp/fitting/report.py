"""The fit report: likelihoods, every fitted value with its interval, what moved, what was held,
and the held-out comparison; as Markdown for people and JSON for programs (the dashboard)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from atpomdp.fitting.estimator import ATPOMDPEstimator
from atpomdp.fitting.evaluate import BKT_MISSING, HeldOutScore
from atpomdp.fitting.parameters import FITTABLE_FIELDS, HELD_REASONS, Estimate

#: How many of the entries that moved most the report names.
TOP_MOVERS = 5


@dataclass(frozen=True)
class FitReport:
    """What ``atpomdp fit`` reports (the JSON form is :meth:`to_dict`)."""

    start: str
    method: str
    intervals: str | None
    confidence: float
    children: int
    attempts: int
    free_parameters: int
    nuisance_parameters: int
    loglik: float
    start_loglik: float
    aic: float
    bic: float
    iterations: int
    passes: int
    seconds: float
    estimates: list[Estimate]
    held: dict[str, str]
    initial_knowledge: list[list[float]]
    initial_engagement: float | None
    held_out: list[HeldOutScore] = field(default_factory=list)
    folds: int | None = None

    @classmethod
    def from_estimator(
        cls,
        estimator: ATPOMDPEstimator,
        start_name: str,
        held_out: list[HeldOutScore] | None = None,
        folds: int | None = None,
    ) -> FitReport:
        space = estimator.space_
        held = {name: reason for name, reason in HELD_REASONS.items()}
        for name in ("action_prob_knowledge_gain_mult", "action_prob_engagement_gain_mult"):
            if name in space.free:
                held[f"{name}[0]"] = (
                    "the no-action multiplier anchors the scale (only base x multiplier is "
                    "identified)"
                )
        for name in FITTABLE_FIELDS:
            if name not in space.free:
                held[name] = "not freed (--free)"
        initial = estimator.initial_distribution_
        knowledge = space.layout.knowledge_marginal(initial)  # (level, K)
        engaged = (
            float(space.layout.engagement_marginal(initial)[0, 1])
            if space.initial_mode == "fit"
            else None
        )
        return cls(
            start=start_name,
            method=estimator.method,
            intervals=estimator.intervals,
            confidence=estimator.confidence,
            children=estimator.n_children_,
            attempts=estimator.n_attempts_,
            free_parameters=space.n_file_parameters,
            nuisance_parameters=space.size - space.n_file_parameters,
            loglik=float(estimator.loglik_),
            start_loglik=float(estimator.start_loglik_),
            aic=float(estimator.aic_),
            bic=float(estimator.bic_),
            iterations=int(estimator.n_iter_),
            passes=int(estimator.n_passes_),
            seconds=float(estimator.fit_seconds_),
            estimates=list(estimator.estimates_),
            held=held,
            initial_knowledge=[[float(x) for x in row] for row in knowledge],
            initial_engagement=engaged,
            held_out=list(held_out or []),
            folds=folds,
        )

    def movers(self) -> list[Estimate]:
        """The entries that moved most, by the change on the interval scale (logit / log)."""
        return sorted(
            self.estimates,
            key=lambda e: -abs(_display(e.field, e.fitted) - _display(e.field, e.start)),
        )[:TOP_MOVERS]

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["movers"] = [e.name for e in self.movers()]
        return _finite(data)

    def to_markdown(self) -> str:
        pct = f"{self.confidence:.0%}"
        lines = [
            "# AT-POMDP fit",
            "",
            f"Start: `{self.start}`. {self.children} children, {self.attempts} attempts. Method: "
            f"{self.method} "
            f"maximum likelihood ({self.iterations} iterations, {self.passes} forward-backward "
            f"passes, {self.seconds:.1f} s).",
            "",
            "| | log-likelihood | AIC | BIC |",
            "|---|---|---|---|",
            f"| fitted ({self.free_parameters} file entries + {self.nuisance_parameters} for "
            "where children start) "
            f"| {self.loglik:.1f} | {self.aic:.1f} | {self.bic:.1f} |",
            f"| start | {self.start_loglik:.1f} | | |",
            "",
            f"## Fitted values ({pct} intervals: {self.intervals or 'none'})",
            "",
            "| entry | start | fitted | interval | moved |",
            "|---|---|---|---|---|",
        ]
        for e in self.estimates:
            interval = "" if e.low is None or e.high is None else f"[{e.low:.4g}, {e.high:.4g}]"
            moved = _display(e.field, e.fitted) - _display(e.field, e.start)
            lines.append(
                f"| `{e.name}` | {e.start:.4g} | {e.fitted:.4g} | {interval} | {moved:+.2f} |"
            )
        lines += [
            "",
            "*moved*: change on the logit scale (probabilities) or the log scale (multipliers).",
            "",
            "Moved most: "
            + ", ".join(f"`{e.name}` ({e.start:.4g} → {e.fitted:.4g})" for e in self.movers())
            + ".",
            "",
            "## Held from the start file",
            "",
        ]
        lines += [f"- `{name}`: {reason}" for name, reason in self.held.items()]
        lines += [
            "",
            "## Where children start (nuisance, not in the parameter file)",
            "",
            "| pretest level | "
            + " | ".join(f"P(K{k})" for k in range(len(self.initial_knowledge)))
            + " |",
            "|---|" + "---|" * len(self.initial_knowledge),
        ]
        for level, row in enumerate(self.initial_knowledge):
            lines.append(f"| {level} | " + " | ".join(f"{p:.3f}" for p in row) + " |")
        if self.initial_engagement is not None:
            lines += ["", f"P(engaged at the start) = {self.initial_engagement:.3f}."]
        if self.held_out:
            lines += [
                "",
                f"## Held-out comparison ({self.folds}-fold over children)",
                "",
                "| model | next-observation log-loss | correctness log-loss | correctness AUC |",
                "|---|---|---|---|",
            ]
            for s in self.held_out:
                lines.append(
                    f"| {s.model} | {s.observation_logloss:.4f} | {s.correct_logloss:.4f} | "
                    f"{s.correct_auc:.4f} |"
                )
            lines += [
                "",
                "Observation log-loss over the attempts past the speed rule's warm-up; pyBKT and "
                "majority predict",
                "correctness only, spread over the speeds by the training children's frequencies.",
            ]
            if all(s.model != "pyBKT" for s in self.held_out):
                lines += ["", BKT_MISSING]
        return "\n".join(lines) + "\n"

    def write(self, directory: Path) -> tuple[Path, Path]:
        directory.mkdir(parents=True, exist_ok=True)
        md, js = directory / "fit-report.md", directory / "fit-report.json"
        md.write_text(self.to_markdown(), encoding="utf-8")
        js.write_text(json.dumps(self.to_dict(), indent=2), encoding="utf-8")
        return md, js


def _display(field_name: str, value: float) -> float:
    value = min(max(value, 1e-12), 1e12 if field_name.startswith("action_") else 1 - 1e-12)
    return math.log(value) if field_name.startswith("action_") else math.log(value / (1 - value))


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: they become ``None``."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value

"""The parameter file's fields as one unconstrained vector, for fitting.

Which fields can be learned from an event log, and how each is kept valid:

- probabilities (``prob_engagement_loss``, ``prob_correct_answer``,
  ``prob_correct_answer_after_1_attempt``, ``prob_drop_for_low_engagement``): a logit each;
- a base probability and its per-action multipliers (``prob_knowledge_gain`` with
  ``action_prob_knowledge_gain_mult``, ``prob_engagement_gain`` with
  ``action_prob_engagement_gain_mult``): only the products enter the model, so the no-action
  multiplier is held as the scale's anchor (1.0 in both published files) and the others are
  free. The product must stay a probability, as the parameter file's validation demands: the
  base entries are ``cap * sigmoid`` with ``cap = 1 / max(held multipliers)``, and the free
  multipliers ``sigmoid / max(base)``, so no product can pass 1;
- the speed distributions (``prob_speeds_for_high_engagement``, ``..._low_...``): the model
  normalises them, so they are fitted on the simplex (softmax, the start's largest entry as
  reference) and written normalised.

Held, never fitted: rewards and discount (the log says nothing about them: they are the
planner's, not the child's), the label lists, ``action_speed_multipliers`` (confounded with
the speed distributions; 1.0 throughout in both files), and the multipliers' anchors.

Besides the file's fields the fit has nuisance parameters the file has no place for: where
children start, P(knowledge | pretest level) and P(engaged), before the first attempt
(``initial="fit"``), or the tutor's deployed initial belief held fixed (``initial="deployed"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from atpomdp.domain.model import A0R, PROBABILITY_FIELDS, StateLayout, deployed_initial_belief
from atpomdp.domain.params import ATPOMDPParams

InitialMode = Literal["fit", "deployed"]

#: Fields a fit may free, in the file's order of meaning: every field of T and O but the speed
#: multipliers, which the fit holds (see ``HELD_REASONS``).
FITTABLE_FIELDS = tuple(name for name in PROBABILITY_FIELDS if name != "action_speed_multipliers")
#: Freed when the caller names none: every fittable field.
DEFAULT_FREE = FITTABLE_FIELDS
_PROBABILITY_LISTS = (
    "prob_engagement_loss",
    "prob_correct_answer",
    "prob_correct_answer_after_1_attempt",
    "prob_drop_for_low_engagement",
)
_GAINS = (
    ("prob_knowledge_gain", "action_prob_knowledge_gain_mult"),
    ("prob_engagement_gain", "action_prob_engagement_gain_mult"),
)
_SIMPLEX = ("prob_speeds_for_high_engagement", "prob_speeds_for_low_engagement")
#: Probabilities are started no closer to 0 or 1 than this (a logit must be finite).
EDGE = 1e-4
#: Reasons for the fields that are never fitted.
HELD_REASONS = {
    "discount": "not identifiable from a log: the planner's discount, not the child's behaviour",
    "knowledge_reward": "not identifiable from a log: a reward is the planner's choice",
    "engagement_reward": "not identifiable from a log: a reward is the planner's choice",
    "end_state_remain_reward": "not identifiable from a log: a reward is the planner's choice",
    "action_rewards": "not identifiable from a log: a reward is the planner's choice",
    "reward_for_first_attempt_actions": "not identifiable from a log: a reward is the planner's "
    "choice",
    "action_speed_multipliers": "confounded with the speed distributions (each row's scale is "
    "free); kept",
}


def _sigmoid(x: Any, xp: Any) -> Any:
    return 1.0 / (1.0 + xp.exp(-xp.clip(x, -700.0, 700.0)))


def _smooth_max(values: Any, xp: Any) -> Any:
    """A smooth upper bound on ``max(values)`` (the 32-norm, at most 4.5% above the max for 4
    entries): a plain max has a kink where entries are equal (all 0.33 in the published
    files), which stalls a quasi-Newton optimiser."""
    return xp.sum(values**32) ** (1.0 / 32)


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=float), EDGE, 1.0 - EDGE)
    return np.log(p) - np.log1p(-p)


@dataclass(frozen=True)
class Estimate:
    """One fitted entry: ``name`` is ``field[i]`` (or ``field`` for a scalar)."""

    name: str
    field: str
    start: float
    fitted: float
    se: float | None
    low: float | None
    high: float | None


class ParameterSpace:
    """The free entries of a parameter file (and the initial-state nuisance) as a vector ``theta``.

    ``theta`` is unconstrained; :meth:`arrays` maps it (differentiably, with ``xp`` numpy or
    ``autograd.numpy``) to the model's probability arrays and the initial distribution by
    pretest level, :meth:`params` to a validated parameter file.
    """

    def __init__(
        self, start: ATPOMDPParams, free: Sequence[str] = DEFAULT_FREE, initial: InitialMode = "fit"
    ) -> None:
        unknown = [f for f in free if f not in FITTABLE_FIELDS]
        if unknown:
            raise ValueError(
                f"The 'free' fields of a fit must be among {', '.join(FITTABLE_FIELDS)}. Got "
                f"{unknown} instead."
            )
        if initial not in ("fit", "deployed"):
            raise ValueError(
                f"The 'initial' of a fit must be 'fit' or 'deployed'. Got {initial!r} instead."
            )
        self.start = start
        self.free = tuple(f for f in FITTABLE_FIELDS if f in free)
        self.initial_mode = initial
        self.n_knowledge = len(start.knowledge_states)
        self.layout = StateLayout.of(start)
        self._start_arrays = {
            name: np.asarray(getattr(start, name), dtype=float) for name in PROBABILITY_FIELDS
        }
        self._slices: dict[str, slice] = {}
        pieces: list[np.ndarray] = []

        def add(name: str, values: np.ndarray) -> None:
            offset = sum(len(p) for p in pieces)
            self._slices[name] = slice(offset, offset + len(values))
            pieces.append(np.asarray(values, dtype=float).ravel())

        s = self._start_arrays
        for name in self.free:
            if name in _PROBABILITY_LISTS:
                add(name, _logit(np.atleast_1d(s[name])))
            elif name in _SIMPLEX:
                probs = s[name] / s[name].sum()
                ref = int(np.argmax(probs))
                logits = np.log(np.clip(probs, EDGE, None)) - np.log(probs[ref])
                add(name, np.delete(logits, ref))
        for base, mult in _GAINS:
            base_cap, mult_cap = self._caps(base, mult)
            if base in self.free:
                add(base, _logit(s[base] / base_cap))
            if mult in self.free:
                add(mult, _logit(s[mult][1:] / mult_cap))
        if initial == "fit":
            k = self.n_knowledge
            start_k = self.layout.knowledge_marginal(
                np.array([deployed_initial_belief(start, level) for level in range(k)])
            )
            logits = np.log(np.clip(start_k, EDGE, None))
            logits -= np.diag(logits)[:, None]
            add("initial_knowledge", logits[~np.eye(k, dtype=bool)])
            add("initial_engagement", _logit(np.array([0.9])))
        self.theta0 = np.concatenate(pieces) if pieces else np.zeros(0)

    def _caps(self, base: str, mult: str) -> tuple[float, float]:
        """The start's bounds: base entries below 1 / max(held multipliers), multipliers below 1 /
        max(base)."""
        s = self._start_arrays
        return self._base_cap(mult), 1.0 / float(_smooth_max(s[base], np))

    def _base_cap(self, mult: str) -> float:
        """Base entries stay below 1 / max(held multipliers) (and below 1)."""
        held = self._start_arrays[mult][:1] if mult in self.free else self._start_arrays[mult]
        return 1.0 / max(float(held.max()), 1.0)

    @property
    def size(self) -> int:
        return int(self.theta0.shape[0])

    @property
    def n_file_parameters(self) -> int:
        """Entries of the parameter file that the fit moves (the nuisance not counted)."""
        return sum(
            sl.stop - sl.start
            for name, sl in self._slices.items()
            if not name.startswith("initial_")
        )

    # ------------------------------------------------------------------ the map
    def arrays(self, theta: Any, xp: Any = np) -> tuple[dict[str, Any], Any]:
        """``(fields, initial)``: the model's probability arrays and ``initial[level, s]``."""
        out: dict[str, Any] = dict(self._start_arrays)
        sl = self._slices
        for name in self.free:
            if name in _PROBABILITY_LISTS:
                value = _sigmoid(theta[sl[name]], xp)
                out[name] = value if self._start_arrays[name].ndim else xp.reshape(value, ())
            elif name in _SIMPLEX:
                start = self._start_arrays[name]
                ref = int(np.argmax(start / start.sum()))
                logits = theta[sl[name]]
                full = xp.concatenate([logits[:ref], xp.zeros(1), logits[ref:]])
                weights = xp.exp(full - xp.max(full))
                out[name] = weights / xp.sum(weights)
        for base, mult in _GAINS:
            if base in self.free:
                out[base] = self._base_cap(mult) * _sigmoid(theta[sl[base]], xp)
            if mult in self.free:
                anchor = self._start_arrays[mult][:1]
                free_mult = _sigmoid(theta[sl[mult]], xp) / _smooth_max(out[base], xp)
                out[mult] = xp.concatenate([anchor, free_mult])
        return out, self._initial(theta, xp)

    def _initial(self, theta: Any, xp: Any) -> Any:
        k = self.n_knowledge
        if self.initial_mode == "deployed":
            return np.array([deployed_initial_belief(self.start, level) for level in range(k)])
        off = ~np.eye(k, dtype=bool)
        # Scatter the off-diagonal logits into a (K, K) matrix with zeros on the diagonal.
        scatter = np.zeros((k * k, int(off.sum())))
        scatter[np.flatnonzero(off.ravel()), np.arange(int(off.sum()))] = 1.0
        logits = xp.reshape(xp.dot(scatter, theta[self._slices["initial_knowledge"]]), (k, k))
        weights = xp.exp(logits - xp.max(logits, axis=1, keepdims=True))
        p_knowledge = weights / xp.sum(weights, axis=1, keepdims=True)  # (level, K)
        engaged = _sigmoid(theta[self._slices["initial_engagement"]], xp)  # (1,)
        p_engagement = xp.concatenate([1.0 - engaged, engaged])  # (E,)
        layout = self.layout
        on_first = (np.arange(layout.n_attempt) == A0R).astype(float)
        # (level, knowledge, engagement, attempt): the layout's grid, flattened to its states
        joint = (
            xp.reshape(p_knowledge, (k, k, 1, 1))
            * xp.reshape(p_engagement, (1, 1, 2, 1))
            * on_first
        )
        return xp.reshape(joint, (k, layout.n_states))

    def params(self, theta: np.ndarray) -> ATPOMDPParams:
        """The parameter file for ``theta``: the start with the free fields replaced."""
        fields, _ = self.arrays(np.asarray(theta, dtype=float))
        data = self.start.model_dump()
        for name in self.free:
            value = np.asarray(fields[name], dtype=float)
            data[name] = float(value) if value.ndim == 0 else [float(x) for x in value]
        return ATPOMDPParams.model_validate(data)

    def initial_distribution(self, theta: np.ndarray) -> np.ndarray:
        """``initial[level, s]``: where a child with that pretest level starts."""
        return np.asarray(self._initial(np.asarray(theta, dtype=float), np))

    # ------------------------------------------------------------------ reading the entries
    def entry_names(self) -> list[tuple[str, str]]:
        """``(name, field)`` of every fitted file entry, in :meth:`natural` order."""
        names: list[tuple[str, str]] = []
        for name in self.free:
            start = self._start_arrays[name]
            if start.ndim == 0:
                names.append((name, name))
            else:
                names.extend(
                    (f"{name}[{i}]", name) for i in range(start.shape[0]) if not _anchored(name, i)
                )
        return names

    def natural(self, theta: Any, xp: Any = np) -> Any:
        """The fitted file entries as one vector, on the scale where intervals are built
        (logit for probabilities, log for multipliers): see :meth:`entry_names`."""
        fields, _ = self.arrays(theta, xp)
        return self._on_display(fields, xp)

    def natural_of(self, params: ATPOMDPParams) -> np.ndarray:
        """The same entries of another parameter file (a known truth, another start) on the
        same scale as :meth:`natural`, so that fits from different starts compare entry by
        entry."""
        fields = {name: np.asarray(getattr(params, name), dtype=float) for name in self.free}
        for name in _SIMPLEX:
            if name in fields:
                fields[name] = fields[name] / fields[name].sum()
        return np.asarray(self._on_display(fields, np))

    def _on_display(self, fields: dict[str, Any], xp: Any) -> Any:
        parts = []
        for name in self.free:
            value = xp.reshape(fields[name], (-1,))
            if name.startswith("action_"):
                parts.append(xp.log(value[1:]))
            else:
                parts.append(xp.log(value) - xp.log(1.0 - value))
        return xp.concatenate(parts) if parts else np.zeros(0)

    def start_values(self) -> np.ndarray:
        values: list[float] = []
        for name in self.free:
            start = np.atleast_1d(self._start_arrays[name])
            if name in _SIMPLEX:
                start = start / start.sum()
            values.extend(float(v) for i, v in enumerate(start) if not _anchored(name, i))
        return np.array(values)


def _anchored(name: str, index: int) -> bool:
    return name.startswith("action_") and index == 0


def from_display(name: str, value: np.ndarray) -> np.ndarray:
    """Back from the interval scale of :meth:`ParameterSpace.natural` to the file's values."""
    value = np.clip(np.asarray(value, dtype=float), -700.0, 700.0)  # exp stays finite
    if name.startswith("action_"):
        return np.exp(value)
    return 1.0 / (1.0 + np.exp(-value))

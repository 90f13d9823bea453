"""Exact Bayesian belief updates."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP


class ImpossibleObservationError(ValueError):
    """The observation has probability 0 under the belief and action."""

    def __init__(self, belief: np.ndarray, action: int, observation: int, labels: str = "") -> None:
        self.belief = np.array(belief, copy=True)
        self.action = action
        self.observation = observation
        super().__init__(
            f"observation {observation}{labels} is impossible after action {action} "
            f"from belief {np.array2string(self.belief, precision=4, separator=', ')}"
        )


def update_belief(
    model: TabularPOMDP, belief: np.ndarray, action: int, observation: int
) -> np.ndarray:
    """b'(s') ∝ O[a, s', o] · Σ_s T[a, s, s'] b(s).

    ``action`` and ``observation`` are indices (labels are accepted too); an index out of range
    raises ``KeyError`` rather than wrapping around. Raises :class:`ImpossibleObservationError`
    when Pr(o | b, a) = 0.
    """
    action = model.index("action", action)
    observation = model.index("observation", observation)
    unnormalised = (belief @ model.T[action]) * model.O[action, :, observation]
    total = unnormalised.sum()
    if not total > 0.0:
        raise ImpossibleObservationError(
            belief,
            action,
            observation,
            f" ({model.observations[observation]!r}, action {model.actions[action]!r})",
        )
    posterior: np.ndarray = unnormalised / total
    return posterior


def observation_probabilities(model: TabularPOMDP, belief: np.ndarray, action: int) -> np.ndarray:
    """Pr(o | b, a), shape (O,)."""
    probabilities: np.ndarray = (belief @ model.T[action]) @ model.O[action]
    return probabilities


@dataclass
class BeliefUpdate:
    """One update: the action taken, what was observed and the belief after it."""

    action: int
    observation: int
    belief: np.ndarray


@dataclass
class BeliefTracker:
    """Holds the current belief over a model's states and the history of updates."""

    model: TabularPOMDP
    belief: np.ndarray = field(default=None)  # type: ignore[arg-type]  # None: start at b0
    history: list[BeliefUpdate] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.belief = self._checked(self.belief)

    def _checked(self, belief: np.ndarray | None) -> np.ndarray:
        """A float copy of ``belief`` (the model's b0 when None), which must be a distribution."""
        if belief is None:
            return np.array(self.model.b0, dtype=float)
        b = np.array(belief, dtype=float)
        if (
            b.shape != (self.model.n_states,)
            or not np.isfinite(b).all()
            or (b < 0).any()
            or abs(b.sum() - 1.0) > 1e-9
        ):
            raise ValueError(
                f"belief must be a distribution over {self.model.n_states} states; got {b}"
            )
        return b

    def update(self, action: int | str, observation: int | str) -> np.ndarray:
        """Bayes-update the belief on ``action`` then ``observation`` (labels or indices).

        On :class:`ImpossibleObservationError` the belief and history are left unchanged.
        """
        a = self.model.index("action", action)
        o = self.model.index("observation", observation)
        self.belief = update_belief(self.model, self.belief, a, o)
        self.history.append(BeliefUpdate(a, o, self.belief.copy()))
        return self.belief

    def reset(self, belief: np.ndarray | None = None) -> None:
        """Start again from ``belief`` (the model's b0 when None) with an empty history."""
        self.belief = self._checked(belief)
        self.history.clear()

"""The tabular POMDP, validated once when it is built."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

#: Tolerance on every probability row's sum.
PROBABILITY_TOLERANCE = 1e-9


class ModelValidationError(ValueError):
    """A model array or label set is not a valid POMDP; the message names array and index."""


@dataclass(frozen=True, eq=False)
class TabularPOMDP:
    """A finite POMDP with explicit arrays.

    Attributes
    ----------
    T : ndarray, shape (A, S, S)
        ``T[a, s, s']`` = Pr(s' | s, a).
    O : ndarray, shape (A, S, O)
        ``O[a, s', o]`` = Pr(o | s', a).
    R : ndarray, shape (A, S, S, O)
        ``R[a, s, s', o]``, the reward of one step. A 2-D ``(A, S)`` or 3-D ``(A, S, S)``
        array may be given; it is broadcast over the missing trailing axes as a read-only
        view, so a reward that does not depend on s' or o costs no (A, S, S, O) array.
    b0 : ndarray, shape (S,)
        The initial belief.
    discount : float
        In [0, 1).
    states, actions, observations : tuple of str
        Unique labels, one per index.
    """

    T: np.ndarray
    O: np.ndarray
    R: np.ndarray
    b0: np.ndarray
    discount: float
    states: tuple[str, ...] = field(default=())
    actions: tuple[str, ...] = field(default=())
    observations: tuple[str, ...] = field(default=())
    _R_compact: np.ndarray = field(init=False, repr=False)  # R before broadcasting

    def __post_init__(self) -> None:
        T = _float_array("T", self.T, ndim=3)
        O = _float_array("O", self.O, ndim=3)
        n_actions, n_states, n_states2 = T.shape
        if n_states != n_states2 or 0 in T.shape:
            raise ModelValidationError(
                f"T must have shape (A, S, S) with A, S >= 1; got {T.shape}."
            )
        if O.shape[:2] != (n_actions, n_states) or O.shape[2] == 0:
            raise ModelValidationError(
                f"O must have shape (A={n_actions}, S={n_states}, O) with O >= 1; got {O.shape}."
            )
        n_obs = O.shape[2]
        R = _float_array("R", _compact_reward(self.R), ndim=None)
        if R.ndim == 2:
            R = R[:, :, None, None]
        elif R.ndim == 3:
            R = R[:, :, :, None]
        expected_r = (n_actions, n_states, n_states, n_obs)
        if (
            R.ndim != 4
            or any(r not in (1, e) for r, e in zip(R.shape, expected_r))
            or R.shape[:2] != expected_r[:2]
        ):
            raise ModelValidationError(
                f"R must have shape (A, S), (A, S, S) or (A, S, S, O) = {expected_r}; got "
                f"{np.shape(self.R)}."
            )
        compact_r = R
        R = np.broadcast_to(R, expected_r)  # a read-only view: no copy along the missing axes
        b0 = _float_array("b0", self.b0, ndim=1)
        if b0.shape != (n_states,):
            raise ModelValidationError(f"b0 must have shape (S={n_states},); got {b0.shape}.")
        _check_distributions("T", T)
        _check_distributions("O", O)
        _check_distributions("b0", b0[None, :], index_prefix=False)
        try:
            discount = float(self.discount)
        except (TypeError, ValueError):
            discount = float("nan")
        if not (0.0 <= discount < 1.0):
            raise ModelValidationError(
                f"The discount must be a float in [0, 1). Got {self.discount!r} instead."
            )
        states = _labels("states", self.states, n_states, "s")
        actions = _labels("actions", self.actions, n_actions, "a")
        observations = _labels("observations", self.observations, n_obs, "o")
        for name, value in (("T", T), ("O", O), ("R", R), ("b0", b0)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        compact_r.setflags(write=False)
        object.__setattr__(self, "_R_compact", compact_r)
        object.__setattr__(self, "discount", discount)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "observations", observations)

    @property
    def n_states(self) -> int:
        return int(self.T.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_observations(self) -> int:
        return int(self.O.shape[2])

    @cached_property
    def R_as(self) -> np.ndarray:
        """Expected immediate reward, shape (A, S): sum over s', o of T * O * R."""
        R = self._R_compact
        if R.shape[2] == 1 and R.shape[3] == 1:
            out = np.array(R[:, :, 0, 0])
        elif R.shape[3] == 1:
            out = np.einsum("ast,ast->as", self.T, R[:, :, :, 0])
        else:
            out = np.einsum("ast,ato,asto->as", self.T, self.O, R)
        out.setflags(write=False)
        return out

    @cached_property
    def R_ass(self) -> np.ndarray:
        """Reward averaged over observations, shape (A, S, S'): sum over o of O[a, s', o] R."""
        R = self._R_compact
        if R.shape[3] == 1:
            out = np.array(np.broadcast_to(R[:, :, :, 0], self.T.shape))
        else:
            out = np.einsum("ato,asto->ast", self.O, R)
        out.setflags(write=False)
        return out

    @cached_property
    def TO(self) -> np.ndarray:
        """Joint step probabilities, shape (A, O, S, S'): ``T[a, s, s'] * O[a, s', o]``."""
        out = np.ascontiguousarray(np.einsum("ast,ato->aost", self.T, self.O))
        out.setflags(write=False)
        return out

    def index(self, kind: str, label: str | int) -> int:
        """Index of a state / action / observation given by label or index."""
        labels: tuple[str, ...] = getattr(
            self, {"state": "states", "action": "actions", "observation": "observations"}[kind]
        )
        if isinstance(label, (int, np.integer)):
            if not 0 <= int(label) < len(labels):
                raise KeyError(f"{kind} index {label} out of range 0..{len(labels) - 1}")
            return int(label)
        try:
            return labels.index(label)
        except ValueError:
            raise KeyError(f"unknown {kind} {label!r}; known: {', '.join(labels)}") from None

    def with_initial_belief(self, b0: np.ndarray) -> TabularPOMDP:
        """The same model with another initial belief."""
        return TabularPOMDP(
            self.T, self.O, self.R, b0, self.discount, self.states, self.actions, self.observations
        )

    def allclose(self, other: TabularPOMDP, atol: float = 1e-12) -> bool:
        """Whether two models have the same labels and arrays within ``atol``."""
        return (
            self.states == other.states
            and self.actions == other.actions
            and self.observations == other.observations
            and abs(self.discount - other.discount) <= atol
            and all(
                np.allclose(getattr(self, n), getattr(other, n), rtol=0.0, atol=atol)
                for n in ("T", "O", "R", "b0")
            )
        )


def _float_array(name: str, value: object, ndim: int | None) -> np.ndarray:
    """A float copy of ``value`` (so the model owns its arrays), checked for rank and finiteness."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelValidationError(f"{name} must be a numeric array; {exc}.") from None
    if ndim is not None and array.ndim != ndim:
        raise ModelValidationError(f"{name} must be {ndim}-dimensional; got shape {array.shape}.")
    _check_finite(name, array)
    return array


def _compact_reward(value: object) -> object:
    """``value`` without the axes a broadcast view repeats (stride 0), so a model rebuilt from
    another model's ``R`` does not materialise the (A, S, S, O) array."""
    if isinstance(value, np.ndarray) and value.ndim == 4:
        for axis in (2, 3):
            if value.strides[axis] == 0 and value.shape[axis] > 1:
                value = value[(slice(None),) * axis + (slice(0, 1),)]
    return value


def _index_text(idx: tuple[int, ...]) -> str:
    return ", ".join(str(i) for i in idx)


def _check_finite(name: str, array: np.ndarray) -> None:
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        raise ModelValidationError(
            f"{name}[{_index_text(idx)}] is {float(array[idx])!r}; every entry must be finite."
        )


def _check_distributions(name: str, array: np.ndarray, index_prefix: bool = True) -> None:
    """Every row along the last axis must be non-negative and sum to 1."""
    negative = np.argwhere(array < 0)
    if negative.size:
        idx = tuple(int(i) for i in negative[0])
        shown = idx if index_prefix else idx[1:]
        raise ModelValidationError(
            f"{name}[{_index_text(shown)}] is {float(array[idx])!r}; probabilities must be >= 0."
        )
    sums = array.sum(axis=-1)
    off = np.argwhere(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE)
    if off.size:
        idx = tuple(int(i) for i in off[0])
        where = f"{name}[{_index_text(idx)}, :]" if index_prefix else name
        raise ModelValidationError(
            f"{where} sums to {float(sums[idx])!r}; a probability row must sum to 1 within "
            f"{PROBABILITY_TOLERANCE}."
        )


def _labels(name: str, labels: Sequence[str], n: int, prefix: str) -> tuple[str, ...]:
    if not labels:
        return tuple(f"{prefix}{i}" for i in range(n))
    labels = tuple(str(x) for x in labels)
    if len(labels) != n:
        raise ModelValidationError(f"{name} has {len(labels)} labels for {n} indices.")
    seen: set[str] = set()
    for i, label in enumerate(labels):
        if label in seen:
            raise ModelValidationError(f"{name}[{i}] = {label!r} is a duplicate label.")
        seen.add(label)
    return labels

"""A POMDP stored in proportion to its nonzeros, for models too large for dense arrays.

Most real models are sparse: a state has a handful of successors and a few possible
observations. :class:`SparsePOMDP` keeps, per action ``a``,

- ``T[a]``: a CSR matrix of shape (S, S), ``T[a][s, s'] = Pr(s' | s, a)``;
- ``O[a]``: a CSR matrix of shape (S, O), ``O[a][s', o] = Pr(o | s', a)``;

and the expected immediate reward ``R_as`` of shape (A, S) (all that a solver or a Monte-Carlo
estimate of a value needs). The solvers convert a :class:`TabularPOMDP` with
:func:`as_sparse`; the ``.pomdpx`` reader builds a :class:`SparsePOMDP` directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from atpomdp.pomdp.model import (
    PROBABILITY_TOLERANCE,
    ModelValidationError,
    TabularPOMDP,
    _labels,
)

__all__ = ["SparsePOMDP", "as_sparse"]


@dataclass(frozen=True, eq=False)
class SparsePOMDP:
    """A finite POMDP with sparse transition and observation matrices (see the module notes).

    Attributes
    ----------
    T : tuple of scipy.sparse.csr_matrix, one (S, S) matrix per action
    O : tuple of scipy.sparse.csr_matrix, one (S, O) matrix per action
    R_as : ndarray, shape (A, S)
        Expected immediate reward of taking action a in state s.
    b0 : ndarray, shape (S,)
    discount : float in [0, 1)
    states, actions, observations : tuple of str
    """

    T: tuple[sp.csr_matrix, ...]
    O: tuple[sp.csr_matrix, ...]
    R_as: np.ndarray
    b0: np.ndarray
    discount: float
    states: tuple[str, ...] = field(default=())
    actions: tuple[str, ...] = field(default=())
    observations: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.T or len(self.T) != len(self.O):
            raise ModelValidationError(
                f"T and O need one matrix per action; got {len(self.T)} and {len(self.O)}."
            )
        T = tuple(_csr(f"T[{a}]", m) for a, m in enumerate(self.T))
        O = tuple(_csr(f"O[{a}]", m) for a, m in enumerate(self.O))
        n_actions, n_states, n_obs = len(T), T[0].shape[0], O[0].shape[1]
        for a in range(n_actions):
            if T[a].shape != (n_states, n_states):
                raise ModelValidationError(
                    f"T[{a}] must have shape (S, S) = ({n_states}, {n_states}); got {T[a].shape}."
                )
            if O[a].shape != (n_states, n_obs):
                raise ModelValidationError(
                    f"O[{a}] must have shape (S, O) = ({n_states}, {n_obs}); got {O[a].shape}."
                )
            _check_rows(f"T[{a}]", T[a])
            _check_rows(f"O[{a}]", O[a])
        R = np.array(self.R_as, dtype=float)
        if R.shape != (n_actions, n_states) or not np.isfinite(R).all():
            raise ModelValidationError(
                f"R_as must be a finite (A, S) = ({n_actions}, {n_states}) array; got shape "
                f"{R.shape}."
            )
        b0 = np.array(self.b0, dtype=float)
        if b0.shape != (n_states,) or (b0 < 0).any() or abs(b0.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise ModelValidationError(
                f"b0 must be a probability vector over the {n_states} states."
            )
        discount = float(self.discount)
        if not 0.0 <= discount < 1.0:
            raise ModelValidationError(
                f"The discount must be a float in [0, 1). Got {self.discount!r} instead."
            )
        R.setflags(write=False)
        b0.setflags(write=False)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "O", O)
        object.__setattr__(self, "R_as", R)
        object.__setattr__(self, "b0", b0)
        object.__setattr__(self, "discount", discount)
        object.__setattr__(self, "states", _labels("states", self.states, n_states, "s"))
        object.__setattr__(self, "actions", _labels("actions", self.actions, n_actions, "a"))
        object.__setattr__(
            self, "observations", _labels("observations", self.observations, n_obs, "o")
        )

    @property
    def n_states(self) -> int:
        return int(self.T[0].shape[0])

    @property
    def n_actions(self) -> int:
        return len(self.T)

    @property
    def n_observations(self) -> int:
        return int(self.O[0].shape[1])

    @property
    def nbytes(self) -> int:
        """Bytes held by the model's arrays."""
        matrices = sum(
            m.data.nbytes + m.indices.nbytes + m.indptr.nbytes for m in (*self.T, *self.O)
        )
        return int(matrices + self.R_as.nbytes + self.b0.nbytes)

    @classmethod
    def from_tabular(cls, model: TabularPOMDP) -> SparsePOMDP:
        return cls(
            T=tuple(sp.csr_matrix(model.T[a]) for a in range(model.n_actions)),
            O=tuple(sp.csr_matrix(model.O[a]) for a in range(model.n_actions)),
            R_as=np.array(model.R_as),
            b0=model.b0,
            discount=model.discount,
            states=model.states,
            actions=model.actions,
            observations=model.observations,
        )

    def to_tabular(self) -> TabularPOMDP:
        """The same model with dense arrays (only sensible for small models)."""
        return TabularPOMDP(
            T=np.stack([m.toarray() for m in self.T]),
            O=np.stack([m.toarray() for m in self.O]),
            R=self.R_as,
            b0=self.b0,
            discount=self.discount,
            states=self.states,
            actions=self.actions,
            observations=self.observations,
        )


def as_sparse(model: TabularPOMDP | SparsePOMDP) -> SparsePOMDP:
    """``model`` as a :class:`SparsePOMDP` (itself when it is one)."""
    return model if isinstance(model, SparsePOMDP) else SparsePOMDP.from_tabular(model)


def _csr(name: str, matrix: object) -> sp.csr_matrix:
    try:
        out = sp.csr_matrix(matrix, dtype=float)  # type: ignore[call-overload]  # any matrix-like
    except (TypeError, ValueError) as exc:
        raise ModelValidationError(f"{name} must be a numeric matrix; {exc}.") from None
    out.eliminate_zeros()
    out.sum_duplicates()
    out.sort_indices()
    if not np.isfinite(out.data).all():
        raise ModelValidationError(f"{name} has a non-finite entry; every entry must be finite.")
    if (out.data < 0).any():
        raise ModelValidationError(f"{name} has a negative entry; probabilities must be >= 0.")
    checked: sp.csr_matrix = out
    return checked


def _check_rows(name: str, matrix: sp.csr_matrix) -> None:
    sums = np.asarray(matrix.sum(axis=1)).ravel()
    off = np.flatnonzero(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE)
    if off.size:
        i = int(off[0])
        raise ModelValidationError(
            f"{name}[{i}, :] sums to {float(sums[i])!r}; a probability row must sum to 1 within "
            f"{PROBABILITY_TOLERANCE}."
        )

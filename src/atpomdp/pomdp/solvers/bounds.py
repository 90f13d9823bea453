"""Value-function bounds for point-based solvers.

:class:`LowerBound` is a set of alpha vectors (each the value of a conditional plan, so their
upper envelope is below V*). :class:`UpperBound` is the sawtooth interpolation (Hauskrecht 2000)
over corner values and a set of belief-value points, all of them proven upper bounds on V*.
Both are grown by Bellman backups at beliefs, which keep them valid.
"""

from __future__ import annotations

import numpy as np

from atpomdp.pomdp.solvers.kernels import sawtooth

_INITIAL_CAPACITY = 256
_POINT_ARRAYS = ("_points", "_support_index", "_support_value", "_support_size", "_value", "_delta")


class LowerBound:
    """Alpha vectors ``alphas[:n]`` (shape (n, S)) with root actions ``actions[:n]``."""

    def __init__(self, alphas: np.ndarray, actions: np.ndarray) -> None:
        n, n_states = alphas.shape
        capacity = max(_INITIAL_CAPACITY, 2 * n)
        self._alphas = np.empty((capacity, n_states))
        self._actions = np.empty(capacity, dtype=np.int64)
        self._alphas[:n] = alphas
        self._actions[:n] = actions
        self.n = n

    @property
    def alphas(self) -> np.ndarray:
        return self._alphas[: self.n]

    @property
    def actions(self) -> np.ndarray:
        return self._actions[: self.n]

    def values(self, beliefs: np.ndarray) -> np.ndarray:
        """max_i alpha_i · b for each row of ``beliefs`` (shape (K, S)) -> (K,)."""
        best: np.ndarray = (beliefs @ self.alphas.T).max(axis=1)
        return best

    def add(self, alpha: np.ndarray, action: int) -> None:
        if self.n == self._alphas.shape[0]:
            self._alphas = np.concatenate([self._alphas, np.empty_like(self._alphas)])
            self._actions = np.concatenate([self._actions, np.empty_like(self._actions)])
        self._alphas[self.n] = alpha
        self._actions[self.n] = action
        self.n += 1

    def compact(self, keep: np.ndarray) -> None:
        """Keep the vectors of mask ``keep`` (n,), in order."""
        rows = np.flatnonzero(keep)
        self._alphas[: len(rows)] = self._alphas[rows]
        self._actions[: len(rows)] = self._actions[rows]
        self.n = len(rows)


class UpperBound:
    """Sawtooth upper bound: corner values ``corner`` (S,) plus points ``points[:m]`` (m, S).

    For a belief b, with base(b) = corner · b,
    V̄(b) = base(b) + min(0, min_i c_i(b) · delta_i), where delta_i = v_i - base(b_i) <= 0 and
    c_i(b) = min over the support of b_i of b(s) / b_i(s). Points are stored sparsely (their
    support indices and values) because beliefs in structured POMDPs have small supports.
    """

    def __init__(self, corner: np.ndarray) -> None:
        self.corner = np.array(corner, dtype=float)
        n_states = self.corner.shape[0]
        self._points = np.empty((_INITIAL_CAPACITY, n_states))
        self._support_index = np.empty((_INITIAL_CAPACITY, n_states), dtype=np.int64)
        self._support_value = np.empty((_INITIAL_CAPACITY, n_states))
        self._support_size = np.empty(_INITIAL_CAPACITY, dtype=np.int64)
        self._value = np.empty(_INITIAL_CAPACITY)
        self._delta = np.empty(_INITIAL_CAPACITY)
        self.m = 0

    @property
    def points(self) -> np.ndarray:
        return self._points[: self.m]

    @property
    def point_values(self) -> np.ndarray:
        return self._value[: self.m]

    def values(self, beliefs: np.ndarray) -> np.ndarray:
        """V̄ at each row of ``beliefs`` (K, S) -> (K,)."""
        beliefs = np.ascontiguousarray(beliefs, dtype=float)
        return sawtooth(
            self._support_index,
            self._support_value,
            self._support_size,
            self._delta,
            self.m,
            self.corner,
            beliefs,
        )

    def add(self, belief: np.ndarray, value: float) -> bool:
        """Record V* <= ``value`` at ``belief``; returns whether it tightened the bound there.

        A pure-state belief tightens the corner value itself.
        """
        current = float(self.values(belief[None, :])[0])
        if value >= current - 1e-12:
            return False
        support = np.flatnonzero(belief > 0.0)
        if len(support) == 1:
            self.corner[support[0]] = min(self.corner[support[0]], value)
            self._refresh_deltas()
            return True
        if self.m == self._points.shape[0]:
            self._grow()
        i = self.m
        self._points[i] = belief
        k = len(support)
        self._support_index[i, :k] = support
        self._support_value[i, :k] = belief[support]
        self._support_size[i] = k
        self._value[i] = value
        self._delta[i] = min(value - belief @ self.corner, 0.0)
        self.m += 1
        return True

    def prune(self) -> None:
        """Drop points whose value the other points already imply (no belief's bound changes)."""
        if self.m < 2:
            return
        values = self.point_values
        keep = np.ones(self.m, dtype=bool)
        for i in np.argsort(-values):
            keep[i] = False
            others = np.flatnonzero(keep)
            implied = sawtooth(
                self._support_index[others],
                self._support_value[others],
                self._support_size[others],
                self._delta[others],
                len(others),
                self.corner,
                self._points[i : i + 1],
            )[0]
            if implied > values[i] + 1e-12:
                keep[i] = True
        self._compact(np.flatnonzero(keep))

    def lower_corners(self, values: np.ndarray) -> None:
        """Lower the corner values to ``values`` (S,) where those are below them (each a
        valid upper bound at its state, as a later FIB iterate is)."""
        self.corner = np.minimum(self.corner, values)
        self._refresh_deltas()

    def _refresh_deltas(self) -> None:
        self._delta[: self.m] = np.minimum(
            self._value[: self.m] - self._points[: self.m] @ self.corner, 0.0
        )

    def _compact(self, keep: np.ndarray) -> None:
        for name in _POINT_ARRAYS:
            array = getattr(self, name)
            array[: len(keep)] = array[keep]
        self.m = len(keep)

    def _grow(self) -> None:
        for name in _POINT_ARRAYS:
            array = getattr(self, name)
            setattr(self, name, np.concatenate([array, np.empty_like(array)]))


#: Most entries (beliefs x vectors) of one product in :func:`supported` (8 MB of float64).
SUPPORT_ENTRIES = 2**20


def supported(
    alphas: list[np.ndarray], beliefs: list[np.ndarray], n_fixed: int
) -> list[np.ndarray]:
    """Which vectors of each block to keep (SARSOP's pruning): the first ``n_fixed`` (the
    initial policies' values) and those best at one of the block's ``beliefs``; one bool
    mask (n_x,) per block x, for ``alphas[x]`` (n_x, S_x) and ``beliefs[x]`` (K_x, S_x).

    The bound at those beliefs is unchanged and the search's backups get faster; but a kept
    vector is the value of a plan that may continue with a dropped one, so the max-vector
    policy over the kept vectors alone can fall below the bound (measured on TagAvoid). The
    searches set the dropped vectors aside and return them with the policy: over all vectors
    made, each one's successors are still there, so the policy achieves its bound everywhere.
    """
    keep = []
    for a, b in zip(alphas, beliefs):
        mask = np.zeros(len(a), dtype=bool)
        mask[: min(n_fixed, len(a))] = True
        if len(a):
            # in chunks of beliefs, so the (beliefs, vectors) products stay small
            step = max(1, SUPPORT_ENTRIES // len(a))
            for lo in range(0, len(b), step):
                mask[(b[lo : lo + step] @ a.T).argmax(axis=1)] = True
        keep.append(mask)
    return keep

"""Bounds at one belief tightened by expanding its belief tree over a solve's bounds.

A solve's bounds hold at every belief, but they are tightest where its search went. Expanding
the tree of beliefs below one belief b (every action, every observation class) and backing the
bounds up from the leaves gives, at b,

- ``Q_lower(b, a)``: the value of a real policy (take a, then follow the best lower-bound action
  at each node down to the leaves, then the solve's vectors), so a lower bound on Q*(b, a);
- ``Q_upper(b, a)``: a Bellman backup of upper bounds, so an upper bound on Q*(b, a);

and both are at least as tight as one backup of the solve's bounds at b. At each node the
leaf bounds themselves are kept where they are tighter (the larger lower, the smaller upper),
so a deeper tree never loosens a bound. An action's subtree is skipped when its one-step upper
bound already lies below the best upper bound of the actions expanded before it (it cannot
raise the maximum), and a node whose gap, weighted by its probability and discount, is below
``tolerance`` is a leaf. When some action's lower bound reaches every other action's upper
bound, that action is proven optimal at b (:attr:`ActionBounds.proven_best`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from atpomdp.pomdp.solvers.structure import BlockedModel
from atpomdp.pomdp.sparse import SparsePOMDP


class BoundedSearch(Protocol):
    """What the expansion needs of a search: its model, its structure and its bounds."""

    model: SparsePOMDP
    blocks: BlockedModel

    def bounds(self, belief: np.ndarray) -> tuple[float, float]: ...


@dataclass(frozen=True)
class ActionBounds:
    """Proven bounds on Q*(b, a) for every action at one belief.

    Attributes
    ----------
    lower, upper : ndarray, shape (A,)
        ``lower[a] <= Q*(b, a) <= upper[a]``.
    nodes : int
        Beliefs whose bounds were read or backed up.
    """

    lower: np.ndarray
    upper: np.ndarray
    nodes: int

    @property
    def proven_best(self) -> int | None:
        """The action whose lower bound is at least every other action's upper bound, if any."""
        best = int(np.argmax(self.lower))
        others = np.delete(self.upper, best)
        return best if not len(others) or self.lower[best] >= others.max() else None


class TreeBounds:
    """Bounds at beliefs from expanding their trees over ``search``'s bounds.

    Parameters
    ----------
    search : BoundedSearch
        A finished (or paused) point-based search: its ``bounds(b)`` must be valid bounds on V*.
    depth : int
        Most levels expanded below the belief.
    tolerance : float
        A node whose gap times its discounted probability is below this is a leaf.
    """

    def __init__(self, search: BoundedSearch, depth: int = 8, tolerance: float = 1e-4) -> None:
        if depth < 1 or not tolerance >= 0:
            raise ValueError(f"depth must be >= 1 and tolerance >= 0; got {depth}, {tolerance}")
        self.search, self.depth, self.tolerance = search, depth, tolerance
        model = search.model
        self.gamma = float(model.discount)
        self.rewards = model.R_as  # (A, S)
        self.transitions = [sp.csr_matrix(m.T) for m in model.T]  # T[a].T: b' = T[a].T @ b
        # (S', C_a) likelihood of each observation class per action
        self.likelihoods = [
            np.stack(
                [np.asarray(model.O[a][:, group].sum(axis=1)).ravel() for group in groups], axis=1
            )
            for a, groups in enumerate(search.blocks.classes)
        ]
        self.nodes = 0

    def actions(self, belief: np.ndarray) -> ActionBounds:
        """Bounds on Q*(belief, a) for every action (each action's subtree is expanded)."""
        self.nodes = 0
        b = np.asarray(belief, dtype=float)
        pairs = [self._q(b, a, self.depth, 1.0) for a in range(len(self.transitions))]
        lower, upper = (np.array(side) for side in zip(*pairs))
        return ActionBounds(lower, upper, self.nodes)

    def value(self, belief: np.ndarray) -> tuple[float, float]:
        """Bounds (lower, upper) on V*(belief)."""
        self.nodes = 0
        return self._v(np.asarray(belief, dtype=float), self.depth, 1.0)

    # ------------------------------------------------------------------ recursion
    def _children(self, b: np.ndarray, a: int) -> list[tuple[float, np.ndarray]]:
        """(probability, next belief) of each observation class with a positive probability."""
        joint = (self.transitions[a] @ b)[:, None] * self.likelihoods[a]  # (S', C)
        totals = joint.sum(axis=0)
        return [(float(p), joint[:, c] / p) for c, p in enumerate(totals) if p > 0.0]

    def _leaf(self, b: np.ndarray) -> tuple[float, float]:
        self.nodes += 1
        return self.search.bounds(b)

    def _one_step(self, b: np.ndarray, a: int) -> tuple[float, float]:
        lower = upper = float(self.rewards[a] @ b)
        for p, child in self._children(b, a):
            low, up = self._leaf(child)
            lower += self.gamma * p * low
            upper += self.gamma * p * up
        return lower, upper

    def _q(self, b: np.ndarray, a: int, depth: int, weight: float) -> tuple[float, float]:
        lower = upper = float(self.rewards[a] @ b)
        for p, child in self._children(b, a):
            low, up = self._v(child, depth - 1, weight * self.gamma * p)
            lower += self.gamma * p * low
            upper += self.gamma * p * up
        return lower, upper

    def _v(self, b: np.ndarray, depth: int, weight: float) -> tuple[float, float]:
        low, up = self._leaf(b)
        if depth == 0 or weight * (up - low) <= self.tolerance:
            return low, up
        shallow = [(self._one_step(b, a), a) for a in range(len(self.transitions))]
        shallow.sort(key=lambda item: -item[0][1])  # largest upper bound first
        best_lower = max(q[0] for q, _ in shallow)
        best_upper = -np.inf
        for (_, q_upper), a in shallow:
            if q_upper <= best_upper:
                break  # this and every later action's upper bound cannot raise the maximum
            deep_lower, deep_upper = self._q(b, a, depth, weight)
            best_lower = max(best_lower, deep_lower)
            best_upper = max(best_upper, min(deep_upper, q_upper))
        return max(low, best_lower), min(up, best_upper)

"""The point-based search with every per-belief operation compiled (numba).

Same algorithm and same data as :class:`atpomdp.pomdp.solvers.point_based._Search` (the plain
reference; the tests check that both give the same expansions, backups and bounds), laid out in
flat arrays so whole trials run without returning to Python:

- blocks ``x`` have ``size[x]`` states, padded to ``width``;
- ``rewards[x, a, :]`` is R restricted to block x;
- block x's (action, class) pairs are ``pair_lo[x]:pair_hi[x]``, each with ``pair_action``,
  ``pair_target`` (the block it leads into) and its step T O from x's states to the target's
  states as a sparse matrix: row s of pair p is ``step_col[q]``, ``step_val[q]`` for q in
  ``step_ptr[p, s]:step_ptr[p, s + 1]`` (so memory follows the model's nonzeros);
- lower bound of block x: ``alpha[x, :n_alpha[x]]`` with root actions ``alpha_action``, and
  the same vectors transposed in ``alpha_t[x, :, :n_alpha[x]]`` (each state's entries of all
  vectors side by side, so that a belief's value under every vector is summed over its
  support with contiguous, vectorised reads; the kernels keep both, Python code re-derives
  ``alpha_t`` with :meth:`CompiledSearch.sync_transposed` after changing ``alpha``);
- upper bound of block x: corners ``corner[x]``, points stored sparsely (``support_index``,
  ``support_value``, ``support_size``), their values and deltas, ``n_point[x]`` of them.

A block whose vectors or points fill their capacity skips further additions until Python
grows the arrays between trials (a skipped addition loses nothing but tightness).
"""

from __future__ import annotations

import time
from functools import cached_property
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numba import njit

from atpomdp.pomdp.solvers.belief_set import BeliefSet
from atpomdp.pomdp.solvers.bounds import supported
from atpomdp.pomdp.solvers.dynamics import SampledDynamics, draw_step
from atpomdp.pomdp.solvers.kernels import (
    sawtooth,
    step_bounds,
    undominated_rows,
)
from atpomdp.pomdp.solvers.kernels import sawtooth_value as _upper_value
from atpomdp.pomdp.solvers.structure import BlockedModel
from atpomdp.pomdp.sparse import SparsePOMDP

_TOL = 1e-12


class CompiledSearch:
    """Bounds and trials for one model, in flat arrays; grown from Python when nearly full."""

    def __init__(
        self,
        model: SparsePOMDP,
        blocks: BlockedModel,
        initial_alphas: np.ndarray,
        initial_actions: np.ndarray,
        corner: np.ndarray,
        mdp_action: np.ndarray,
        capacity: int = 0,
    ) -> None:
        self.model = model
        self.mdp_action = np.ascontiguousarray(mdp_action, dtype=np.int64)  # (S,)
        self.blocks = blocks
        self.gamma = float(model.discount)
        nb = blocks.n_blocks
        self.width = width = max(len(s) for s in blocks.states)
        self.size = np.array([len(s) for s in blocks.states], dtype=np.int64)
        n_a = model.n_actions
        self.rewards = np.zeros((nb, n_a, width))
        for x, r in enumerate(blocks.rewards):
            self.rewards[x, :, : r.shape[1]] = r
        actions: list[int] = []
        targets: list[int] = []
        lo: list[int] = []
        hi: list[int] = []
        self.pair_of = np.full((nb, n_a, blocks.n_classes), -1, dtype=np.int64)
        ptr_rows, cols, vals, offset = [], [], [], 0
        for x in range(nb):
            lo.append(len(actions))
            for tr in blocks.transitions[x]:
                for (a, c), step in zip(tr.pairs, tr.steps):
                    self.pair_of[x, a, c] = len(actions)
                    actions.append(int(a))
                    targets.append(tr.target)
                    row_ptr = np.full(width + 1, step.indptr[-1], dtype=np.int64)
                    row_ptr[: len(step.indptr)] = step.indptr
                    ptr_rows.append(row_ptr + offset)
                    cols.append(step.indices.astype(np.int64))
                    vals.append(step.data)
                    offset += int(step.indptr[-1])
            hi.append(len(actions))
        self.pair_action = np.array(actions, dtype=np.int64)
        self.pair_target = np.array(targets, dtype=np.int64)
        self.step_ptr = np.array(ptr_rows, dtype=np.int64).reshape(-1, width + 1)
        self.step_col = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
        self.step_val = np.concatenate(vals) if vals else np.zeros(0)
        self.pair_lo = np.array(lo, dtype=np.int64)
        self.pair_hi = np.array(hi, dtype=np.int64)
        max_pairs = max(1, int((self.pair_hi - self.pair_lo).max()))
        self.scratch_belief = np.zeros((max_pairs, width))
        self.scratch_support = np.zeros((max_pairs, width), dtype=np.int64)
        self.scratch_count = np.zeros(max_pairs, dtype=np.int64)
        self.mark = np.zeros(width + 1, dtype=np.int64)
        self.n_actions = n_a
        if capacity <= 0:  # about 16 MB per array to start with, 64..1024 entries per block
            capacity = int(min(1024, max(64, 2**21 // (nb * width))))

        k = len(initial_alphas)
        cap = max(capacity, 2 * k)
        self.alpha = np.zeros((nb, cap, width))
        self.alpha_action = np.zeros((nb, cap), dtype=np.int64)
        self.n_alpha = np.full(nb, k, dtype=np.int64)
        self.n_initial = k
        for x, xs in enumerate(blocks.states):
            self.alpha[x, :k, : len(xs)] = initial_alphas[:, xs]
            self.alpha_action[x, :k] = initial_actions[:, x]
        self.alpha_t = np.zeros((nb, width, cap))
        self.sync_transposed()
        self.corner = np.zeros((nb, width))
        for x, xs in enumerate(blocks.states):
            self.corner[x, : len(xs)] = corner[xs]
        self.support_index = np.zeros((nb, capacity, width), dtype=np.int64)
        self.support_value = np.zeros((nb, capacity, width))
        self.support_size = np.zeros((nb, capacity), dtype=np.int64)
        self.point_value = np.zeros((nb, capacity))
        self.delta = np.zeros((nb, capacity))
        self.n_point = np.zeros(nb, dtype=np.int64)
        self._pruned_at = (self.n_vectors, np.ones_like(self.n_point))
        self.path_block = np.zeros(1, dtype=np.int64)
        self.path_belief = np.zeros((1, width))
        self.beliefs = BeliefSet(width)
        # per block, (vectors (k, size), actions (k,)) pruned from the search, kept for the policy
        self.pruned: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(nb)]

    # ------------------------------------------------------------------ capacity
    def reserve(self, extra: int) -> None:
        """Make room for ``extra`` more vectors and points in every block (a block that fills
        up anyway skips additions, see the module notes)."""
        if int(self.n_alpha.max()) + extra > self.alpha.shape[1]:
            new = max(2 * self.alpha.shape[1], int(self.n_alpha.max()) + extra)
            self.alpha = _grow(self.alpha, new)
            self.alpha_action = _grow(self.alpha_action, new)
            self.alpha_t = np.zeros((self.alpha.shape[0], self.width, new))
            self.sync_transposed()
        if int(self.n_point.max()) + extra > self.support_index.shape[1]:
            new = max(2 * self.support_index.shape[1], int(self.n_point.max()) + extra)
            for name in _POINT_ARRAYS:
                setattr(self, name, _grow(getattr(self, name), new))

    def sync_transposed(self) -> None:
        """Copy every block's vectors into :attr:`alpha_t` (after Python code changed them)."""
        if self.alpha_t.shape[2] != self.alpha.shape[1]:
            self.alpha_t = np.zeros((self.alpha.shape[0], self.width, self.alpha.shape[1]))
        for x in range(self.alpha.shape[0]):
            n = int(self.n_alpha[x])
            self.alpha_t[x, :, :n] = self.alpha[x, :n].T

    # ------------------------------------------------------------------ operations
    def split(self, belief: np.ndarray) -> tuple[int, np.ndarray]:
        x, b = self.blocks.split(belief)
        padded = np.zeros(self.width)
        padded[: len(b)] = b
        return x, padded

    def bounds(self, belief: np.ndarray) -> tuple[float, float]:
        x, b = self.split(belief)
        return (
            float(_lower_value(self.alpha_t[x], self.n_alpha[x], b)),
            float(
                _upper_value(
                    self.support_index[x],
                    self.support_value[x],
                    self.support_size[x],
                    self.delta[x],
                    self.n_point[x],
                    self.corner[x],
                    b,
                )
            ),
        )

    @property
    def n_vectors(self) -> int:
        return int(self.n_alpha.sum())

    @property
    def n_points(self) -> int:
        return int(self.n_point.sum())

    def maintain(self, b0: np.ndarray) -> None:
        """Prune the lower bound once it has doubled since its last pruning (see
        :meth:`prune_lower`), and a block's points once they have."""
        lower_at, upper_at = self._pruned_at
        if self.n_vectors > 2 * lower_at + 64:
            self.prune_lower(b0)
            self._pruned_at = (self.n_vectors, upper_at)
        for x in range(self.blocks.n_blocks):
            if self.n_point[x] > 2 * upper_at[x] + 256:
                self.prune_upper(x)
                upper_at[x] = self.n_point[x]

    @cached_property
    def dynamics(self) -> SampledDynamics:
        return SampledDynamics.of(self.model, self.blocks)

    @property
    def nbytes(self) -> int:
        """Bytes held by the search's arrays."""
        return int(sum(v.nbytes for v in vars(self).values() if isinstance(v, np.ndarray)))

    def trial(
        self, belief: np.ndarray, epsilon: float, max_depth: int, follow_lower: bool = False
    ) -> int:
        """One trial from ``belief`` (see :meth:`ReferenceSearch.trial`); its beliefs join
        :attr:`beliefs`. Returns the path's length."""
        self.reserve(min(max_depth + 2, 64))
        self._path_room(max_depth)
        x, b = self.split(belief)
        length = int(_trial(self.arrays(), x, b, epsilon, max_depth, follow_lower, self.gamma))
        for i in range(length):
            self.beliefs.add(int(self.path_block[i]), self.path_belief[i])
        return length

    def lower_corners(self, corner: np.ndarray) -> None:
        """Lower the upper bound's corners to ``corner`` (S,, valid upper bounds on V* at
        each state) where those are below them; the points' deltas follow."""
        for x, xs in enumerate(self.blocks.states):
            size, n = len(xs), int(self.n_point[x])
            self.corner[x, :size] = np.minimum(self.corner[x, :size], corner[xs])
            if n == 0:
                continue
            listed = np.arange(self.width) < self.support_size[x, :n, None]  # (n, width)
            base = (
                np.where(listed, self.support_value[x, :n], 0.0)
                * self.corner[x][self.support_index[x, :n]]
            ).sum(axis=1)
            self.delta[x, :n] = np.minimum(self.point_value[x, :n] - base, 0.0)

    def sampled_trial(self, start_state: int, uniforms: np.ndarray, max_depth: int) -> int:
        """One sampled trial (see :meth:`ReferenceSearch.sampled_trial`) from ``start_state``,
        drawn from b0, each step's next state and observation drawn by the next two of
        ``uniforms`` (at least 2 * ``max_depth``); its beliefs join :attr:`beliefs`. Returns
        the path's length."""
        self.reserve(min(max_depth + 2, 64))
        self._path_room(max_depth)
        x, b = self.split(self.model.b0)
        length = int(
            _sampled_trial(
                self.arrays(),
                x,
                b,
                int(start_state),
                self.mdp_action,
                self.dynamics,
                self.pair_of,
                np.ascontiguousarray(uniforms, dtype=float),
                max_depth,
                self.gamma,
            )
        )
        for i in range(length):
            self.beliefs.add(int(self.path_block[i]), self.path_belief[i])
        return length

    def _path_room(self, max_depth: int) -> None:
        if self.path_block.shape[0] < max_depth + 2:
            self.path_block = np.zeros(max_depth + 2, dtype=np.int64)
            self.path_belief = np.zeros((max_depth + 2, self.width))

    def sweep(self, order: np.ndarray) -> int:
        """Lower-bound backups at ``beliefs`` ``order`` (indices), skipping those already
        improved since the sweep began (see :meth:`ReferenceSearch.sweep`); returns how many
        were backed up."""
        self.reserve(len(order))
        return int(
            _sweep(
                self.arrays(),
                self.beliefs.block,
                self.beliefs.point,
                np.asarray(order, dtype=np.int64),
                self.gamma,
            )
        )

    def backup(self, belief: np.ndarray) -> None:
        self.reserve(2)
        x, b = self.split(belief)
        _backup(self.arrays(), x, b, self.gamma, True)

    def arrays(self) -> SearchArrays:
        """The kernels' view of the search's current arrays."""
        return SearchArrays(
            self.rewards,
            self.pair_lo,
            self.pair_hi,
            self.pair_action,
            self.pair_target,
            self.step_ptr,
            self.step_col,
            self.step_val,
            self.alpha,
            self.alpha_t,
            self.alpha_action,
            self.n_alpha,
            self.corner,
            self.support_index,
            self.support_value,
            self.support_size,
            self.point_value,
            self.delta,
            self.n_point,
            self.scratch_belief,
            self.scratch_support,
            self.scratch_count,
            self.mark,
            self.path_block,
            self.path_belief,
            self.n_actions,
        )

    def simulate(
        self,
        episodes: int,
        horizon: int,
        seed: int,
        used: np.ndarray | None = None,
        first: int = 0,
    ) -> np.ndarray:
        """Discounted returns (episodes,) of the policy the current vectors define (the action
        of the best vector of the belief's block), each episode at most ``horizon`` steps and
        ended early in a state every action keeps with reward 0. Rewards are the expected
        ``R_as[a, s]``, which leaves the mean unchanged. ``used`` (bool, like ``n_alpha``
        by capacity), if given, gets every vector that chose an action marked. Each episode
        draws from its own stream, so ``simulate(n, h, seed)`` runs the episodes ``first=0``
        to ``n - 1`` of any chunked calls with the same seed."""
        model, d = self.model, self.dynamics
        x0, start = self.split(model.b0)
        returns: np.ndarray = _simulate(
            self.arrays(),
            self.gamma,
            d,
            np.ascontiguousarray(model.R_as),
            x0,
            start,
            self.pair_of,
            int(episodes),
            int(first),
            int(horizon),
            int(seed),
            np.zeros(self.alpha.shape[:2], dtype=np.bool_) if used is None else used,
        )
        return returns

    # ------------------------------------------------------------------ pruning (Python)
    def finalize(self, b0: np.ndarray, drop_dominated: bool = True) -> None:
        """Put the vectors pruned during the search back beside the kept ones: together
        they are the policy (see :func:`~atpomdp.pomdp.solvers.bounds.supported`), less those
        another one dominates entry by entry (which the policy does not need), unless
        ``drop_dominated`` is off (:meth:`compact` follows, which keeps none of them: the
        dominance check costs the kept vectors times all, seconds at 100,000 vectors)."""
        total = self.n_alpha + np.array([sum(len(a) for a, _ in part) for part in self.pruned])
        if int(total.max()) > self.alpha.shape[1]:
            self.alpha = _grow(self.alpha, int(total.max()))
            self.alpha_action = _grow(self.alpha_action, int(total.max()))
        for x, part in enumerate(self.pruned):
            size, n = int(self.size[x]), int(self.n_alpha[x])
            for vectors, actions in part:
                self.alpha[x, n : n + len(vectors), :size] = vectors
                self.alpha_action[x, n : n + len(vectors)] = actions
                n += len(vectors)
            if not drop_dominated:
                self.n_alpha[x] = n
                continue
            rows = undominated_rows(self.alpha[x, :n, :size])
            self.alpha[x, : len(rows)] = self.alpha[x, rows]
            self.alpha_action[x, : len(rows)] = self.alpha_action[x, rows]
            self.n_alpha[x] = len(rows)
        self.pruned = [[] for _ in self.pruned]
        self.sync_transposed()

    def compact(
        self, b0: np.ndarray, episodes: int, horizon: int, seed: int, seconds: float
    ) -> int:
        """Keep, of the policy :meth:`finalize` made, the initial (block-policy) vectors and
        those that chose an action in up to ``episodes`` simulated episodes (drawn in chunks,
        until ``seconds`` have passed; at least one chunk); returns how many episodes ran.

        The finalized set holds every vector the search made (each plan's successors, so its
        bound is achieved everywhere) and grows with the search's length; the compacted policy
        acts as the finalized one at every belief the episodes met (b0 among them, so the
        bound there is unchanged), so it achieves the same value up to the episodes that were
        not drawn (the Monte-Carlo check measures it). Keeping also every vector best at a
        collected belief kept six times as many on the AT-POMDP (8,312 against 1,349 after
        20 s) for the same simulated value."""
        deadline = time.perf_counter() + seconds
        used = np.zeros(self.alpha.shape[:2], dtype=np.bool_)
        done = 0
        while done < episodes and (done == 0 or time.perf_counter() < deadline):
            chunk = min(COMPACT_CHUNK, episodes - done)
            self.simulate(chunk, horizon, seed, used, first=done)
            done += chunk
        for x in range(self.blocks.n_blocks):
            n = int(self.n_alpha[x])
            keep = used[x, :n].copy()
            keep[: self.n_initial] = True
            rows = np.flatnonzero(keep)
            self.alpha[x, : len(rows)] = self.alpha[x, rows]
            self.alpha_action[x, : len(rows)] = self.alpha_action[x, rows]
            self.n_alpha[x] = len(rows)
        self.sync_transposed()
        return done

    def _supported(self, b0: np.ndarray) -> list[np.ndarray]:
        """Per block, which vectors are best at b0 or at a collected belief (or initial)."""
        x0, start = self.split(b0)
        alphas, beliefs = [], []
        for x in range(self.blocks.n_blocks):
            n, size = int(self.n_alpha[x]), int(self.size[x])
            alphas.append(self.alpha[x, :n, :size])
            at = self.beliefs.point[self.beliefs.block == x, :size]
            beliefs.append(np.vstack([at, start[None, :size]]) if x == x0 else at)
        return supported(alphas, beliefs, self.n_initial)

    def prune_lower(self, b0: np.ndarray) -> None:
        """Keep the vectors best at b0 or at a collected belief for the search
        (:func:`~atpomdp.pomdp.solvers.bounds.supported`); the others wait in
        :attr:`pruned` for :meth:`finalize`."""
        for x, mask in enumerate(self._supported(b0)):
            size = int(self.size[x])
            dropped = np.flatnonzero(~mask)
            if len(dropped):
                self.pruned[x].append(
                    (self.alpha[x, dropped, :size].copy(), self.alpha_action[x, dropped].copy())
                )
            rows = np.flatnonzero(mask)
            self.alpha[x, : len(rows)] = self.alpha[x, rows]
            self.alpha_action[x, : len(rows)] = self.alpha_action[x, rows]
            self.n_alpha[x] = len(rows)
        self.sync_transposed()

    def prune_upper(self, x: int) -> None:
        """Drop block x's points that the others already imply."""
        m = int(self.n_point[x])
        if m < 2:
            return
        keep = _implied_points(
            self.support_index[x],
            self.support_value[x],
            self.support_size[x],
            self.delta[x],
            self.point_value[x],
            m,
            self.corner[x],
            self.width,
        )
        idx = np.flatnonzero(keep)
        for name in _POINT_ARRAYS:
            array = getattr(self, name)
            array[x, : len(idx)] = array[x, idx]
        self.n_point[x] = len(idx)

    def policy_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        floor = (
            min(
                float(self.alpha[x, : self.n_alpha[x], : self.size[x]].min())
                for x in range(self.blocks.n_blocks)
            )
            - 1.0
        )
        rows, acts = [], []
        for x, xs in enumerate(self.blocks.states):
            n = int(self.n_alpha[x])
            full = np.full((n, self.model.n_states), floor)
            full[:, xs] = self.alpha[x, :n, : len(xs)]
            rows.append(full)
            acts.append(self.alpha_action[x, :n].copy())
        return np.vstack(rows), np.concatenate(acts)


_POINT_ARRAYS = ("support_index", "support_value", "support_size", "point_value", "delta")


def _grow(array: np.ndarray, rows: int) -> np.ndarray:
    out = np.zeros((array.shape[0], rows, *array.shape[2:]), dtype=array.dtype)
    out[:, : array.shape[1]] = array
    return out


#: Episodes :meth:`CompiledSearch.compact` simulates between looks at its clock.
COMPACT_CHUNK = 5


@njit(cache=True, nogil=True)
def _support(b: np.ndarray) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """The indices where b is nonzero, increasing, in the first n entries of an array; n."""
    held = np.empty(b.shape[0], dtype=np.int64)
    n = 0
    for s in range(b.shape[0]):
        if b[s] != 0.0:
            held[n] = s
            n += 1
    return held, n


@njit(cache=True, nogil=True)
def _lower_value(alpha_t: np.ndarray, n: int, b: np.ndarray) -> float:  # pragma: no cover
    """max over the first n vectors (transposed: ``alpha_t`` is (width, capacity)) of
    alpha · b, summed over b's support only."""
    held, n_held = _support(b)
    values = np.zeros(n)
    for j in range(n_held):
        w = b[held[j]]
        row = alpha_t[held[j]]
        for i in range(n):
            values[i] += row[i] * w
    best = -np.inf
    for i in range(n):
        best = max(best, values[i])
    return best


@njit(cache=True, nogil=True)
def _implied_points(
    support_index: np.ndarray,
    support_value: np.ndarray,
    support_size: np.ndarray,
    delta: np.ndarray,
    value: np.ndarray,
    m: int,
    corner: np.ndarray,
    width: int,
) -> np.ndarray:  # pragma: no cover
    """Which of m points to keep: visiting them from the highest value down, a point is
    dropped when the points still kept (and the corners) already bound it as tightly."""
    live = delta[:m].copy()  # a dropped point gets delta 0, which removes it from the sawtooth
    keep = np.ones(m, dtype=np.bool_)
    point = np.zeros(width)
    for i in np.argsort(-value[:m]):
        for j in range(support_size[i]):
            point[support_index[i, j]] = support_value[i, j]
        saved = live[i]
        live[i] = 0.0
        implied = _upper_value(support_index, support_value, support_size, live, m, corner, point)
        for j in range(support_size[i]):
            point[support_index[i, j]] = 0.0
        if implied > value[i] + _TOL:
            live[i] = saved
        else:
            keep[i] = False
    return keep


class SearchArrays(NamedTuple):
    """The arrays the compiled kernels share (see the module notes for each one's meaning);
    rebuilt by :meth:`CompiledSearch.arrays` after any of them grows."""

    rewards: np.ndarray  # (blocks, A, width)
    pair_lo: np.ndarray  # (blocks,)
    pair_hi: np.ndarray  # (blocks,)
    pair_action: np.ndarray  # (pairs,)
    pair_target: np.ndarray  # (pairs,)
    step_ptr: np.ndarray  # (pairs, width + 1)
    step_col: np.ndarray  # (nonzeros,)
    step_val: np.ndarray  # (nonzeros,)
    alpha: np.ndarray  # (blocks, capacity, width)
    alpha_t: np.ndarray  # (blocks, width, capacity): alpha, transposed
    alpha_action: np.ndarray  # (blocks, capacity)
    n_alpha: np.ndarray  # (blocks,)
    corner: np.ndarray  # (blocks, width)
    support_index: np.ndarray  # (blocks, capacity, width)
    support_value: np.ndarray  # (blocks, capacity, width)
    support_size: np.ndarray  # (blocks, capacity)
    point_value: np.ndarray  # (blocks, capacity)
    delta: np.ndarray  # (blocks, capacity)
    n_point: np.ndarray  # (blocks,)
    scratch: np.ndarray  # (max pairs, width) successor beliefs of the last expansion
    support: np.ndarray  # (max pairs, width) their supports, n_support[k] entries each
    n_support: np.ndarray  # (max pairs,)
    mark: np.ndarray  # (width + 1,) stamps for listing supports; the last entry is the stamp
    path_block: np.ndarray  # (max depth + 2,) the last trial's blocks
    path_belief: np.ndarray  # (max depth + 2, width) and beliefs
    n_actions: int


@njit(cache=True, nogil=True)
def _successor(
    m: SearchArrays, p: int, k: int, b: np.ndarray, held: np.ndarray, n_held: int
) -> int:  # pragma: no cover
    """b @ step_p, unnormalised, into ``scratch[k]`` (dense) with its support listed in
    ``support[k, :n]`` (the previous content of that row is cleared first); returns n.
    ``held[:n_held]`` lists b's support (:func:`_support`), so a wide block's zeros cost
    nothing."""
    scratch, support, count, mark = m.scratch, m.support, m.n_support, m.mark
    width = b.shape[0]
    for j in range(count[k]):
        scratch[k, support[k, j]] = 0.0
    n = 0
    mark[width] += 1
    stamp = mark[width]
    for i in range(n_held):
        s = held[i]
        w = b[s]
        for q in range(m.step_ptr[p, s], m.step_ptr[p, s + 1]):
            t = m.step_col[q]
            if mark[t] != stamp:
                mark[t] = stamp
                support[k, n] = t
                n += 1
            scratch[k, t] += w * m.step_val[q]
    count[k] = n
    return n


@njit(cache=True, nogil=True)
def _expand(
    m: SearchArrays,
    x: int,
    b: np.ndarray,
    gamma: float,
    with_upper: bool,
    upper_out: np.ndarray,
    lower_out: np.ndarray,
    prob_out: np.ndarray,
    best_out: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Lower and upper Q(b, a); per pair of block x: probability, successor belief (in the
    scratch array), its lower value and best vector, and (for candidate actions, and only
    ``with_upper``) upper value. Without ``with_upper`` the upper Q-values are the linear
    (corner) bounds alone."""
    alpha_t, n_alpha, corner, scratch, support = (
        m.alpha_t,
        m.n_alpha,
        m.corner,
        m.scratch,
        m.support,
    )
    values = np.empty(alpha_t.shape[2])
    held, n_held = _support(b)
    immediate = np.zeros(m.n_actions)
    for a in range(m.n_actions):
        r = 0.0
        for i in range(n_held):
            r += m.rewards[x, a, held[i]] * b[held[i]]
        immediate[a] = r
    q_lower = immediate.copy()
    q_base = immediate.copy()
    lo, hi = m.pair_lo[x], m.pair_hi[x]
    for p in range(lo, hi):
        k = p - lo
        y = m.pair_target[p]
        n = _successor(m, p, k, b, held, n_held)
        total = 0.0
        for j in range(n):
            total += scratch[k, support[k, j]]
        prob_out[k] = total
        a = m.pair_action[p]
        if total > 0.0:
            n_y = n_alpha[y]
            for i in range(n_y):
                values[i] = 0.0
            for j in range(n):
                t = support[k, j]
                w = scratch[k, t]
                row = alpha_t[y, t]
                for i in range(n_y):
                    values[i] += row[i] * w
            best = -np.inf
            arg = 0
            for i in range(n_y):
                if values[i] > best:
                    best = values[i]
                    arg = i
            lin = 0.0
            for j in range(n):
                t = support[k, j]
                lin += corner[y, t] * scratch[k, t]
            q_lower[a] += gamma * best
            q_base[a] += gamma * lin
            for j in range(n):
                scratch[k, support[k, j]] /= total
            lower_out[k] = best / total
            best_out[k] = arg
        else:
            lower_out[k] = -np.inf
            best_out[k] = 0
        upper_out[k] = np.nan
    if not with_upper:
        return q_lower, q_base
    top = -np.inf
    for a in range(m.n_actions):
        top = max(top, q_lower[a])
    # an action whose linear (corner) bound is below the best lower Q-value cannot be optimal:
    # its linear bound stands; the others get the sawtooth at their successors
    q_upper = q_base.copy()
    for a in range(m.n_actions):
        if q_base[a] >= top:
            q_upper[a] = immediate[a]
    for p in range(lo, hi):
        k = p - lo
        a = m.pair_action[p]
        if q_base[a] >= top and prob_out[k] > 0.0:
            y = m.pair_target[p]
            u = _upper_value(
                m.support_index[y],
                m.support_value[y],
                m.support_size[y],
                m.delta[y],
                m.n_point[y],
                corner[y],
                scratch[k],
            )
            upper_out[k] = u
            q_upper[a] += gamma * prob_out[k] * u
    return q_lower, q_upper


@njit(cache=True, nogil=True)
def _add_upper(m: SearchArrays, x: int, b: np.ndarray, value: float) -> None:  # pragma: no cover
    """Record V* <= value at (x, b) where that is below the current sawtooth: a new point, or
    the corner itself for a belief on one state."""
    corner, support_index, support_value = m.corner, m.support_index, m.support_value
    width = b.shape[0]
    current = _upper_value(
        support_index[x],
        support_value[x],
        m.support_size[x],
        m.delta[x],
        m.n_point[x],
        corner[x],
        b,
    )
    if value >= current - _TOL:
        return
    k = 0
    last = 0
    for s in range(width):
        if b[s] > 0.0:
            k += 1
            last = s
    if k == 1:
        corner[x, last] = min(corner[x, last], value)
        for i in range(m.n_point[x]):
            base = 0.0
            for j in range(m.support_size[x, i]):
                base += support_value[x, i, j] * corner[x, support_index[x, i, j]]
            m.delta[x, i] = min(m.point_value[x, i] - base, 0.0)
    elif m.n_point[x] < support_index.shape[1]:
        i = m.n_point[x]
        base = 0.0
        j = 0
        for s in range(width):
            base += b[s] * corner[x, s]
            if b[s] > 0.0:
                support_index[x, i, j] = s
                support_value[x, i, j] = b[s]
                j += 1
        m.support_size[x, i] = j
        m.point_value[x, i] = value
        m.delta[x, i] = min(value - base, 0.0)
        m.n_point[x] = i + 1


@njit(cache=True, nogil=True)
def _add_lower(
    m: SearchArrays, x: int, b: np.ndarray, gamma: float, q_lower: np.ndarray, best_out: np.ndarray
) -> bool:  # pragma: no cover
    """Add the backed-up vector of the best lower Q-value (each successor's best vector in
    ``best_out``) if it improves the lower bound at b; returns whether it was added."""
    alpha = m.alpha
    width = b.shape[0]
    a_best = 0
    for a in range(m.n_actions):
        if q_lower[a] > q_lower[a_best]:
            a_best = a
    i = m.n_alpha[x]
    if q_lower[a_best] <= _lower_value(m.alpha_t[x], i, b) + _TOL or i >= alpha.shape[1]:
        return False
    for s in range(width):
        alpha[x, i, s] = m.rewards[x, a_best, s]
    lo = m.pair_lo[x]
    for p in range(lo, m.pair_hi[x]):
        if m.pair_action[p] != a_best:
            continue
        y = m.pair_target[p]
        j = best_out[p - lo]
        for s in range(width):
            acc = 0.0
            for q in range(m.step_ptr[p, s], m.step_ptr[p, s + 1]):
                acc += m.step_val[q] * alpha[y, j, m.step_col[q]]
            alpha[x, i, s] += gamma * acc
    for s in range(width):
        m.alpha_t[x, s, i] = alpha[x, i, s]
    m.alpha_action[x, i] = a_best
    m.n_alpha[x] = i + 1
    return True


@njit(cache=True, nogil=True)
def _backup(
    m: SearchArrays, x: int, b: np.ndarray, gamma: float, with_upper: bool
) -> bool:  # pragma: no cover - compiled
    """Bellman backup at (x, b): the lower bound always, the upper one ``with_upper``;
    returns whether a vector was added."""
    n_pairs = m.pair_hi[x] - m.pair_lo[x]
    upper_out = np.empty(n_pairs)
    lower_out = np.empty(n_pairs)
    prob_out = np.empty(n_pairs)
    best_out = np.empty(n_pairs, dtype=np.int64)
    q_lower, q_upper = _expand(m, x, b, gamma, with_upper, upper_out, lower_out, prob_out, best_out)
    if with_upper:
        _add_upper(m, x, b, q_upper.max())
    return _add_lower(m, x, b, gamma, q_lower, best_out)


@njit(cache=True, nogil=True)
def _sweep(
    m: SearchArrays,
    belief_block: np.ndarray,
    belief_point: np.ndarray,
    order: np.ndarray,
    gamma: float,
) -> int:  # pragma: no cover - compiled
    """Perseus-style lower-bound backups at the beliefs ``order`` lists, in that order: a
    belief whose lower value has already risen since the sweep began (a vector backed up at
    another belief improved it) is skipped. Returns the number of backups done."""
    start = np.empty(order.shape[0])
    for k in range(order.shape[0]):
        i = order[k]
        x = belief_block[i]
        start[k] = _lower_value(m.alpha_t[x], m.n_alpha[x], belief_point[i])
    done = 0
    for k in range(order.shape[0]):
        i = order[k]
        x = belief_block[i]
        if _lower_value(m.alpha_t[x], m.n_alpha[x], belief_point[i]) > start[k] + _TOL:
            continue
        _backup(m, x, belief_point[i], gamma, False)
        done += 1
    return done


@njit(cache=True, nogil=True)
def _start_path(m: SearchArrays, x0: int, b0: np.ndarray) -> None:  # pragma: no cover
    """A trial's path, one belief long: (x0, b0)."""
    m.path_block[0] = x0
    for s in range(b0.shape[0]):
        m.path_belief[0, s] = b0[s]


@njit(cache=True, nogil=True)
def _back_up_path(
    m: SearchArrays, length: int, gamma: float, with_upper: bool
) -> None:  # pragma: no cover - compiled
    """Backups along a trial's first ``length`` beliefs, deepest first, so each one sees
    its successors' new bounds (the lower bound always, the upper one ``with_upper``)."""
    for i in range(length - 1, -1, -1):
        _backup(m, m.path_block[i], m.path_belief[i].copy(), gamma, with_upper)


@njit(cache=True, nogil=True)
def _trial(
    m: SearchArrays,
    x0: int,
    b0: np.ndarray,
    epsilon: float,
    max_depth: int,
    follow_lower: bool,
    gamma: float,
) -> int:  # pragma: no cover - compiled
    path_block, path_belief, scratch = m.path_block, m.path_belief, m.scratch
    width = b0.shape[0]
    _start_path(m, x0, b0)
    length = 1
    x = x0
    n_max = scratch.shape[0]
    upper_out = np.empty(n_max)
    lower_out = np.empty(n_max)
    prob_out = np.empty(n_max)
    best_out = np.empty(n_max, dtype=np.int64)
    threshold = epsilon
    for depth in range(max_depth):
        b = path_belief[length - 1]
        q_lower, q_upper = _expand(m, x, b, gamma, True, upper_out, lower_out, prob_out, best_out)
        chooser = q_lower if follow_lower else q_upper
        a = 0
        for c in range(m.n_actions):
            if chooser[c] > chooser[a]:
                a = c
        threshold = threshold / gamma
        best_excess = 0.0
        best_k = -1
        lo = m.pair_lo[x]
        for p in range(lo, m.pair_hi[x]):
            k = p - lo
            if m.pair_action[p] != a or prob_out[k] <= 0.0:
                continue
            excess = prob_out[k] * (upper_out[k] - lower_out[k] - threshold)
            if excess > best_excess:
                best_excess = excess
                best_k = k
        if best_k < 0:
            break
        y = m.pair_target[lo + best_k]
        path_block[length] = y
        for s in range(width):
            path_belief[length, s] = scratch[best_k, s]
        length += 1
        x = y
    _back_up_path(m, length, gamma, True)
    return length


@njit(cache=True, nogil=True)
def _sampled_trial(
    m: SearchArrays,
    x0: int,
    b0: np.ndarray,
    s0: int,
    mdp_action: np.ndarray,
    d: SampledDynamics,
    pair_of: np.ndarray,
    uniforms: np.ndarray,
    max_depth: int,
    gamma: float,
) -> int:  # pragma: no cover - compiled
    """The path of a sampled trial into ``path_block``/``path_belief``, then lower-bound
    backups along it, deepest first; returns its length."""
    path_block, path_belief, scratch, support = m.path_block, m.path_belief, m.scratch, m.support
    width = b0.shape[0]
    _start_path(m, x0, b0)
    length = 1
    x = x0
    s = s0
    for depth in range(max_depth):
        if d.terminal[s]:
            break
        a = mdp_action[s]
        s2, o = draw_step(d, a, s, uniforms[2 * depth], uniforms[2 * depth + 1])
        p = pair_of[x, a, d.class_of[a, o]]
        here = path_belief[length - 1]
        held, n_held = _support(here)
        n = _successor(m, p, 0, here, held, n_held)
        total = 0.0
        for j in range(n):
            total += scratch[0, support[0, j]]
        y = m.pair_target[p]
        moved = y != x
        for t in range(width):
            path_belief[length, t] = scratch[0, t] / total
            moved = moved or abs(path_belief[length, t] - path_belief[length - 1, t]) > _TOL
        if not moved:
            break  # a belief that stays put (a known absorbing state) has nothing more to learn
        x = y
        path_block[length] = x
        length += 1
        s = s2
    _back_up_path(m, length, gamma, False)
    return length


@njit(cache=True, nogil=True)
def _simulate(
    arr: SearchArrays,
    gamma: float,
    d: SampledDynamics,
    R_as: np.ndarray,
    x0: int,
    start: np.ndarray,
    pair_of: np.ndarray,
    episodes: int,
    first: int,
    horizon: int,
    seed: int,
    used: np.ndarray,
) -> np.ndarray:  # pragma: no cover
    """Discounted returns (E,) of the max-vector policy: the true state moves by the model's
    T and O (stacked CSR, row a*S + s), the belief by the block steps it was solved with.
    Episode ``first + e`` draws from its own stream (from ``seed`` and its number), so
    episodes drawn in chunks are the episodes drawn at once. ``used[x, i]`` (bool, n_blocks x
    capacity) is set for every vector that chose an action."""
    b0_cum = d.b0_cumulative
    n_states = b0_cum.shape[0]
    width = arr.scratch.shape[1]
    out = np.zeros(episodes)
    b = np.zeros(width)  # the belief over block x's states, its support listed in held[:n]
    held = np.zeros(width, dtype=np.int64)
    seen = np.full(width, -1, dtype=np.int64)
    start_support = np.flatnonzero(start)
    nxt_index = np.zeros(width, dtype=np.int64)
    nxt_value = np.zeros(width)
    slot = np.zeros(width, dtype=np.int64)
    for e in range(episodes):
        np.random.seed((seed * 1_000_003 + first + e) % 2**32)
        s = min(
            np.searchsorted(b0_cum, np.random.random() * b0_cum[-1], side="right"), n_states - 1
        )
        x = x0
        b[:] = start
        n = len(start_support)
        held[:n] = start_support
        weight = 1.0
        ret = 0.0
        for step in range(horizon):
            if d.terminal[s]:
                break
            best = -np.inf
            chosen = 0
            for i in range(arr.n_alpha[x]):
                v = 0.0
                for j in range(n):
                    v += arr.alpha[x, i, held[j]] * b[held[j]]
                if v > best:
                    best = v
                    chosen = i
            used[x, chosen] = True
            a = arr.alpha_action[x, chosen]
            ret += weight * R_as[a, s]
            weight *= gamma
            u_state = np.random.random()
            s2, o = draw_step(d, a, s, u_state, np.random.random())
            p = pair_of[x, a, d.class_of[a, o]]
            # b' = b @ step_p, normalised; the old entries are zeroed as they are read
            m = 0
            stamp = e * horizon + step
            for j in range(n):
                i = held[j]
                w = b[i]
                b[i] = 0.0
                for q in range(arr.step_ptr[p, i], arr.step_ptr[p, i + 1]):
                    t = arr.step_col[q]
                    if seen[t] != stamp:
                        seen[t] = stamp
                        nxt_index[m] = t
                        nxt_value[m] = 0.0
                        slot[t] = m
                        m += 1
                    nxt_value[slot[t]] += w * arr.step_val[q]
            total = 0.0
            for j in range(m):
                total += nxt_value[j]
            for j in range(m):
                held[j] = nxt_index[j]
                b[nxt_index[j]] = nxt_value[j] / total
            n = m
            x = arr.pair_target[p]
            s = s2
        out[e] = ret
    return out


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel on a one-state model; returns the
    seconds it took. Solvers call it before starting their clock, so time limits measure the
    search, not the compiler."""
    from atpomdp.pomdp.sparse import SparsePOMDP

    start = time.perf_counter()
    one = np.ones((1, 1))
    sawtooth(
        np.zeros((1, 1), dtype=np.int64),
        one,
        np.ones(1, dtype=np.int64),
        -np.ones(1),
        1,
        np.ones(1),
        one,
    )
    step_bounds(np.ones(1), np.ones((1, 1, 1)), one, np.ones(1))
    tiny = SparsePOMDP(
        T=(sp.csr_matrix(one),),
        O=(sp.csr_matrix(one),),
        R_as=np.zeros((1, 1)),
        b0=np.ones(1),
        discount=0.5,
    )
    blocks = BlockedModel.from_model(tiny)
    search = CompiledSearch(
        tiny,
        blocks,
        np.zeros((1, 1)),
        np.zeros((1, 1), dtype=np.int64),
        np.ones(1),
        np.zeros(1, dtype=np.int64),
        capacity=4,
    )
    search.trial(tiny.b0, 1.0, 2, False)
    search.sampled_trial(0, np.zeros(4), 2)
    search.sweep(np.zeros(1, dtype=np.int64))
    search.backup(tiny.b0)
    search.bounds(tiny.b0)
    # prune_upper returns before its kernel with fewer than two points: compile it directly
    _implied_points(
        search.support_index[0],
        search.support_value[0],
        search.support_size[0],
        search.delta[0],
        search.point_value[0],
        0,
        search.corner[0],
        search.width,
    )
    search.simulate(2, 2, 0)
    return time.perf_counter() - start

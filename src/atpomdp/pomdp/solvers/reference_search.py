"""The point-based search in plain numpy: the reference the compiled search is tested against.

Same algorithm and data as :class:`atpomdp.pomdp.solvers.compiled_search.CompiledSearch`, one
Python object per block (:class:`LowerBound`, :class:`UpperBound`) and dense block steps, so it
is meant for small models and for checking the compiled search.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from atpomdp.pomdp.solvers.belief_set import BeliefSet
from atpomdp.pomdp.solvers.bounds import LowerBound, UpperBound, supported
from atpomdp.pomdp.solvers.dynamics import SampledDynamics
from atpomdp.pomdp.solvers.exact import pointwise_undominated
from atpomdp.pomdp.solvers.kernels import draw_column, step_bounds
from atpomdp.pomdp.solvers.structure import BlockedModel, BlockTransitions
from atpomdp.pomdp.sparse import SparsePOMDP


class ReferenceSearch:
    """The per-block bounds and the belief operations on them, for one model.

    A belief is handled as (block x, vector over x's states); see :mod:`.structure`.
    """

    def __init__(
        self,
        model: SparsePOMDP,
        blocks: BlockedModel,
        initial: np.ndarray,
        initial_actions: np.ndarray,
        corner: np.ndarray,
        mdp_action: np.ndarray,
    ) -> None:
        self.model = model
        self.mdp_action = np.asarray(mdp_action, dtype=np.int64)  # (S,) the MDP's best actions
        self.gamma = model.discount
        self.blocks = blocks
        self._steps = [[tr.step for tr in row] for row in blocks.transitions]  # dense, per block
        self.lower = [
            LowerBound(initial[:, xs], initial_actions[:, x])
            for x, xs in enumerate(self.blocks.states)
        ]
        self.n_initial = len(initial)
        self.upper = [UpperBound(corner[xs]) for xs in self.blocks.states]
        self._lower_pruned_at = self.n_vectors
        self._upper_pruned_at = [1 for _ in self.upper]
        self.beliefs = BeliefSet(max(len(xs) for xs in self.blocks.states))
        # per block, (vectors, actions) pruned from the search, kept for the policy
        self.pruned: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in self.lower]

    @property
    def n_vectors(self) -> int:
        return sum(lb.n for lb in self.lower)

    @property
    def n_points(self) -> int:
        return sum(ub.m for ub in self.upper)

    # ------------------------------------------------------------- bounds at a belief
    def bounds(self, belief: np.ndarray) -> tuple[float, float]:
        """Proven (lower, upper) at a full-length belief lying in one block."""
        x, b = self.blocks.split(belief)
        return float(self.lower[x].values(b[None, :])[0]), float(
            self.upper[x].values(b[None, :])[0]
        )

    def expand(self, x: int, b: np.ndarray, with_upper: bool = True) -> _Expansion:
        """Successors of (x, b) under every action and observation class, with both bounds
        (without ``with_upper``, the upper Q-values are the linear corner bounds alone)."""
        immediate = self.blocks.rewards[x] @ b
        q_lower = immediate.copy()
        q_base = immediate.copy()
        steps = []
        for tr, step in zip(self.blocks.transitions[x], self._steps[x]):
            G, prob, best, score, base = step_bounds(
                b, step, self.lower[tr.target].alphas, self.upper[tr.target].corner
            )
            np.add.at(q_lower, tr.pairs[:, 0], self.gamma * score)
            np.add.at(q_base, tr.pairs[:, 0], self.gamma * base)
            with np.errstate(divide="ignore", invalid="ignore"):
                steps.append(
                    _Step(
                        tr,
                        step,
                        G / prob[:, None],
                        prob,
                        best,
                        score / prob,
                        np.full(len(prob), np.nan),
                    )
                )
        if not with_upper:
            return _Expansion(q_lower, q_base, steps)
        # an action whose linear (corner) bound is below the best lower Q-value cannot be
        # optimal: its linear bound stands, and the sawtooth is evaluated only for the others
        candidates = q_base >= q_lower.max()
        q_upper = q_base.copy()
        q_upper[candidates] = immediate[candidates]
        for st in steps:
            use = candidates[st.transition.pairs[:, 0]] & (st.probability > 0)
            if use.any():
                st.upper[use] = self.upper[st.transition.target].values(st.beliefs[use])
                np.add.at(
                    q_upper,
                    st.transition.pairs[use, 0],
                    self.gamma * st.probability[use] * st.upper[use],
                )
        return _Expansion(q_lower, q_upper, steps)

    def backup(self, belief: np.ndarray) -> None:
        self._backup(*self.blocks.split(belief))

    def _backup(self, x: int, b: np.ndarray, with_upper: bool = True) -> None:
        """Bellman backup at (x, b): the lower bound, and the upper one ``with_upper``."""
        expansion = self.expand(x, b, with_upper)
        if with_upper:
            self.upper[x].add(b, float(expansion.q_upper.max()))
        a = int(expansion.q_lower.argmax())
        if expansion.q_lower[a] > float(self.lower[x].values(b[None, :])[0]) + 1e-12:
            alpha = self.blocks.rewards[x][a].copy()
            for st in expansion.steps:
                mine = st.transition.pairs[:, 0] == a
                if mine.any():
                    chosen = self.lower[st.transition.target].alphas[st.best[mine]]  # (P_a, |y|)
                    alpha += self.gamma * np.einsum("pst,pt->s", st.step[mine], chosen)
            self.lower[x].add(alpha, a)

    def trial(
        self, b0: np.ndarray, epsilon: float, max_depth: int, follow_lower: bool = False
    ) -> int:
        """One HSVI trial from b0; with ``follow_lower`` it takes the lower bound's greedy
        action instead of the upper bound's, refining the beliefs the current policy visits.
        The path's beliefs join :attr:`beliefs`; returns its length."""
        x, b = self.blocks.split(b0)
        path = [(x, b)]
        for depth in range(max_depth):
            expansion = self.expand(x, b)
            a = int((expansion.q_lower if follow_lower else expansion.q_upper).argmax())
            threshold = epsilon * self.gamma ** -(depth + 1)
            best_excess, best_next = 0.0, None
            for st in expansion.steps:
                mine = (st.transition.pairs[:, 0] == a) & (st.probability > 0)
                if not mine.any():
                    continue
                excess = st.probability * (st.upper - st.lower - threshold)
                excess[~mine] = -np.inf
                i = int(excess.argmax())
                if excess[i] > best_excess:
                    best_excess, best_next = float(excess[i]), (st.transition.target, st.beliefs[i])
            if best_next is None:
                break
            x, b = best_next
            path.append((x, b))
        for x, b in reversed(path):
            self._backup(x, b)
        for x, b in path:
            self.beliefs.add(x, b)
        return len(path)

    def lower_corners(self, corner: np.ndarray) -> None:
        """Lower the upper bound's corners to ``corner`` (S,, valid upper bounds on V* at
        each state) where those are below them."""
        for x, xs in enumerate(self.blocks.states):
            self.upper[x].lower_corners(corner[xs])

    def sampled_trial(self, start_state: int, uniforms: np.ndarray, max_depth: int) -> int:
        """One sampled trial (FSVI, Shani, Brafman & Shimony 2007): a true state, drawn from
        b0 as ``start_state``, moves by the model while the agent takes the action the fully
        observable MDP's policy takes in that state; the belief follows the observations
        drawn (each step's next state and observation by the next two of ``uniforms``) until
        a terminal state, a belief its step leaves unchanged, or ``max_depth`` steps. Then
        lower-bound backups along the path, deepest first. Without the upper bound it is
        cheap, and it backs up the beliefs a good policy meets, drawn as often as they occur,
        where HSVI's trials follow only the one observation of largest excess. The path's
        beliefs join :attr:`beliefs`; returns its length."""
        d, n_states = self.dynamics, self.model.n_states
        x, b = self.blocks.split(self.model.b0)
        path = [(x, b)]
        s = int(start_state)
        for depth in range(max_depth):
            if d.terminal[s]:
                break
            a = int(self.mdp_action[s])
            s = draw_column(d.T_ptr, d.T_col, d.T_val, a * n_states + s, uniforms[2 * depth])
            o = draw_column(d.O_ptr, d.O_col, d.O_val, a * n_states + s, uniforms[2 * depth + 1])
            c = d.class_of[a, o]
            for tr, step in zip(self.blocks.transitions[x], self._steps[x]):
                hit = np.flatnonzero((tr.pairs[:, 0] == a) & (tr.pairs[:, 1] == c))
                if len(hit):
                    successor = b @ step[hit[0]]
                    y, successor = tr.target, successor / successor.sum()
                    break
            if y == x and np.abs(successor - b).max() <= 1e-12:
                break  # a belief that stays put (a known absorbing state) has nothing to learn
            x, b = y, successor
            path.append((x, b))
        for x, b in reversed(path):
            self._backup(x, b, with_upper=False)
        for x, b in path:
            self.beliefs.add(x, b)
        return len(path)

    @cached_property
    def dynamics(self) -> SampledDynamics:
        return SampledDynamics.of(self.model, self.blocks)

    def sweep(self, order: np.ndarray) -> int:
        """Lower-bound backups at the collected beliefs ``order`` lists (indices into
        :attr:`beliefs`), in that order, skipping a belief whose lower value has risen since
        the sweep began (Perseus: a vector backed up elsewhere already improved it). Returns
        the number of backups done."""
        chosen = [(int(self.beliefs.block[i]), self.beliefs.point[i]) for i in order]
        chosen = [(x, b[: len(self.blocks.states[x])]) for x, b in chosen]
        start = [self._lower_value(x, b) for x, b in chosen]
        done = 0
        for (x, b), before in zip(chosen, start):
            if self._lower_value(x, b) > before + 1e-12:
                continue
            self._backup(x, b, with_upper=False)
            done += 1
        return done

    def _lower_value(self, x: int, b: np.ndarray) -> float:
        return float(self.lower[x].values(b[None, :])[0])

    def maintain(self, b0: np.ndarray) -> None:
        """Prune the lower bound once it has doubled since its last pruning (see
        :meth:`prune_lower`), and a block's points once they have (those the others imply)."""
        if self.n_vectors > 2 * self._lower_pruned_at + 64:
            self.prune_lower(b0)
            self._lower_pruned_at = self.n_vectors
        for x in range(self.blocks.n_blocks):
            if self.upper[x].m > 2 * self._upper_pruned_at[x] + 256:
                self.upper[x].prune()
                self._upper_pruned_at[x] = self.upper[x].m

    def finalize(self, b0: np.ndarray, drop_dominated: bool = True) -> None:
        """Put the vectors pruned during the search back beside the kept ones: together
        they are the policy (see :func:`~atpomdp.pomdp.solvers.bounds.supported`), less those
        another one dominates entry by entry (which the policy does not need), unless
        ``drop_dominated`` is off."""
        for lb, part in zip(self.lower, self.pruned):
            for vectors, actions in part:
                for alpha, action in zip(vectors, actions):
                    lb.add(alpha, int(action))
            if not drop_dominated:
                continue
            keep = np.zeros(lb.n, dtype=bool)
            keep[pointwise_undominated(lb.alphas)] = True
            lb.compact(keep)
        self.pruned = [[] for _ in self.pruned]

    def prune_lower(self, b0: np.ndarray) -> None:
        """Keep the vectors best at b0 or at a collected belief for the search
        (:func:`~atpomdp.pomdp.solvers.bounds.supported`); the others wait in
        :attr:`pruned` for :meth:`finalize`."""
        x0, start = self.blocks.split(b0)
        beliefs = []
        for x, xs in enumerate(self.blocks.states):
            at = self.beliefs.point[self.beliefs.block == x, : len(xs)]
            beliefs.append(np.vstack([at, start[None, :]]) if x == x0 else at)
        keep = supported([lb.alphas for lb in self.lower], beliefs, self.n_initial)
        for lb, mask, part in zip(self.lower, keep, self.pruned):
            if not mask.all():
                part.append((lb.alphas[~mask].copy(), lb.actions[~mask].copy()))
            lb.compact(mask)

    def policy_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        """Full-length vectors (N, S) and actions (N,): each block's vectors, padded elsewhere
        with a value below every vector entry so that, at any belief lying in one block, only
        that block's vectors can attain the maximum."""
        floor = min(float(lb.alphas.min()) for lb in self.lower) - 1.0
        rows, actions = [], []
        for xs, lb in zip(self.blocks.states, self.lower):
            full = np.full((lb.n, self.model.n_states), floor)
            full[:, xs] = lb.alphas
            rows.append(full)
            actions.append(lb.actions)
        return np.vstack(rows), np.concatenate(actions)


@dataclass(frozen=True)
class _Step:
    """Successors of one belief into one target block, one row per (action, class) pair."""

    transition: BlockTransitions
    step: np.ndarray  # (P, |x|, |y|) the transition's steps, dense
    beliefs: np.ndarray  # (P, |y|) normalised successor beliefs (NaN rows where probability is 0)
    probability: np.ndarray  # (P,)
    best: np.ndarray  # (P,) index of the best lower-bound vector of the target block
    lower: np.ndarray  # (P,) lower bound at each successor belief
    upper: np.ndarray  # (P,) upper bound at each successor belief (NaN where not needed)


@dataclass(frozen=True)
class _Expansion:
    q_lower: np.ndarray  # (A,)
    q_upper: np.ndarray  # (A,)
    steps: list[_Step]

"""A point-based solver of the HSVI family (Smith & Simmons 2004, 2005) with certified bounds.

It keeps a lower bound (alpha vectors, initialised with the values of block-conditioned
policies) and an upper bound (sawtooth over belief points, with corners from the fast informed
bound, refined as the gap narrows). Its time is shared among HSVI trials (beliefs reachable
from b0 where the bounds disagree most, both bounds backed up along each), sampled trials
(FSVI: beliefs a good policy meets, the lower bound backed up) and Perseus-style sweeps over
the beliefs collected. It stops when the gap at b0 reaches the target or the time limit
passes; the bounds it reports at b0 are proven (each is the value of a Bellman backup of a
valid bound).

The time limit covers everything after the one-off compilation of the kernels (reported apart
as ``compile_seconds``): reading the structure, the initial bounds (whose iterations stop at
their own share of the limit, valid bounds at any iterate) and the search, which is checked
between trials. The model is handled sparsely throughout (:mod:`atpomdp.pomdp.sparse`).

Structure it uses without knowing the domain: observations with proportional likelihoods are
merged, and the states are split into observable blocks (:mod:`.structure`), so each belief
and each bound lives on one block's states.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.solvers.mdp import Contraction, MDPOperators
from atpomdp.pomdp.solvers.structure import BlockedModel
from atpomdp.pomdp.sparse import SparsePOMDP, as_sparse

if TYPE_CHECKING:
    from atpomdp.pomdp.solvers.compiled_search import CompiledSearch
    from atpomdp.pomdp.solvers.reference_search import ReferenceSearch

#: Shares of the time left after the structure is found by which the initial lower bound
#: (block policies) and then the initial upper bound (FIB) stop.
BLOCK_POLICY_SHARE, FIB_SHARE = 0.15, 0.4
#: The FIB corners are first taken this close to their fixed point (a share of the value
#: scale, max |R| / (1 - γ)); the search refines them once its gap at b0 is within
#: :data:`CORNER_GAP_RATIO` of their distance.
INITIAL_CORNER_TOLERANCE = 1e-4
CORNER_GAP_RATIO = 100.0
#: Most FIB iterations in one call (an iterate is a valid bound whenever it stops).
MAX_CORNER_ITERATIONS = 100_000
#: Seconds one chunk of lower-bound sweeps aims to last (the time limit is checked between).
SWEEP_SECONDS = 0.02
#: Seconds the compacting episodes may take, ending no later than this long after the time
#: limit (at least one chunk runs, so a search that overran its limit compacts with fewer).
COMPACT_SECONDS = 0.5
#: A compacting episode or a sampled trial ends once the discount has shrunk the rest to this
#: share of a step.
EPISODE_WEIGHT = 0.01
#: Largest policy (vectors x states) :meth:`PointBasedSolver.solve` writes out in full.
MAX_POLICY_ENTRIES = 50_000_000


@dataclass(frozen=True)
class BoundsSnapshot:
    """The proven bounds at b0 at one moment of a solve."""

    seconds: float
    lower: float
    upper: float
    n_alpha: int
    n_points: int
    trials: int

    @property
    def gap(self) -> float:
        return self.upper - self.lower


@dataclass
class SolveOutcome:
    """A finished search: its bounds (``metadata``) and the search itself, whose vectors are
    the policy (per block, so that even large models stay in memory)."""

    search: CompiledSearch | ReferenceSearch
    model: SparsePOMDP
    metadata: dict[str, Any]

    def policy(self, max_entries: int = MAX_POLICY_ENTRIES) -> AlphaVectorPolicy:
        """The policy as full-length alpha vectors (padded outside each block); a policy of
        more than ``max_entries`` entries (vectors x states) is refused with a ValueError."""
        n = self.search.n_vectors * self.model.n_states
        if n > max_entries:
            raise ValueError(
                f"the policy has {self.search.n_vectors} vectors over {self.model.n_states} states "
                f"({n:,} entries, more than {max_entries:,}); use the outcome's search "
                "(per-block vectors) instead of full-length vectors"
            )
        alphas, actions = self.search.policy_vectors()
        return AlphaVectorPolicy(
            alphas,
            actions,
            actions=self.model.actions,
            states=self.model.states,
            metadata=self.metadata,
        )

    def simulate(self, episodes: int, horizon: int, seed: int = 0) -> np.ndarray:
        """Discounted returns of ``episodes`` Monte-Carlo episodes of the policy (compiled
        search only); see :meth:`CompiledSearch.simulate`."""
        from atpomdp.pomdp.solvers.compiled_search import CompiledSearch

        if not isinstance(self.search, CompiledSearch):
            raise TypeError(
                "simulation runs on the compiled search; solve with implementation='compiled'"
            )
        return self.search.simulate(episodes, horizon, seed)


@dataclass
class PointBasedSolver:
    """Heuristic search value iteration with sawtooth upper and alpha-vector lower bounds.

    Parameters
    ----------
    target_gap : float
        Stop once upper - lower at b0 is at most this.
    time_limit : float
        Stop after this many seconds (see the module notes for what they cover).
    max_depth : int
        Longest trial.
    gap_fraction : float
        Each trial aims to shrink the gap at b0 to this fraction of its current value (HSVI2's
        adaptive epsilon), never below ``target_gap``.
    lower_trial_every : int
        Every this many trials, one follows the lower bound's greedy action (the policy being
        returned) instead of the upper bound's; 0 turns this off.
    sampled_share : float
        Share of the search's time given to sampled trials (FSVI: the true state drawn, the
        MDP's action for it, lower-bound backups along the path; see
        :meth:`ReferenceSearch.sampled_trial`); 0 turns them off.
    sweep_share : float
        Share of the search's time given to Perseus-style lower-bound backups over the
        beliefs the trials collected (in random order, a chunk between trials); 0 turns them
        off. HSVI trials, which alone tighten the upper bound, take the rest.
    compact_episodes : int
        The returned policy keeps, of every vector the search made, the initial ones and
        those that chose an action in up to this many simulated episodes, as many as
        :data:`COMPACT_SECONDS` allow (compiled search: :meth:`CompiledSearch.compact`).
        The whole set grows with the search (about 75,000 vectors after 20 s on the AT-POMDP)
        while the policy acts from a few thousand. 0 returns the whole set.
    seed : int
        Seeds the sampled trials, the order of the sweeps' backups and the compacting
        episodes.
    implementation : {"compiled", "reference"}
        The numba search (:mod:`.compiled_search`) or the plain reference
        (:mod:`.reference_search`) it is tested against; both compute the same bounds.
    progress : callable, optional
        Called with a :class:`BoundsSnapshot` after every trial.
    """

    target_gap: float = 1e-3
    time_limit: float = 60.0
    max_depth: int = 400
    gap_fraction: float = 0.9
    lower_trial_every: int = 2
    sampled_share: float = 0.25
    sweep_share: float = 0.25
    compact_episodes: int = 1000
    seed: int = 0
    implementation: Literal["compiled", "reference"] = "compiled"
    progress: Callable[[BoundsSnapshot], None] | None = None
    history: list[BoundsSnapshot] = field(default_factory=list, init=False)

    def solve(self, model: TabularPOMDP | SparsePOMDP) -> AlphaVectorPolicy:
        return self.run(model).policy()

    def run(self, model: TabularPOMDP | SparsePOMDP) -> SolveOutcome:
        """Solve ``model``; the outcome holds the bounds and the per-block policy."""
        if not (self.target_gap > 0 and self.time_limit > 0 and np.isfinite(self.time_limit)):
            raise ValueError(
                f"target_gap and time_limit must be positive; got {self.target_gap}, "
                f"{self.time_limit}"
            )
        shares = {"sampled_share": self.sampled_share, "sweep_share": self.sweep_share}
        if not all(0.0 <= v < 1.0 for v in shares.values()) or sum(shares.values()) >= 1.0:
            raise ValueError(
                "sampled_share and sweep_share must lie in [0, 1) and leave the HSVI trials "
                f"a share; got {self.sampled_share} and {self.sweep_share}"
            )
        from atpomdp.pomdp.solvers.compiled_search import warm_up

        compile_seconds = warm_up()
        start = time.perf_counter()
        sparse = as_sparse(model)
        initial = initial_bounds(sparse, start, self.time_limit, self.target_gap)
        search = make_search(sparse, initial, self.implementation)
        setup_seconds = time.perf_counter() - start
        b0 = np.asarray(sparse.b0, dtype=float)
        self.history = []
        trials = 0

        def snapshot() -> BoundsSnapshot:
            lower, upper = search.bounds(b0)
            snap = BoundsSnapshot(
                time.perf_counter() - start, lower, upper, search.n_vectors, search.n_points, trials
            )
            self.history.append(snap)
            if self.progress is not None:
                self.progress(snap)
            return snap

        snap = snapshot()
        rng = np.random.default_rng(self.seed)
        sweeps = _Sweeps(search, rng)
        gamma = float(sparse.discount)
        episode_steps = self.max_depth
        if gamma < 1.0:
            weighted = math.ceil(math.log(EPISODE_WEIGHT) / math.log(max(gamma, 1e-12)))
            episode_steps = min(self.max_depth, max(1, weighted))
        schedule = _Schedule(
            {
                "trial": 1.0 - self.sampled_share - self.sweep_share,
                "sampled": self.sampled_share,
                "sweep": self.sweep_share,
            }
        )
        sampled = 0
        fib = initial.fib
        while snap.gap > self.target_gap and snap.seconds < self.time_limit:
            if (
                fib.distance_bound > initial.corner_tolerance
                and CORNER_GAP_RATIO * fib.distance_bound > snap.gap
            ):
                # the corners' own slack is now a real part of the gap: refine them
                fib.advance(
                    initial.corner_tolerance,
                    MAX_CORNER_ITERATIONS,
                    deadline=min(time.perf_counter() + SWEEP_SECONDS, start + self.time_limit),
                )
                search.lower_corners(fib.vectors.max(axis=0))
                snap = snapshot()
                continue
            work = schedule.next(sweep_ready=search.beliefs.n > 0)
            began = time.perf_counter()
            if work == "sweep":
                sweeps.run(start + self.time_limit)
            elif work == "sampled":
                state = int(search.dynamics.start_states(rng.random(1))[0])
                search.sampled_trial(state, rng.random(2 * episode_steps), episode_steps)
                sampled += 1
            else:
                epsilon = max(self.target_gap, self.gap_fraction * snap.gap)
                search.trial(
                    b0,
                    epsilon,
                    self.max_depth,
                    follow_lower=self.lower_trial_every > 0
                    and trials % self.lower_trial_every == 1,
                )
                trials += 1
            schedule.spent[work] += time.perf_counter() - began
            search.maintain(b0)
            snap = snapshot()
        # final backup at b0 so the root's own vector is in the set
        search.backup(b0)
        compacting = self.compact_episodes > 0 and self.implementation == "compiled"
        search.finalize(b0, drop_dominated=not compacting)
        compact_seconds, compact_done = 0.0, 0
        if compacting:
            began = time.perf_counter()
            compact_done = search.compact(  # type: ignore[union-attr]
                b0,
                self.compact_episodes,
                episode_steps,
                self.seed,
                min(COMPACT_SECONDS, max(0.0, start + self.time_limit + COMPACT_SECONDS - began)),
            )
            compact_seconds = time.perf_counter() - began
        snap = snapshot()
        metadata = {
            "solver": "point-based (HSVI, sawtooth upper bound)",
            "lower_bound": snap.lower,
            "upper_bound": snap.upper,
            "gap": snap.gap,
            "seconds": snap.seconds,
            "setup_seconds": setup_seconds,
            "compile_seconds": compile_seconds,
            "compact_seconds": compact_seconds,
            "compact_episodes": compact_done,
            "trials": snap.trials,
            "sampled_trials": sampled,
            "sweep_backups": sweeps.backups,
            "seconds_by_work": dict(schedule.spent),
            "n_upper_points": snap.n_points,
            "n_blocks": search.blocks.n_blocks,
            "history": [asdict(h) for h in self.history[:: max(1, len(self.history) // 200)]],
        }
        return SolveOutcome(search, sparse, metadata)


class _Schedule:
    """Which kind of work runs next: the one furthest below its share of the time all of
    them have taken so far (ties go to the first listed, so the search opens with a trial)."""

    def __init__(self, shares: dict[str, float]) -> None:
        self.shares = {work: share for work, share in shares.items() if share > 0}
        self.spent = dict.fromkeys(self.shares, 0.0)

    def next(self, sweep_ready: bool) -> str:
        ready = [w for w in self.shares if w != "sweep" or sweep_ready]
        return min(ready, key=lambda w: self.spent[w] / self.shares[w])


class _Sweeps:
    """Perseus-style sweeps, a chunk at a time: each chunk is the next part of a random
    permutation of the collected beliefs, sized to last about :data:`SWEEP_SECONDS` (and to
    end by the deadline)."""

    def __init__(self, search: CompiledSearch | ReferenceSearch, rng: np.random.Generator) -> None:
        self.search, self.rng = search, rng
        self.backups = 0
        self._order = np.zeros(0, dtype=np.int64)
        self._seconds_per_backup = 1e-4

    def run(self, deadline: float) -> None:
        if len(self._order) == 0:
            self._order = self.rng.permutation(self.search.beliefs.n)
        began = time.perf_counter()
        budget = min(SWEEP_SECONDS, max(0.0, deadline - began))
        size = int(max(1, min(len(self._order), budget / self._seconds_per_backup)))
        chunk, self._order = self._order[:size], self._order[size:]
        done = self.search.sweep(chunk)
        seconds = time.perf_counter() - began
        self.backups += done
        if done:
            self._seconds_per_backup = max(1e-7, seconds / done)


@dataclass
class InitialBounds:
    """What a search starts from, each part stopped at its share of the time limit.

    Attributes
    ----------
    blocks : BlockedModel
        The model's observable blocks (:mod:`.structure`).
    vectors, actions : ndarray, shapes (k, S) and (k, blocks)
        Block-policy values, the lower bound's first vectors (:func:`block_policy_vectors`).
    fib : Contraction
        The FIB iteration (A, S), from the MDP's Q-values raised above Q*. Every iterate is
        an upper bound; the search takes the corners it has and refines them when its gap
        calls for it.
    mdp_action : ndarray of int, shape (S,)
        The fully observable MDP's best action per state, the sampled trials' guide.
    corner_tolerance : float
        How close to its fixed point the FIB iteration is worth taking (the target gap's
        hundredth, and no more than 1e-10 of the value scale).
    """

    blocks: BlockedModel
    vectors: np.ndarray
    actions: np.ndarray
    fib: Contraction
    mdp_action: np.ndarray
    corner_tolerance: float


def initial_bounds(
    model: SparsePOMDP,
    start: float | None = None,
    time_limit: float = float("inf"),
    target_gap: float = 1e-3,
) -> InitialBounds:
    """Structure, block-policy vectors and FIB corners, each of the initial bounds stopped at
    its share of what is left of ``time_limit`` (counted from ``start``) once the structure
    is found, and FIB at a loose tolerance (:data:`INITIAL_CORNER_TOLERANCE`) at first."""
    start = time.perf_counter() if start is None else start
    blocks = BlockedModel.from_model(model)
    # the shares are of the time the structure left (on a large model it takes a good part
    # of a short limit); the lower bound's policies come first, as they make the policy
    after = time.perf_counter()
    left = max(0.0, start + time_limit - after)
    operators = MDPOperators(model)
    vectors, actions = block_policy_vectors(
        model, blocks, deadline=after + BLOCK_POLICY_SHARE * left, operators=operators
    )
    q_mdp = operators.mdp_upper()
    scale = max(1.0, float(np.abs(model.R_as).max()) / (1.0 - model.discount))
    tolerance = min(1e-10 * scale, 0.01 * target_gap)
    fib = Contraction(operators.fib, q_mdp, model.discount)
    fib.advance(
        max(tolerance, INITIAL_CORNER_TOLERANCE * scale),
        MAX_CORNER_ITERATIONS,
        deadline=after + FIB_SHARE * left,
    )
    return InitialBounds(blocks, vectors, actions, fib, q_mdp.argmax(axis=0), tolerance)


def make_search(
    model: SparsePOMDP,
    initial: InitialBounds,
    implementation: Literal["compiled", "reference"] = "compiled",
) -> CompiledSearch | ReferenceSearch:
    """The compiled or the reference search, started from ``initial``'s bounds as they are
    (the corners from its FIB iterate so far)."""
    corner = initial.fib.vectors.max(axis=0)
    parts = (initial.blocks, initial.vectors, initial.actions, corner, initial.mdp_action)
    if implementation == "reference":
        from atpomdp.pomdp.solvers.reference_search import ReferenceSearch

        return ReferenceSearch(model, *parts)
    from atpomdp.pomdp.solvers.compiled_search import CompiledSearch

    return CompiledSearch(model, *parts)


def build_search(
    model: SparsePOMDP,
    implementation: Literal["compiled", "reference"] = "compiled",
    start: float | None = None,
    time_limit: float = float("inf"),
    target_gap: float = 1e-3,
) -> CompiledSearch | ReferenceSearch:
    """A search from the initial bounds (:func:`initial_bounds`), its corners refined to
    their tolerance."""
    initial = initial_bounds(model, start, time_limit, target_gap)
    initial.fib.advance(initial.corner_tolerance, MAX_CORNER_ITERATIONS)
    return make_search(model, initial, implementation)


def block_policy_vectors(
    model: TabularPOMDP | SparsePOMDP,
    blocks: BlockedModel,
    keep: int = 16,
    max_policies: int = 50_000,
    deadline: float | None = None,
    operators: MDPOperators | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Values of policies that choose one action per observable block, solved exactly.

    Such a policy only needs what the agent always knows (its block), so its value vector is
    a valid lower bound in every block (the lower bound starts from them). With one block these
    are the blind policies. All A^blocks policies are evaluated when there are at most
    ``max_policies`` (else only the blind ones), blind ones first, until ``deadline`` (the
    blind ones always: A solves, the least that makes a useful policy). The ``keep`` best at b0
    are returned, shapes (keep, S) and (keep, blocks): the action each policy takes per block.
    """
    sparse = as_sparse(model)
    n_a, n_b = sparse.n_actions, blocks.n_blocks
    blind = np.repeat(np.arange(n_a)[:, None], n_b, axis=1)
    if n_b > 1 and n_a**n_b <= max_policies:
        every = np.array(np.meshgrid(*[np.arange(n_a)] * n_b, indexing="ij")).reshape(n_b, -1).T
        mixed = every[~np.all(every == every[:, :1], axis=1)]
        choices = np.vstack([blind, mixed])
    else:
        choices = blind
    operators = MDPOperators(sparse) if operators is None else operators
    values, done = [], []
    for i, choice in enumerate(choices):
        if deadline is not None and i >= n_a and time.perf_counter() > deadline:
            break
        values.append(operators.evaluate(choice[blocks.block_of]))
        done.append(choice)
    table = np.array(values)
    best = np.argsort(-(table @ sparse.b0), kind="stable")[:keep]
    return table[best], np.array(done)[best]

"""Exact value iteration by incremental pruning (Cassandra, Littman & Zhang 1997).

For tiny problems (a handful of states) and for cross-checking the approximate solvers: every
value function it returns comes with a proven interval for V* at every belief.

Why the bounds hold:

- The iteration starts from a lower bound on V*: the blind-policy vectors, improved by
  point-based backups on a grid of beliefs (each backed-up vector is the value of a conditional
  plan, so the set stays a lower bound; near the fixed point it also keeps the exact sets
  small). A Bellman backup of a lower bound is a lower bound, and pruning only removes
  vectors, so every V_n <= V*.
- Pruning drops a vector only with a certificate (the dual of the pruning linear program) that
  the kept vectors are within ``prune_tolerance`` of it at every belief; the certified errors of
  one backup add up to ε_n, so H V_{n-1} - ε_n <= V_n <= H V_{n-1}.
- With d_n = max_b (V_n(b) - V_{n-1}(b)), also certified by linear-programming duality,
  V*(b) - V_n(b) <= (γ d_n + ε_n) / (1 - γ) for every b (one-sided, since V_n <= V*).
  With exact pruning this is the familiar γδ / (1 - γ).

Certificates come from the dual multipliers of scipy's HiGHS solver but are re-evaluated in
plain arithmetic, so the solver's own tolerances cannot make a bound unsound.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.solvers.mdp import blind_lower_bound_vectors, fib_vectors

#: Relative gap under which two vector values at a belief count as tied.
_TIE_TOLERANCE = 1e-12
#: Pruning first keeps the best vector at each point of a belief grid of about this many
#: points per state (no linear program needed for those).
_SEED_BELIEFS_PER_STATE = 100
#: The componentwise-dominance pass costs N^2 S; above this many vectors the linear programs
#: (with their bulk mixture checks) are cheaper.
_POINTWISE_LIMIT = 2000


class TimeLimitReached(Exception):
    """The deadline given to a backup passed before it finished."""


@dataclass(frozen=True)
class DominanceCheck:
    """How much better a vector w can be than a set U of vectors, δ* = max_b min_u (w - u)·b.

    Attributes
    ----------
    belief : ndarray, shape (S,)
        A belief at which w is ``advantage`` above every u (the LP's witness).
    advantage : float
        min_u (w - u)·belief, a lower bound on δ*.
    certificate : float
        max_s (w - c)(s) for ``combination`` c, an upper bound on δ*:
        w·b <= max_u u·b + certificate at every belief b.
    combination : ndarray, shape (S,)
        c = Σ_j λ_j u_j with λ in the simplex (the LP's dual weights, or a single u), so
        c·b <= max_u u·b at every belief.
    """

    belief: np.ndarray
    advantage: float
    certificate: float
    combination: np.ndarray


@dataclass(frozen=True)
class BackupResult:
    """One exact Bellman backup of a set of alpha vectors.

    Attributes
    ----------
    alphas : ndarray, shape (N, S)
        The pruned vectors of H V.
    alpha_actions : ndarray of int, shape (N,)
        Root action of each vector.
    error_bound : float
        Certified bound on max_b (H V(b) - V_new(b)), the value lost by pruning (>= 0).
    """

    alphas: np.ndarray
    alpha_actions: np.ndarray
    error_bound: float


def dominance_check(w: np.ndarray, others: np.ndarray) -> DominanceCheck:
    """Solve max δ s.t. (w - u)·b >= δ for every row u of ``others`` (K, S), b in the simplex."""
    from scipy.optimize import linprog  # imported here: scipy.optimize is slow to import

    n_others, n_states = others.shape
    # Variables (b_1..b_S, δ): minimise -δ subject to δ + (u - w)·b <= 0, Σ b = 1, b >= 0.
    result = linprog(
        c=np.r_[np.zeros(n_states), -1.0],
        A_ub=np.hstack([others - w, np.ones((n_others, 1))]),
        b_ub=np.zeros(n_others),
        A_eq=np.r_[np.ones(n_states), 0.0][None, :],
        b_eq=np.ones(1),
        bounds=[(0.0, None)] * n_states + [(None, None)],
        method="highs",
    )
    gaps = w[None, :] - others  # (K, S)
    if result.status == 0 and result.x is not None:
        belief = _to_simplex(result.x[:n_states], n_states)
        weights = np.clip(-np.asarray(result.ineqlin.marginals, dtype=float), 0.0, None)
    else:  # pragma: no cover - HiGHS solves these small bounded LPs; stay sound if it does not
        belief = np.full(n_states, 1.0 / n_states)
        weights = np.zeros(n_others)
    # A single vector is also a valid dual point; take whichever certificate is tighter.
    single = int(gaps.max(axis=1).argmin())
    combination, certificate = others[single], float(gaps[single].max())
    if weights.sum() > 0.0:
        mixed = (weights / weights.sum()) @ others
        if float(np.max(w - mixed)) < certificate:
            combination, certificate = mixed, float(np.max(w - mixed))
    return DominanceCheck(belief, float((gaps @ belief).min()), certificate, combination)


def pointwise_undominated(vectors: np.ndarray) -> np.ndarray:
    """Indices of the vectors that no other vector dominates componentwise.

    Of identical vectors the first is kept. No tolerance: dropped vectors lose nothing.
    """
    n = vectors.shape[0]
    keep = np.ones(n, dtype=bool)
    chunk = max(1, 2_000_000 // max(1, n * vectors.shape[1]))
    for start in range(0, n, chunk):
        block = vectors[start : start + chunk]  # (C, S)
        ge = (vectors[None, :, :] >= block[:, None, :]).all(
            axis=2
        )  # ge[c, j]: vectors[j] >= block[c]
        gt = (vectors[None, :, :] > block[:, None, :]).any(axis=2)
        rows = np.arange(start, start + block.shape[0])
        earlier = np.arange(n)[None, :] < rows[:, None]
        beaten = ge & (gt | earlier)
        beaten[np.arange(block.shape[0]), rows] = False
        keep[rows] = ~beaten.any(axis=1)
    return np.flatnonzero(keep)


def prune(
    vectors: np.ndarray, tolerance: float, deadline: float | None = None
) -> tuple[np.ndarray, float]:
    """Indices of a subset of ``vectors`` (N, S) with the same upper envelope, and its error.

    Cheap passes first: the best vector at each point of a belief grid is kept; vectors under a
    mixture of two kept vectors, and vectors dominated componentwise, are dropped. Lark's
    linear-programming filter settles the rest. A vector is dropped only with a certificate of
    at most ``tolerance`` (a convex combination of kept vectors that it exceeds by no more than
    that in any state), so the returned error, the largest certificate of a dropped vector
    (>= 0), bounds how far the envelope fell.
    Raises :class:`TimeLimitReached` once ``time.perf_counter()`` passes ``deadline``.
    """
    _check_deadline(deadline)
    _, first = np.unique(vectors, axis=0, return_index=True)
    candidates_idx = np.sort(first)
    candidates = vectors[candidates_idx]
    n = candidates.shape[0]
    if n <= 1:
        return candidates_idx, 0.0
    active = np.ones(n, dtype=bool)
    kept: list[int] = []
    error = 0.0

    def drop_covered(combination: np.ndarray) -> None:
        # Every active vector within tolerance of a point below the envelope is dominated;
        # one combination often settles many vectors without a linear program of their own.
        nonlocal error
        excess = (candidates - combination).max(axis=1)
        covered = active & (excess <= tolerance)
        if covered.any():
            error = max(error, float(excess[covered].max()))
            active[covered] = False

    def keep(j: int) -> None:
        active[j] = False
        kept.append(j)
        drop_covered(candidates[j])

    def drop_under_mixtures() -> None:
        nonlocal error
        remaining = np.flatnonzero(active)
        excess = _pair_mixture_excess(candidates[remaining], candidates[kept], tolerance)
        covered = excess <= tolerance
        if covered.any():
            error = max(error, float(excess[covered].max()))
            active[remaining[covered]] = False

    # The best vector at any belief belongs to the envelope (ties go to the lexicographically
    # largest, so a vector that only touches the envelope there is not chosen).
    for j in _best_on_grid(candidates):
        if active[j]:
            keep(j)
    drop_under_mixtures()
    _check_deadline(deadline)
    remaining = np.flatnonzero(active)
    if len(remaining) <= _POINTWISE_LIMIT:
        # Exact componentwise dominance loses nothing: the dominating vector is kept or is
        # itself dropped with a certificate that then covers both.
        active[remaining] = False
        active[remaining[pointwise_undominated(candidates[remaining])]] = True
    mixtures_checked_at = len(kept)
    while active.any():
        _check_deadline(deadline)
        if len(kept) >= 1.25 * mixtures_checked_at:
            mixtures_checked_at = len(kept)
            drop_under_mixtures()
            continue
        i = int(np.flatnonzero(active)[-1])
        check = dominance_check(candidates[i], candidates[kept])
        if check.certificate <= tolerance:
            active[i] = False
            error = max(error, check.certificate)
            drop_covered(check.combination)
            continue
        j = _best_index(candidates, check.belief)
        if check.advantage > tolerance and active[j]:
            keep(j)
        else:  # The LP could not settle it within tolerance: keeping the vector is always safe.
            keep(i)
    return candidates_idx[np.array(kept, dtype=np.int64)], max(error, 0.0)


def max_improvement(new: np.ndarray, old: np.ndarray, deadline: float | None = None) -> float:
    """Certified upper bound on max_b (max_i new_i·b - max_j old_j·b), clipped at 0.

    new : (N, S), old : (K, S).
    """
    # One-vector certificates bound each new vector's gain cheaply; only vectors whose cheap
    # bound exceeds the best certified gain so far need a linear program.
    cheap = (new[:, None, :] - old[None, :, :]).max(axis=2).min(axis=1)  # (N,)
    best = 0.0
    for i in np.argsort(-cheap):
        if cheap[i] <= best:
            break
        _check_deadline(deadline)
        best = max(best, min(cheap[i], dominance_check(new[i], old).certificate))
    return best


def exact_backup(
    model: TabularPOMDP,
    alphas: np.ndarray,
    alpha_actions: np.ndarray,
    prune_tolerance: float = 1e-9,
    deadline: float | None = None,
) -> BackupResult:
    """The Bellman backup H V of V(b) = max_i alphas[i]·b, by incremental pruning.

    For each action a and observation o the projected vectors
    g[a, o, i] = R[a] / |O| + γ Σ_s' T(s, a, s') O(a, s', o) alphas[i, s'] are pruned, then
    cross-summed one observation at a time with a prune after each sum, and the per-action
    sets are united and pruned once more. ``alpha_actions`` is accepted for symmetry with the
    policy and not needed by the backup. Raises :class:`TimeLimitReached` once
    ``time.perf_counter()`` passes ``deadline``.
    """
    del alpha_actions
    n_a, n_o, n_s = model.n_actions, model.n_observations, model.n_states
    alphas = np.asarray(alphas, dtype=float)
    # projected[a, o, i, s] = Σ_s' TO[a, o, s, s'] alphas[i, s']
    projected = np.einsum("aost,it->aois", model.TO, alphas)
    per_action: list[np.ndarray] = []
    per_action_error: list[float] = []
    for a in range(n_a):
        share = model.R_as[a] / n_o
        total, error = _pruned(share + model.discount * projected[a, 0], prune_tolerance, deadline)
        for o in range(1, n_o):
            term, term_error = _pruned(
                share + model.discount * projected[a, o], prune_tolerance, deadline
            )
            crossed = (total[:, None, :] + term[None, :, :]).reshape(-1, n_s)
            total, cross_error = _pruned(crossed, prune_tolerance, deadline)
            error += term_error + cross_error
        per_action.append(total)
        per_action_error.append(error)
    union = np.vstack(per_action)
    actions = np.concatenate([np.full(len(v), a, dtype=np.int64) for a, v in enumerate(per_action)])
    kept, union_error = prune(union, prune_tolerance, deadline)
    return BackupResult(union[kept], actions[kept], max(per_action_error) + union_error)


def simplex_grid(n_states: int, max_points: int) -> np.ndarray:
    """The finest regular grid on the belief simplex with at most ``max_points`` points (K, S).

    Resolution r gives every belief whose entries are multiples of 1/r; the corners (r = 1)
    are always included, even when they alone exceed ``max_points``.
    """
    if n_states == 1:
        return np.ones((1, 1))
    resolution = 1
    while math.comb(resolution + 1 + n_states - 1, n_states - 1) <= max_points:
        resolution += 1
    points = []
    # Stars and bars: the bar positions choose how r units are split over the states.
    for bars in combinations(range(resolution + n_states - 1), n_states - 1):
        edges = (-1, *bars, resolution + n_states - 1)
        points.append([edges[k + 1] - edges[k] - 1 for k in range(n_states)])
    grid: np.ndarray = np.array(points, dtype=float) / resolution
    return grid


def point_based_lower_bound(
    model: TabularPOMDP, beliefs: np.ndarray, max_iterations: int = 10_000, tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Alpha vectors (N, S) and root actions (N,) from point-based backups at ``beliefs`` (K, S).

    Starts from the blind-policy vectors; every vector is the value of a conditional plan, so
    the result is a lower bound on V* whether or not the iteration has settled. Stops when no
    belief's value moves by more than ``tol`` or after ``max_iterations`` backups.
    """
    alphas = blind_lower_bound_vectors(model)
    actions = np.arange(model.n_actions)
    n_beliefs = beliefs.shape[0]
    values = (beliefs @ alphas.T).max(axis=1)
    for _ in range(max_iterations):
        # projected[a, o, i, s] = Σ_s' TO[a, o, s, s'] alphas[i, s']
        projected = np.einsum("aost,it->aois", model.TO, alphas)
        best = (projected @ beliefs.T).argmax(axis=2)  # (A, O, K): best vector per (a, o, b)
        chosen = np.take_along_axis(projected, best[:, :, :, None], axis=2)  # (A, O, K, S)
        backed_up = model.R_as[:, None, :] + model.discount * chosen.sum(axis=1)  # (A, K, S)
        best_action = np.einsum("aks,ks->ak", backed_up, beliefs).argmax(axis=0)  # (K,)
        candidates = backed_up[best_action, np.arange(n_beliefs)]  # (K, S)
        alphas, first = np.unique(candidates, axis=0, return_index=True)
        actions = best_action[first]
        new_values = (beliefs @ alphas.T).max(axis=1)
        moved = float(np.max(np.abs(new_values - values)))
        values = new_values
        if moved <= tol:
            break
    return alphas, actions


@dataclass(frozen=True)
class ExactValueIteration:
    """Exact value iteration with proven bounds on V*.

    Parameters
    ----------
    epsilon : float
        Stop once V* is proven within ``epsilon`` of V_n at every belief.
    max_iterations : int
        Stop after this many backups even if not converged (the bounds stay valid).
    prune_tolerance : float or None
        Largest certified value a pruned vector may lose; one backup prunes 2|O| times, so it
        enters the bound as up to 2|O| · prune_tolerance / (1 - γ). None (the default) picks
        0.05 · epsilon · (1 - γ) / |O|, which spends a tenth of ``epsilon`` on pruning and
        keeps the near-duplicate vectors of exact iterates from multiplying.
    time_limit : float or None
        Seconds after which the iteration stops; a backup still running is abandoned and the
        last finished one returned (its bounds are valid).
    warm_start_beliefs : int
        Size of the belief grid for the point-based warm start (0: start from the blind-policy
        vectors alone). The warm start changes only where the iteration starts, not its bounds.

    The returned policy's ``value(b)`` is a lower bound on V*(b); ``metadata["max_gap"]`` bounds
    V*(b) - value(b) at every belief (infinite if no backup finished). ``metadata["upper_bound"]``
    is the smaller of value(b0) + max_gap and the Fast Informed Bound at b0.
    """

    epsilon: float = 1e-6
    max_iterations: int = 10_000
    prune_tolerance: float | None = None
    time_limit: float | None = None
    warm_start_beliefs: int = 200

    def __post_init__(self) -> None:
        for name in ("epsilon", "prune_tolerance"):
            value = getattr(self, name)
            if name == "prune_tolerance" and value is None:
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (np.isfinite(value) and value > 0)
            ):
                allowed = (
                    "a positive float or None" if name == "prune_tolerance" else "a positive float"
                )
                raise ValueError(
                    f"The '{name}' parameter of ExactValueIteration must be {allowed}."
                    f" Got {value!r} instead."
                )
        if (
            isinstance(self.max_iterations, bool)
            or not isinstance(self.max_iterations, int)
            or self.max_iterations < 1
        ):
            raise ValueError(
                "The 'max_iterations' parameter of ExactValueIteration must be an integer >= 1."
                f" Got {self.max_iterations!r} instead."
            )
        if (
            isinstance(self.warm_start_beliefs, bool)
            or not isinstance(self.warm_start_beliefs, int)
            or self.warm_start_beliefs < 0
        ):
            raise ValueError(
                "The 'warm_start_beliefs' parameter of ExactValueIteration must be an integer"
                f" >= 0. Got {self.warm_start_beliefs!r} instead."
            )
        if self.time_limit is not None and not (
            isinstance(self.time_limit, (int, float)) and self.time_limit > 0
        ):
            raise ValueError(
                "The 'time_limit' parameter of ExactValueIteration must be a positive number of"
                f" seconds or None. Got {self.time_limit!r} instead."
            )

    def solve(self, model: TabularPOMDP) -> AlphaVectorPolicy:
        start = time.perf_counter()
        gamma = model.discount
        prune_tolerance = self.prune_tolerance
        if prune_tolerance is None:
            prune_tolerance = 0.05 * self.epsilon * (1.0 - gamma) / model.n_observations
        if self.warm_start_beliefs > 0:
            beliefs = simplex_grid(model.n_states, self.warm_start_beliefs)
            # Settling the warm start much beyond epsilon buys nothing: the exact backups follow.
            settle = 0.1 * self.epsilon * (1.0 - gamma)
            initial, initial_actions = point_based_lower_bound(model, beliefs, tol=settle)
        else:
            initial, initial_actions = blind_lower_bound_vectors(model), np.arange(model.n_actions)
        kept, _ = prune(initial, prune_tolerance)
        alphas, actions = initial[kept], initial_actions[kept]
        deadline = None if self.time_limit is None else start + self.time_limit
        max_gap = np.inf
        iterations = 0
        while iterations < self.max_iterations:
            try:
                backup = exact_backup(model, alphas, actions, prune_tolerance, deadline)
                rise = max_improvement(backup.alphas, alphas, deadline)
            except TimeLimitReached:
                break  # V_n and its gap from the last finished backup stay valid.
            alphas, actions = backup.alphas, backup.alpha_actions
            iterations += 1
            max_gap = (gamma * rise + backup.error_bound) / (1.0 - gamma)
            if max_gap <= self.epsilon:
                break
        converged = max_gap <= self.epsilon
        if not converged:
            warnings.warn(
                f"ExactValueIteration stopped after {iterations} backups with V* proven within "
                f"{max_gap:.3g} of the returned lower bound, above epsilon={self.epsilon:.3g}.",
                RuntimeWarning,
                stacklevel=2,
            )
        lower = float(np.max(alphas @ model.b0))
        # FIB vectors bound V* from above everywhere; they keep the upper bound finite even
        # when no backup finished.
        fib_upper = float(np.max(fib_vectors(model) @ model.b0))
        return AlphaVectorPolicy(
            alphas=alphas,
            alpha_actions=actions,
            actions=model.actions,
            states=model.states,
            metadata={
                "solver": "exact-vi",
                "lower_bound": lower,
                "upper_bound": min(lower + float(max_gap), fib_upper),
                "max_gap": float(max_gap),
                "iterations": iterations,
                "converged": bool(converged),
                "n_vectors": len(alphas),
                "seconds": time.perf_counter() - start,
            },
        )


def _pruned(
    vectors: np.ndarray, tolerance: float, deadline: float | None
) -> tuple[np.ndarray, float]:
    kept, error = prune(vectors, tolerance, deadline)
    return vectors[kept], error


def _pair_mixture_excess(candidates: np.ndarray, kept: np.ndarray, tolerance: float) -> np.ndarray:
    """For each candidate w (N, S), the smallest max_s (w - λu - (1 - λ)v)(s) found over
    mixtures of two kept vectors (K, S) near it, or +inf where none comes within tolerance.

    Each such mixture lies under the envelope of ``kept``, so the value is a valid dominance
    certificate. For each candidate only pairs among the kept vectors best at the grid belief
    where it comes closest to the kept envelope are tried; with two states that is where its
    linear-programming certificate lives.
    """
    n, n_states = candidates.shape
    out = np.full(n, np.inf)
    if len(kept) < 2 or n == 0:
        return out
    grid = _seed_grid(n_states)
    kept_values = kept @ grid.T  # (K, G)
    envelope = kept_values.max(axis=0)
    n_near = min(len(kept), 2 * n_states + 2)
    pairs = np.array(list(combinations(range(n_near), 2)))  # (P, 2)
    chunk = max(1, 200_000 // (len(pairs) * n_states))
    for start in range(0, n, chunk):
        w = candidates[start : start + chunk]  # (C, S)
        closest = np.argmax(w @ grid.T - envelope, axis=1)  # (C,) grid index
        near = np.argsort(-kept_values[:, closest], axis=0)[:n_near].T  # (C, n_near)
        u = kept[near[:, pairs[:, 0]]]  # (C, P, S)
        v = kept[near[:, pairs[:, 1]]]
        # Need λ in [0, 1] with w - v - tolerance <= λ (u - v) in every state.
        d = u - v
        e = w[:, None, :] - v - tolerance
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = e / d
        lo = np.maximum(0.0, np.where(d > 0, ratio, -np.inf).max(axis=2))
        hi = np.minimum(1.0, np.where(d < 0, ratio, np.inf).min(axis=2))
        flat_ok = np.where(d == 0, e <= 0, True).all(axis=2)
        feasible = (lo <= hi) & flat_ok
        lam = np.where(feasible, 0.5 * (lo + np.minimum(hi, 1.0)), 0.0)[:, :, None]
        excess = (w[:, None, :] - (lam * u + (1.0 - lam) * v)).max(axis=2)  # (C, P)
        excess = np.where(feasible, excess, np.inf)
        out[start : start + chunk] = excess.min(axis=1)
    return out


def _best_on_grid(vectors: np.ndarray) -> list[int]:
    """Indices of the vectors best at some point of the seeding grid (ties as in _best_index)."""
    grid = _seed_grid(vectors.shape[1])
    values = vectors @ grid.T  # (N, K)
    top = values.max(axis=0)
    n_tied = (values >= top - _TIE_TOLERANCE * np.maximum(1.0, np.abs(top))).sum(axis=0)
    winners = set(np.argmax(values, axis=0)[n_tied == 1].tolist())
    winners.update(_best_index(vectors, grid[k]) for k in np.flatnonzero(n_tied > 1))
    return sorted(winners)


@lru_cache(maxsize=64)
def _seed_grid(n_states: int) -> np.ndarray:
    grid = simplex_grid(n_states, _SEED_BELIEFS_PER_STATE * n_states)
    grid.setflags(write=False)
    return grid


def _best_index(vectors: np.ndarray, belief: np.ndarray) -> int:
    """The vector best at ``belief``; ties go to the lexicographically largest vector."""
    values = vectors @ belief
    top = values.max()
    tied = np.flatnonzero(values >= top - _TIE_TOLERANCE * max(1.0, abs(top)))
    if len(tied) == 1:
        return int(tied[0])
    order = np.lexsort(vectors[tied].T[::-1])
    return int(tied[order[-1]])


def _check_deadline(deadline: float | None) -> None:
    if deadline is not None and time.perf_counter() > deadline:
        raise TimeLimitReached


def _to_simplex(x: np.ndarray, n_states: int) -> np.ndarray:
    x = np.clip(np.asarray(x, dtype=float), 0.0, None)
    total = x.sum()
    return x / total if total > 0 else np.full(n_states, 1.0 / n_states)

"""Bounds on a POMDP's optimal value from its underlying MDP.

Three families of vectors, each of shape (A, S) with one row per action:

- :func:`qmdp_vectors`, the Q-values of the fully observable MDP. The QMDP bound
  max_a alpha_a · b is an upper bound on V*(b): it assumes the state becomes known after one step.
- :func:`fib_vectors`, the Fast Informed Bound (Hauskrecht 2000). It takes each observation
  into account before choosing the next action, so it lies between V* and QMDP.
- :func:`blind_lower_bound_vectors`, the values of the blind policies "always take action a".
  Each is the value of a real policy, hence a lower bound; point-based solvers start from them.

Every function iterates from the side its bound is on (upper bounds from the constant
max R / (1 - γ), lower bounds from min R / (1 - γ)). The operators are monotone, so every
iterate, converged or not, is a valid bound. Iteration stops when the iterate is within ``tol``
of the operator's fixed point in the sup norm: with Bellman residual
δ = ||alpha_{k+1} - alpha_k||∞, the fixed point is within γδ / (1 - γ) of alpha_{k+1}, or
when a ``deadline`` (a :func:`time.perf_counter` value) passes: every iterate is a valid bound,
so a solver can stop them whenever its time is up.

The operators work on sparse matrices (:class:`~atpomdp.pomdp.sparse.SparsePOMDP`), one sparse
product per iteration, so they cost time and memory in proportion to the model's nonzeros.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy
from atpomdp.pomdp.sparse import SparsePOMDP, as_sparse

Model = TabularPOMDP | SparsePOMDP

#: Default distance, in the sup norm, between returned vectors and their fixed point.
DEFAULT_TOLERANCE = 1e-10
DEFAULT_MAX_ITERATIONS = 100_000


@dataclass(frozen=True)
class FixedPoint:
    """The outcome of iterating a monotone contraction.

    Attributes
    ----------
    vectors : ndarray, shape (A, S)
        The last iterate, one row per action.
    iterations : int
        Number of operator applications.
    distance_bound : float
        Proven bound on the sup-norm distance from ``vectors`` to the fixed point.
    converged : bool
        Whether ``distance_bound`` reached the requested tolerance.
    """

    vectors: np.ndarray
    iterations: int
    distance_bound: float
    converged: bool


def mdp_value_iteration(
    model: Model, tol: float = DEFAULT_TOLERANCE, max_iter: int = DEFAULT_MAX_ITERATIONS
) -> np.ndarray:
    """Q-values of the fully observable MDP, shape (A, S): ``Q[a, s]``.

    Iterates Q <- R + γ T max_a Q from above, so the result is never below the MDP's Q*, and
    is within ``tol`` of it (sup norm) unless ``max_iter`` was reached (then a warning says so).
    """
    return _mdp_fixed_point(MDPOperators(model), tol, max_iter).vectors


def qmdp_vectors(model: Model, tol: float = DEFAULT_TOLERANCE) -> np.ndarray:
    """QMDP vectors, shape (A, S); ``max_a alpha_a · b`` is an upper bound on V*(b)."""
    return mdp_value_iteration(model, tol)


def fib_vectors(
    model: Model, tol: float = DEFAULT_TOLERANCE, deadline: float | None = None
) -> np.ndarray:
    """Fast Informed Bound vectors, shape (A, S); never above the QMDP vectors.

    alpha_a(s) = R(s, a) + γ Σ_o max_a' Σ_s' T(s, a, s') O(a, s', o) alpha_a'(s').
    """
    return _fib_fixed_point(MDPOperators(model), tol, DEFAULT_MAX_ITERATIONS, deadline).vectors


def blind_lower_bound_vectors(
    model: Model, tol: float = DEFAULT_TOLERANCE, deadline: float | None = None
) -> np.ndarray:
    """Blind-policy vectors, shape (A, S): alpha_a = R_a + γ T_a alpha_a, each a lower bound."""
    operators = MDPOperators(model)
    return _blind_fixed_point(operators, tol, DEFAULT_MAX_ITERATIONS, deadline).vectors


# --------------------------------------------------------------------------- solvers
@dataclass(frozen=True)
class QMDPSolver:
    """The QMDP policy: act greedily on the MDP Q-values averaged over the belief.

    Its ``value`` is an upper bound on V*, not the value of following the policy.

    Parameters
    ----------
    tol : float
        Sup-norm distance allowed between the returned vectors and the MDP's Q*.
    """

    tol: float = DEFAULT_TOLERANCE

    def __post_init__(self) -> None:
        _check_tolerance(type(self).__name__, self.tol)

    def solve(self, model: Model) -> AlphaVectorPolicy:
        start = time.perf_counter()
        result = _mdp_fixed_point(MDPOperators(model), self.tol, DEFAULT_MAX_ITERATIONS)
        return _one_vector_per_action(model, result, "qmdp", time.perf_counter() - start)


@dataclass(frozen=True)
class FIBSolver:
    """The Fast Informed Bound policy: greedy on the FIB vectors; ``value`` is an upper bound.

    Parameters
    ----------
    tol : float
        Sup-norm distance allowed between the returned vectors and the FIB fixed point.
    """

    tol: float = DEFAULT_TOLERANCE

    def __post_init__(self) -> None:
        _check_tolerance(type(self).__name__, self.tol)

    def solve(self, model: Model) -> AlphaVectorPolicy:
        start = time.perf_counter()
        result = _fib_fixed_point(MDPOperators(model), self.tol, DEFAULT_MAX_ITERATIONS)
        return _one_vector_per_action(model, result, "fib", time.perf_counter() - start)


def _one_vector_per_action(
    model: Model, result: FixedPoint, name: str, seconds: float
) -> AlphaVectorPolicy:
    return AlphaVectorPolicy(
        alphas=result.vectors,
        alpha_actions=np.arange(model.n_actions),
        actions=model.actions,
        states=model.states,
        metadata={
            "solver": name,
            "upper_bound": float(np.max(result.vectors @ model.b0)),
            "iterations": result.iterations,
            "distance_bound": result.distance_bound,
            "converged": result.converged,
            "seconds": seconds,
        },
    )


# --------------------------------------------------------------------------- operators
class MDPOperators:
    """The three backups of one model, with the sparse products they need built once.

    ``stacked_T`` is (A*S, S): row a*S + s is T[a][s, :]. ``stacked_TO`` is (K*S, S) over the
    K (action, observation) pairs with a nonzero observation column: row k*S + s is
    T[a_k][s, :] * O[a_k][:, o_k]; ``pair_action`` (K,) is a_k.
    """

    def __init__(self, model: Model) -> None:
        sparse = as_sparse(model)
        self.model = sparse
        self.n_actions, self.n_states = sparse.n_actions, sparse.n_states
        self.discount = sparse.discount
        self.R_as = sparse.R_as
        self.stacked_T = sp.vstack(sparse.T, format="csr")
        self._dense_T = self.stacked_T.toarray() if sparse.n_states <= 400 else None
        blocks, actions = [], []
        for a in range(sparse.n_actions):
            columns = sparse.O[a].tocsc()
            for o in np.flatnonzero(np.diff(columns.indptr)):
                weights = columns[:, int(o)].toarray().ravel()
                blocks.append(sparse.T[a].multiply(weights[None, :]).tocsr())
                actions.append(a)
        self.stacked_TO = sp.vstack(blocks, format="csr")
        self.pair_action = np.array(actions, dtype=np.int64)
        # (A, K) indicator: sums the pairs of each action
        self.by_action = sp.csr_matrix(
            (np.ones(len(actions)), (self.pair_action, np.arange(len(actions)))),
            shape=(sparse.n_actions, len(actions)),
        )

    def evaluate(self, per_state: np.ndarray) -> np.ndarray:
        """Exact value (S,) of the policy taking action ``per_state[s]`` in state s."""
        rows = per_state * self.n_states + np.arange(self.n_states)
        reward = self.R_as[per_state, np.arange(self.n_states)]
        if self._dense_T is not None:
            return np.linalg.solve(
                np.eye(self.n_states) - self.discount * self._dense_T[rows], reward
            )
        system = (
            sp.identity(self.n_states, format="csc") - self.discount * self.stacked_T[rows].tocsc()
        )
        return np.asarray(spla.spsolve(system, reward))

    def mdp_upper(self, max_rounds: int = 100) -> np.ndarray:
        """MDP Q-values (A, S) by policy iteration, raised by their Bellman residual / (1 - γ):
        then they lie above Q* and their backup lies below them, as FIB's start needs."""
        policy = self.R_as.argmax(axis=0)
        for _ in range(max_rounds):
            q = self.mdp(np.broadcast_to(self.evaluate(policy), (self.n_actions, self.n_states)))
            improved = np.where(
                q.max(axis=0) > q[policy, np.arange(self.n_states)] + 1e-12,
                q.argmax(axis=0),
                policy,
            )
            if np.array_equal(improved, policy):
                break
            policy = improved
        residual = float(np.abs(self.mdp(q) - q).max())
        scale = max(1.0, float(np.abs(q).max()))
        return q + (residual / (1.0 - self.discount) + 1e-12 * scale) if self.discount < 1 else q

    def mdp(self, q: np.ndarray) -> np.ndarray:
        """One Bellman backup of MDP Q-values (A, S) -> (A, S): R + γ T max_a q."""
        future = (self.stacked_T @ q.max(axis=0)).reshape(self.n_actions, self.n_states)
        backed_up: np.ndarray = self.R_as + self.discount * future
        return backed_up

    def fib(self, alphas: np.ndarray) -> np.ndarray:
        """One FIB backup (A, S) -> (A, S): R + γ Σ_o max_a' TO[a, o] @ alphas[a']."""
        projected = np.asarray(self.stacked_TO @ alphas.T)  # (K*S, A)
        best = _row_max(projected).reshape(len(self.pair_action), self.n_states)
        backed_up: np.ndarray = self.R_as + self.discount * np.asarray(self.by_action @ best)
        return backed_up

    def blind(self, alphas: np.ndarray) -> np.ndarray:
        """One backup of every blind policy's value (A, S) -> (A, S): R_a + γ T_a alpha_a."""
        future = np.stack([self.model.T[a] @ alphas[a] for a in range(self.n_actions)])
        backed_up: np.ndarray = self.R_as + self.discount * future
        return backed_up


def _row_max(values: np.ndarray) -> np.ndarray:
    """``values.max(axis=1)`` of a tall, narrow array (rows, A), column by column: numpy
    reduces along a short axis several times slower (TagAvoid's FIB: 5.7 ms against 1.2 ms)."""
    best = values[:, 0].copy()
    for k in range(1, values.shape[1]):
        np.maximum(best, values[:, k], out=best)
    return best


def mdp_backup(model: Model, q: np.ndarray) -> np.ndarray:
    """One Bellman backup of MDP Q-values (A, S) -> (A, S): R + γ T max_a q."""
    return MDPOperators(model).mdp(q)


def fib_backup(model: Model, alphas: np.ndarray) -> np.ndarray:
    """One FIB backup (A, S) -> (A, S): R + γ Σ_o max_a' TO[a, o] @ alphas[a']."""
    return MDPOperators(model).fib(alphas)


def blind_backup(model: Model, alphas: np.ndarray) -> np.ndarray:
    """One backup of every blind policy's value (A, S) -> (A, S): R_a + γ T_a alpha_a."""
    return MDPOperators(model).blind(alphas)


def _mdp_fixed_point(
    operators: MDPOperators, tol: float, max_iter: int, deadline: float | None = None
) -> FixedPoint:
    start = np.full((operators.n_actions, operators.n_states), _reward_extreme(operators, np.max))
    return _iterate(
        operators.mdp, start, operators.discount, tol, max_iter, "MDP value iteration", deadline
    )


def _fib_fixed_point(
    operators: MDPOperators, tol: float, max_iter: int, deadline: float | None = None
) -> FixedPoint:
    # Starting from (nearly) the QMDP vectors, an upper bound with H(q) <= q, keeps every FIB
    # iterate between V* and QMDP, and converges faster than the constant start.
    return _iterate(
        operators.fib,
        operators.mdp_upper(),
        operators.discount,
        tol,
        max_iter,
        "FIB iteration",
        deadline,
    )


def _blind_fixed_point(
    operators: MDPOperators, tol: float, max_iter: int, deadline: float | None = None
) -> FixedPoint:
    start = np.full((operators.n_actions, operators.n_states), _reward_extreme(operators, np.min))
    return _iterate(
        operators.blind,
        start,
        operators.discount,
        tol,
        max_iter,
        "blind-policy iteration",
        deadline,
    )


def _reward_extreme(operators: MDPOperators, extreme: Callable[[np.ndarray], float]) -> float:
    """max R / (1 - γ) or min R / (1 - γ): the value of always getting the best/worst reward."""
    return float(extreme(operators.R_as)) / (1.0 - operators.discount)


def _iterate(
    backup: Callable[[np.ndarray], np.ndarray],
    start: np.ndarray,
    discount: float,
    tol: float,
    max_iter: int,
    name: str,
    deadline: float | None = None,
) -> FixedPoint:
    """Apply a γ-contraction until the iterate is provably within ``tol`` of its fixed point,
    or until ``deadline`` passes (then quietly: the caller asked for that)."""
    _check_tolerance(name, tol)
    iteration = Contraction(backup, start, discount)
    result = iteration.advance(tol, max_iter, deadline)
    if not result.converged and (deadline is None or time.perf_counter() <= deadline):
        warnings.warn(
            f"{name} stopped after {max_iter} iterations {result.distance_bound:.3g} from its "
            f"fixed point, above the tolerance {tol:.3g}; the vectors are still a valid bound.",
            RuntimeWarning,
            stacklevel=3,
        )
    return result


class Contraction:
    """A γ-contraction's iteration, resumable: :meth:`advance` goes on from the last iterate.

    Every iterate of the bounds here is a valid bound, so a solver can take a loose one early
    and ask for more precision later (the point-based search refines its FIB corners so)."""

    def __init__(
        self, backup: Callable[[np.ndarray], np.ndarray], start: np.ndarray, discount: float
    ) -> None:
        self.backup, self.discount = backup, discount
        self.vectors = np.array(start, dtype=float)
        self.iterations = 0
        self.distance_bound = np.inf

    def advance(self, tol: float, max_iter: int, deadline: float | None = None) -> FixedPoint:
        """Iterate until within ``tol`` of the fixed point, ``max_iter`` more iterations or
        ``deadline``, whichever comes first (at least one iteration unless already within)."""
        if self.discount == 0.0:
            if self.iterations == 0:
                self.vectors, self.iterations, self.distance_bound = (
                    self.backup(self.vectors),
                    1,
                    0.0,
                )
            return self.result(tol)
        factor = self.discount / (1.0 - self.discount)
        for _ in range(max_iter):
            if self.distance_bound <= tol:
                break
            new = self.backup(self.vectors)
            self.distance_bound = factor * float(np.max(np.abs(new - self.vectors)))
            self.vectors = new
            self.iterations += 1
            if deadline is not None and time.perf_counter() > deadline:
                break
        return self.result(tol)

    def result(self, tol: float) -> FixedPoint:
        return FixedPoint(
            self.vectors, self.iterations, self.distance_bound, self.distance_bound <= tol
        )


def _check_tolerance(owner: str, tol: float) -> None:
    if isinstance(tol, bool) or not (
        isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0
    ):
        raise ValueError(
            f"The 'tol' parameter of {owner} must be a positive float. Got {tol!r} instead."
        )

"""Hot loops of the point-based solver, compiled with numba, each beside a plain reference.

The tests check that every compiled kernel agrees with its reference implementation.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _undominated_in_order(
    vectors: np.ndarray, order: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    keep = np.zeros(vectors.shape[0], dtype=np.bool_)
    kept = np.empty(vectors.shape[0], dtype=np.int64)
    n_kept = 0
    for j in order:
        beaten = False
        for i in range(n_kept):
            k = kept[i]
            at_least = True
            for s in range(vectors.shape[1]):
                if vectors[k, s] < vectors[j, s]:
                    at_least = False
                    break
            if at_least:
                beaten = True
                break
        if not beaten:
            keep[j] = True
            kept[n_kept] = j
            n_kept += 1
    return keep


def undominated_rows(vectors: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the rows of ``vectors`` (N, d) that no other row dominates
    componentwise, the first of identical rows kept: the same rows as
    :func:`atpomdp.pomdp.solvers.exact.pointwise_undominated`, for thousands of rows.

    Rows are visited by decreasing sum (a row that dominates another has a larger sum, or is
    its copy and comes first in the stable order), each against the rows kept so far only
    (dominance is transitive), so the work is about the kept rows times all rows.
    """
    vectors = np.ascontiguousarray(vectors, dtype=np.float64)
    order = np.argsort(-vectors.sum(axis=1), kind="stable")
    return np.flatnonzero(_undominated_in_order(vectors, order))


def sawtooth_reference(
    points: np.ndarray, delta: np.ndarray, corner: np.ndarray, beliefs: np.ndarray
) -> np.ndarray:
    """Sawtooth values, plain numpy: points (M, S), delta (M,), corner (S,), beliefs (K, S) ->
    (K,)."""
    base: np.ndarray = beliefs @ corner
    if len(points) == 0:
        return base
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(points[None, :, :] > 0, beliefs[:, None, :] / points[None, :, :], np.inf)
    c = ratio.min(axis=2)  # (K, M)
    values: np.ndarray = base + np.minimum((c * delta[None, :]).min(axis=1), 0.0)
    return values


@njit(cache=True, nogil=True)
def sawtooth_value(
    support_index: np.ndarray,
    support_value: np.ndarray,
    support_size: np.ndarray,
    delta: np.ndarray,
    m: int,
    corner: np.ndarray,
    belief: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """Sawtooth value at one belief with sparse points: the i-th point has ``support_size[i]``
    entries ``support_value[i, j]`` at states ``support_index[i, j]``. A point whose delta is
    0 adds nothing, so zeroing a delta removes that point."""
    base = 0.0
    for s in range(belief.shape[0]):
        base += belief[s] * corner[s]
    best = 0.0
    for i in range(m):
        d = delta[i]
        if d >= best:  # c <= 1, so c * d >= d >= best: this point cannot do better
            continue
        c = np.inf
        for j in range(support_size[i]):
            r = belief[support_index[i, j]] / support_value[i, j]
            if r < c:
                c = r
                if c * d >= best:
                    break
        v = c * d
        best = min(best, v)
    return base + best


@njit(cache=True, nogil=True)
def sawtooth(
    support_index: np.ndarray,
    support_value: np.ndarray,
    support_size: np.ndarray,
    delta: np.ndarray,
    m: int,
    corner: np.ndarray,
    beliefs: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled
    """:func:`sawtooth_value` at each row of ``beliefs`` (K, S) -> (K,)."""
    out = np.empty(beliefs.shape[0])
    for k in range(beliefs.shape[0]):
        out[k] = sawtooth_value(
            support_index, support_value, support_size, delta, m, corner, beliefs[k]
        )
    return out


def step_bounds_reference(
    belief: np.ndarray, step: np.ndarray, alphas: np.ndarray, corner: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Successor quantities for a belief (S_x,) and steps (P, S_x, S_y), plain numpy.

    Returns the unnormalised successors G (P, S_y), their probabilities (P,), the index of the
    best lower-bound vector for each (P,), its score alphas[best] · G (P,), and the linear
    corner bound corner · G (P,).
    """
    G = np.einsum("s,pst->pt", belief, step)
    scores = G @ alphas.T
    best = scores.argmax(axis=1)
    return G, G.sum(axis=1), best, scores[np.arange(len(G)), best], G @ corner


@njit(cache=True, nogil=True)
def step_bounds(
    belief: np.ndarray, step: np.ndarray, alphas: np.ndarray, corner: np.ndarray
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]:  # pragma: no cover - compiled
    """Compiled :func:`step_bounds_reference`; skips zero entries of the belief."""
    n_pairs, n_from, n_to = step.shape
    n_alphas = alphas.shape[0]
    G = np.zeros((n_pairs, n_to))
    prob = np.zeros(n_pairs)
    best = np.zeros(n_pairs, dtype=np.int64)
    best_score = np.zeros(n_pairs)
    base = np.zeros(n_pairs)
    for p in range(n_pairs):
        for s in range(n_from):
            w = belief[s]
            if w != 0.0:
                for t in range(n_to):
                    G[p, t] += w * step[p, s, t]
        total = 0.0
        linear = 0.0
        for t in range(n_to):
            total += G[p, t]
            linear += G[p, t] * corner[t]
        prob[p] = total
        base[p] = linear
        top = -np.inf
        arg = 0
        for j in range(n_alphas):
            v = 0.0
            for t in range(n_to):
                v += alphas[j, t] * G[p, t]
            if v > top:
                top = v
                arg = j
        best[p] = arg
        best_score[p] = top
    return G, prob, best, best_score, base


@njit(cache=True, nogil=True)
def draw_column(
    ptr: np.ndarray, col: np.ndarray, val: np.ndarray, row: int, u: float
) -> int:  # pragma: no cover
    """Column of CSR row ``row`` (a probability row) drawn by the uniform ``u``; the last
    nonzero column when rounding leaves ``u`` past the row's sum."""
    acc = 0.0
    for q in range(ptr[row], ptr[row + 1]):
        acc += val[q]
        if u < acc:
            return int(col[q])
    return int(col[ptr[row + 1] - 1])

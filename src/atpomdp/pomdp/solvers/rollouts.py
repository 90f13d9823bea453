"""Monte-Carlo returns of a point-based solve's policy, all episodes stepped together.

The policy is the one :class:`~atpomdp.pomdp.solvers.compiled_search.CompiledSearch` holds:
in block x at belief b, the root action of the block's vector with the largest alpha · b. Each
step, the episodes in one block choose their actions by one matrix product (episodes x
vectors, where the time goes), then one compiled pass over the episodes draws each next state
and observation (from uniforms the generator drew) and moves each belief along the search's
own (block, action, observation class) step.
An episode stops after ``horizon`` steps or in a state that every action keeps with reward 0.
This pays off for blocks of a few dozen states. Outside ``dense_widths`` the search's own
per-episode simulator runs instead: in narrower blocks writing the episodes x vectors product
costs more than its running maximum over the vectors (AT-POMDP, blocks of 8: 9.5 s against
2.4 s), and in wider ones dense beliefs pay the block's full width at every step where the
per-episode simulator follows each belief's support (TagAvoid, one block of 870).
Rewards are the expected ``R_as[a, s]``, which leaves the mean unchanged.

It draws from a :class:`numpy.random.Generator`, so it agrees with the search's own per-episode
simulator in distribution, not draw by draw.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from atpomdp.pomdp.simulate import as_generator
from atpomdp.pomdp.solvers.dynamics import SampledDynamics, draw_step

if TYPE_CHECKING:
    from atpomdp.pomdp.solvers.compiled_search import CompiledSearch

#: Episodes whose action values are computed in one product (bounds its memory).
_CHUNK = 4096
#: Narrowest and widest largest block (states) simulated with all episodes together.
DENSE_WIDTHS = (32, 128)


def simulate_returns(
    search: CompiledSearch,
    episodes: int,
    horizon: int,
    rng: np.random.Generator | int,
    dense_widths: tuple[int, int] = DENSE_WIDTHS,
) -> np.ndarray:
    """Discounted returns, shape (episodes,), of the policy ``search``'s vectors define (a
    largest block outside ``dense_widths``: the search's per-episode simulator, seeded from
    ``rng``)."""
    generator = as_generator(rng)
    if not dense_widths[0] <= search.width <= dense_widths[1]:
        return search.simulate(episodes, horizon, int(generator.integers(2**31)))
    model, blocks, d = search.model, search.blocks, search.dynamics
    gamma = float(model.discount)
    x0, start = blocks.split(model.b0)
    beliefs = np.zeros((episodes, search.width))  # (E, width): belief over the episode's block
    beliefs[:, : len(start)] = start
    block = np.full(episodes, x0, dtype=np.int64)
    state = d.start_states(generator.random(episodes))
    returns = np.zeros(episodes)
    live = np.flatnonzero(~d.terminal[state])
    weight = 1.0
    for _ in range(horizon):
        if not len(live):
            break
        actions = np.empty(len(live), dtype=np.int64)
        for x in np.unique(block[live]):
            mine = np.flatnonzero(block[live] == x)
            size, n = int(search.size[x]), int(search.n_alpha[x])
            vectors = search.alpha[x, :n, :size].T
            for lo in range(0, len(mine), _CHUNK):
                part = mine[lo : lo + _CHUNK]
                best = np.argmax(beliefs[live[part], :size] @ vectors, axis=1)
                actions[part] = search.alpha_action[x, best]
        keep = _advance(
            live,
            actions,
            generator.random((len(live), 2)),
            weight,
            beliefs,
            block,
            state,
            returns,
            model.R_as,
            d,
            search.pair_of,
            search.pair_target,
            search.step_ptr,
            search.step_col,
            search.step_val,
            search.size,
        )
        weight *= gamma
        live = live[keep]
    return returns


@njit(cache=True, nogil=True)
def _advance(
    live: np.ndarray,
    actions: np.ndarray,
    uniforms: np.ndarray,
    weight: float,
    beliefs: np.ndarray,
    block: np.ndarray,
    state: np.ndarray,
    returns: np.ndarray,
    R_as: np.ndarray,
    d: SampledDynamics,
    pair_of: np.ndarray,
    pair_target: np.ndarray,
    step_ptr: np.ndarray,
    step_col: np.ndarray,
    step_val: np.ndarray,
    size: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled
    """One step of every live episode (reward, next state, observation, belief); returns
    which of them go on (not in a terminal state)."""
    width = beliefs.shape[1]
    nxt = np.zeros(width)
    keep = np.ones(len(live), dtype=np.bool_)
    for i in range(len(live)):
        e = live[i]
        a = actions[i]
        s = state[e]
        returns[e] += weight * R_as[a, s]
        s2, o = draw_step(d, a, s, uniforms[i, 0], uniforms[i, 1])
        x = block[e]
        p = pair_of[x, a, d.class_of[a, o]]
        total = 0.0
        for t in range(width):
            nxt[t] = 0.0
        for j in range(size[x]):
            w = beliefs[e, j]
            if w == 0.0:
                continue
            for q in range(step_ptr[p, j], step_ptr[p, j + 1]):
                nxt[step_col[q]] += w * step_val[q]
                total += w * step_val[q]
        for t in range(width):
            beliefs[e, t] = nxt[t] / total
        block[e] = pair_target[p]
        state[e] = s2
        keep[i] = not d.terminal[s2]
    return keep

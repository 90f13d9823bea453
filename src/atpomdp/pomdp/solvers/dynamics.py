"""A model's true dynamics in flat arrays, for the compiled code that samples them.

The Monte-Carlo simulators (:meth:`CompiledSearch.simulate`, :mod:`.rollouts`) and the sampled
trials of the search draw a true state, an action's next state and its observation from the
same arrays, so the rule for each draw lives here once (:func:`~.kernels.draw_column` draws a
column of a CSR row from one uniform).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from numba import njit

from atpomdp.pomdp.solvers.kernels import draw_column
from atpomdp.pomdp.solvers.structure import BlockedModel
from atpomdp.pomdp.sparse import SparsePOMDP


class SampledDynamics(NamedTuple):
    """T and O stacked as CSR matrices of A*S rows (row a*S + s is T[a][s, :] or O[a][s, :]),
    as ``(indptr, indices, data)`` triples of int64, int64 and float arrays. A named tuple of
    arrays, so compiled code takes it as one argument.

    Attributes
    ----------
    terminal : ndarray of bool, shape (S,)
        States every action keeps with reward 0: an episode (or a trial) ends there.
    class_of : ndarray of int, shape (A, O)
        The observation class (:func:`~.structure.observation_classes`) of each observation
        after each action, which names the search's block step.
    b0_cumulative : ndarray, shape (S,)
        Cumulative sums of b0, for drawing a start state.
    """

    T_ptr: np.ndarray
    T_col: np.ndarray
    T_val: np.ndarray
    O_ptr: np.ndarray
    O_col: np.ndarray
    O_val: np.ndarray
    terminal: np.ndarray
    class_of: np.ndarray
    b0_cumulative: np.ndarray

    @classmethod
    def of(cls, model: SparsePOMDP, blocks: BlockedModel) -> SampledDynamics:
        T = sp.vstack(model.T, format="csr")
        O = sp.vstack(model.O, format="csr")
        stays = np.ones(model.n_states, dtype=bool)
        for a in range(model.n_actions):
            stays &= np.isclose(model.T[a].diagonal(), 1.0, rtol=0.0, atol=1e-12)
        class_of = np.zeros((model.n_actions, model.n_observations), dtype=np.int64)
        for a, groups in enumerate(blocks.classes):
            for c, group in enumerate(groups):
                class_of[a, group] = c
        return cls(
            T.indptr.astype(np.int64),
            T.indices.astype(np.int64),
            T.data,
            O.indptr.astype(np.int64),
            O.indices.astype(np.int64),
            O.data,
            stays & np.all(model.R_as == 0.0, axis=0),
            class_of,
            np.cumsum(model.b0),
        )

    def start_states(self, uniforms: np.ndarray) -> np.ndarray:
        """States drawn from b0, one per uniform in [0, 1) (same shape)."""
        cumulative = self.b0_cumulative
        drawn = np.searchsorted(cumulative, np.asarray(uniforms) * cumulative[-1], side="right")
        states: np.ndarray = np.minimum(drawn, len(cumulative) - 1).astype(np.int64)
        return states


@njit(cache=True, nogil=True)
def draw_step(
    d: SampledDynamics, a: int, s: int, u_state: float, u_observation: float
) -> tuple[int, int]:  # pragma: no cover - compiled
    """(next state, observation) of action ``a`` in state ``s``: the next state by T, then
    the observation by O at it, each drawn by its own uniform."""
    n_states = d.terminal.shape[0]
    s2 = draw_column(d.T_ptr, d.T_col, d.T_val, a * n_states + s, u_state)
    return s2, draw_column(d.O_ptr, d.O_col, d.O_val, a * n_states + s2, u_observation)

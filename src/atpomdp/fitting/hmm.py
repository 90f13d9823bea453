"""Forward-backward over the AT-POMDP's T and O, for many children at once.

The model is an input-output HMM: at an attempt step with help action ``a`` and observation
``o`` the hidden state moves by ``T[a]`` and emits ``o`` by ``O[a]``; at a new-session step
it moves by the carry-over rule and emits nothing. The forward pass is the tutor's belief
update with its normaliser kept.

**The observable attempt kind.** The state's attempt component (A0r, A0w, A1, A2) is known
at every step from the observations (the solver calls it an observable block), so the
passes run over the hidden part only, H = knowledge x engagement = 8 states: an attempt
step multiplies by the (8, 8) slice ``T[a][(., att), (., att')] * O[a][(., att'), o]`` with
``att'`` the kind the observation leads to, and a new session leaves the hidden part alone
(the carry-over rule moves only the attempt kind). Every step is then one batched
(N, 8) x (N, 8, 8) product over all children. An attempt in the speed rule's warm-up
(speed medium by rule) emits its correctness alone: the two extra observation columns sum O
over the speeds.

Arrays: ``T[a, s, s']`` and ``O[a, s', o]`` in the model's :class:`StateLayout`;
``table[i, h, h']`` the step matrices indexed by :attr:`StepTable.index`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from atpomdp.domain.model import A0R, StateLayout
from atpomdp.fitting.sequences import ATTEMPT, NEW_SESSION, ChildSequences
from atpomdp.tutoring import rules


class StepTable:
    """Enumerates the step matrices ``(action, attempt kind, observation)`` of a model shape.

    Observations ``0 .. 2 SP - 1`` are the model's; ``2 SP`` and ``2 SP + 1`` are "right,
    speed not classified" and "wrong, speed not classified". The last index is the identity
    (a step with no attempt).
    """

    def __init__(self, n_actions: int, layout: StateLayout, n_speeds: int) -> None:
        n_hidden = layout.n_knowledge * layout.n_engagement
        self.n_actions, self.n_hidden, self.n_speeds = n_actions, n_hidden, n_speeds
        self.n_obs = 2 * n_speeds + 2  # with the two warm-up columns
        self.n_attempt = layout.n_attempt
        self.n_kinds = n_actions * self.n_attempt * self.n_obs
        self.identity = self.n_kinds
        n_s = layout.n_states
        t_index = np.empty((self.n_kinds, n_hidden, n_hidden), dtype=np.int64)
        o_index = np.empty((self.n_kinds, n_hidden, n_hidden), dtype=np.int64)
        for a in range(n_actions):
            for att in range(self.n_attempt):
                for o in range(self.n_obs):
                    i = self.kind(a, att, o)
                    after = self.next_attempt(np.array([att]), np.array([o]))[0]
                    source, target = layout.attempt_states(att), layout.attempt_states(after)
                    t_index[i] = (a * n_s + source[:, None]) * n_s + target[None, :]
                    o_index[i] = np.broadcast_to(
                        (a * n_s + target[None, :]) * self.n_obs + o, (n_hidden, n_hidden)
                    )
        self._t_index, self._o_index = t_index, o_index

    def kind(self, action: Any, attempt: Any, observation: Any) -> Any:
        return (action * self.n_attempt + attempt) * self.n_obs + observation

    def next_attempt(self, attempt: np.ndarray, observation: np.ndarray) -> np.ndarray:
        """The attempt kind an observation leads to
        (:func:`~atpomdp.tutoring.rules.next_attempts`)."""
        wrong = np.where(
            observation >= 2 * self.n_speeds,
            observation - 2 * self.n_speeds,
            observation // self.n_speeds,
        )
        return rules.next_attempts(attempt, wrong == 0)

    def index(self, seqs: ChildSequences) -> tuple[np.ndarray, np.ndarray]:
        """``(kind (N, L), attempt kind before each step (N, L))`` for the sequences."""
        n, length = seqs.step.shape
        kinds = np.full((n, length), self.identity, dtype=np.int64)
        before = np.zeros((n, length), dtype=np.int64)
        attempt = np.full(n, A0R, dtype=np.int64)
        for t in range(length):
            step = seqs.step[:, t]
            attempt = np.where(step == NEW_SESSION, rules.carry_over_attempts(attempt), attempt)
            before[:, t] = attempt
            is_attempt = step == ATTEMPT
            obs = seqs.observation[:, t]
            obs = np.where(seqs.speed_known[:, t], obs, 2 * self.n_speeds + obs // self.n_speeds)
            kinds[:, t] = np.where(
                is_attempt, self.kind(seqs.action[:, t], attempt, obs), self.identity
            )
            attempt = np.where(is_attempt, self.next_attempt(attempt, obs), attempt)
        return kinds, before

    def table(self, T: Any, O: Any, xp: Any = np) -> Any:
        """The step matrices ``(n_kinds, H, H)`` (without the identity) from T and O."""
        n_sp = self.n_speeds
        right = xp.sum(O[:, :, :n_sp], axis=2, keepdims=True)
        wrong = xp.sum(O[:, :, n_sp : 2 * n_sp], axis=2, keepdims=True)
        o_ext = xp.concatenate([O, right, wrong], axis=2)
        return xp.reshape(T, (-1,))[self._t_index] * xp.reshape(o_ext, (-1,))[self._o_index]

    def with_identity(self, table: np.ndarray) -> np.ndarray:
        return np.concatenate([table, np.eye(self.n_hidden)[None]], axis=0)


@dataclass(frozen=True)
class ExpectedCounts:
    """The E-step: log-likelihood and the posterior expected use of every step-matrix entry.

    loglik : ndarray, shape (N,)
        Each child's log-likelihood of their observations.
    table : ndarray, shape (n_kinds, H, H)
        Expected number of times each step kind moved hidden state h to h'.
    initial : ndarray, shape (N, H)
        Each child's posterior over the hidden state before the first attempt.
    """

    loglik: np.ndarray
    table: np.ndarray
    initial: np.ndarray


def forward(
    table: np.ndarray, initial: np.ndarray, kinds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The filtering pass: ``(alphas (L + 1, N, H), scales (N, L))``.

    ``table`` includes the identity; ``alphas[t + 1]`` is each child's belief over the
    hidden state after step ``t`` and ``scales[n, t]`` is Pr(o_t | o_<t) (1 off attempts).
    """
    n, length = kinds.shape
    alphas = np.empty((length + 1, n, initial.shape[1]))
    alphas[0] = initial
    scales = np.empty((n, length))
    for t in range(length):
        joint = np.matmul(alphas[t][:, None, :], table[kinds[:, t]])[:, 0, :]
        scale = joint.sum(axis=1)
        scales[:, t] = scale
        alphas[t + 1] = joint / scale[:, None]
    return alphas, scales


def expected_counts(table: np.ndarray, initial: np.ndarray, kinds: np.ndarray) -> ExpectedCounts:
    """Forward-backward (scaled): log-likelihood and expected counts of the step entries.

    One compiled pass over each child's steps (:func:`_forward_backward`); ``table`` includes
    the identity, whose counts are dropped.
    """
    loglik, counts, posterior = _forward_backward(
        np.ascontiguousarray(table, dtype=np.float64),
        np.ascontiguousarray(initial, dtype=np.float64),
        np.ascontiguousarray(kinds, dtype=np.int64),
        table.shape[0] - 1,
    )
    return ExpectedCounts(loglik=loglik, table=counts[:-1], initial=posterior)


@njit(cache=True, nogil=True)
def _forward_backward(
    table: np.ndarray, initial: np.ndarray, kinds: np.ndarray, identity: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(loglik (N,), counts (n_table, H, H), initial * beta (N, H))``, child by child.

    The forward pass keeps each step's normalised belief ``alpha[t]`` and normaliser
    ``scale[t]`` = Pr(o_t | o_<t); the backward pass, with ``w = beta[t + 1] / scale[t]``,
    adds ``alpha[t][h] table[k][h, h'] w[h']`` (the posterior of the move h -> h' at step t)
    to the counts of the step's kind k. Steps of the identity kind (new sessions, padding)
    leave both passes unchanged.
    """
    n, length = kinds.shape
    h = table.shape[1]
    loglik = np.zeros(n)
    counts = np.zeros(table.shape)
    posterior = np.empty((n, h))
    alphas = np.empty((length + 1, h))
    scales = np.ones(length)
    beta = np.empty(h)
    weighted = np.empty(h)
    for i in range(n):
        alphas[0] = initial[i]
        for t in range(length):
            k = kinds[i, t]
            if k == identity:
                alphas[t + 1] = alphas[t]
                scales[t] = 1.0
                continue
            total = 0.0
            for b in range(h):
                acc = 0.0
                for a in range(h):
                    acc += alphas[t, a] * table[k, a, b]
                alphas[t + 1, b] = acc
                total += acc
            scales[t] = total
            for b in range(h):
                alphas[t + 1, b] /= total
            loglik[i] += np.log(total)
        beta[:] = 1.0
        for t in range(length - 1, -1, -1):
            k = kinds[i, t]
            if k == identity:
                continue
            for b in range(h):
                weighted[b] = beta[b] / scales[t]
            for a in range(h):
                acc = 0.0
                for b in range(h):
                    move = table[k, a, b] * weighted[b]
                    counts[k, a, b] += alphas[t, a] * move
                    acc += move
                beta[a] = acc
        for a in range(h):
            posterior[i, a] = initial[i, a] * beta[a]
    return loglik, counts, posterior


def predictive(
    steps: StepTable,
    table: np.ndarray,
    initial: np.ndarray,
    kinds: np.ndarray,
    before: np.ndarray,
    action: np.ndarray,
) -> np.ndarray:
    """``(N, L, 2 SP)``: each attempt's predicted distribution over the model's observations
    given the child's earlier steps (0 off attempts)."""
    alphas, _ = forward(table, initial, kinds)
    n, length = kinds.shape
    n_full = 2 * steps.n_speeds
    row_sums = table.sum(axis=2)  # (n_table, H): P(o and the move | hidden state)
    out = np.zeros((n, length, n_full))
    is_attempt = kinds != steps.identity
    for t in range(length):
        rows = np.flatnonzero(is_attempt[:, t])
        if rows.size == 0:
            continue
        options = steps.kind(
            action[rows, t][:, None], before[rows, t][:, None], np.arange(n_full)[None, :]
        )
        out[rows, t] = np.einsum("ns,nos->no", alphas[t, rows], row_sums[options])
    return out

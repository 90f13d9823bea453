"""Structure a solver can exploit without knowing the domain.

Two exact reductions:

- *Equivalent observations*: after action a, observations whose columns O[a, :, o] are
  proportional always give the same posterior, so they can be merged into one class.
- *Observable blocks* (mixed observability): a partition of the states such that b0 lies in one
  block and every (block, action, observation class) leads into a single block. Every belief
  reachable from b0 then lies inside one block, so value functions can be stored per block
  with vectors over that block's states only. A model without such structure has one block.

Everything here works on sparse matrices (:class:`~atpomdp.pomdp.sparse.SparsePOMDP`), in time
and memory proportional to the model's nonzeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.sparse import SparsePOMDP, as_sparse


def observation_classes(
    model: TabularPOMDP | SparsePOMDP, atol: float = 1e-15
) -> list[list[list[int]]]:
    """For each action, the observations grouped into classes with proportional columns.

    A column that is zero everywhere is a class of its own (that observation never occurs).
    """
    sparse = as_sparse(model)
    out: list[list[list[int]]] = []
    for a in range(sparse.n_actions):
        columns = sparse.O[a].tocsc()
        classes: list[list[int]] = []
        keys: list[tuple[tuple[int, ...], np.ndarray] | None] = []
        for o in range(sparse.n_observations):
            lo, hi = columns.indptr[o], columns.indptr[o + 1]
            rows, values = columns.indices[lo:hi], columns.data[lo:hi]
            total = values.sum()
            key = (tuple(rows.tolist()), values / total) if total > 0 else None
            for group, ref in zip(classes, keys):
                if (
                    key is not None
                    and ref is not None
                    and ref[0] == key[0]
                    and np.allclose(key[1] * total, ref[1] * total, rtol=0.0, atol=atol)
                ):
                    group.append(o)
                    break
            else:
                classes.append([o])
                keys.append(key)
        out.append(classes)
    return out


def merged_steps(model: SparsePOMDP, classes: list[list[list[int]]]) -> list[list[sp.csr_matrix]]:
    """``step[a][c][s, s'] = T[a][s, s'] * sum_{o in class c} O[a][s', o]``, CSR (S, S)."""
    out: list[list[sp.csr_matrix]] = []
    for a, groups in enumerate(classes):
        weights = np.stack(
            [np.asarray(model.O[a][:, group].sum(axis=1)).ravel() for group in groups], axis=1
        )
        row = [
            sp.csr_matrix(model.T[a].multiply(weights[:, c][None, :])) for c in range(len(groups))
        ]
        for m in row:
            m.eliminate_zeros()  # multiply keeps the zeros it makes, which are not steps
        out.append(row)
    return out


def observable_blocks(
    model: TabularPOMDP | SparsePOMDP, steps: list[list[sp.csr_matrix]] | None = None
) -> np.ndarray:
    """The finest partition closed under (action, observation class) steps; block id per state (S,).

    The support of b0 is one block; then, for every block and every (action, class) step, the
    successor states of the block's members are joined into one block, until nothing changes
    (each round is one connected-components pass over the steps' nonzeros).
    """
    sparse = as_sparse(model)
    steps = merged_steps(sparse, observation_classes(sparse)) if steps is None else steps
    n = sparse.n_states
    support = np.flatnonzero(sparse.b0 > 0)
    coo = [m.tocoo() for row in steps for m in row if m.nnz]
    labels = np.arange(n)
    edges_from = [np.full(len(support), support[0])]
    edges_to = [support]
    while True:
        rows, cols = list(edges_from), list(edges_to)
        for m in coo:
            group = labels[m.row]
            # each (block, step) group of successors is joined to its first member
            order = np.lexsort((m.col, group))
            g, c = group[order], m.col[order]
            first = np.ones(len(g), dtype=bool)
            first[1:] = g[1:] != g[:-1]
            heads = np.repeat(c[first], np.diff(np.flatnonzero(np.append(first, True))))
            rows.append(heads.astype(np.int64))
            cols.append(c.astype(np.int64))
        rows.append(np.arange(n))
        cols.append(labels)
        graph = sp.coo_matrix(
            (np.ones(sum(len(r) for r in rows)), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n, n),
        )
        _, component = connected_components(graph, directed=False)
        # canonical label: the smallest state of each component
        smallest = np.full(component.max() + 1, n)
        np.minimum.at(smallest, component, np.arange(n))
        new = smallest[component]
        if np.array_equal(new, labels):
            break
        labels = new
    _, block_of = np.unique(labels, return_inverse=True)
    return np.asarray(block_of, dtype=np.int64).reshape(-1)


@dataclass(frozen=True)
class BlockTransitions:
    """Steps out of one block x into one block y.

    Attributes
    ----------
    target : int
        The block y.
    pairs : ndarray of int, shape (P, 2)
        The (action, observation class) pairs leading from x into y.
    steps : list of csr_matrix, each (|x|, |y|)
        ``T O`` restricted to each pair, from x's states to y's states.
    """

    target: int
    pairs: np.ndarray
    steps: list[sp.csr_matrix]

    @property
    def step(self) -> np.ndarray:
        """The steps as one dense array (P, |x|, |y|) (for the plain reference search)."""
        return np.ascontiguousarray(np.stack([m.toarray() for m in self.steps]))


@dataclass(frozen=True)
class BlockedModel:
    """A model's steps reorganised by observable blocks.

    Attributes
    ----------
    block_of : ndarray of int, shape (S,)
        Block id of each state.
    states : list of ndarray of int
        The states of each block, in increasing order.
    rewards : list of ndarray, shape (A, |x|)
        Expected immediate rewards restricted to each block.
    transitions : list of list of BlockTransitions
        For each block, its steps grouped by target block.
    classes : list of list of list of int
        For each action, its observation classes (see :func:`observation_classes`).
    n_actions, n_classes : int
    """

    block_of: np.ndarray
    states: list[np.ndarray]
    rewards: list[np.ndarray]
    transitions: list[list[BlockTransitions]]
    classes: list[list[list[int]]]
    n_actions: int
    n_classes: int

    @classmethod
    def from_model(cls, model: TabularPOMDP | SparsePOMDP) -> BlockedModel:
        sparse = as_sparse(model)
        classes = observation_classes(sparse)
        steps = merged_steps(sparse, classes)
        block_of = observable_blocks(sparse, steps)
        n_blocks = int(block_of.max()) + 1
        order = np.argsort(block_of, kind="stable")
        bounds = np.searchsorted(block_of[order], np.arange(n_blocks + 1))
        states = [order[bounds[x] : bounds[x + 1]] for x in range(n_blocks)]
        position = np.empty(sparse.n_states, dtype=np.int64)  # index of each state inside its block
        for xs in states:
            position[xs] = np.arange(len(xs))
        rewards = [np.ascontiguousarray(sparse.R_as[:, xs]) for xs in states]
        grouped: list[dict[int, list[tuple[int, int, sp.csr_matrix]]]] = [
            {} for _ in range(n_blocks)
        ]
        for a, row in enumerate(steps):
            for c, step in enumerate(row):
                coo = step.tocoo()
                if not coo.nnz:
                    continue
                source = block_of[coo.row]
                for x in np.unique(source):
                    mine = source == x
                    y = int(block_of[coo.col[mine][0]])
                    sub = sp.csr_matrix(
                        (coo.data[mine], (position[coo.row[mine]], position[coo.col[mine]])),
                        shape=(len(states[x]), len(states[y])),
                    )
                    sub.sort_indices()
                    grouped[int(x)].setdefault(y, []).append((a, c, sub))
        transitions = [
            [
                BlockTransitions(
                    target=y,
                    pairs=np.array([(a, c) for a, c, _ in items], dtype=np.int64).reshape(-1, 2),
                    steps=[m for _, _, m in items],
                )
                for y, items in sorted(by_target.items())
            ]
            for by_target in grouped
        ]
        n_classes = max(len(c) for c in classes)
        return cls(block_of, states, rewards, transitions, classes, sparse.n_actions, n_classes)

    @property
    def n_blocks(self) -> int:
        return len(self.states)

    def split(self, belief: np.ndarray) -> tuple[int, np.ndarray]:
        """(block, belief over the block's states) of a belief lying in one block."""
        blocks = np.unique(self.block_of[belief > 0])
        if len(blocks) != 1:
            raise ValueError(
                f"belief spans blocks {blocks.tolist()}; it must lie in one observable block"
            )
        x = int(blocks[0])
        return x, np.ascontiguousarray(belief[self.states[x]])

"""The beliefs a point-based search has visited, kept for backups between its trials.

Trials reach beliefs one path at a time; backing the lower bound up again over all of them
(Perseus, Spaan & Vlassis 2005) spreads what one path learnt to the others, which is where
most of the early progress on navigation problems comes from. Both searches
(:mod:`.compiled_search`, :mod:`.reference_search`) record their trials' beliefs here.
"""

from __future__ import annotations

import numpy as np

#: Most entries (beliefs x width) the set holds, 32 MB of float64; later beliefs are dropped.
MAX_ENTRIES = 2**22
#: Beliefs that agree to this many decimals count as the same one.
DECIMALS = 10


class BeliefSet:
    """Distinct beliefs ``point[:n]`` (n, width), each over the states of block ``block[:n]``
    (padded with zeros to ``width``), in the order they were first seen."""

    def __init__(self, width: int, max_entries: int = MAX_ENTRIES) -> None:
        self.width = width
        self.limit = max(1, max_entries // max(1, width))
        capacity = min(self.limit, 256)
        self._block = np.zeros(capacity, dtype=np.int64)
        self._point = np.zeros((capacity, width))
        self._seen: set[bytes] = set()
        self.n = 0

    @property
    def block(self) -> np.ndarray:
        return self._block[: self.n]

    @property
    def point(self) -> np.ndarray:
        return self._point[: self.n]

    def add(self, x: int, belief: np.ndarray) -> bool:
        """Record belief (≤ width,) over block x's states; returns whether it was new (and the
        set had room)."""
        key = int(x).to_bytes(8, "little") + np.round(belief, DECIMALS).tobytes()
        if key in self._seen or self.n >= self.limit:
            return False
        self._seen.add(key)
        if self.n == len(self._block):
            grown = min(self.limit, 2 * len(self._block))
            self._block = np.resize(self._block, grown)
            point = np.zeros((grown, self.width))
            point[: self.n] = self._point[: self.n]
            self._point = point
        self._block[self.n] = x
        self._point[self.n, : len(belief)] = belief
        self.n += 1
        return True

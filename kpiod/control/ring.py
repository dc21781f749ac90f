"""Fixed-size ring buffers for the command history and each predictor link's history.

Allocated once; `push` copies into the next slot. `ago(j)` is the entry pushed j pushes ago
(0 = newest). `gather(lags, out)` fills `out[i] = ago(lags[i])` without allocating.
"""

from __future__ import annotations

import numpy as np


class RingBuffer:
    """`depth` entries of shape `shape` (float64)."""

    def __init__(self, depth: int, shape: tuple[int, ...]):
        if depth < 1:
            raise ValueError(f"ring depth must be >= 1, got {depth}")
        self.depth = depth
        self.data = np.zeros((depth, *shape))
        self.head = 0
        self._idx: dict[tuple[int, ...], np.ndarray] = {}  # index scratch per lag shape

    def fill(self, value) -> None:
        """Every entry = value (a reset: the history is as if `value` had always been pushed)."""
        self.data[...] = value
        self.head = 0

    def push(self, value) -> None:
        self.head = (self.head + 1) % self.depth
        self.data[self.head] = value

    def slot(self, j: int) -> int:
        """Index into `data` of the entry pushed j pushes ago."""
        return (self.head - j) % self.depth

    def ago(self, j: int) -> np.ndarray:
        return self.data[(self.head - j) % self.depth]

    def gather(self, lags: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[i] = ago(lags[i]) for an integer array of lags, any shape (allocation-free after
        the first use of each shape)."""
        idx = self._idx.get(lags.shape)
        if idx is None:
            idx = self._idx[lags.shape] = np.zeros(lags.shape, dtype=np.intp)
        np.subtract(self.head, lags, out=idx)
        return np.take(self.data, idx, axis=0, out=out, mode="wrap")  # wrap: index mod depth

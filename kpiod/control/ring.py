"""Fixed-size ring buffers for the command history and each predictor link's history.

Allocated once; `push` copies into the next slot. `ago(j)` is the entry pushed j pushes ago
(0 = newest). `reader(lags, out, entry_axis)` binds a fixed selection of lagged entries to an
output array: each `read()` fills it by one take, with the flat indices tabulated once for every
head position (no index arithmetic per tick, no allocation); `read(newer)` shifts every lag by
the same number of pushes.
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
        self._slots = list(self.data)  # one view per slot, made once

    def fill(self, value) -> None:
        """Every entry = value (a reset: the history is as if `value` had always been pushed)."""
        self.data[...] = value
        self.head = 0

    def push(self, value) -> None:
        self.head = head = (self.head + 1) % self.depth
        np.copyto(self._slots[head], value)

    def slot(self, j: int) -> int:
        """Index into `data` of the entry pushed j pushes ago."""
        return (self.head - j) % self.depth

    def ago(self, j: int) -> np.ndarray:
        return self._slots[(self.head - j) % self.depth]

    def reader(self, lags: np.ndarray, out: np.ndarray, entry_axis: int = -1) -> LaggedRead:
        """A `LaggedRead` filling out with ago(lags[…]): lags any integer shape L, out of shape L
        with the entry (1-D) inserted at `entry_axis`."""
        return LaggedRead(self, lags, out, entry_axis)


class LaggedRead:
    """out[…, e, …] = ring.ago(lags[…])[e] by one `take` from the flat data (`read()`)."""

    __slots__ = ("_ring", "_flat", "_table", "_out")

    def __init__(self, ring: RingBuffer, lags: np.ndarray, out: np.ndarray, entry_axis: int):
        size = ring.data[0].size
        if ring.data.ndim != 2:
            raise ValueError("a lagged read needs 1-D entries")
        lags = np.asarray(lags, dtype=np.intp)
        entry_axis %= lags.ndim + 1
        heads = np.arange(ring.depth).reshape((-1,) + (1,) * lags.ndim)
        slots = np.mod(heads - lags, ring.depth)[..., np.newaxis] * size + np.arange(size)
        table = np.moveaxis(slots, -1, entry_axis + 1)
        if table.shape[1:] != out.shape or not out.flags.c_contiguous:
            raise ValueError(f"a lagged read of lags {lags.shape} fills a C-contiguous {table.shape[1:]}, "
                             f"got {out.shape}")
        self._ring = ring
        self._flat = ring.data.reshape(-1)
        self._table = list(np.ascontiguousarray(table))  # the flat indices for each head position
        self._out = out

    def read(self, newer: int = 0) -> np.ndarray:
        """Fill out; `newer` > 0 reads every entry that many pushes newer than its lag says
        (lags − newer, each ≥ 0: the caller's delay shorter than the one the lags were built
        for), `newer` < 0 that many pushes older (lags − newer below the depth)."""
        table = self._table
        return self._flat.take(table[(self._ring.head + newer) % len(table)], out=self._out,
                               mode="clip")

"""The input delay line is an exact integer-tick ring buffer."""

import numpy as np
import pytest

from kpiod.sim.delay import DelayLine


def test_delay_line_returns_each_row_exactly_ticks_later():
    line = DelayLine(50, 6, 1500.0)
    out = np.empty(6)
    for k in range(200):
        got = line.push(np.full(6, float(k)), out)
        assert got is out
        assert np.all(out == (k - 50 if k >= 50 else 1500.0))


def test_zero_delay_passes_through_and_pending_lists_the_future():
    out = np.empty(2)
    assert np.all(DelayLine(0, 2, 0.0).push([3.0, 4.0], out) == [3.0, 4.0])
    line = DelayLine(3, 2, 0.0)
    for k in range(5):
        line.push([k, -k], out)
    assert np.array_equal(line.pending(), [[2, -2], [3, -3], [4, -4]])
    assert np.array_equal(line.push([9, 9], out), [2, -2])


def test_delay_line_rejects_a_fractional_or_negative_delay():
    for ticks in (-1, 2.5):
        with pytest.raises(ValueError):
            DelayLine(ticks, 6, 1500.0)

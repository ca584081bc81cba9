"""The figures draw a long trace as its envelope: the same extremes, in time order, gaps kept."""

from __future__ import annotations

import numpy as np

from rig.results.figures import envelope


def test_a_short_trace_is_drawn_whole():
    t = np.arange(100) * 1e-3
    y = np.sin(t)
    et, ey = envelope(t, y, points=400)
    assert et is t and ey is y


def test_the_envelope_keeps_every_bins_extremes_in_time_order():
    rng = np.random.default_rng(5)
    n = 25_003  # not a multiple of the bins: the last bin is short
    t = np.arange(n) * 1e-3
    y = np.cumsum(rng.normal(size=n))
    y[12_345] = 1e3  # a spike the figure must show
    et, ey = envelope(t, y, points=1000)
    size = -(-n // 500)  # points a bin
    assert len(et) == len(ey) == 2 * -(-n // size) <= 1000
    assert np.all(np.diff(et) >= 0)  # in time order
    assert ey.max() == 1e3 and ey.min() == y.min()
    # every point drawn is a point of the trace, at its own time
    idx = np.rint(et / 1e-3).astype(int)
    assert np.array_equal(y[idx], ey)
    # each bin is drawn by its minimum and maximum, the last (shorter) one too
    for b in (0, 250, len(et) // 2 - 1):
        chunk = y[b * size : (b + 1) * size]
        assert sorted(ey[2 * b : 2 * b + 2]) == [chunk.min(), chunk.max()]


def test_a_gap_in_the_trace_stays_a_gap():
    t = np.arange(10_000) * 1e-3
    y = np.ones_like(t)
    y[4_000:6_000] = np.nan  # no valid value here
    y[3_990] = 5.0
    et, ey = envelope(t, y, points=100)
    gap = (et > 4.1) & (et < 5.9)
    assert gap.any() and np.isnan(ey[gap]).all()
    assert np.nanmax(ey) == 5.0

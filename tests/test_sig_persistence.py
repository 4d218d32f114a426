"""Algorithm 1 (boundary segmentation by persistence) on radius functions computed by hand."""

from __future__ import annotations

import numpy as np

from recognizers.sig.persistence import segment_boundary, segments_from_labels


def _piecewise(knots, n):
    """Linear interpolation through (index, value) knots on a cycle of n samples."""
    xs = [k for k, _ in knots] + [knots[0][0] + n]
    ys = [v for _, v in knots] + [knots[0][1]]
    return np.interp(np.arange(n), xs, ys)


def test_three_lobes_hand_computed_persistence():
    # peaks 3.0 @50, 2.0 @150, 2.5 @250; valleys 1.2 @100, 1.5 @200, 1.0 @0
    rho = _piecewise([(0, 1.0), (50, 3.0), (100, 1.2), (150, 2.0), (200, 1.5), (250, 2.5)], 300)
    labels, pers = segment_boundary(rho)
    segs = segments_from_labels(labels)
    assert sorted(p for p, _, _ in segs) == [50, 150, 250]
    # elder rule by hand: at 1.5 the 2.0 peak dies (0.5); at 1.2 the component of 2.5 dies (1.3);
    # the global maximum lives from 3.0 to the global minimum 1.0 (2.0)
    assert np.isclose(pers[150], 0.5) and np.isclose(pers[250], 1.3) and np.isclose(pers[50], 2.0)
    # each minimum goes to the older of its two neighbours
    assert labels[100] == 50 and labels[200] == 250 and labels[0] == 50
    arcs = {p: (a, b) for p, a, b in segs}
    assert arcs[150] == (101, 199) and arcs[250] == (200, 299) and arcs[50] == (0, 100)


def test_k_lobes_give_k_segments():
    for k in (1, 2, 5, 7):
        phi = np.arange(400) / 400
        rho = 1.5 + np.cos(2 * np.pi * k * phi)
        labels, _ = segment_boundary(rho)
        assert len(segments_from_labels(labels)) == k


def test_narrow_ripple_merged_by_size():
    rho = _piecewise([(0, 1.0), (50, 3.0), (100, 1.2), (150, 2.0), (200, 1.5), (250, 2.5)], 300)
    rho[74:77] += np.array([0.3, 0.6, 0.3])  # 3-pixel spike on a flank: persistent but tiny
    labels, _ = segment_boundary(rho, tau_size=5)
    assert sorted(p for p, _, _ in segments_from_labels(labels)) == [50, 150, 250]
    labels, _ = segment_boundary(rho, tau_size=2)  # kept when tau_size is smaller than the spike
    assert len(segments_from_labels(labels)) == 4


def test_shallow_close_peaks_merged_far_below_kept():
    # two peaks 2.0 and 1.95 with a saddle at 1.92: persistence 0.03 <= 0.1, heights 0.05 apart
    close = _piecewise([(0, 1.0), (40, 2.0), (60, 1.92), (80, 1.95), (150, 1.0), (220, 2.4)], 300)
    labels, _ = segment_boundary(close)
    assert sorted(p for p, _, _ in segments_from_labels(labels)) == [40, 220]
    # same shallow saddle but the younger peak (a knuckle) is far below its neighbour: kept
    knuckle = _piecewise([(0, 1.0), (40, 2.6), (60, 1.32), (80, 1.35), (150, 1.0), (220, 2.4)], 300)
    labels, pers = segment_boundary(knuckle)
    assert sorted(p for p, _, _ in segments_from_labels(labels)) == [40, 80, 220]
    assert np.isclose(pers[80], 0.03)


def test_plateau_ties_broken_by_index():
    rho = _piecewise([(0, 1.0), (10, 2.0), (19, 2.0), (35, 1.2)], 50)  # flat top at 10..19
    labels, _ = segment_boundary(rho)
    segs = segments_from_labels(labels)
    assert len(segs) == 1 and segs[0][0] == 10  # peak = first index of the plateau
    assert np.all(labels[10:20] == 10)

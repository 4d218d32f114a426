"""The fit's hand point cloud: thinned to at most ``max_points``, as many as that once the hand
has more, spread evenly over it, the same on every run.

A grid step chosen as ``ceil(sqrt(n / max_points))`` jumped: one pixel more than
``max_points`` on the strided mask doubled the step and kept a quarter, and the fit of a hand
at 650 mm in the demo's 320 x 240 frame went from 478 points to 119 (flagged ``few_points``).
"""

from __future__ import annotations

import numpy as np
import pytest

from capture.sim_render import SimRenderer
from dbtools.annotate.fit import FLAG_FEW_POINTS, FitParams, HandFitter, thin_evenly
from dbtools.camera import Intrinsics
from dbtools.refposes import reference_pose

INTR = Intrinsics.default(320, 240)  # the demo's camera


def _blob(radius: float, step: int = 2, shape=(240, 320)):
    """Pixels (raster order) of an ellipse sampled on a ``step`` grid, like a strided mask."""
    m = np.zeros(shape, bool)
    yy, xx = np.mgrid[0 : shape[0] : step, 0 : shape[1] : step]
    m[::step, ::step] = ((yy - 118.0) ** 2 / 1.6 + (xx - 163.0) ** 2) < radius**2
    return np.nonzero(m)


def test_points_kept_grow_with_the_mask_and_reach_max_points():
    cap = 1200
    sizes, kept = [], []
    for radius in np.linspace(10.0, 110.0, 120):
        vs, us = _blob(radius)
        idx = thin_evenly(vs, us, cap, 2)
        sizes.append(len(vs))
        kept.append(len(idx))
        assert len(np.unique(idx)) == len(idx) and np.all(np.diff(idx) > 0)
    sizes, kept = np.array(sizes), np.array(kept)
    assert sizes.max() > 5 * cap  # the sweep goes far past the cap
    order = np.argsort(sizes, kind="stable")
    assert np.all(np.diff(kept[order]) >= 0)  # never fewer for a larger mask
    assert np.all(kept <= cap)
    np.testing.assert_array_equal(kept[sizes <= cap], sizes[sizes <= cap])  # small: all kept
    assert np.all(kept[sizes > cap] >= 0.95 * cap)  # large: (about) max_points


def test_points_kept_across_the_cap_one_pixel_at_a_time():
    vs, us = _blob(60.0)
    n = len(vs)
    got = [len(thin_evenly(vs, us, cap, 2)) for cap in range(n - 3, n + 3)]
    assert got == [min(n, c) for c in range(n - 3, n + 3)]
    # a grid's worth more than the cap (the old step jump kept a quarter)
    assert len(thin_evenly(vs, us, n // 4 - 1, 2)) == n // 4 - 1


def test_thinned_points_spread_evenly_over_the_mask():
    vs, us = _blob(90.0)
    cap = 1200
    idx = thin_evenly(vs, us, cap, 2)
    kv, ku = vs[idx], us[idx]
    # every 4 x 4 block of the mask's bounding box keeps its share of the mask
    vb = np.linspace(vs.min(), vs.max() + 1, 5)
    ub = np.linspace(us.min(), us.max() + 1, 5)
    for a in range(4):
        for b in range(4):
            inm = (vs >= vb[a]) & (vs < vb[a + 1]) & (us >= ub[b]) & (us < ub[b + 1])
            ink = (kv >= vb[a]) & (kv < vb[a + 1]) & (ku >= ub[b]) & (ku < ub[b + 1])
            if inm.sum() > 400:
                assert ink.sum() / cap == pytest.approx(inm.sum() / len(vs), rel=0.15)
    # no pixel of the mask is far from a kept point: the spacing of an even spread, not stripes
    spacing = np.sqrt(len(vs) / cap) * 2  # px between kept points if spread on a square grid
    d2 = (vs[:, None] - kv[None, :]) ** 2 + (us[:, None] - ku[None, :]) ** 2
    assert np.sqrt(d2.min(1)).max() <= 1.5 * spacing
    # rows and columns thinned alike (within a factor of 1.5)
    rows = np.unique(kv)
    col_gap = np.mean(np.concatenate([np.diff(np.sort(ku[kv == r])) for r in rows]))
    row_gap = np.mean(np.diff(rows))
    assert 1 / 1.5 < col_gap / row_gap < 1.5, (col_gap, row_gap)
    # deterministic
    np.testing.assert_array_equal(idx, thin_evenly(vs, us, cap, 2))


def test_off_grid_pixels_are_thinned_in_pixel_units():
    """A caller's full-resolution mask given with ``grid`` 2 (``HandFitter.cloud_of``): the cells
    are pixels, not the grid's (which would keep a quarter as many)."""
    m = np.zeros((240, 320), bool)
    m[60:180, 100:220] = True
    vs, us = np.nonzero(m)
    idx = thin_evenly(vs, us, 1200, 2)
    assert len(idx) == 1200
    kv, ku = vs[idx], us[idx]
    d2 = (vs[::7, None] - kv[None, :]) ** 2 + (us[::7, None] - ku[None, :]) ** 2
    assert np.sqrt(d2.min(1)).max() <= 1.5 * np.sqrt(len(vs) / 1200)


def test_no_few_points_flag_from_thinning_alone():
    """The same frame fitted with max_points one above and one below the strided mask's size:
    about the same number of points, no ``few_points`` (the old step jump kept a quarter)."""
    rend = SimRenderer(INTR, seed=2)
    pose = reference_pose("open").copy()
    pose[:3] = [np.pi * 0.95, 0.15, -0.1]
    pose[3:6] = [-15.0, 30.0, 650.0]
    f = rend.render(pose)
    full = HandFitter(INTR, params=FitParams(max_points=10**6)).fit(f.depth, pose[6:])
    n = int(np.count_nonzero(full.mask))
    assert 300 < n < 5000, n
    fits = {}
    for cap in (n + 1, n - 1):
        fitter = HandFitter(INTR, params=FitParams(max_points=cap))
        assert len(fitter.cloud_of(fitter.depth_mm(f.depth), full.mask)) == min(n, cap)
        fits[cap] = r = fitter.fit(f.depth, pose[6:])
        assert not r.flags & FLAG_FEW_POINTS, (cap, r.n_points, r.message)
    assert fits[n - 1].n_points >= 0.95 * fits[n + 1].n_points

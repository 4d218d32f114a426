"""The simulator's per-pixel kernels against their whole-array numpy formulation."""

from __future__ import annotations

import numpy as np

from capture.sim_shade import noisy_depth, shade_hits, stereo_readout


def test_shade_hits_matches_numpy():
    rng = np.random.default_rng(3)
    h, w = 37, 53
    t = rng.uniform(300, 900, (h, w)).astype(np.float32)
    t[rng.random((h, w)) < 0.3] = np.inf  # misses
    depth = rng.uniform(400, 2500, (h, w)).astype(np.float32)  # some hits behind the wall
    prim = rng.integers(0, 40, (h, w)).astype(np.uint32)
    normals = rng.normal(size=(h, w, 3)).astype(np.float32)
    rays = np.zeros((h, w, 6), np.float32)
    rays[..., 3:5] = rng.uniform(-0.5, 0.5, (h, w, 2))
    rays[..., 5] = 1
    inv_norm = (1 / np.linalg.norm(rays[..., 3:], axis=-1)).astype(np.float32)
    lut = np.r_[rng.integers(1, 7, 40), 0].astype(np.uint8)
    skin, arm = np.array([120.0, 150.0, 205.0]), np.array([110.0, 140.0, 195.0])
    color = rng.integers(0, 255, (h, w, 3)).astype(np.uint8)
    # numpy formulation
    front = np.isfinite(t) & (t > 0) & (t < depth)
    want_parts = np.where(front, lut[np.minimum(prim, 40)], 0)
    want_depth = np.where(front, t, depth)
    cos = np.abs((normals * rays[..., 3:]).sum(-1)) * inv_norm
    lum = (np.float32(0.35) + np.float32(0.65) * cos)[..., None]
    tone = np.where((want_parts == 6)[..., None], arm, skin)
    want_color = np.where(front[..., None], np.clip(tone * lum, 0, 255).astype(np.uint8), color)
    parts = np.zeros((h, w), np.uint8)
    d, c = depth.copy(), color.copy()
    shade_hits(t, prim, normals, rays, inv_norm, d, parts, c, lut, 6, skin, arm)
    np.testing.assert_array_equal(parts, want_parts)
    np.testing.assert_array_equal(d, want_depth)
    assert np.abs(c.astype(int) - want_color).max() <= 1  # float32 sums may round apart


def test_noisy_depth_matches_numpy_and_drops_only_edges():
    rng = np.random.default_rng(4)
    h, w = 40, 60
    depth = np.full((h, w), 2000, np.float32)
    depth[10:30, 20:45] = 600  # a near box: its outline is a depth edge
    bank = rng.standard_normal((h, w)).astype(np.float32)
    drop = rng.random((h, w)).astype(np.float32)
    out = np.empty((h, w), np.uint16)
    noisy_depth(depth, bank, drop, 1.5, 0.3, out)
    z = depth * np.float32(1e-3)
    want = np.round(depth + np.float32(1.5) * z * z * bank).astype(np.uint16)
    edge = np.zeros((h, w), bool)
    jx, jy = np.abs(np.diff(depth, axis=1)) > 25, np.abs(np.diff(depth, axis=0)) > 25
    edge[:, :-1] |= jx
    edge[:, 1:] |= jx
    edge[:-1] |= jy
    edge[1:] |= jy
    want[edge & (drop < 0.3)] = 0
    np.testing.assert_array_equal(out, want)
    assert (out == 0).any() and not (out[~edge] == 0).any()


def _stereo_numpy(zz, near, lost, noise, holes, fb_out, sig_q, step, q, max_disp, jump, occl):
    """The stereo readout as whole-array numpy in float32 (edge bleed, disparity, shadow)."""
    bleed = (near < zz - jump) & (near < 1e6) & ~lost
    zz = np.where(bleed, near, zz)
    d = fb_out / zz
    d = d + sig_q * noise
    d = np.round(d / step) * step
    bad = lost | (zz >= 1e6) | (d * q > max_disp) | (d <= step)
    if occl:
        cols = np.arange(zz.shape[1], dtype=np.float32)[None, :]
        xr = cols - np.where(bad, 0.0, d)
        right_min = np.minimum.accumulate(xr[:, ::-1], axis=1)[:, ::-1]
        hidden = np.zeros(zz.shape, bool)
        hidden[:, :-1] = right_min[:, 1:] < xr[:, :-1] - 0.5
        bad |= hidden
    bad |= holes
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(bad, 0.0, fb_out / d)
    return np.clip(np.round(out), 0, 65535).astype(np.uint16)


def test_stereo_readout_matches_numpy():
    import cv2

    rng = np.random.default_rng(6)
    h, w = 45, 260
    f = np.float32
    seen = set()
    for trial in range(6):
        z = rng.uniform(400, 2500, (h, w)).astype(np.float32)
        z[:, 90:150] = rng.uniform(400, 700)  # a near block: fattening and a shadow
        lost = rng.random((h, w)) < 0.05
        zz = np.where(lost | (rng.random((h, w)) < 0.03), np.float32(1e6), z).astype(np.float32)
        near = cv2.erode(zz, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
        noise = rng.standard_normal((h, w)).astype(np.float32)
        holes = rng.random((h, w)) < 0.02
        # a matching width that is not a power of two of the output's: constants not exact
        q = 640 / (601 + trial)
        args = (467.3 * 75.0, 0.08 / q, 1 / 8 / q, q, 95.0, 25.0)
        for occl in (True, False):
            want = _stereo_numpy(zz, near, lost, noise, holes, *args, occl)
            out = np.empty((h, w), np.uint16)
            stereo_readout(zz, near, lost, noise, holes, *map(f, args), occl, out)
            np.testing.assert_array_equal(out, want)
            seen.add(((want == 0).mean() > 0.02, (want > 0).mean() > 0.5))
    assert seen == {(True, True)}  # both readings and holes of every kind were exercised

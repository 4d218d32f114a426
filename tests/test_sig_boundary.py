"""Boundary tracing: the compiled path gives bit for bit what the plain NumPy steps give.

``_reference`` is the straightforward NumPy version of ``trace_boundary`` (roll to the start
pixel, offsets, φ, reverse if φ winds backwards, ρ, border flags); the compiled kernels must
reproduce it exactly, on blobs of many shapes, cut by the image border, with and without a box,
for 0/1, 0/255 and boolean masks.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recognizers.sig.boundary import circ_diff, trace_boundary


def _reference(mask, cx, cy, r, bbox=None):
    full = np.asarray(mask)
    h, w = full.shape
    x0, y0, x1, y1 = bbox if bbox is not None else (0, 0, w, h)
    m = (full[y0:y1, x0:x1] > 0).astype(np.uint8)
    contours, _ = cv2.findContours(
        m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(int(x0), int(y0))
    )
    pts = max(contours, key=len).reshape(-1, 2).astype(np.int32)
    row = int(round(cy))
    start = (int(np.flatnonzero(m[row - y0])[0] + x0), row)
    hit = np.flatnonzero((pts[:, 0] == start[0]) & (pts[:, 1] == start[1]))
    if hit.size == 0:
        d = np.abs(pts[:, 0] - start[0]) + np.abs(pts[:, 1] - start[1])
        hit = np.array([int(np.argmin(d))])
    pts = np.roll(pts, -int(hit[0]), axis=0)
    xy = (pts.astype(np.float64) - np.array([cx, cy])) / r
    phi = ((np.arctan2(xy[:, 1], xy[:, 0]) + np.pi) / (2 * np.pi)) % 1.0
    if float(np.sum(circ_diff(np.roll(phi, -1), phi))) < 0:
        pts = np.concatenate([pts[:1], pts[1:][::-1]])
        xy = np.concatenate([xy[:1], xy[1:][::-1]])
        phi = np.concatenate([phi[:1], phi[1:][::-1]])
    rho = np.hypot(xy[:, 0], xy[:, 1])
    ob = (pts[:, 0] == 0) | (pts[:, 0] == w - 1) | (pts[:, 1] == 0) | (pts[:, 1] == h - 1)
    return pts, phi, rho, ob


def _blob(rng, h=240, w=320, cut=False):
    """A palm disc with 1-5 finger bars (and a forearm leaving the frame if ``cut``)."""
    m = np.zeros((h, w), np.uint8)
    cx, cy = rng.uniform(0.3 * w, 0.7 * w), rng.uniform(0.3 * h, 0.7 * h)
    r = rng.uniform(15, 35)
    cv2.circle(m, (int(cx), int(cy)), int(r), 1, -1)
    for _ in range(int(rng.integers(1, 6))):
        a = rng.uniform(0, 2 * np.pi)
        ln = rng.uniform(1.5, 3.2) * r
        tip = (int(cx + ln * np.cos(a)), int(cy + ln * np.sin(a)))
        cv2.line(m, (int(cx), int(cy)), tip, 1, int(rng.integers(4, 12)))
    if cut:
        cv2.line(m, (int(cx), int(cy)), (int(cx + rng.uniform(-30, 30)), h + 20), 1, int(r))
    return m, float(cx), float(cy), float(r)


def _same(got, want):
    for g, w_ in zip((got.points, got.phi, got.rho, got.on_border), want, strict=True):
        assert g.dtype == w_.dtype and g.shape == w_.shape
        assert g.tobytes() == w_.tobytes()


@pytest.mark.parametrize("cut", [False, True])
def test_compiled_tracing_is_bit_identical_to_numpy(cut):
    rng = np.random.default_rng(4 + cut)
    reversed_seen = 0
    for _ in range(60):
        m, cx, cy, r = _blob(rng, cut=cut)
        n, lab = cv2.connectedComponents(m)
        keep = (lab == lab[int(round(cy)), int(round(cx))]).astype(np.uint8)
        ys, xs = np.nonzero(keep)
        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        want = _reference(keep, cx, cy, r)
        _same(trace_boundary(keep, cx, cy, r), want)
        _same(trace_boundary(keep, cx, cy, r, box), _reference(keep, cx, cy, r, box))
        _same(trace_boundary(keep * 255, cx, cy, r, box), want)
        _same(trace_boundary(keep.astype(bool), cx, cy, r), want)
        # OpenCV's contour runs one way; φ must increase along the result, so the tail is reversed
        raw = cv2.findContours(keep, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0]
        pts = max(raw, key=len).reshape(-1, 2)
        start = int(np.flatnonzero((pts == want[0][0]).all(1))[0])
        reversed_seen += not np.array_equal(np.roll(pts, -start, 0), want[0])
        if cut:
            assert want[3].any()
    assert reversed_seen > 0


def test_start_pixel_and_mask_left_untouched():
    m = np.zeros((40, 50), np.uint8)
    m[10:30, 8:40] = 1
    before = m.copy()
    b = trace_boundary(m, 24.0, 20.0, 9.0)
    assert tuple(b.points[0]) == (8, 20)  # leftmost silhouette pixel on the centre's row
    assert np.array_equal(m, before)
    assert np.all(np.diff(b.phi[1:10]) >= 0) or np.all(np.diff(b.phi[-10:]) >= 0)

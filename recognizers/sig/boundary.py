"""Boundary tracing and polar coordinates of a silhouette (SIG paper, eqs. 2-4).

The closed boundary B (the 8-connected outer border pixels of the silhouette)
starts at the leftmost silhouette pixel on the horizontal line through the
palm centre c and runs in the direction in which the polar angle φ increases
(in image coordinates, y down: left, up, right, down). Pixels are mapped to
``x = (p - c) / r``, ``φ = (atan2(y, x) + π) / 2π`` (a fraction of a turn,
in [0, 1)) and ``ρ = |x|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

__all__ = ["Boundary", "trace_boundary", "circ_diff"]


def circ_diff(a, b):
    """Signed circular difference a ⊖ b on the unit circle, in [-0.5, 0.5)."""
    return (np.asarray(a) - np.asarray(b) + 0.5) % 1.0 - 0.5


@dataclass
class Boundary:
    """A traced boundary with its polar coordinates.

    Attributes
    ----------
    points : (n, 2) int32 pixel (column, row) of each boundary pixel, in traversal order
    phi : (n,) float64 polar angle as a fraction of a turn, [0, 1)
    rho : (n,) float64 distance to c in units of r
    on_border : (n,) bool, True for pixels on the image border (a cut by the frame)
    """

    points: np.ndarray
    phi: np.ndarray
    rho: np.ndarray
    on_border: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


@numba.njit(cache=True)
def _start_and_offsets(pts, sx, sy, cx, cy, r):
    """The contour rotated to start at pixel (sx, sy) (or the nearest contour pixel in the
    city-block metric, first on ties) and its offsets (p - c) / r, (n, 2) float64."""
    n = pts.shape[0]
    start = -1
    for k in range(n):
        if pts[k, 0] == sx and pts[k, 1] == sy:
            start = k
            break
    if start < 0:  # the leftmost pixel is not on the outer border (cannot happen for a filled mask)
        best = -1
        for k in range(n):
            dist = abs(pts[k, 0] - sx) + abs(pts[k, 1] - sy)
            if best < 0 or dist < best:
                best = dist
                start = k
    out = np.empty((n, 2), np.int32)
    xy = np.empty((n, 2), np.float64)
    for k in range(n):
        src = (k + start) % n
        out[k, 0] = pts[src, 0]
        out[k, 1] = pts[src, 1]
        xy[k, 0] = (np.float64(pts[src, 0]) - cx) / r
        xy[k, 1] = (np.float64(pts[src, 1]) - cy) / r
    return out, xy


@numba.njit(cache=True)
def _orient_and_border(pts, xy, phi, w, h):
    """Reverse the traversal after index 0 in place if φ winds backwards along it (the signed
    turn of φ is -1); returns the pixels on the image border."""
    n = phi.shape[0]
    turn = 0.0
    for k in range(n):
        turn += (phi[(k + 1) % n] - phi[k] + 0.5) % 1.0 - 0.5
    if turn < 0:
        lo = 1
        hi = n - 1
        while lo < hi:
            for c in range(2):
                t = pts[lo, c]
                pts[lo, c] = pts[hi, c]
                pts[hi, c] = t
                u = xy[lo, c]
                xy[lo, c] = xy[hi, c]
                xy[hi, c] = u
            v = phi[lo]
            phi[lo] = phi[hi]
            phi[hi] = v
            lo += 1
            hi -= 1
    border = np.empty(n, np.bool_)
    for k in range(n):
        x = pts[k, 0]
        y = pts[k, 1]
        border[k] = x == 0 or x == w - 1 or y == 0 or y == h - 1
    return border


def trace_boundary(
    mask: np.ndarray, cx: float, cy: float, r: float, bbox: tuple[int, int, int, int] | None = None
) -> Boundary:
    """Trace the outer boundary of the silhouette around the palm centre.

    Parameters
    ----------
    mask : (H, W) uint8, 1 on one connected silhouette.
    cx, cy, r : centre pixel and radius of the largest inscribed circle (pixels).
    bbox : (x0, y0, x1, y1), optional
        A box holding the whole silhouette (exclusive ends): only it is scanned.

    Returns
    -------
    Boundary, starting at the leftmost silhouette pixel of row ``round(cy)``,
    with φ increasing along it.
    """
    full = np.asarray(mask)
    h, w = full.shape
    x0, y0, x1, y1 = bbox if bbox is not None else (0, 0, w, h)
    box = full[y0:y1, x0:x1]
    # findContours reads any non-zero uint8 as silhouette, so a uint8 mask needs no 0/1 copy
    m = box if box.dtype == np.uint8 else (box > 0).astype(np.uint8)
    if r <= 0:
        raise ValueError(f"inscribed radius must be positive, got {r}")
    contours, _ = cv2.findContours(
        m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(int(x0), int(y0))
    )
    if not contours:
        raise ValueError("silhouette has no boundary")
    pts = max(contours, key=len).reshape(-1, 2).astype(np.int32)
    row = int(round(cy))
    cols = np.flatnonzero(m[row - y0]) + x0 if y0 <= row < y1 else np.zeros(0, np.int64)
    if cols.size == 0:
        raise ValueError("no silhouette pixel on the row of the palm centre")
    pts, xy = _start_and_offsets(pts, int(cols[0]), row, float(cx), float(cy), float(r))
    phi = ((np.arctan2(xy[:, 1], xy[:, 0]) + np.pi) / (2 * np.pi)) % 1.0
    # direction: the total signed turn of φ along the contour must be +1
    on_border = _orient_and_border(pts, xy, phi, w, h)
    rho = np.hypot(xy[:, 0], xy[:, 1])
    return Boundary(points=pts, phi=phi, rho=rho, on_border=on_border)

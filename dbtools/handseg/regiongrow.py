"""Hand segmentation by region growing on depth (Xu et al. eq. 4) and the wrist cut.

``region_grow`` starts from the seed's 8-neighbourhood (region A) and, ring by
ring, adds each neighbouring pixel x whose depth differs from the *mean depth
of A* by less than ``t_mean`` (eq. 4); A's mean is updated after each ring, as
in the paper ("after traversing all boundary points in N, A and N are both
updated").  Two guards are added and documented: a pixel must also be within
``t_step`` of the neighbour it is reached from (no jumping across a depth edge
inside the mean band), and within ``max_radius_px`` of the seed (a hand plus a
stub of forearm, so the growth does not run along the arm into the body).

``wrist_cut`` removes the forearm with the two priors the paper names: the
*edge* prior (the wrist is where the outline pinches: the narrowest
cross-section between the palm and the forearm) and the *area* prior (a hand
covers roughly 40..260 cm^2; if more remains the cut moves towards the palm).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from dbtools.handseg.median import LazyMedian, cached_median

__all__ = ["region_grow", "wrist_cut", "WristCut"]


@nb.njit(cache=True)
def _grow(img, depth, k, sx, sy, t_mean, t_step, max_r2, out):
    """``depth`` holds the filtered values (negative = not yet computed: ``cached_median``
    of ``img`` with a k x k window fills them as they are read)."""
    h, w = depth.shape
    buf = np.empty(max(k * k, 1), np.float32)
    n_max = h * w
    qx = np.empty(n_max, np.int32)
    qy = np.empty(n_max, np.int32)
    nq = 0
    total = 0.0
    count = 0
    # initial region A: the seed's 8-connected neighbourhood (valid pixels near the seed depth)
    z0 = cached_median(img, depth, sy, sx, k, buf)
    if z0 <= 0:
        return 0
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            x = sx + dx
            y = sy + dy
            if not (0 <= x < w and 0 <= y < h):
                continue
            d = cached_median(img, depth, y, x, k, buf)
            if d > 0 and abs(d - z0) < t_step:
                out[y, x] = 1
                qx[nq] = x
                qy[nq] = y
                nq += 1
                total += d
                count += 1
    start = 0
    while start < nq:
        mean = total / count
        end = nq
        for i in range(start, end):
            px = qx[i]
            py = qy[i]
            dp = depth[py, px]
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    x = px + dx
                    y = py + dy
                    if x < 0 or y < 0 or x >= w or y >= h or out[y, x] != 0:
                        continue
                    if (x - sx) * (x - sx) + (y - sy) * (y - sy) > max_r2:
                        continue
                    d = cached_median(img, depth, y, x, k, buf)
                    if d <= 0:
                        continue
                    if abs(d - mean) < t_mean and abs(d - dp) < t_step:
                        out[y, x] = 1
                        qx[nq] = x
                        qy[nq] = y
                        nq += 1
                        total += d
                        count += 1
        start = end
    return count


def region_grow(
    depth_mm: np.ndarray,
    seed_xy: tuple[int, int],
    t_mean_mm: float = 70.0,
    t_step_mm: float = 20.0,
    max_radius_px: float | None = None,
) -> np.ndarray:
    """Region of pixels connected to the seed under the mean-depth criterion of eq. (4).

    Parameters
    ----------
    depth_mm : (H, W) float32 mm, 0 = no reading; or a ``LazyMedian`` of the depth, whose
        filtered values are computed only at the pixels the growth reads.
    seed_xy : (x, y) seed pixel (must have a reading).
    t_mean_mm : threshold on |d(x) - mean depth of A| (eq. 4).
    t_step_mm : threshold on the depth step to the neighbour x is reached from.
    max_radius_px : growth limit around the seed (None = unlimited).

    Returns
    -------
    (H, W) uint8 0/1 mask (empty if the seed has no reading).
    """
    if isinstance(depth_mm, LazyMedian):
        img, d, k = depth_mm.raw, depth_mm.values, depth_mm.size
    else:
        d = np.ascontiguousarray(depth_mm, dtype=np.float32)
        d = np.where(d > 0, d, np.float32(0))  # every value "computed": nothing is filtered
        img, k = d, 1
    h, w = d.shape
    x, y = int(seed_xy[0]), int(seed_xy[1])
    out = np.zeros((h, w), np.uint8)
    if not (0 <= x < w and 0 <= y < h):
        return out
    r2 = float(max_radius_px) ** 2 if max_radius_px else float(h * h + w * w)
    _grow(img, d, k, x, y, float(t_mean_mm), float(t_step_mm), r2, out)
    return out


@dataclass(frozen=True)
class WristCut:
    """Result of the wrist cut: the hand mask and where it was cut."""

    mask: np.ndarray  # (H, W) uint8 0/1
    palm_xy: tuple[float, float]  # palm centre (max of the distance transform), pixels
    palm_radius_px: float
    arm_dir: tuple[float, float] | None  # unit vector palm -> forearm, None if no forearm seen
    cut_offset_px: float | None  # distance of the cut line from the palm centre along arm_dir


def wrist_cut(
    mask: np.ndarray,
    seed_xy: tuple[float, float],
    px_per_mm: float,
    area_range_mm2: tuple[float, float] = (4000.0, 26000.0),
    search_radius_mm: float = 70.0,
) -> WristCut:
    """Cut the forearm off a grown hand+arm region (edge and area priors).

    Parameters
    ----------
    mask : (H, W) 0/1 region from ``region_grow``.
    seed_xy : the tracked hand centre; the palm centre is searched within
        ``search_radius_mm`` of it.
    px_per_mm : image scale at the hand's depth (f / z).
    area_range_mm2 : the hand-area prior (min, max) in mm^2.

    Returns
    -------
    WristCut (the mask may be unchanged when no forearm is in view).
    """
    m = (np.asarray(mask) > 0).astype(np.uint8)
    h, w = m.shape
    pad = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(pad, cv2.DIST_L2, 3)[1:-1, 1:-1]
    sx, sy = float(seed_xy[0]), float(seed_xy[1])
    rs = search_radius_mm * px_per_mm
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return WristCut(m, (sx, sy), 0.0, None, None)
    near = (xs - sx) ** 2 + (ys - sy) ** 2 <= rs * rs
    if not near.any():
        near = np.ones_like(near)
    k = int(np.argmax(dist[ys[near], xs[near]]))
    cx, cy = float(xs[near][k]), float(ys[near][k])
    r = float(dist[int(cy), int(cx)])
    px_area = 1.0 / (px_per_mm * px_per_mm)
    # forearm: thick pixels (distance > 0.45 r) well away from the palm (> 1.7 r)
    dd = np.hypot(xs - cx, ys - cy)
    thick = (dist[ys, xs] > 0.45 * r) & (dd > 1.7 * r)
    if np.count_nonzero(thick) < max(4, 0.3 * r):
        return WristCut(m, (cx, cy), r, None, None)
    a = np.array([xs[thick].mean() - cx, ys[thick].mean() - cy])
    a /= np.linalg.norm(a) + 1e-12
    s = (xs - cx) * a[0] + (ys - cy) * a[1]
    # edge prior: width profile of the outline across the arm axis; the wrist is the pinch
    lo, hi = 0.9 * r, 2.0 * r
    bins = np.arange(np.floor(lo), np.ceil(hi) + 1.0)
    widths = np.histogram(s, bins=bins)[0].astype(float)
    if len(widths) >= 3:
        widths = np.convolve(widths, np.ones(3) / 3, mode="same")
        cut = float(bins[int(np.argmin(widths))])
    else:
        cut = 1.3 * r
    keep = s < cut
    # area prior: too large -> move the cut towards the palm
    max_px = area_range_mm2[1] / px_area
    while np.count_nonzero(keep) > max_px and cut > 0.8 * r:
        cut -= max(1.0, 0.1 * r)
        keep = s < cut
    out = np.zeros_like(m)
    out[ys[keep], xs[keep]] = 1
    # keep only the component holding the palm centre
    n, lab = cv2.connectedComponents(out, connectivity=8)
    if n > 2:
        out = (lab == lab[int(cy), int(cx)]).astype(np.uint8)
    return WristCut(out, (cx, cy), r, (float(a[0]), float(a[1])), cut)

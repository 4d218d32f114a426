"""Median filter of the depth image with an even (4 x 4) window, as in Xu et al. section III.

OpenCV's ``medianBlur`` accepts odd apertures only; this module implements the
even window directly (numba).  Conventions, fixed and tested:

* the window of output pixel (r, c) covers rows ``r - (k-1)//2 .. r + k//2`` and
  the same columns (for k = 4: offsets -1..+2, MATLAB ``medfilt2``'s anchor);
* the median of the k*k values is the mean of the two middle order statistics
  (the k*k/2-th and (k*k/2+1)-th smallest) when k*k is even;
* missing readings (0) take part as values, so isolated holes are filled and
  thin invalid seams are kept, which is what the paper uses the filter for;
* the image is extended by edge replication.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["median_filter_even", "median_filter", "median_filter_valid", "LazyMedian"]


@nb.njit(cache=True)
def _sort4(a, b, c, d):
    if a > b:
        a, b = b, a
    if c > d:
        c, d = d, c
    if a > c:
        a, c = c, a
    if b > d:
        b, d = d, b
    if b > c:
        b, c = c, b
    return a, b, c, d


@nb.njit(cache=True)
def _median4x4(img, out):
    h, w = img.shape
    cols = np.empty((w + 3, 4), dtype=np.float32)
    for r in range(h):
        r0 = max(r - 1, 0)
        r1 = r
        r2 = min(r + 1, h - 1)
        r3 = min(r + 2, h - 1)
        # sorted 4-row column for every (padded) column: index j <-> image column j-1
        for j in range(w + 3):
            c = min(max(j - 1, 0), w - 1)
            a, b, cc, d = _sort4(img[r0, c], img[r1, c], img[r2, c], img[r3, c])
            cols[j, 0] = a
            cols[j, 1] = b
            cols[j, 2] = cc
            cols[j, 3] = d
        for c in range(w):
            # 4-way merge of columns c..c+3 (image columns c-1..c+2) up to the 9th value
            p0 = 0
            p1 = 0
            p2 = 0
            p3 = 0
            v8 = np.float32(0.0)
            v9 = np.float32(0.0)
            for k in range(9):
                best = np.float32(3.4e38)
                which = 0
                if p0 < 4 and cols[c, p0] < best:
                    best = cols[c, p0]
                    which = 0
                if p1 < 4 and cols[c + 1, p1] < best:
                    best = cols[c + 1, p1]
                    which = 1
                if p2 < 4 and cols[c + 2, p2] < best:
                    best = cols[c + 2, p2]
                    which = 2
                if p3 < 4 and cols[c + 3, p3] < best:
                    best = cols[c + 3, p3]
                    which = 3
                if which == 0:
                    p0 += 1
                elif which == 1:
                    p1 += 1
                elif which == 2:
                    p2 += 1
                else:
                    p3 += 1
                if k == 7:
                    v8 = best
                v9 = best
            out[r, c] = np.float32(0.5) * (v8 + v9)


@nb.njit(cache=True)
def _median_generic(img, k, out):
    h, w = img.shape
    lo = (k - 1) // 2
    n = k * k
    buf = np.empty(n, dtype=np.float32)
    for r in range(h):
        for c in range(w):
            m = 0
            for dr in range(-lo, k - lo):
                rr = min(max(r + dr, 0), h - 1)
                for dc in range(-lo, k - lo):
                    cc = min(max(c + dc, 0), w - 1)
                    buf[m] = img[rr, cc]
                    m += 1
            s = np.sort(buf)
            if n % 2 == 0:
                out[r, c] = np.float32(0.5) * (s[n // 2 - 1] + s[n // 2])
            else:
                out[r, c] = s[n // 2]


def _depth_image(depth: np.ndarray, size: int, valid: bool = False) -> np.ndarray:
    """``depth`` as a contiguous float32 (H, W) image, checked with the window ``size``;
    ``valid``: non-finite values read as missing (0)."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {d.shape}")
    if int(size) < 1:
        raise ValueError(f"median window must be >= 1, got {size}")
    img = np.ascontiguousarray(d, dtype=np.float32)
    return np.where(np.isfinite(img), img, np.float32(0)) if valid else img


def median_filter(depth: np.ndarray, size: int = 4) -> np.ndarray:
    """Median filter with a ``size`` x ``size`` window (any size >= 1, even or odd).

    Parameters
    ----------
    depth : (H, W) array, any numeric dtype (e.g. uint16 mm or float32 mm).
    size : int
        Window side.  4 (the paper's) uses a fast merge kernel; other sizes a
        generic sort.

    Returns
    -------
    (H, W) float32 filtered image, same unit as the input.
    """
    img = _depth_image(depth, size)
    out = np.empty_like(img)
    if img.size == 0:
        return out
    if int(size) == 4:
        _median4x4(img, out)
    else:
        _median_generic(img, int(size), out)
    return out


def median_filter_even(depth: np.ndarray) -> np.ndarray:
    """The paper's 4 x 4 depth median filter; see the module docstring for the conventions."""
    return median_filter(depth, 4)


@nb.njit(cache=True)
def _valid_median_at(img, r, c, k, buf):
    """Median of the valid (> 0) readings of the k x k window of (r, c), 0 when fewer than
    half are valid (window anchor and edge replication as ``median_filter``)."""
    h, w = img.shape
    lo = (k - 1) // 2
    m = 0
    for dr in range(-lo, k - lo):
        rr = min(max(r + dr, 0), h - 1)
        for dc in range(-lo, k - lo):
            cc = min(max(c + dc, 0), w - 1)
            v = img[rr, cc]
            if v > 0:
                j = m  # insertion into the sorted buffer
                while j > 0 and buf[j - 1] > v:
                    buf[j] = buf[j - 1]
                    j -= 1
                buf[j] = v
                m += 1
    if 2 * m < k * k:
        return np.float32(0.0)
    if m % 2 == 0:
        return np.float32(0.5) * (buf[m // 2 - 1] + buf[m // 2])
    return buf[m // 2]


@nb.njit(cache=True)
def _median_valid(img, k, out):
    h, w = img.shape
    buf = np.empty(k * k, dtype=np.float32)
    for r in range(h):
        for c in range(w):
            out[r, c] = _valid_median_at(img, r, c, k, buf)


@nb.njit(cache=True)
def cached_median(img, cache, r, c, k, buf):
    """``cache[r, c]``, computed first (``_valid_median_at``) while it is still negative."""
    v = cache[r, c]
    if v < 0:
        v = _valid_median_at(img, r, c, k, buf)
        cache[r, c] = v
    return v


@nb.njit(cache=True)
def _fill_box(img, cache, y0, y1, x0, x1, k):
    buf = np.empty(k * k, dtype=np.float32)
    for r in range(y0, y1):
        for c in range(x0, x1):
            if cache[r, c] < 0:
                cache[r, c] = _valid_median_at(img, r, c, k, buf)


class LazyMedian:
    """``median_filter_valid`` of an image, computed only where it is read.

    Region growing visits the hand and a ring around it, and the seed search a small window:
    a few thousand of a frame's pixels.  ``values`` holds the filtered value where computed
    and -1 elsewhere; ``box`` fills a window, ``full`` the whole image; ``region_grow``
    (``dbtools.handseg.regiongrow``) fills what it visits.  Every value is the one
    ``median_filter_valid`` gives at that pixel.
    """

    def __init__(self, depth: np.ndarray, size: int = 4) -> None:
        self.raw = _depth_image(depth, size, valid=True)
        self.size = int(size)
        self.values = np.full(self.raw.shape, -1.0, np.float32)

    @property
    def shape(self) -> tuple[int, int]:
        return self.raw.shape

    def box(self, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
        """The filtered window [y0:y1, x0:x1] (a view of ``values``; clipped to the image)."""
        h, w = self.raw.shape
        y0, y1, x0, x1 = max(0, y0), min(h, y1), max(0, x0), min(w, x1)
        if y1 > y0 and x1 > x0:
            _fill_box(self.raw, self.values, y0, y1, x0, x1, self.size)
        return self.values[y0:y1, x0:x1]

    def full(self) -> np.ndarray:
        """The whole filtered image."""
        h, w = self.raw.shape
        return self.box(0, h, 0, w)

    def computed(self) -> np.ndarray:
        """Filtered values where computed, 0 elsewhere (for reading a region's depths)."""
        return np.maximum(self.values, 0)


def median_filter_valid(depth: np.ndarray, size: int = 4) -> np.ndarray:
    """``size`` x ``size`` median over the *valid* (non-zero) readings of each window.

    ``median_filter`` lets missing readings (0) take part as values, so at the rim of a
    hole the mean of the two middle values can be a depth half-way between 0 and the
    surface -- a phantom point nearer than anything in the scene.  Hand-centred crops
    (whose silhouette is "the nearest object") have such rims all along the hand's
    shadow, so they are filtered here instead: a pixel gets the median of the valid
    readings in its window (same anchor and edge replication as ``median_filter``) when
    at least half of the window is valid, else 0.
    """
    img = _depth_image(depth, size, valid=True)
    out = np.empty_like(img)
    if img.size:
        _median_valid(img, int(size), out)
    return out

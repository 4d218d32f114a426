"""Contour Fourier descriptor (Xu et al. eqs. 5-6).

Eq. (5) is the DFT of the contour points k(n) = x_n + j y_n.  Eq. (6) as
printed divides every magnitude by |F_0|; but F_0 is the contour's centroid,
so that quotient changes when the shape moves (and is undefined at the
origin).  The reading used here, which keeps every invariance the text claims:

* translation: F_0 is discarded (the text says so);
* scale: the magnitudes are divided by |F_1|, the first non-zero harmonic
  (the standard normalisation of complex-coordinate Fourier descriptors;
  dividing by |F_0| is the normalisation of the *centroid-distance* signature);
* rotation and start point: only magnitudes are kept (they live in the phase);
* orientation of traversal: the contour is traversed counter-clockwise in the
  (x, y) plane (positive shoelace area), so F_1 is the dominant harmonic;
* "the first few elements": low frequencies of both signs, in the order
  F_-1, F_2, F_-2, F_3, F_-3, ... (F_1 itself is always 1 and is dropped);
* the contour is first resampled to ``n_samples`` points equally spaced along
  its arc length, so the descriptor does not depend on the pixel sampling.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "largest_contour",
    "resample_contour",
    "fourier_descriptor",
    "mask_fourier_descriptor",
    "frequency_order",
]


def largest_contour(mask: np.ndarray) -> np.ndarray:
    """(N, 2) float64 (x, y) points of the longest outer contour of a 0/1 mask.

    Only the mask's bounding box (one pixel of margin) is traced: a hand in a whole frame
    covers a few percent of it."""
    m = np.asarray(mask)
    m = m if m.dtype == np.uint8 else (m > 0).astype(np.uint8)
    bx, by, bw, bh = cv2.boundingRect(m)
    if bw == 0 or bh == 0:
        raise ValueError("empty mask: no contour")
    x0, y0 = max(bx - 1, 0), max(by - 1, 0)
    box = np.ascontiguousarray(m[y0 : by + bh + 1, x0 : bx + bw + 1])
    cnts, _ = cv2.findContours(box, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cnts:
        raise ValueError("empty mask: no contour")
    return max(cnts, key=len).reshape(-1, 2).astype(np.float64) + (x0, y0)


def resample_contour(points: np.ndarray, n_samples: int) -> np.ndarray:
    """Closed polygon (N, 2) -> (n_samples, 2) points equally spaced along its perimeter."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"a contour needs at least 3 (x, y) points, got shape {p.shape}")
    q = np.vstack([p, p[:1]])
    seg = np.hypot(*np.diff(q, axis=0).T)
    s = np.r_[0.0, np.cumsum(seg)]
    if s[-1] <= 0:
        raise ValueError("degenerate contour (zero length)")
    t = np.linspace(0.0, s[-1], int(n_samples), endpoint=False)
    return np.stack([np.interp(t, s, q[:, 0]), np.interp(t, s, q[:, 1])], 1)


def frequency_order(p: int) -> np.ndarray:
    """The DFT indices kept for a p-long descriptor: -1, 2, -2, 3, -3, ... (length p)."""
    ks = [-1]
    k = 2
    while len(ks) < p:
        ks += [k, -k]
        k += 1
    return np.array(ks[:p], dtype=np.int64)


def fourier_descriptor(points: np.ndarray, p: int, n_samples: int = 256) -> np.ndarray:
    """Translation-, scale-, rotation- and start-point-invariant descriptor of a closed contour.

    Parameters
    ----------
    points : (N, 2) contour points (x, y), in order.
    p : number of values kept (p < n_samples / 2).
    n_samples : arc-length resampling before the DFT.

    Returns
    -------
    (p,) float64, |F_k| / |F_1| for k in ``frequency_order(p)``.
    """
    if p <= 0:
        return np.zeros(0)
    if 2 * p + 2 > n_samples:
        raise ValueError(f"descriptor length {p} needs n_samples > {2 * p + 2}")
    q = resample_contour(points, n_samples)
    x, y = q[:, 0], q[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    if area2 < 0:
        q = q[::-1]
    z = q[:, 0] + 1j * q[:, 1]
    F = np.fft.fft(z) / len(z)  # eq. (5)
    f1 = abs(F[1])
    if f1 <= 1e-12:
        raise ValueError("degenerate contour (no first harmonic)")
    return np.abs(F[frequency_order(p)]) / f1  # eq. (6), read as described above


def mask_fourier_descriptor(
    mask: np.ndarray, p: int, n_samples: int = 256, min_points: int = 20
) -> np.ndarray:
    """``fourier_descriptor`` of the longest outer contour of a mask; ValueError if too short."""
    c = largest_contour(mask)
    if len(c) < min_points:
        raise ValueError(f"hand contour too short ({len(c)} points < {min_points})")
    return fourier_descriptor(c, p, n_samples)

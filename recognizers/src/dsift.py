"""Dense SIFT on a grid, computed once per image (the vl_dsift way) instead of per keypoint.

OpenCV's ``SIFT.compute`` with a list of keypoints builds the whole Gaussian pyramid
(the input upsampled by 2, four octaves) and then walks the window of every keypoint
separately.  For a regular grid of upright keypoints of one size, every descriptor is a
weighted sum of the same orientation planes, and the weights separate in x and y:

1. the image is blurred to the scale OpenCV describes an octave-0 keypoint at
   (sigma 1.6 with 0.5 assumed in the input: ``BLUR_SIGMA`` more);
2. gradients by central differences (``dx = I[y, x+1] - I[y, x-1]``,
   ``dy = I[y-1, x] - I[y+1, x]``, zero on the outermost pixels, as OpenCV);
3. each pixel's magnitude is split between the two nearest of 8 orientation planes
   (linear in the angle);
4. a descriptor bin (row bin r, column bin c) of the keypoint at (X, Y) sums the plane
   with the kernel ``k_r(y - Y) * k_c(x - X)``, where ``k_j(t)`` is the triangular
   (bilinear) weight of bin j (bins 3 * size / 2 px wide, centred at
   ``(j - 1.5) * width``) times SIFT's Gaussian window (sigma = 2 bin widths) in
   that coordinate.  Both factors separate, so the whole grid is two matrix products
   per plane: ``A @ plane @ B.T`` with A (4 rows of kernels per grid row) and B
   (per grid column);
5. SIFT's normalisation: unit L2, values clipped at 0.2, unit L2 again, times 512,
   rounded to integers and saturated at 255 (OpenCV's ``saturate_cast<uchar>``; it
   matters after RootSIFT's square root, which would magnify the sub-unit entries
   that OpenCV stores as 0).

Layout and conventions are OpenCV's (row bin, column bin, orientation; angle measured
counter-clockwise with y up), so the descriptors agree with ``cv2.SIFT.compute`` on the
same keypoints (upright, ``size`` px) to a correlation of ~0.999 and are nearest
neighbours of their OpenCV counterparts, with the same entries at 0
(``tests/test_src_dsift.py``).  OpenCV describes a keypoint without an angle
(``angle = -1``) turned by 1 degree; the orientation part of that turn is kept
(``OPENCV_UPRIGHT_DEG``), the spatial part (under 2 % of a bin at the window's rim) is not.
"""

from __future__ import annotations

import cv2
import numba as nb
import numpy as np

__all__ = ["dense_sift", "BLUR_SIGMA", "N_ORI"]

#: extra Gaussian blur of the input: sqrt(1.6^2 - 0.5^2), SIFT's base scale over the assumed
#: camera blur
BLUR_SIGMA = float(np.sqrt(1.6**2 - 0.5**2))
N_ORI = 8
#: OpenCV describes a keypoint without an angle (``angle = -1``) at 360 - (-1) = 361 degrees,
#: i.e. with orientations measured from 1 degree; the spatial part of that turn (under 2 % of a
#: bin at the window's rim) is left out, the orientation part kept so the bins match
OPENCV_UPRIGHT_DEG = 1.0
N_BINS = 4  # spatial bins per side
MAG_CLIP = 0.2  # SIFT_DESCR_MAG_THR
INT_SCALE = 512.0  # SIFT_INT_DESCR_FCTR


@nb.njit(cache=True)
def _orientation_planes(img, out, ori_offset):
    """Gradient magnitude of every pixel split between its two nearest of 8 orientation planes."""
    h, w = img.shape
    two_pi = 2.0 * np.pi
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            dx = img[y, x + 1] - img[y, x - 1]
            dy = img[y - 1, x] - img[y + 1, x]
            m = np.sqrt(dx * dx + dy * dy)
            if m == 0.0:
                continue
            a = np.arctan2(dy, dx) - ori_offset
            if a < 0.0:
                a += two_pi
            ob = a * (N_ORI / two_pi)
            o0 = int(np.floor(ob))
            f = ob - o0
            o0 = o0 % N_ORI
            o1 = (o0 + 1) % N_ORI
            out[o0, y, x] += m * (1.0 - f)
            out[o1, y, x] += m * f


def _kernels(centres: np.ndarray, n: int, bin_px: float) -> np.ndarray:
    """(N_BINS * len(centres), n) float32: row j * len(centres) + a is bin j's weight over
    the n pixel positions for the keypoint at ``centres[a]``."""
    off = np.arange(n, dtype=np.float64)[None, None, :] - centres[None, :, None]
    c = (np.arange(N_BINS) - (N_BINS / 2 - 0.5))[:, None, None] * bin_px
    tri = np.maximum(0.0, 1.0 - np.abs(off - c) / bin_px)
    gauss = np.exp(-((off / bin_px) ** 2) / (2.0 * (N_BINS / 2) ** 2))
    return (tri * gauss).astype(np.float32).reshape(N_BINS * len(centres), n)


def dense_sift(gray: np.ndarray, ys: np.ndarray, xs: np.ndarray, size: float = 16.0) -> np.ndarray:
    """Upright SIFT descriptors (n, 128) float32 at the integer pixels (ys[i], xs[i]).

    Parameters
    ----------
    gray : (H, W) uint8 or float image.
    ys, xs : (n,) integer rows and columns of the keypoints (any subset of a grid, any order).
    size : keypoint diameter in pixels, as ``cv2.KeyPoint.size`` (spatial bin = 1.5 * size).

    Returns
    -------
    (n, 128) float32, OpenCV's layout and scale (see the module docstring).
    """
    g = np.asarray(gray)
    if g.ndim != 2:
        raise ValueError(f"dense_sift needs a 2-D gray image, got shape {g.shape}")
    ys = np.asarray(ys, dtype=np.int64).ravel()
    xs = np.asarray(xs, dtype=np.int64).ravel()
    if len(ys) != len(xs):
        raise ValueError(f"{len(ys)} rows and {len(xs)} columns of keypoints")
    if len(ys) == 0:
        return np.zeros((0, 128), np.float32)
    h, w = g.shape
    img = cv2.GaussianBlur(g.astype(np.float32), (0, 0), BLUR_SIGMA)
    planes = np.zeros((N_ORI, h, w), np.float32)
    _orientation_planes(img, planes, np.deg2rad(OPENCV_UPRIGHT_DEG))
    bin_px = 3.0 * float(size) / 2.0  # SIFT_DESCR_SCL_FCTR * scale, scale = size / 2
    uy, iy = np.unique(ys, return_inverse=True)
    ux, ix = np.unique(xs, return_inverse=True)
    A = _kernels(uy.astype(np.float64), h, bin_px)  # (4 * ny, h)
    B = _kernels(ux.astype(np.float64), w, bin_px)  # (4 * nx, w)
    D = (A @ planes) @ B.T  # (8, 4 * ny, 4 * nx)
    D = D.reshape(N_ORI, N_BINS, len(uy), N_BINS, len(ux))[:, :, iy, :, ix]  # (n, 8, 4, 4)
    D = np.ascontiguousarray(D.transpose(0, 2, 3, 1)).reshape(len(ys), 128)
    n = np.linalg.norm(D, axis=1, keepdims=True)
    D = np.minimum(D, MAG_CLIP * n)
    n = np.linalg.norm(D, axis=1, keepdims=True)
    D = np.rint(D * (INT_SCALE / np.maximum(n, 1e-7)))
    return np.minimum(D, 255.0).astype(np.float32)

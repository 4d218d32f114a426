"""Bag of features over SIFT descriptors of the masked color hand (Xu et al. section IV).

The paper detects SIFT keypoints on the color hand image (background removed by
the depth mask) and quantises their 128-d descriptors with a k-means codebook of
q codevectors; the posture's descriptor s is the normalised frequency histogram.

What this module adds, each a named parameter of ``SiftParams`` / ``Codebook``
(docs/recognizers.md has the measurements behind the defaults):

* ``size``: the hand's bounding box is resized so its longer side has this many
  pixels before SIFT (the ASL crops are 60-170 px; SIFT's smallest octave needs
  more than that for a stable keypoint set);
* ``mode``: ``"detect"`` = SIFT's own difference-of-Gaussian keypoints (the paper's
  wording), ``"dense"`` = descriptors on a regular grid (``step`` px, support
  ``scale`` px) at the grid points inside the hand mask.  A hand at 100 px has
  few, unstable DoG extrema, and which ones fire changes between near-identical
  frames; the grid gives every crop the same sampling of its surface.  ``"dense"``
  computes the grid at once (``recognizers.src.dsift``: gradients once, orientation
  planes, separable binning; ~10x faster); ``"dense-opencv"`` gives the same
  keypoints to ``cv2.SIFT.compute`` one by one (the reference it is tested against);
* ``mask_color``: pixels outside the depth mask are set to black before SIFT,
  so that background texture does not vote (the paper maps the depth silhouette
  onto the color image for exactly that);
* ``root``: RootSIFT (L1-normalise, square root), which makes Euclidean k-means
  and nearest-codevector quantisation behave like the Hellinger kernel;
* ``Codebook.norm``: how the histogram is normalised -- ``"l1"`` (frequencies, the
  paper's "normalized frequency histogram"), ``"l2"``, or ``"power"`` (square root
  of the frequencies, then L2: bursty words such as the uniform black background
  count less).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from recognizers.src.dsift import dense_sift

__all__ = ["SiftParams", "sift_descriptors", "Codebook"]

_SIFT = None
#: how descriptors are taken (module docstring)
SIFT_MODES = ("dense", "dense-opencv", "detect")


def _sift():
    global _SIFT
    if _SIFT is None:
        _SIFT = cv2.SIFT_create()
    return _SIFT


@dataclass(frozen=True)
class SiftParams:
    """How SIFT descriptors are taken from the color hand (module docstring)."""

    mode: str = "dense"
    size: int = 128
    step: int = 6
    scale: float = 16.0
    margin: int = 6
    mask_color: bool = True
    root: bool = True

    def __post_init__(self) -> None:
        if self.mode not in SIFT_MODES:
            raise ValueError(f"sift mode must be one of {', '.join(SIFT_MODES)}, got {self.mode!r}")
        if self.size < 16:
            raise ValueError(f"sift size must be >= 16 px, got {self.size}")
        if self.step < 1 or self.scale <= 0:
            raise ValueError(
                f"dense step and scale must be positive, got {self.step}, {self.scale}"
            )

    def params(self) -> dict:
        return asdict(self)


def _hand_box(color: np.ndarray, m: np.ndarray, p: SiftParams) -> tuple[np.ndarray, np.ndarray]:
    """Gray hand box (longer side ``p.size``) and its mask; only the box is converted to gray."""
    bx, by, bw, bh = cv2.boundingRect(m)
    if bw == 0 or bh == 0:
        raise ValueError("empty hand mask on the color image")
    x0, x1 = max(0, bx - p.margin), min(m.shape[1], bx + bw + p.margin)
    y0, y1 = max(0, by - p.margin), min(m.shape[0], by + bh + p.margin)
    c = color[y0:y1, x0:x1]
    g = c if c.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(c), cv2.COLOR_BGR2GRAY)
    mm = m[y0:y1, x0:x1]
    s = float(p.size) / max(g.shape)
    size = (max(1, int(round(g.shape[1] * s))), max(1, int(round(g.shape[0] * s))))
    g = cv2.resize(g, size, interpolation=cv2.INTER_LINEAR if s >= 1 else cv2.INTER_AREA)
    mm = cv2.resize(mm, size, interpolation=cv2.INTER_NEAREST)
    if p.mask_color:
        g = np.where(mm > 0, g, 0).astype(np.uint8)
    return g, mm


def sift_descriptors(
    color: np.ndarray, mask: np.ndarray, params: SiftParams | None = None
) -> np.ndarray:
    """SIFT descriptors (n, 128) float32 of the masked hand in a color image.

    Parameters
    ----------
    color : (H, W, 3) uint8 BGR (or (H, W) gray).
    mask : (H, W) 0/1 hand mask on the color image.
    params : SiftParams (default: dense RootSIFT on a 128 px hand box).
    """
    p = params or SiftParams()
    c = np.asarray(color)
    m = (np.asarray(mask) > 0).astype(np.uint8)
    if c.shape[:2] != m.shape:
        raise ValueError(
            f"color {c.shape[1]}x{c.shape[0]} and mask {m.shape[1]}x{m.shape[0]} differ"
        )
    g, mm = _hand_box(c, m, p)
    if p.mode == "detect":
        _, des = _sift().detectAndCompute(g, cv2.dilate(mm, np.ones((5, 5), np.uint8)) * 255)
    else:
        ys, xs = np.mgrid[p.step // 2 : g.shape[0] : p.step, p.step // 2 : g.shape[1] : p.step]
        inside = mm[ys, xs] > 0
        if p.mode == "dense":
            des = dense_sift(g, ys[inside], xs[inside], p.scale) if inside.any() else None
        else:
            kps = [
                cv2.KeyPoint(float(x), float(y), float(p.scale))
                for x, y in zip(xs[inside], ys[inside], strict=True)
            ]
            des = _sift().compute(g, kps)[1] if kps else None
    if des is None:
        return np.zeros((0, 128), np.float32)
    des = des.astype(np.float32)
    # a grid point on a flat patch (no gradient at all) has nothing to describe
    des = des[des.sum(1) > 1e-3]
    if p.root:
        des = np.sqrt(des / np.maximum(des.sum(1, keepdims=True), 1e-12))
    return des


class Codebook:
    """k-means codebook of SIFT descriptors and the BoF histogram.

    Parameters
    ----------
    size : q, the number of codevectors (bins).
    max_train : at most this many descriptors (a random subset) feed k-means.
    seed : random seed of the subset and of k-means.
    norm : histogram normalisation, "l1", "l2" or "power" (module docstring).
    """

    def __init__(self, size: int, max_train: int = 40000, seed: int = 0, norm: str = "l1") -> None:
        if size < 1:
            raise ValueError(f"codebook size must be >= 1, got {size}")
        if norm not in ("l1", "l2", "power"):
            raise ValueError(f"histogram norm must be l1, l2 or power, got {norm!r}")
        self.size = int(size)
        self.max_train = int(max_train)
        self.seed = int(seed)
        self.norm = norm
        self.centres: np.ndarray | None = None

    def fit(self, descriptors: list[np.ndarray] | np.ndarray) -> "Codebook":
        """Cluster the training descriptors ((n, 128) or a list of per-image arrays)."""
        from sklearn.cluster import KMeans

        X = np.vstack(descriptors) if isinstance(descriptors, list) else np.asarray(descriptors)
        if len(X) < self.size:
            raise ValueError(f"{len(X)} descriptors cannot make a codebook of {self.size}")
        rng = np.random.default_rng(self.seed)
        if len(X) > self.max_train:
            X = X[rng.choice(len(X), self.max_train, replace=False)]
        km = KMeans(self.size, n_init=1, random_state=self.seed, max_iter=100).fit(X)
        self.centres = km.cluster_centers_.astype(np.float32)
        self._c2 = (self.centres.astype(np.float64) ** 2).sum(1)
        return self

    def words(self, descriptors: np.ndarray) -> np.ndarray:
        """Index of the nearest codevector of every descriptor (n,)."""
        if self.centres is None:
            raise RuntimeError("codebook not fitted")
        d = np.asarray(descriptors, dtype=np.float32)
        dist = self._c2[None, :] - 2.0 * (d @ self.centres.T).astype(np.float64)
        return np.argmin(dist, axis=1)

    def histogram(self, descriptors: np.ndarray) -> np.ndarray:
        """(q,) normalised frequency histogram of one image's descriptors (``norm``)."""
        if len(descriptors) == 0:
            raise ValueError("no SIFT descriptors")
        h = np.bincount(self.words(descriptors), minlength=self.size).astype(np.float64)
        if self.norm == "l1":
            return h / h.sum()
        if self.norm == "power":
            h = np.sqrt(h)
        return h / np.linalg.norm(h)

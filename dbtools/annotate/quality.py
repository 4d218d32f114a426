"""Silhouette checks of a fit: does the model stay inside the hand that the camera sees?

The depth-agreement scores of ``fit`` cannot see a model part lying over
pixels without a reading or over the forearm (its depth agrees).  A flipped
or rotated fit (the model's fingers over the forearm, the thumb on the wrong
side of the palm) keeps a good residual and coverage there.  These checks use
the observed silhouette instead:

- ``SilhouetteMap``: the segmentation mask, closed over sampling gaps, with
  the distance (pixels) of every pixel to it (0 inside) and, for every pixel
  without a reading, how deep it lies inside its no-reading area (``holes``);
- ``outside_evidence``: what the camera says about projected model points
  clearly outside the silhouette: free space where the reading lies behind the
  model, or where the model lies deeper inside a no-reading area than the
  sensor loses of a surface it sees (``FitParams.hole_px``); unknown where the
  reading is missing next to readings (a lost fingertip, a stereo hole, the
  edge of the occlusion shadow) or lies in front of the model (an occluder);
- ``outside_fraction``: the share of the visible model surface that is not
  confirmed on the hand (``outside``);
- ``tip_distances_mm``: how far (mm at the tip's depth) each fingertip of the
  model lies over free space from what may be the hand;
- ``SilhouetteMap.border_points``: where the silhouette leaves the image.  The
  arm enters the picture across the image border, the hand's end is free: a
  fit whose hand points towards those exits (``exit_ahead``) sits on the
  forearm, facing the wrong way.

A missing reading is no measurement, not evidence that nothing is there.  A
stereo camera loses parts of the hand narrower than its matching window
(fingertips first, more of them the farther the hand: an OAK's 7-pixel window
at 640-pixel matching is 3.5 pixels of the demo's 320-pixel depth image), the
occlusion shadow beside the hand and low-texture blobs; a structured-light one
(the SR305) loses a pixel along the outline, and reads 0 where its pattern
does not come back, beyond its range most of all.  A model point over a
missing reading that touches a reading (``FitParams.hole_px``, 1.5 px: the 8
neighbours) is unknown: it may hold the hand as well as the background.  Deeper
inside a no-reading area it counts as free space, as a reading behind the model
does: there the depth cannot tell a lost part's interior from the occlusion
shadow it merges with, nor the SR305's background beyond range (also between
spread fingers, whose gaps are only a few pixels wide) from a hole, and a
wider bound lets fits shifted by 2 cm or turned pass.  A fingertip is measured
from what may be the hand: the silhouette and the unknown pixels that touch it
(``SilhouetteMap.reach_px``), so that a model tip a pixel beside a lost
fingertip does not count as the whole lost length outside.

``outside`` is ``1 - on / max(on + free, MIN_SILHOUETTE_EVIDENCE * N)`` over
the N visible model samples (``on``: within ``free_tol_mm`` of the silhouette
or over a reading at their depth; off the image counts as free): unknown
samples count neither way, down to a floor on the evidence below which the
shortfall counts as outside, so that a fit lying mostly over unknown pixels
cannot pass on the few samples it has (the same rule as ``fit.coverage``).  A
fit whose model surface lies in free space (``outside`` > ``max_outside``) or
whose fingertips lie far over free space is flagged ``implausible``
(``fit.FLAG_IMPLAUSIBLE``).
"""

from __future__ import annotations

import cv2
import numpy as np

from dbtools.camera import Intrinsics
from dbtools.handmodel import TIP_POINTS

_K3 = np.ones((3, 3), np.uint8)

#: the least share of the visible model surface that the silhouette must say something about
#: (over the hand, or over free space, ``outside_evidence``) for ``outside`` to be the share of
#: that part alone; below it the shortfall counts as outside.  What a sensor loses of a right
#: fit are the thin parts, fingertips first: the distal phalanges are about a sixth of the
#: visible surface of an open hand, the outline's dropout a few per cent more; a fit with more
#: than a quarter of its surface over unknown pixels is not confirmed by the few it has
MIN_SILHOUETTE_EVIDENCE = 0.75


class SilhouetteMap:
    """Distance to the observed silhouette, computed on a grid of ``step`` pixels.

    Parameters
    ----------
    mask_small : (h, w) uint8/bool, the silhouette sampled every ``step`` pixels
        (``mask_full[::step, ::step]``); closed with a 3 x 3 kernel there.
    step : the sampling step, >= 1.
    shape : (H, W) of the full-resolution image.
    """

    def __init__(self, mask_small: np.ndarray, step: int, shape: tuple[int, int]) -> None:
        self.step = max(1, int(step))
        self.shape = (int(shape[0]), int(shape[1]))
        m = (np.asarray(mask_small) > 0).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _K3)
        self.mask_small = m
        #: cache of ``border_points`` for the frame (set by the first caller)
        self.border: np.ndarray | None = None
        #: cache of ``holes``: (H, W) float32 px from every pixel without a reading to the
        #: nearest reading (0 where there is one)
        self.hole_px: np.ndarray | None = None
        #: cache of ``reach_px`` by its hole depth
        self._reach: dict[float, np.ndarray] = {}
        # full-resolution pixels from the silhouette (0 inside)
        self.dist_px = cv2.distanceTransform(1 - m, cv2.DIST_L2, 3) * np.float32(self.step)

    def border_points(self, depth_mm: np.ndarray, intr: Intrinsics, margin: int = 1) -> np.ndarray:
        """3-D points (N, 3) mm of the silhouette's pixels on the image border (``margin`` grid cells)."""
        m = self.mask_small
        edge = np.zeros(m.shape, bool)
        k = max(1, int(margin))
        edge[:k], edge[-k:], edge[:, :k], edge[:, -k:] = True, True, True, True
        vs, us = np.nonzero((m > 0) & edge)
        vs, us = vs * self.step, us * self.step
        z = np.asarray(depth_mm, dtype=np.float64)[vs, us]
        ok = z > 0
        vs, us, z = vs[ok], us[ok], z[ok]
        return intr.backproject(us, vs, z)

    def holes(self, depth_mm: np.ndarray) -> np.ndarray:
        """(H, W) float32: distance (full-resolution px) of every pixel without a reading
        (``depth_mm <= 0``) to the nearest pixel with one; 0 where there is a reading.
        Computed once per frame (cached: the map belongs to one frame)."""
        if self.hole_px is None:
            d = np.asarray(depth_mm)
            if d.shape != self.shape:
                raise ValueError(f"depth is {d.shape} but the silhouette is {self.shape}")
            none = (d <= 0).astype(np.uint8)
            if none.all():  # no reading anywhere: every pixel is infinitely deep in the hole
                self.hole_px = np.full(self.shape, np.inf, np.float32)
            else:
                # exact distances between pixel centres: 1 beside, sqrt(2) diagonal, 2 ...
                self.hole_px = cv2.distanceTransform(none, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        return self.hole_px

    @classmethod
    def from_full(cls, mask: np.ndarray, step: int = 2) -> "SilhouetteMap":
        """From a full-resolution mask (H, W); sampled every ``step`` pixels after a max-pool."""
        m = (np.asarray(mask) > 0).astype(np.uint8)
        k = max(1, int(step))
        if k > 1:
            m = cv2.dilate(m, np.ones((k, k), np.uint8))[::k, ::k]
        return cls(m, k, np.shape(mask))

    def reach_px(self, depth_mm: np.ndarray, hole_px: float) -> np.ndarray:
        """(h, w) on the ``step`` grid: distance (full-resolution px) of every pixel to what may be
        the hand: the silhouette and the pixels without a reading within ``hole_px`` of a
        reading that touch it (a part the sensor lost, a hole, the stereo shadow beside the
        hand).  Cached per ``hole_px``."""
        key = round(float(hole_px), 3)
        if key not in self._reach:
            k = self.step
            m = self.mask_small > 0
            d = np.asarray(depth_mm)
            shallow = (d[::k, ::k] <= 0) & (self.holes(d)[::k, ::k] <= key)
            region = m | shallow[: m.shape[0], : m.shape[1]]
            _n, lab = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
            touching = np.unique(lab[m])
            region = np.isin(lab, touching[touching > 0])
            dist = cv2.distanceTransform((~region).astype(np.uint8), cv2.DIST_L2, 3)
            self._reach[key] = dist * np.float32(k)
        return self._reach[key]

    def distance_px(self, uv: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
        """Distance (N,) in full-resolution pixels of points ``uv`` (N, 2) to the silhouette (or
        the region of ``dist``, a map on the ``step`` grid such as ``reach_px``'s).

        Points outside the image are infinitely far.
        """
        dist = self.dist_px if dist is None else dist
        uv = np.asarray(uv, dtype=np.float64)
        h, w = self.shape
        out = np.full(len(uv), np.inf, np.float32)
        ok = (
            np.isfinite(uv).all(1)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < w)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < h)
        )
        if ok.any():
            i = np.minimum((uv[ok, 1] / self.step).astype(int), dist.shape[0] - 1)
            j = np.minimum((uv[ok, 0] / self.step).astype(int), dist.shape[1] - 1)
            out[ok] = dist[i, j]
        return out


def outside_evidence(
    dist_px: np.ndarray,
    z_mm: np.ndarray,
    obs_mm: np.ndarray,
    hole_px: np.ndarray,
    intr: Intrinsics,
    tol_mm: float,
    agree_mm: float,
    hole_px_max: float,
) -> np.ndarray:
    """What the silhouette and the depth say about model points (N,): +1 on the hand, -1 in free
    space, 0 unknown.

    Parameters
    ----------
    dist_px : (N,) pixel distance of each projected model point to the silhouette.
    z_mm : (N,) the model points' depth, mm.
    obs_mm : (N,) the observed depth at their pixels, mm (0 = no reading).
    hole_px : (N,) how deep each pixel lies in its no-reading area (``SilhouetteMap.holes``),
        px: 0 where there is a reading.
    tol_mm : a point within this (mm at its depth) of the silhouette is on the hand.
    agree_mm : tolerance of the depth agreement, mm.
    hole_px_max : a missing reading within this many pixels of a reading is unknown; deeper in a
        no-reading area it is free space.

    Returns
    -------
    (N,) int8: +1 within ``tol_mm`` of the silhouette, or outside it where the reading lies
    within ``agree_mm`` of the point (a finger that the segmentation missed); -1 more than
    ``tol_mm`` outside where the reading lies more than ``agree_mm`` behind the point (the
    camera sees the background through it) or where there is no reading deeper than
    ``hole_px_max`` inside a no-reading area (nothing within the sensor's range); 0 outside
    where the reading is missing within ``hole_px_max`` of a reading (a lost fingertip, a hole, a
    shadow: it may hold the hand as well as the background) or lies more than ``agree_mm``
    in front of the point (an occluder: the model may be behind it).
    """
    d = np.asarray(dist_px, dtype=np.float64)
    z = np.asarray(z_mm, dtype=np.float64)
    obs = np.asarray(obs_mm, dtype=np.float64)
    hole = np.asarray(hole_px, dtype=np.float64)
    if not (d.shape == z.shape == obs.shape == hole.shape) or d.ndim != 1:
        raise ValueError(
            f"dist_px, z_mm, obs_mm and hole_px must be (N,) alike, got "
            f"{d.shape}, {z.shape}, {obs.shape} and {hole.shape}"
        )
    px_mm = z / intr.fx  # mm per pixel at the point's depth
    far = d * px_mm > tol_mm
    read = obs > 0
    diff = obs - z
    out = np.ones(z.shape, np.int8)
    out[far] = 0
    out[far & read & (np.abs(diff) <= agree_mm)] = 1
    behind = read & (diff > agree_mm)
    deep = ~read & (hole > hole_px_max)
    out[far & (behind | deep)] = -1
    return out


def outside_fraction(
    on_hand: np.ndarray, free: np.ndarray, min_evidence: float = MIN_SILHOUETTE_EVIDENCE
) -> float:
    """The share of model samples (N,) not confirmed on the hand: ``1 - on_hand / max(on_hand +
    free, min_evidence * N)`` in 0..1 (1 for no samples).

    Parameters
    ----------
    on_hand, free : (N,) bool, the samples that ``outside_evidence`` puts on the hand and in free
        space (off the image counts as free); neither: unknown.
    min_evidence : the denominator is at least this share of N.
    """
    g, b = np.asarray(on_hand, bool), np.asarray(free, bool)
    if g.shape != b.shape or g.ndim != 1:
        raise ValueError(f"on_hand and free must be (N,) alike, got {g.shape} and {b.shape}")
    if np.any(g & b):
        raise ValueError("a sample cannot be both on the hand and in free space")
    den = max(float(g.sum() + b.sum()), float(min_evidence) * len(g))
    return 1.0 - float(g.sum()) / den if den > 0 else 1.0


def tip_distances_mm(
    joints_cam: np.ndarray,
    sil: SilhouetteMap,
    intr: Intrinsics,
    depth_mm: np.ndarray,
    agree_mm: float,
    hole_px_max: float = 0.0,
) -> np.ndarray:
    """Distance (5,) in mm (at the tip's depth) of each model fingertip that lies over free space
    (a reading more than ``agree_mm`` behind the tip, or no reading deeper than
    ``hole_px_max`` inside a no-reading area) from what may be the hand: the silhouette, or a missing reading
    within ``hole_px_max`` of a reading (a fingertip that the sensor lost: the model's tip a pixel
    beside it must not count as the whole lost length outside).  0 over the silhouette, over
    such a missing reading, or where the depth has something at or in front of the tip (a
    fingertip that the segmentation missed, an occluder); inf off the image or behind the
    camera.  ``hole_px_max`` 0 counts every missing reading as free space and measures from the
    silhouette alone.

    Parameters
    ----------
    joints_cam : (20, 3) the model's points in the camera frame, mm.
    depth_mm : (H, W) the observed depth, mm, 0 = no reading.
    """
    tips = np.asarray(joints_cam, dtype=np.float64)[list(TIP_POINTS)]
    out = np.full(len(tips), np.inf)
    front = tips[:, 2] > 1.0
    if front.any():
        uv = intr.project(tips[front])
        z = tips[front, 2]
        reach = sil.reach_px(depth_mm, hole_px_max) if hole_px_max > 0 else None
        d = sil.distance_px(uv, reach).astype(np.float64)
        fin = np.isfinite(d)
        obs = np.zeros(len(uv))
        hole = np.zeros(len(uv))
        ij = np.round(uv[fin]).astype(int)
        h, w = depth_mm.shape
        vi, ui = np.clip(ij[:, 1], 0, h - 1), np.clip(ij[:, 0], 0, w - 1)
        obs[fin] = depth_mm[vi, ui]
        hole[fin] = sil.holes(depth_mm)[vi, ui]
        px_mm = z / intr.fx
        free = (obs - z > agree_mm) | ((obs <= 0) & (hole > hole_px_max))
        d[fin & ~free] = 0.0
        out[front] = d * px_mm
    return out

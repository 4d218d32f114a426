"""Openness signals of the hand, one per stream, on a common 0 (fist) .. 1 (open hand) scale.

Glove side: how far the fingertips reach from the wrist in the palm plane
(forward kinematics of the glove's model angles), placed on the line from the
reference fist (0) to the reference open hand (1) of ``dbtools.refposes``: an
absolute scale, and nearly linear in what the camera sees (the mean finger
flexion is not: the silhouette barely changes in the first third of an
opening, while the fingers are still curled inside the fist's outline).

Camera side, from depth alone: the nearest silhouette (``dbtools.silhouette``)
and its convex-hull deficit ``1 - area / hull_area`` (a fist is almost
convex, spread fingers leave large gaps between them), plus its area beyond
the palm's inscribed circle, for diagnostics.  The camera scale depends on
the camera and the hand, so it is normalised by the levels of the gesture
that was found (``normalise``).

A second camera channel times the same transitions again: the area of the
silhouette's convex hull, times the hand's depth squared (proportional to the
hull's area in the hand's plane, so a hand that moves nearer does not open).
The hull is set by the silhouette's extreme points only (fingertips, knuckles,
forearm), while the deficit divides two areas and so carries every edge
pixel's depth noise and dropout; the two respond differently to sensor noise
and to small movements off the fist-open path, so their timing errors are
partly independent (``camera_channels``).

The hull-area channel is timed against its glove-side twin, ``glove_hull_openness``: the
convex hull of the hand model projected on the palm plane.  A hand that leaves the fist-open
path (fingers spread or closed together, the thumb in or out, tremor) changes the camera's
hull and the twin alike; the fingertip extension does not see it, and the fit takes what only
one of the two signals sees for a time shift.
"""

from __future__ import annotations

from typing import Callable, Iterable, Sequence

import cv2
import numpy as np

from dbtools.fk import forward_kinematics
from dbtools.handmodel import (
    DEFAULT_MODEL,
    FOREARM_RADII,
    N_ANGLES,
    N_POSE,
    N_WRIST,
    TIP_POINTS,
)
from dbtools.refposes import reference_angles
from dbtools.silhouette import (
    SegmentationError,
    depth_to_metres,
    inscribed_circle,
    nearest_silhouette,
)

__all__ = [
    "glove_openness",
    "glove_hull_openness",
    "camera_features",
    "camera_channels",
    "camera_openness",
    "normalise",
]


def _extension(angles: np.ndarray) -> np.ndarray:
    """Mean distance (mm) of the five fingertips from the wrist in the palm plane (hand-frame x, y)."""
    poses = np.zeros(angles.shape[:-1] + (N_POSE,))
    poses[..., N_WRIST:] = angles
    tips = forward_kinematics(poses)[..., list(TIP_POINTS), :2]
    return np.linalg.norm(tips, axis=-1).mean(axis=-1)


_FIST_EXT = float(_extension(reference_angles("fist")[None])[0])
_OPEN_EXT = float(_extension(reference_angles("open")[None])[0])


def _glove_angles(angles: np.ndarray) -> np.ndarray:
    """``angles`` as a float (N, 21) array; ValueError naming the shape otherwise."""
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_ANGLES:
        raise ValueError(f"glove angles must have shape (N, {N_ANGLES}), got {a.shape}")
    return a


def glove_openness(angles: np.ndarray) -> np.ndarray:
    """Openness of glove model angles: fingertip extension in the palm plane.

    The mean distance of the fingertips from the wrist, projected on the palm
    plane (forward kinematics of the hand model), is what a camera facing the
    palm sees of the hand opening; it is placed on the line from the reference
    fist (0) to the reference open hand (1).

    Parameters
    ----------
    angles : (N, 21) joint angles, radians (model order ``ANGLE_DOF``).

    Returns
    -------
    (N,) float: 0 at the reference fist, 1 at the reference open hand (not clipped).
    """
    a = _glove_angles(angles)
    return (_extension(a) - _FIST_EXT) / (_OPEN_EXT - _FIST_EXT)


def _hull_area(angles: np.ndarray) -> np.ndarray:
    """Convex-hull area (mm^2) of the hand model projected on the palm plane (hand-frame x, y).

    The hull of what a camera facing the palm sees of the hand: a disc of the capsule radius
    around every joint and fingertip of the forward kinematics, the palm's outline, and the
    wrist as wide as the forearm (the forearm below it adds about the same to every pose).
    """
    m = DEFAULT_MODEL
    n = len(angles)
    poses = np.zeros(angles.shape[:-1] + (N_POSE,))
    poses[..., N_WRIST:] = angles
    pts = forward_kinematics(poses, m)[..., :2].reshape(n, 5, 4, 2)
    # radius at each of a digit's 4 points: the base radius of its segments, the tip radius last
    r = np.concatenate([m.radii[:, :, 0], m.radii[:, 2:, 1]], axis=1)  # (5, 4)
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    circ = np.stack([np.cos(ang), np.sin(ang)], 1)  # (16, 2)
    discs = (pts[:, :, :, None, :] + r[None, :, :, None, None] * circ).reshape(n, -1, 2)
    fr = FOREARM_RADII[0]
    fixed = np.vstack([m.palm_points[:, :2], [[fr, 0.0], [-fr, 0.0]]]).astype(np.float32)
    out = np.empty(n)
    for i, d in enumerate(discs.astype(np.float32)):
        out[i] = cv2.contourArea(cv2.convexHull(np.vstack([d, fixed])))
    return out


_FIST_HULL, _OPEN_HULL = (
    float(v) for v in _hull_area(np.stack([reference_angles("fist"), reference_angles("open")]))
)


def glove_hull_openness(angles: np.ndarray) -> np.ndarray:
    """Openness of glove model angles measured as the camera's hull-area channel measures it.

    The convex-hull area of the hand model seen from the palm (``_hull_area``), placed on the
    line from the reference fist (0) to the reference open hand (1).  It is the glove-side twin
    of ``camera_channels``' hull area x depth^2: a pose off the fist-open path (fingers spread
    or closed together, the thumb in or out) changes both alike, where the fingertip extension
    of ``glove_openness`` does not see it, and a change the two signals see differently cannot
    be told from a time shift (the gesture's rise and fall then disagree about the map).

    Parameters
    ----------
    angles : (N, 21) joint angles, radians (model order ``ANGLE_DOF``).

    Returns
    -------
    (N,) float: 0 at the reference fist, 1 at the reference open hand (not clipped).
    """
    a = _glove_angles(angles)
    return (_hull_area(a) - _FIST_HULL) / (_OPEN_HULL - _FIST_HULL)


def _silhouette_hull(depth: np.ndarray, tau_m: float):
    """(mask, outer contour, hull area px) of the nearest silhouette, or None (no hand in view)."""
    try:
        mask = nearest_silhouette(depth, tau_m)
    except SegmentationError:
        return None
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)
    return mask, c, float(cv2.contourArea(cv2.convexHull(c)))


def _deficit(c: np.ndarray, hull: float) -> float:
    return 1.0 - min(cv2.contourArea(c) / hull, 1.0) if hull > 0 else float("nan")


def camera_features(depth: np.ndarray, tau_m: float = 0.25) -> tuple[float, float, float]:
    """(hull deficit, area beyond the palm circle / r^2, area in px) of one depth frame.

    ``depth`` (H, W) uint16 mm or float metres, 0 = no reading.  NaNs when no
    silhouette can be cut (no hand in view).
    """
    sil = _silhouette_hull(depth, tau_m)
    if sil is None:
        return float("nan"), float("nan"), float("nan")
    mask, c, hull = sil
    area = float(np.count_nonzero(mask))
    deficit = _deficit(c, hull)
    cx, cy, r = inscribed_circle(mask)
    yy, xx = np.nonzero(mask)
    beyond = float(np.count_nonzero(np.hypot(xx - cx, yy - cy) > 1.6 * r)) / max(r * r, 1.0)
    return deficit, beyond, area


def camera_channels(depth: np.ndarray, tau_m: float = 0.25) -> tuple[float, float]:
    """(hull deficit, hull area x depth^2) of one depth frame: the two camera timing channels.

    The second is the convex hull's area in pixels times the square of the silhouette's
    median depth (m): proportional to the hull's metric area (the focal length squared is a
    constant of the camera).  NaNs when no silhouette can be cut.
    """
    sil = _silhouette_hull(depth, tau_m)
    if sil is None:
        return float("nan"), float("nan")
    mask, c, hull = sil
    z = depth_to_metres(depth)[mask > 0]
    z = z[z > 0]
    zm = float(np.median(z)) if len(z) else float("nan")
    return _deficit(c, hull), hull * zm * zm


def camera_openness(
    depths: Iterable[np.ndarray] | Sequence[np.ndarray] | Callable[[int], np.ndarray],
    indices: Sequence[int] | None = None,
    tau_m: float = 0.25,
) -> np.ndarray:
    """Raw camera openness (convex-hull deficit, about 0.1 fist .. 0.5 open) of depth frames.

    Parameters
    ----------
    depths : iterable of (H, W) depth frames, or a callable ``depth(i)`` used with ``indices``.
    indices : frame indices to evaluate when ``depths`` is a callable.

    Returns
    -------
    (N,) float, NaN where no silhouette was found.
    """
    if callable(depths):
        if indices is None:
            raise ValueError("camera_openness: a depth callable needs the frame indices")
        frames: Iterable[np.ndarray] = (depths(int(i)) for i in indices)
    else:
        frames = depths
    return np.array([camera_features(d, tau_m)[0] for d in frames], dtype=np.float64)


def normalise(signal: np.ndarray, low: float, high: float) -> np.ndarray:
    """Map ``low`` -> 0 and ``high`` -> 1 (linear, not clipped; NaNs kept)."""
    if not np.isfinite(low) or not np.isfinite(high) or high == low:
        raise ValueError(f"cannot normalise between {low} and {high}")
    return (np.asarray(signal, dtype=np.float64) - low) / (high - low)

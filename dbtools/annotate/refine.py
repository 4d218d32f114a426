"""Bounded refinement of a few joint angles (and the wrist) around the glove's values.

The glove is the prior, not the truth: after the rigid ICP, ``refine_angles``
lets a small set of named angles move within ``+-bound`` of their glove values
(and the wrist pose a little), minimising with ``scipy.optimize.least_squares``
(trust-region reflective, box bounds, soft-L1 loss):

- data term: the analytic distance (mm) of the hand's data points to the
  capsule surface (``HandSurface.distance``);
- silhouette term: points spread along the model's bones, projected into the
  depth image, pay their distance (converted to mm at their depth) to the
  observed silhouette, so that a finger cannot stray into free space;
- surface term (with ``depth``): the model's visible capsule surface against the
  observed depth (``surface_agreement``), so that a finger cannot hide inside the
  hand or float over free space to explain a few points;
- prior term: (angle - glove angle) / ``prior_sigma`` (default bound / 2).

``common_abd_deg`` > 0 adds one more unknown: a common rotation of the four
fingers' MCP abductions in the palm plane (the same turn for all four, each
with its digit's abduction sign).  A glove that measures abduction between
neighbouring fingers cannot see it; the depth can.  Its prior is
``common_abd_deg / 2`` and it is bounded by ``common_abd_deg``.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dbtools.annotate.surface import HandSurface, palm_hull
from dbtools.camera import Intrinsics
from dbtools.handmodel import (
    ANGLE_DOF,
    ANGLE_LOWER,
    ANGLE_UPPER,
    DIGITS,
    DOF_INDEX,
    N_WRIST,
    HandModel,
)

_FINGER_ABD = np.array([DOF_INDEX[f"{d}_mcp_abd"] for d in DIGITS[1:]])

#: every joint angle: the MAP refinement (the glove reading as a Gaussian prior at the glove's
#: stated error, ``FitParams.refine_prior_deg``; parts without depth evidence keep the reading)
ALL_ANGLES = ANGLE_DOF

#: a default set: the MCP flexion and abduction of the fingers, the thumb's TM joint
DEFAULT_REFINE = (
    "thumb_tm_flex",
    "thumb_tm_abd",
    "index_mcp_abd",
    "middle_mcp_abd",
    "ring_mcp_abd",
    "little_mcp_abd",
    "index_mcp_flex",
    "middle_mcp_flex",
    "ring_mcp_flex",
    "little_mcp_flex",
)

_BONE_T = np.array([0.35, 0.7, 1.0])
# the model -> data term: points on every capsule at these fractions and ring angles
_SURF_T = np.linspace(0.1, 1.0, 5)
_SURF_PHI = np.linspace(0, 2 * np.pi, 12, endpoint=False)
N_SURFACE_POINTS = 15 * len(_SURF_T) * len(_SURF_PHI)
#: largest disagreement (mm) one model point can add (model surface over free space)
SURFACE_CAP_MM = 15.0


def unknown_or(sil: np.ndarray, depth: np.ndarray | None, reach_px: int = 15) -> np.ndarray:
    """The silhouette (uint8 0/1) joined with the pixels next to it (within ``reach_px``)
    without a reading: where the camera reads nothing (a stereo camera loses thin
    fingertips), a model part is not outside the hand."""
    if depth is None:
        return sil
    k = 2 * int(reach_px) + 1
    near = cv2.dilate(sil.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    return (sil.astype(bool) | (near & (np.asarray(depth) <= 0))).astype(np.uint8)


#: a model point this much (mm) behind another part of the model along its ray is hidden
SELF_OCCLUSION_MM = 4.0
_OCC_T = np.linspace(0.0, 1.0, 6)


def self_occluded(pc: np.ndarray, surf: HandSurface, rm: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Which model points ``pc`` (N, 3, camera frame, mm) are hidden from the camera by
    another part of the model (a finger curled behind the palm or behind another finger):
    their line of sight enters a capsule (spheres along its axis) or the palm slab more
    than ``SELF_OCCLUSION_MM`` before reaching them.  (N,) bool.

    Such points carry no depth evidence: the observed depth there belongs to the part in
    front, so comparing them with it would pull the hidden part onto the visible one."""
    n = np.linalg.norm(pc, axis=1)
    u = pc / np.maximum(n, 1e-9)[:, None]
    s_max = n - SELF_OCCLUSION_MM
    a, b = surf.seg_a, surf.seg_b
    c = (a[:, None, :] + _OCC_T[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3) @ rm.T + t
    r = (surf.seg_ra[:, None] + _OCC_T[None, :] * (surf.seg_rb - surf.seg_ra)[:, None]).reshape(-1)
    tc = u @ c.T  # (N, C) ray parameter of each sphere centre's closest approach
    d2 = (c * c).sum(1)[None, :] - tc * tc
    h2 = r[None, :] ** 2 - d2
    enter = tc - np.sqrt(np.maximum(h2, 0.0))
    occ = ((h2 > 0) & (enter < s_max[:, None]) & (tc > 0)).any(1)
    # the palm slab: a convex polytope, ray entry / exit over its planes (camera frame)
    _, _, planes = palm_hull(surf.model)
    nc = planes[:, :3] @ rm.T
    dc = planes[:, 3] - nc @ t
    den = u @ nc.T  # (N, F)
    with np.errstate(divide="ignore", invalid="ignore"):
        lim = -dc[None, :] / den
    s_in = np.where(den < 0, lim, 0.0).max(1)
    s_out = np.minimum(np.where(den > 0, lim, np.inf).min(1), s_max)
    outside_par = ((np.abs(den) < 1e-12) & (dc[None, :] > 0)).any(1)
    occ |= (s_in < s_out) & ~outside_par
    return occ


def surface_points(
    surf: HandSurface, rm: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The capsules' surface points and outward normals (``N_SURFACE_POINTS``, 3) in the
    camera frame (``rm``, ``t``: wrist rotation 3x3 and position mm)."""
    a, b = surf.seg_a, surf.seg_b
    axis = b - a
    ln = np.linalg.norm(axis, axis=1, keepdims=True)
    y = axis / np.maximum(ln, 1e-9)
    ref = np.where(np.abs(y[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]])
    e1 = np.cross(y, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(y, e1)
    dirs = (
        np.cos(_SURF_PHI)[None, :, None] * e1[:, None, :]
        + np.sin(_SURF_PHI)[None, :, None] * e2[:, None, :]
    )  # (15, P, 3)
    r = surf.seg_ra[:, None] + _SURF_T[None, :] * (surf.seg_rb - surf.seg_ra)[:, None]  # (15, T)
    c = a[:, None, :] + _SURF_T[None, :, None] * axis[:, None, :]  # (15, T, 3)
    p = c[:, :, None, :] + r[:, :, None, None] * dirs[:, None, :, :]  # (15, T, P, 3)
    nrm = np.broadcast_to(dirs[:, None, :, :], p.shape)
    return p.reshape(-1, 3) @ rm.T + t, nrm.reshape(-1, 3) @ rm.T


def hidden_points(surf: HandSurface, rm: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(``N_SURFACE_POINTS``,) bool: the capsule points facing away from the camera or
    hidden by another part of the model (``self_occluded``)."""
    pc, nc = surface_points(surf, rm, t)
    vis = (nc * pc).sum(1) < 0
    if vis.any():
        vis[vis] = ~self_occluded(pc[vis], surf, rm, t)
    return ~vis


def surface_agreement(
    surf: HandSurface,
    rm: np.ndarray,
    t: np.ndarray,
    depth: np.ndarray | None,
    dt: np.ndarray,
    intr: Intrinsics,
    hidden: np.ndarray | None = None,
) -> np.ndarray:
    """Model -> data: each visible point of the capsules against the observed depth (mm),
    ``SURFACE_CAP_MM`` where it lies over free space outside the silhouette, 0 where it is
    hidden or has no reading: (``N_SURFACE_POINTS``,), 0 for the points facing away.

    ``rm``, ``t``: the wrist rotation (3x3) and position (mm); ``depth`` (H, W) mm;
    ``dt`` the distance (px) to the observed silhouette.  Without this term a model
    part may float over free space or grow (calibration) at no cost.  ``hidden``
    (``hidden_points``, e.g. at the start pose of a refinement): points that count 0
    as well (self-occluded parts carry no depth evidence)."""
    pc, nc = surface_points(surf, rm, t)
    vis = (nc * pc).sum(1) < 0
    if hidden is not None:
        vis &= ~hidden
    out = np.zeros(len(pc))
    if depth is None or not vis.any():
        return out
    uv = intr.project(pc[vis])
    u = np.round(uv[:, 0]).astype(int)
    v = np.round(uv[:, 1]).astype(int)
    h, w = depth.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    res = np.full(len(uv), SURFACE_CAP_MM)
    ui, vi = u[inside], v[inside]
    z_obs = depth[vi, ui]
    diff = pc[vis][inside, 2] - z_obs
    r_in = np.clip(diff, -SURFACE_CAP_MM, SURFACE_CAP_MM)
    r_in = np.where(z_obs <= 0, 0.0, r_in)  # no reading: no evidence either way
    r_in = np.where(diff > SURFACE_CAP_MM, 0.0, r_in)  # something nearer hides it
    far = (z_obs > 0) & (diff < -SURFACE_CAP_MM)  # no reading is no evidence of free space
    free = (dt[vi, ui] > 2.0) & far
    r_in = np.where(far & ~free, 0.0, r_in)  # within 2 px of the silhouette's edge: undecided
    r_in = np.where(free, SURFACE_CAP_MM, r_in)
    res[inside] = r_in
    out[vis] = res
    return out


def refine_angles(
    pose: np.ndarray,
    points: np.ndarray,
    mask: np.ndarray,
    intr: Intrinsics,
    model: HandModel,
    names: tuple[str, ...],
    bound: float,
    max_points: int = 350,
    wrist_bound_mm: float = 15.0,
    wrist_bound_rad: float = 0.15,
    silhouette_weight: float = 0.5,
    max_nfev: int = 12,
    common_abd_deg: float = 0.0,
    depth: np.ndarray | None = None,
    surface_weight: float = 0.5,
    prior_sigma: float | None = None,
    self_occlusion: bool = False,
) -> np.ndarray:
    """The refined pose (27,).

    Parameters
    ----------
    pose : (27,) the ICP fit (wrist) with the glove's joint angles.
    points : (N, 3) data points of the hand, camera frame, mm.
    mask : (H, W) observed silhouette (nonzero = hand).
    intr : the depth camera.
    names : joint angle names (``dbtools.handmodel.ANGLE_DOF``) that may move.
    bound : radians each named angle may move from its glove value (also kept in the joint limits).
    prior_sigma : the glove's angle error (radians): the Gaussian prior of the named angles
        around the reading (default ``bound / 2``).
    self_occlusion : the surface term leaves out the capsule points hidden by another part
        of the model at the start pose (``hidden_points``): no depth evidence there, so the
        prior holds them.
    """
    unknown = [n for n in names if n not in DOF_INDEX or DOF_INDEX[n] < N_WRIST]
    if unknown:
        raise ValueError(f"unknown joint angle name(s) for refinement: {', '.join(unknown)}")
    pose = np.asarray(pose, dtype=np.float64)
    idx = np.array([DOF_INDEX[n] for n in names], dtype=int)
    glove = pose[idx].copy()
    lo = np.maximum(glove - bound, ANGLE_LOWER[idx - N_WRIST])
    hi = np.minimum(glove + bound, ANGLE_UPPER[idx - N_WRIST])
    lo, hi = np.minimum(lo, glove - 1e-6), np.maximum(hi, glove + 1e-6)
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    sil = (np.asarray(mask) > 0).astype(np.uint8)
    closed = cv2.morphologyEx(sil, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    dt = cv2.distanceTransform(1 - closed, cv2.DIST_L2, 3)
    r0 = Rotation.from_rotvec(pose[:3])
    t0 = pose[3:6]
    sig_prior = max(bound / 2 if prior_sigma is None else prior_sigma, 1e-3)
    n_c = 1 if common_abd_deg > 0 else 0
    c_bound = np.deg2rad(common_abd_deg)
    abd_sign = model.abd_sign[1:]
    hidden = None
    if self_occlusion and depth is not None and surface_weight > 0:
        hidden = hidden_points(HandSurface.from_angles(pose[N_WRIST:], model), r0.as_matrix(), t0)

    def unpack(x):
        p = pose.copy()
        p[:3] = (Rotation.from_rotvec(x[:3]) * r0).as_rotvec()
        p[3:6] = t0 + x[3:6]
        p[idx] = x[6 : 6 + len(idx)]
        if n_c:
            p[_FINGER_ABD] += abd_sign * x[-1]
        return p

    def residuals(x):
        p = unpack(x)
        surf = HandSurface.from_angles(p[N_WRIST:], model)
        rm = Rotation.from_rotvec(p[:3]).as_matrix()
        q = (pts - p[3:6]) @ rm
        data = surf.distance(q)
        a, b = surf.seg_a, surf.seg_b
        bone = (a[:, None, :] + _BONE_T[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
        bc = bone @ rm.T + p[3:6]
        uv = intr.project(bc)
        u = np.clip(uv[:, 0], 0, intr.width - 1).astype(int)
        v = np.clip(uv[:, 1], 0, intr.height - 1).astype(int)
        out_px = (
            dt[v, u]
            + np.abs(uv[:, 0] - np.clip(uv[:, 0], 0, intr.width - 1))
            + np.abs(uv[:, 1] - np.clip(uv[:, 1], 0, intr.height - 1))
        )
        sil_mm = silhouette_weight * out_px * bc[:, 2] / intr.fx
        terms = [data, sil_mm]
        if depth is not None and surface_weight > 0:
            terms.append(
                surface_weight * surface_agreement(surf, rm, p[3:6], depth, dt, intr, hidden)
            )
        prior = (x[6 : 6 + len(idx)] - glove) / sig_prior
        if n_c:
            prior = np.concatenate([prior, x[-1:] / max(c_bound / 2, 1e-3)])
        return np.concatenate(terms + [prior])

    x0 = np.concatenate([np.zeros(6), glove, np.zeros(n_c)])
    xlo = np.concatenate(
        [-np.full(3, wrist_bound_rad), -np.full(3, wrist_bound_mm), lo, -np.full(n_c, c_bound)]
    )
    xhi = np.concatenate(
        [np.full(3, wrist_bound_rad), np.full(3, wrist_bound_mm), hi, np.full(n_c, c_bound)]
    )
    res = least_squares(
        residuals,
        x0,
        bounds=(xlo, xhi),
        loss="soft_l1",
        f_scale=4.0,
        max_nfev=max_nfev,
        diff_step=1e-3,
        x_scale=np.concatenate(
            [np.full(3, 0.02), np.full(3, 2.0), np.full(len(idx), 0.05), np.full(n_c, 0.05)]
        ),
    )
    out = unpack(res.x)
    out[N_WRIST:] = np.clip(out[N_WRIST:], ANGLE_LOWER, ANGLE_UPPER)
    return out

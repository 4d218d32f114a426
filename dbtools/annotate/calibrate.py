"""Per-subject hand calibration: the hand model's size and shape estimated from a session's depth.

A person's bones and fingers differ from the default model's; a model of the
wrong size puts every joint in the wrong place even when its surface fits
the depth.  ``calibrate_hand`` estimates, from a few frames where the glove
says the hand is open (``open_hand_frames``: the open hand of the
synchronisation gesture, or any flat hand), a ``HandModel`` with

- the overall scale,
- one length factor per digit (its phalanges; the thumb's three segments),
- one radius factor per digit,
- the palm width,

jointly with a small wrist correction per frame.  An open hand shows every
finger's full length in the silhouette and its thickness in the depth, so
these are observable; how a finger's length divides among its phalanges is
not (a straight finger looks the same), so the phalanges of a digit keep the
model's proportions.  Minimised with ``scipy.optimize.least_squares``
(soft-L1): the distance of the hand's depth points to the model surface
(``HandSurface.distance``), the distance (mm at their depth) of points along
the model's bones and fingertips to the observed silhouette, and weak priors
on the factors (log-normal around 1).  The joint angles stay the glove's.

``Calibration.to_dict`` is what annotate writes (``hand_calibration.json``
and the ``annotations.parquet`` metadata).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from dbtools.annotate.refine import N_SURFACE_POINTS, surface_agreement, unknown_or
from dbtools.annotate.surface import HandSurface
from dbtools.camera import Intrinsics
from dbtools.handmodel import ANGLE_DOF, ANGLE_LOWER, ANGLE_UPPER, DIGITS, HandModel

#: flexion angles that must be small for a frame to count as an open hand
_FLEX = tuple(i for i, n in enumerate(ANGLE_DOF) if n.endswith("_flex") and "thumb_tm" not in n)
#: prior spread (log) of digit length, digit radius, palm width
PRIOR_LOG_SD = (0.15, 0.25, 0.12)
_BONE_T = np.array([0.35, 0.7, 1.0])


@dataclass
class CalibrationFrame:
    """One open-hand frame: the hand's depth points (N, 3) camera mm, the fitted wrist (4x4),
    the glove angles (21,) and the observed silhouette (H, W)."""

    points: np.ndarray
    wrist: np.ndarray
    angles: np.ndarray
    mask: np.ndarray
    index: int = -1
    #: (H, W) depth in mm (0 = no reading): the model's visible surface is checked against it
    depth: np.ndarray | None = None


@dataclass
class Calibration:
    """The estimated hand and how well it explains the calibration frames."""

    model: HandModel
    frames: list[int] = field(default_factory=list)
    residual_before_mm: float = float("nan")
    residual_after_mm: float = float("nan")
    factors: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "model": self.model.to_dict(),
            "frames": [int(i) for i in self.frames],
            "residual_before_mm": float(self.residual_before_mm),
            "residual_after_mm": float(self.residual_after_mm),
            "factors": self.factors,
        }


def open_hand_frames(
    angles: np.ndarray, usable: np.ndarray | None = None, max_flex_deg: float = 20.0, n: int = 10
) -> np.ndarray:
    """Indices of up to ``n`` frames, spread in time, whose glove flexions are all below
    ``max_flex_deg`` (the thumb's TM joint excepted): the hand is open and flat."""
    a = np.asarray(angles, dtype=np.float64)
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.abs(a[:, _FLEX]) < np.deg2rad(max_flex_deg), 1)
    if usable is not None:
        ok &= np.asarray(usable, bool)
    idx = np.flatnonzero(ok)
    if len(idx) <= n:
        return idx
    return idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]


def model_of(x: np.ndarray, base: HandModel) -> HandModel:
    """The model of the 11 log factors ``x``: 5 digit lengths, 5 digit radii, palm width.

    The palm's length (where the wrist ends and the forearm begins) cannot be seen in
    depth, so the overall scale (palm and metacarpals) follows the mean digit length;
    each digit's phalanges then take the rest of its factor.
    """
    mean = float(np.mean(x[:5]))
    bones = np.ones((5, 4))
    bones[0, [0, 1, 3]] = np.exp(x[0] - mean)
    for k in range(1, 5):
        bones[k, 1:] = np.exp(x[k] - mean)
    base_b = np.asarray(base.bone_scale or np.ones(20)).reshape(5, 4)
    base_r = np.asarray(base.radius_scale or np.ones(5))
    return HandModel(
        scale=float(np.clip(base.scale * np.exp(mean), 0.3, 3.0)),
        bone_scale=tuple(np.clip(base_b * bones, 0.5, 1.5).reshape(-1)),
        radius_scale=tuple(np.clip(base_r * np.exp(x[5:10]), 0.5, 1.5)),
        palm_width=float(np.clip(base.palm_width * np.exp(x[10]), 0.5, 1.5)),
    )


def calibrate_hand(
    frames: list[CalibrationFrame],
    intr: Intrinsics,
    base: HandModel,
    max_points: int = 250,
    silhouette_weight: float = 0.5,
    max_nfev: int = 30,
    angle_sigma: float = 0.0,
    angle_names: tuple[str, ...] = ANGLE_DOF,
) -> Calibration:
    """Estimate the subject's hand from open-hand frames (see the module docstring).

    ``angle_sigma`` > 0 (radians: the glove's stated angle error) makes every frame's
    ``angle_names`` unknowns too, with the glove reading as a Gaussian prior of that
    spread, bounded by 3 sigma: a glove error in one open-hand frame then bends the
    model's finger instead of shortening or lengthening it for the whole session.

    Returns the base model unchanged (with NaN residuals) when no frame is given.
    """
    if not frames:
        return Calibration(base)
    data = []
    for f in frames:
        pts = np.asarray(f.points, dtype=np.float64)
        if len(pts) > max_points:
            pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
        sil = (np.asarray(f.mask) > 0).astype(np.uint8)
        closed = cv2.morphologyEx(sil, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        if f.depth is not None and len(pts):
            # a strided mask's edge is up to a stride inside the hand's: take every pixel
            # next to it whose depth is within the hand's range
            zmax = float(np.percentile(pts[:, 2], 99)) + 40.0
            grown = cv2.dilate(closed, np.ones((5, 5), np.uint8)) > 0
            closed = (grown & (f.depth > 0) & (f.depth <= zmax)).astype(np.uint8)
        dt = cv2.distanceTransform(1 - unknown_or(closed, f.depth), cv2.DIST_L2, 3)
        data.append((pts, dt, Rotation.from_matrix(f.wrist[:3, :3]), f.wrist[:3, 3].copy()))
    n_f = len(frames)
    n_bone = 15 * len(_BONE_T)
    n_surf = N_SURFACE_POINTS
    prior_sd = np.array([PRIOR_LOG_SD[0]] * 5 + [PRIOR_LOG_SD[1]] * 5 + [PRIOR_LOG_SD[2]])
    n_x = len(prior_sd)
    a_idx = np.array([ANGLE_DOF.index(n) for n in angle_names], int) if angle_sigma > 0 else []
    n_a = len(a_idx)
    n_w = 6 + n_a  # unknowns of one frame: the wrist correction and its refined angles
    glove = [np.asarray(f.angles, np.float64) for f in frames]

    def frame_angles(k, xw):
        a = glove[k].copy()
        if n_a:
            a[a_idx] = np.clip(a[a_idx] + xw[6:], ANGLE_LOWER[a_idx], ANGLE_UPPER[a_idx])
        return a

    def frame_res(k, model, xw):
        pts, dt, r0, t0 = data[k]
        f = frames[k]
        rot = Rotation.from_rotvec(xw[:3]) * r0
        rm = rot.as_matrix()
        t = t0 + xw[3:6]
        surf = HandSurface.from_angles(frame_angles(k, xw), model)
        dist = surf.distance((pts - t) @ rm)
        a, b = surf.seg_a, surf.seg_b
        bone = (a[:, None, :] + _BONE_T[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
        bc = bone @ rm.T + t
        uv = intr.project(bc)
        uc = np.clip(uv[:, 0], 0, intr.width - 1)
        vc = np.clip(uv[:, 1], 0, intr.height - 1)
        out_px = dt[vc.astype(int), uc.astype(int)] + np.abs(uv[:, 0] - uc) + np.abs(uv[:, 1] - vc)
        sil_mm = silhouette_weight * out_px * bc[:, 2] / intr.fx
        out = [dist, sil_mm, surface_agreement(surf, rm, t, f.depth, dt, intr)]
        return np.concatenate(out + [xw[6:] / angle_sigma] if n_a else out)

    def residuals(x):
        model = model_of(x[:n_x], base)
        parts = [frame_res(k, model, x[n_x + n_w * k : n_x + n_w * (k + 1)]) for k in range(n_f)]
        return np.concatenate(parts + [x[:n_x] / prior_sd])

    sizes = [len(d[0]) + n_bone + n_surf + n_a for d in data]
    # sparsity: every residual depends on the shared factors and on its own frame's unknowns
    n_res = sum(sizes) + n_x
    sp = lil_matrix((n_res, n_x + n_w * n_f), dtype=np.int8)
    row = 0
    for k, m in enumerate(sizes):
        sp[row : row + m, :n_x] = 1
        sp[row : row + m, n_x + n_w * k : n_x + n_w * (k + 1)] = 1
        row += m
    for j in range(n_x):
        sp[row + j, j] = 1
    x0 = np.zeros(n_x + n_w * n_f)
    w_lim = np.concatenate([[0.2, 0.2, 0.2, 30.0, 30.0, 30.0], np.full(n_a, 3.0 * angle_sigma)])
    lim = np.concatenate([np.full(n_x, 0.4), np.tile(w_lim, n_f)])
    r_before = residuals(x0)
    res = least_squares(
        residuals,
        x0,
        bounds=(-lim, lim),
        loss="soft_l1",
        f_scale=3.0,
        max_nfev=max_nfev,
        jac_sparsity=sp,
        diff_step=1e-3,
        x_scale=np.concatenate(
            [
                np.full(n_x, 0.05),
                np.tile(
                    np.concatenate([[0.02, 0.02, 0.02, 2.0, 2.0, 2.0], np.full(n_a, 0.05)]), n_f
                ),
            ]
        ),
    )
    model = model_of(res.x[:n_x], base)

    def rms_data(r):
        idx = np.concatenate(
            [np.arange(len(d[0])) + sum(sizes[:k]) for k, d in enumerate(data)]
        ).astype(int)
        v = np.abs(r[idx])
        v = v[v < 20.0]
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")

    factors = factors_vs(model, base)
    return Calibration(
        model,
        [f.index for f in frames],
        rms_data(r_before),
        rms_data(res.fun),
        factors,
    )


def calibrate_from_depth(
    intr: Intrinsics,
    samples: list[tuple[int, np.ndarray, np.ndarray]],
    base: HandModel,
    params=None,
    depth_scale_mm: float | None = None,
    rounds: int = 2,
    glove_sigma_deg: float = 0.0,
) -> Calibration:
    """Fit and calibrate in turns: the wrist of every open-hand frame is fitted with the
    current model (``HandFitter``), then the model is re-estimated (``calibrate_hand``).

    ``samples`` are ``(frame index, depth (H, W), glove angles (21,))``; frames whose fit
    is flagged are left out.  ``rounds`` alternations (the second refits the wrists with
    the new size, which moves them).  ``glove_sigma_deg`` > 0: the glove's stated angle
    error; every frame's joint angles are refined with the reading as their prior
    (``calibrate_hand``'s ``angle_sigma``).
    """
    from dbtools.annotate.fit import HandFitter
    from dbtools.fk import wrist_matrix

    model = base
    cal = Calibration(base)
    first_before = float("nan")
    for r in range(max(1, int(rounds))):
        fitter = HandFitter(intr, model, params, depth_scale_mm)
        frames = []
        for i, depth, ang in samples:
            res = fitter.fit(depth, ang)
            if not res.ok or res.mask is None:
                continue
            w = wrist_matrix(res.pose)
            d = fitter.depth_mm(depth)
            cloud = fitter.cloud_of(d, res.mask)
            cloud = cloud[fitter.select(cloud, w)]
            frames.append(CalibrationFrame(cloud, w, np.asarray(ang, float), res.mask, int(i), d))
        if not frames:
            break
        cal = calibrate_hand(frames, intr, model, angle_sigma=np.deg2rad(glove_sigma_deg))
        if r == 0:
            first_before = cal.residual_before_mm
        model = cal.model
    cal.residual_before_mm = first_before
    cal.factors = factors_vs(cal.model, base) | {
        "n_frames": len(cal.frames),
        "glove_sigma_deg": float(glove_sigma_deg),
    }
    return cal


def factors_vs(model: HandModel, base: HandModel) -> dict:
    """The estimated factors relative to ``base`` (what a reader wants: how the subject differs)."""
    lb, lm = base.bone_lengths(), model.bone_lengths()
    rb, rm = base.radii.mean((1, 2)), model.radii.mean((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        length = {d: float(lm[k].sum() / lb[k].sum()) for k, d in enumerate(DIGITS)}
    return {
        "scale": float(model.scale / base.scale),
        "digit_length": length,
        "digit_radius": {d: float(rm[k] / rb[k]) for k, d in enumerate(DIGITS)},
        "palm_width": float(model.palm_width / base.palm_width),
    }

"""Per-subject hand calibration: the hand model's size and shape estimated from a session's depth.

A person's bones and fingers differ from the default model's; a model of the
wrong size puts every joint in the wrong place even when its surface fits
the depth.  ``calibrate_hand`` estimates, jointly over frames of the session,
a ``HandModel`` with

- ``per_bone=True`` (the default): the length of every bone (19: each finger's
  metacarpal and three phalanges, the thumb's three segments), one radius
  factor per digit and the palm width;
- ``per_bone=False``: one length factor per digit (its phalanges keep the
  model's proportions), one radius factor per digit and the palm width,

together with a small wrist correction per frame and, with ``angle_sigma`` > 0,
the frame's joint angles (the glove reading as a Gaussian prior of the
glove's stated error).

What is observable, and from which frames (``calib_frames``: chosen where the hand holds a
posture, with the glove's readings averaged over it):

- an open, flat hand shows every finger's full length in the silhouette and
  its thickness in the depth, but not how that length divides among the
  phalanges (a straight finger looks the same however it is jointed);
- a flexed finger bends at its joints, so the depth places each joint, and
  each phalanx's length becomes observable separately.  The glove measures
  the bend angles only to a few degrees; with many frames in different
  postures and each frame's angles free around the glove's reading, a
  phalanx length is the one value that explains all of them.

Phalanges that no frame shows well stay near the prior: the model's
proportions.  The prior (log-normal): each digit's mean length factor
``PRIOR_LOG_SD[0]`` around the model's, each bone's deviation from its
digit's mean ``BONE_LOG_SD`` (people's phalanges vary about +-10 % around
the population's proportions); the four finger metacarpals are one such
group.  Where the wrist ends (the palm's length up to the metacarpals' common
base) is not visible in depth: that common part stays at the prior, and it
moves every joint of the hand together, which the per-frame wrist absorbs.

Minimised with ``scipy.optimize.least_squares`` (soft-L1): the distance of
the hand's depth points to the model surface (``HandSurface.distance``), the
distance (mm at their depth) of points along the model's bones and
fingertips to the observed silhouette, the model's visible surface against
the observed depth (``surface_agreement``; parts hidden by another part of
the model at the start pose carry no depth evidence), and the priors.

``Calibration.to_dict`` is what annotate writes (``hand_calibration.json``
and the ``annotations.parquet`` metadata), with every bone's length in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from dbtools.annotate.calib_frames import (  # noqa: F401  (re-exported: where they were)
    calibration_frames,
    flexed_frames,
    held_calibration_frames,
    open_hand_frames,
)
from dbtools.annotate.refine import (
    N_SURFACE_POINTS,
    SURFACE_CAP_MM,
    hidden_points,
    surface_agreement,
    surface_points,
    unknown_or,
)
from dbtools.annotate.surface import HandSurface
from dbtools.camera import Intrinsics
from dbtools.handmodel import ANGLE_DOF, ANGLE_LOWER, ANGLE_UPPER, DIGITS, HandModel

#: prior spread (log) of digit length, digit radius, palm width
PRIOR_LOG_SD = (0.15, 0.25, 0.12)
#: prior spread (log) of one bone's length around its digit's mean factor
BONE_LOG_SD = 0.08
_BONE_T = np.array([0.35, 0.7, 1.0])
BONE_NAMES = ("metacarpal", "proximal", "middle", "distal")
#: the 19 bones with a length, (digit, bone) in ``HandModel.bone_lengths`` order (the thumb
#: has no middle phalanx)
BONE_SLOTS = tuple((k, j) for k in range(5) for j in range(4) if not (k == 0 and j == 2))
_SLOT = {s: i for i, s in enumerate(BONE_SLOTS)}
#: bones that share a prior mean: each digit's length (the thumb's three segments, a
#: finger's three phalanges), then the four finger metacarpals
_DIGIT_GROUPS = tuple(
    tuple(_SLOT[(k, j)] for j in ((0, 1, 3) if k == 0 else (1, 2, 3))) for k in range(5)
)
_META_GROUP = tuple(_SLOT[(k, 0)] for k in range(1, 5))


@dataclass
class CalibrationFrame:
    """One calibration frame: the hand's depth points (N, 3) camera mm, the fitted wrist (4x4),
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
            "bone_lengths_mm": bone_table(self.model),
        }


def bone_table(model: HandModel) -> dict:
    """Every bone's length in mm, ``{digit: {bone: mm}}`` (the thumb without a middle phalanx)."""
    lengths = model.bone_lengths()
    return {
        d: {BONE_NAMES[j]: float(lengths[k, j]) for j in range(4) if (k, j) in _SLOT}
        for k, d in enumerate(DIGITS)
    }


def _expand_digits(x5: np.ndarray) -> np.ndarray:
    """19 bone log factors of 5 digit factors: a digit's bones share its factor, the finger
    metacarpals follow the mean (the hand's overall size)."""
    b = np.full(len(BONE_SLOTS), float(np.mean(x5)))
    for k, g in enumerate(_DIGIT_GROUPS):
        b[list(g)] = x5[k]
    return b


def model_from_logs(
    bones: np.ndarray, radii: np.ndarray, palm: float, base: HandModel
) -> HandModel:
    """The model whose 19 bone lengths (``BONE_SLOTS``) are ``base``'s times ``exp(bones)``,
    radii ``base``'s times ``exp(radii + s)`` (``s`` the mean digit factor: radii follow the
    hand's size) and palm width ``base``'s times ``exp(palm)``.

    The overall scale (palm, metacarpal bases, thumb base) is ``exp(s)``; each bone's
    factor on top of it is the rest."""
    bones = np.asarray(bones, float)
    s = float(np.mean([np.mean(bones[list(g)]) for g in _DIGIT_GROUPS]))
    base_b = np.asarray(base.bone_scale or np.ones(20)).reshape(5, 4).copy()
    bs = np.ones((5, 4))
    for i, (k, j) in enumerate(BONE_SLOTS):
        bs[k, j] = np.exp(bones[i] - s)
    base_r = np.asarray(base.radius_scale or np.ones(5))
    return HandModel(
        scale=float(np.clip(base.scale * np.exp(s), 0.3, 3.0)),
        bone_scale=tuple(np.clip(base_b * bs, 0.5, 1.5).reshape(-1)),
        radius_scale=tuple(np.clip(base_r * np.exp(np.asarray(radii, float)), 0.5, 1.5)),
        palm_width=float(np.clip(base.palm_width * np.exp(palm), 0.5, 1.5)),
    )


def model_of(x: np.ndarray, base: HandModel) -> HandModel:
    """The model of the 11 log factors ``x``: 5 digit lengths, 5 digit radii, palm width.

    The palm's length (where the wrist ends and the forearm begins) cannot be seen in
    depth, so the overall scale (palm and metacarpals) follows the mean digit length;
    each digit's phalanges then take the rest of its factor.
    """
    return model_from_logs(_expand_digits(np.asarray(x[:5], float)), x[5:10], x[10], base)


def logs_of(model: HandModel, base: HandModel) -> tuple[np.ndarray, np.ndarray, float]:
    """The inverse of ``model_from_logs``: ``(bones (19,), radii (5,), palm)`` of ``model``
    relative to ``base``."""
    lm, lb = model.bone_lengths(), base.bone_lengths()
    bones = np.array([np.log(lm[k, j] / lb[k, j]) for k, j in BONE_SLOTS])
    s = float(np.mean([np.mean(bones[list(g)]) for g in _DIGIT_GROUPS]))
    radii = np.log(model.radii[:, 0, 0] / base.radii[:, 0, 0]) - s
    return bones, radii, float(np.log(model.palm_width / base.palm_width))


def _bone_prior(bones: np.ndarray) -> np.ndarray:
    """Prior residuals of 19 bone log factors: each group's mean (``PRIOR_LOG_SD[0]``) and
    each bone's deviation from its group's mean (``BONE_LOG_SD``)."""
    out = []
    for g in _DIGIT_GROUPS + (_META_GROUP,):
        v = bones[list(g)]
        m = float(np.mean(v))
        out.append([m / PRIOR_LOG_SD[0]])
        out.append((v - m) / BONE_LOG_SD)
    return np.concatenate(out)


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``img`` (H, W) sampled at the sub-pixel points ``(u, v)`` (clamped into the image)."""
    h, w = img.shape
    u = np.clip(u, 0.0, w - 1.001)
    v = np.clip(v, 0.0, h - 1.001)
    i, j = v.astype(int), u.astype(int)
    fv, fu = v - i, u - j
    return (
        img[i, j] * (1 - fu) * (1 - fv)
        + img[i, j + 1] * fu * (1 - fv)
        + img[i + 1, j] * (1 - fu) * fv
        + img[i + 1, j + 1] * fu * fv
    )


def _outside_px(dt: np.ndarray, uv: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Pixels (sub-pixel, bilinear) of the points ``uv`` (N, 2) outside the silhouette whose
    distance transform is ``dt``, plus their distance beyond the image's border."""
    uc = np.clip(uv[:, 0], 0, intr.width - 1)
    vc = np.clip(uv[:, 1], 0, intr.height - 1)
    return _bilinear(dt, uc, vc) + np.abs(uv[:, 0] - uc) + np.abs(uv[:, 1] - vc)


def surface_to_depth(
    surf: HandSurface,
    rm: np.ndarray,
    t: np.ndarray,
    depth: np.ndarray | None,
    valid: np.ndarray | None,
    dt: np.ndarray,
    intr: Intrinsics,
    hidden: np.ndarray | None = None,
) -> np.ndarray:
    """Model -> data, smooth in the model's parameters (what a joint estimate over many frames
    needs; ``refine.surface_agreement`` reads whole pixels): each capsule point facing the
    camera (and not in ``hidden``) against the observed depth, (``N_SURFACE_POINTS``,) mm.

    - over the silhouette: the depth difference, bilinear between pixels and weighted by
      the fraction of the four pixels with a reading (``valid``: no reading, no evidence),
      saturating smoothly at ``SURFACE_CAP_MM`` (``cap * tanh(d / cap)``);
    - outside it: the point's distance (mm at its depth) to the silhouette, up to the cap.
    """
    out = np.zeros(N_SURFACE_POINTS)
    if depth is None:
        return out
    pc, nc = surface_points(surf, rm, t)
    vis = (nc * pc).sum(1) < 0
    if hidden is not None:
        vis &= ~hidden
    if not vis.any():
        return out
    p = pc[vis]
    uv = intr.project(p)
    out_mm = np.minimum(_outside_px(dt, uv, intr) * p[:, 2] / intr.fx, SURFACE_CAP_MM)
    wv = _bilinear(valid, uv[:, 0], uv[:, 1])
    z_obs = _bilinear(depth, uv[:, 0], uv[:, 1]) / np.maximum(wv, 1e-6)
    diff = SURFACE_CAP_MM * np.tanh((p[:, 2] - z_obs) / SURFACE_CAP_MM) * wv
    inside = np.clip(1.0 - out_mm, 0.0, 1.0)  # blend over the silhouette's first mm
    out[vis] = inside * diff + (1.0 - inside) * out_mm
    return out


def _frame_data(f: CalibrationFrame, max_points: int):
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
    depth, valid = None, None
    if f.depth is not None:
        # the observed hand's depth only (other surfaces count as no reading), and where it is
        hand = (closed > 0) & (f.depth > 0)
        valid = hand.astype(np.float64)
        depth = np.where(hand, f.depth, 0.0).astype(np.float64)
    rw = Rotation.from_matrix(f.wrist[:3, :3])
    return pts, dt.astype(np.float64), rw, f.wrist[:3, 3].copy(), depth, valid


class CalibrationProblem:
    """The least-squares problem of ``calibrate_hand``: unknowns ``x`` = the shared log factors
    (``n_x``: bone or digit lengths, 5 radii, palm width) then per frame the wrist correction
    (rotation vector, mm) and the angle offsets; ``residuals(x)`` as the module docstring."""

    def __init__(
        self,
        frames: list[CalibrationFrame],
        intr: Intrinsics,
        base: HandModel,
        max_points: int = 250,
        silhouette_weight: float = 0.5,
        angle_sigma: float = 0.0,
        angle_names: tuple[str, ...] = ANGLE_DOF,
        per_bone: bool = False,
        start: HandModel | None = None,
    ) -> None:
        self.frames, self.intr, self.base = frames, intr, base
        self.start = base if start is None else start
        self.per_bone = bool(per_bone)
        self.silhouette_weight = float(silhouette_weight)
        self.angle_sigma = float(angle_sigma)
        self.data = [_frame_data(f, max_points) for f in frames]
        self.n_len = len(BONE_SLOTS) if per_bone else 5
        self.n_x = self.n_len + 6
        self.a_idx = (
            np.array([ANGLE_DOF.index(n) for n in angle_names], int)
            if angle_sigma > 0
            else np.zeros(0, int)
        )
        self.n_a = len(self.a_idx)
        self.n_w = 6 + self.n_a  # unknowns of one frame: the wrist correction and its angles
        self.glove = [np.asarray(f.angles, np.float64) for f in frames]
        # self-occluded model parts (a finger curled behind another) at the start pose carry
        # no depth evidence
        self.hidden = [
            hidden_points(
                HandSurface.from_angles(self.glove[k], self.start), d[2].as_matrix(), d[3]
            )
            if frames[k].depth is not None and per_bone
            else None
            for k, d in enumerate(self.data)
        ]
        self.prior_sd = np.array([PRIOR_LOG_SD[1]] * 5 + [PRIOR_LOG_SD[2]])
        self.sizes = [
            len(d[0]) + 15 * len(_BONE_T) + N_SURFACE_POINTS + self.n_a for d in self.data
        ]

    @property
    def n_unknowns(self) -> int:
        return self.n_x + self.n_w * len(self.frames)

    def shared_of(self, model: HandModel) -> np.ndarray:
        """The shared unknowns (``n_x``,) of a model (relative to the prior ``base``)."""
        b, r, p = logs_of(model, self.base)
        lengths = b if self.per_bone else np.array([np.mean(b[list(g)]) for g in _DIGIT_GROUPS])
        return np.concatenate([lengths, r, [p]])

    def model(self, x: np.ndarray) -> HandModel:
        xs = x[: self.n_x]
        n = self.n_len
        if self.per_bone:
            return model_from_logs(xs[:n], xs[n : n + 5], xs[n + 5], self.base)
        return model_of(xs, self.base)

    def frame_angles(self, k: int, xw: np.ndarray) -> np.ndarray:
        a = self.glove[k].copy()
        if self.n_a:
            i = self.a_idx
            a[i] = np.clip(a[i] + xw[6:], ANGLE_LOWER[i], ANGLE_UPPER[i])
        return a

    def frame_residuals(self, k: int, model: HandModel, xw: np.ndarray) -> np.ndarray:
        pts, dt, rw, t0, depth, valid = self.data[k]
        intr = self.intr
        rm = (Rotation.from_rotvec(xw[:3]) * rw).as_matrix()
        t = t0 + xw[3:6]
        surf = HandSurface.from_angles(self.frame_angles(k, xw), model)
        dist = surf.distance((pts - t) @ rm)
        a, b = surf.seg_a, surf.seg_b
        bone = (a[:, None, :] + _BONE_T[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
        bc = bone @ rm.T + t
        uv = intr.project(bc)
        if self.per_bone:  # smooth terms: many frames' joint fit needs useful derivatives
            out_px = _outside_px(dt, uv, intr)
            surf_r = surface_to_depth(surf, rm, t, depth, valid, dt, intr, self.hidden[k])
        else:  # the one-factor-per-digit estimate as it was: whole-pixel look-ups
            uc = np.clip(uv[:, 0], 0, intr.width - 1)
            vc = np.clip(uv[:, 1], 0, intr.height - 1)
            out_px = (
                dt[vc.astype(int), uc.astype(int)] + np.abs(uv[:, 0] - uc) + np.abs(uv[:, 1] - vc)
            )
            surf_r = surface_agreement(surf, rm, t, self.frames[k].depth, dt, intr)
        sil_mm = self.silhouette_weight * out_px * bc[:, 2] / intr.fx
        out = [dist, sil_mm, surf_r]
        if self.n_a:
            out.append(xw[6:] / self.angle_sigma)
        return np.concatenate(out)

    def prior(self, xs: np.ndarray) -> np.ndarray:
        n = self.n_len
        lp = _bone_prior(xs[:n]) if self.per_bone else xs[:n] / PRIOR_LOG_SD[0]
        return np.concatenate([lp, xs[n : self.n_x] / self.prior_sd])

    def residuals(self, x: np.ndarray) -> np.ndarray:
        model = self.model(x)
        nx, nw = self.n_x, self.n_w
        parts = [
            self.frame_residuals(k, model, x[nx + nw * k : nx + nw * (k + 1)])
            for k in range(len(self.frames))
        ]
        return np.concatenate(parts + [self.prior(x[:nx])])

    def sparsity(self) -> lil_matrix:
        """Every residual depends on the shared factors and on its own frame's unknowns."""
        n_prior = len(self.prior(np.zeros(self.n_x)))
        sp = lil_matrix((sum(self.sizes) + n_prior, self.n_unknowns), dtype=np.int8)
        row, nx, nw = 0, self.n_x, self.n_w
        for k, m in enumerate(self.sizes):
            sp[row : row + m, :nx] = 1
            sp[row : row + m, nx + nw * k : nx + nw * (k + 1)] = 1
            row += m
        sp[row:, :nx] = 1
        return sp

    def limits(self) -> np.ndarray:
        w_lim = np.concatenate(
            [[0.2, 0.2, 0.2, 30.0, 30.0, 30.0], np.full(self.n_a, 3.0 * self.angle_sigma)]
        )
        return np.concatenate([np.full(self.n_x, 0.4), np.tile(w_lim, len(self.frames))])

    def x_scale(self) -> np.ndarray:
        w = np.concatenate([[0.02, 0.02, 0.02, 2.0, 2.0, 2.0], np.full(self.n_a, 0.05)])
        return np.concatenate([np.full(self.n_x, 0.05), np.tile(w, len(self.frames))])

    def data_rms(self, r: np.ndarray) -> float:
        """RMS (mm) of the data-to-model distances within 20 mm in residuals ``r``."""
        starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]])
        idx = np.concatenate(
            [np.arange(len(d[0])) + s for s, d in zip(starts, self.data, strict=True)]
        ).astype(int)
        v = np.abs(r[idx])
        v = v[v < 20.0]
        return float(np.sqrt(np.mean(v**2))) if len(v) else float("nan")

    def solve(self, max_nfev: int = 30):
        """``least_squares``'s result from the start model with no wrist or angle change."""
        lim = self.limits()
        x0 = np.zeros(self.n_unknowns)
        x0[: self.n_x] = self.shared_of(self.start)
        x0 = np.clip(x0, -lim * 0.999, lim * 0.999)
        return x0, least_squares(
            self.residuals,
            x0,
            bounds=(-lim, lim),
            loss="soft_l1",
            f_scale=3.0,
            max_nfev=max_nfev,
            jac_sparsity=self.sparsity(),
            diff_step=1e-3,
            x_scale=self.x_scale(),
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
    per_bone: bool = False,
    start: HandModel | None = None,
) -> Calibration:
    """Estimate the subject's hand from calibration frames (see the module docstring).

    ``base`` is the prior (the model's proportions); ``start`` (default ``base``) the model
    the search starts from, e.g. an earlier round's estimate.  ``per_bone``: every bone's
    length instead of one factor per digit.  ``angle_sigma`` > 0 (radians: the glove's
    stated angle error) makes every frame's ``angle_names`` unknowns too, with the glove
    reading as a Gaussian prior of that spread, bounded by 3 sigma: a glove error in one
    frame then bends the model's finger instead of resizing it for the whole session.

    Returns the start model unchanged (with NaN residuals) when no frame is given.
    """
    if not frames:
        return Calibration(base if start is None else start)
    prob = CalibrationProblem(
        frames, intr, base, max_points, silhouette_weight, angle_sigma, angle_names, per_bone, start
    )
    x0, res = prob.solve(max_nfev)
    model = prob.model(res.x)
    return Calibration(
        model,
        [f.index for f in frames],
        prob.data_rms(prob.residuals(x0)),
        prob.data_rms(res.fun),
        factors_vs(model, base),
    )


def calibrate_from_depth(
    intr: Intrinsics,
    samples: list[tuple[int, np.ndarray, np.ndarray]],
    base: HandModel,
    params=None,
    depth_scale_mm: float | None = None,
    rounds: int = 2,
    glove_sigma_deg: float = 0.0,
    per_bone: bool = False,
    max_nfev: int = 30,
) -> Calibration:
    """Fit and calibrate in turns: the wrist of every calibration frame is fitted with the
    current model (``HandFitter``), then the model is re-estimated (``calibrate_hand``, with
    ``base`` as the prior and the previous round's model as the start).

    ``samples`` are ``(frame index, depth (H, W), glove angles (21,))``; frames whose fit
    is flagged are left out.  ``rounds`` alternations (the second refits the wrists with
    the new size, which moves them).  ``glove_sigma_deg`` > 0: the glove's stated angle
    error; every frame's joint angles are refined with the reading as their prior
    (``calibrate_hand``'s ``angle_sigma``).  ``per_bone``: every bone's length (use flexed
    frames too, ``calibration_frames``).  ``params.edge_fatten_px`` > 0 (the stereo depth's
    band, ``dbtools.annotate.sensor``): every frame's depth has the band given back the
    farther side's reading (``fit.unfattened``), in the wrist fits and every term here.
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
            d = fitter.depth_mm(depth)  # with the stereo band undone, as the fit saw it
            cloud = fitter.cloud_of(d, res.mask)
            cloud = cloud[fitter.select(cloud, w)]
            frames.append(CalibrationFrame(cloud, w, np.asarray(ang, float), res.mask, int(i), d))
        if not frames:
            break
        cal = calibrate_hand(
            frames,
            intr,
            base,
            angle_sigma=np.deg2rad(glove_sigma_deg),
            per_bone=per_bone,
            start=model,
            max_nfev=max_nfev,
        )
        if r == 0:
            first_before = cal.residual_before_mm
        model = cal.model
    cal.residual_before_mm = first_before
    cal.factors = factors_vs(cal.model, base) | {
        "n_frames": len(cal.frames),
        "glove_sigma_deg": float(glove_sigma_deg),
        "per_bone": bool(per_bone),
    }
    return cal


def factors_vs(model: HandModel, base: HandModel) -> dict:
    """The estimated factors relative to ``base`` (what a reader wants: how the subject differs)."""
    lb, lm = base.bone_lengths(), model.bone_lengths()
    rb, rm = base.radii.mean((1, 2)), model.radii.mean((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        length = {d: float(lm[k].sum() / lb[k].sum()) for k, d in enumerate(DIGITS)}
        bone = {
            d: {BONE_NAMES[j]: float(lm[k, j] / lb[k, j]) for j in range(4) if (k, j) in _SLOT}
            for k, d in enumerate(DIGITS)
        }
    return {
        "scale": float(model.scale / base.scale),
        "digit_length": length,
        "bone_length": bone,
        "digit_radius": {d: float(rm[k] / rb[k]) for k, d in enumerate(DIGITS)},
        "palm_width": float(model.palm_width / base.palm_width),
    }

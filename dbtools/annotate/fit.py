"""Fit the global wrist pose (6 DoF) of the glove-posed hand model to one depth frame.

``HandFitter(intrinsics).fit(depth, angles, prev=None)`` runs:

1. segmentation: the shared nearest silhouette (``dbtools.silhouette``), or a
   mask given by the caller (e.g. ``dbtools.handseg.HandExtractor``);
2. the hand point cloud: the silhouette's pixels back-projected with the
   intrinsics (mm), thinned to at most ``max_points`` (zero depth is no reading
   and never becomes a point);
3. initial poses: the previous frame's fitted pose when given, else hypotheses
   from the silhouette (``dbtools.annotate.init``: palm centre from the
   inscribed circle and depth, orientation from principal axes, both palm
   facings, both ends of the arm blob, a few in-plane angles);
4. coarse-to-fine point-to-plane ICP (open3d ``registration_icp`` with
   ``TransformationEstimationPointToPlane(TukeyLoss)``) from the data to the
   model surface of that frame's joint angles.  Before every stage the data is
   re-selected in the current hand frame: points behind the wrist line (the
   forearm) and beyond ``crop_mm`` from the wrist are dropped, and the model
   target keeps only the surface facing the camera;
5. scoring: ``coverage`` (fraction of the visible model surface whose depth
   agrees with the observed depth, free space violations counting against,
   missing depth and occlusion not counting) times ``explained`` (fraction of
   the silhouette's points within ``inlier_mm`` of the model); the best
   hypothesis wins;
6. optional bounded refinement of a few joint angles around the glove's
   values (``dbtools.annotate.refine``);
7. quality flags (``FLAG_*``) from the residual, coverage and point count.

All lengths are millimetres, camera optical frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from dbtools.annotate.init import initial_hypotheses
from dbtools.annotate.surface import HandSurface
from dbtools.camera import Intrinsics
from dbtools.fk import wrist_matrix
from dbtools.handmodel import DEFAULT_MODEL, N_ANGLES, N_POSE, HandModel
from dbtools.silhouette import SegmentationError, nearest_silhouette

_reg = o3d.pipelines.registration

FLAG_NO_HAND = 1  # segmentation found no hand (no fit)
FLAG_FEW_POINTS = 2  # too few depth points on the hand
FLAG_HIGH_RESIDUAL = 4  # data-to-model residual above max_residual_mm
FLAG_LOW_COVERAGE = 8  # the model's visible surface disagrees with the depth
FLAG_LOW_EXPLAINED = 16  # too few silhouette points explained by the model
FLAG_NO_ANGLES = 32  # no (finite) joint angles for this frame
FLAG_ALIGNED_EXCLUDED = 64  # the aligned glove row is unusable (glove gap, outside glove)
FLAG_NAMES = {FLAG_NO_HAND: "no_hand", FLAG_FEW_POINTS: "few_points", FLAG_HIGH_RESIDUAL: "high_residual",
              FLAG_LOW_COVERAGE: "low_coverage", FLAG_LOW_EXPLAINED: "low_explained",
              FLAG_NO_ANGLES: "no_angles", FLAG_ALIGNED_EXCLUDED: "aligned_excluded"}
#: every flag makes the frame a failed fit, excluded from database builds by default
EXCLUDE_FLAGS = sum(FLAG_NAMES)


def flag_names(flags: int) -> list[str]:
    """The names of the bits set in ``flags``."""
    return [n for b, n in FLAG_NAMES.items() if int(flags) & b]


@dataclass(frozen=True)
class FitParams:
    """Settings of the fit (lengths in mm).

    ``stages`` are (max correspondence distance, Tukey k) of the coarse-to-fine
    ICP; ``refine`` names the joint angles refined around the glove's values
    (empty: no refinement), within +-``refine_bound_deg``.
    """

    tau_m: float = 0.15
    seg_stride: int = 2
    max_points: int = 1200
    spacing_mm: float = 4.0
    crop_mm: float = 215.0
    wrist_cut_mm: float = -12.0
    stages: tuple[tuple[float, float], ...] = ((40.0, 25.0), (20.0, 12.0), (10.0, 6.0))
    icp_iterations: int = 12
    inlier_mm: float = 10.0
    agree_mm: float = 15.0
    max_residual_mm: float = 7.0
    min_coverage: float = 0.7
    min_explained: float = 0.6
    min_points: int = 120
    retry_score: float = 0.6
    inplane_deg: tuple[float, ...] = (-30.0, 0.0, 30.0)
    refine: tuple[str, ...] = ()
    refine_bound_deg: float = 15.0


@dataclass
class FitResult:
    """The fit of one frame.  ``pose`` (27,) is NaN when no fit was possible.

    ``joints`` (20, 3) mm camera frame; ``residual_mm`` RMS data-to-model distance of the
    points within 2 x inlier_mm; ``coverage``, ``explained`` in 0..1; ``flags`` bit set of
    ``FLAG_*``; ``message`` says why a frame failed; ``timings_ms`` per stage.
    """

    pose: np.ndarray
    joints: np.ndarray
    residual_mm: float = float("nan")
    coverage: float = 0.0
    explained: float = 0.0
    n_points: int = 0
    flags: int = 0
    message: str = ""
    hypotheses: int = 0
    init: str = ""
    mask: np.ndarray | None = None
    timings_ms: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return (self.flags & EXCLUDE_FLAGS) == 0

    @property
    def score(self) -> float:
        return self.coverage * self.explained


def _as_mm(depth: np.ndarray, depth_scale_mm: float | None) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {d.shape}")
    if depth_scale_mm is not None:
        out = d.astype(np.float32) * np.float32(depth_scale_mm)
    elif np.issubdtype(d.dtype, np.integer):
        out = d.astype(np.float32)
    else:  # float input: metres
        out = d.astype(np.float32) * np.float32(1000.0)
    out[~np.isfinite(out) | (out < 0)] = 0
    return out


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def pose_from_matrix(wrist: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The pose vector (27,) of a 4x4 wrist transform (mm) and joint angles (21,)."""
    p = np.empty(N_POSE)
    p[:3] = Rotation.from_matrix(wrist[:3, :3]).as_rotvec()
    p[3:6] = wrist[:3, 3]
    p[6:] = angles
    return p


class HandFitter:
    """Fit the glove-posed hand model's wrist pose to depth frames of one camera.

    Parameters
    ----------
    intrinsics : Intrinsics of the depth image.
    model : HandModel (bone lengths and radii; scale it to the subject's hand).
    params : FitParams.
    depth_scale_mm : multiply raw depth by this to get mm (None: integers are mm, floats metres).
    """

    def __init__(self, intrinsics: Intrinsics, model: HandModel = DEFAULT_MODEL,
                 params: FitParams = FitParams(), depth_scale_mm: float | None = None) -> None:
        self.intrinsics = intrinsics
        self.model = model
        self.params = params
        self.depth_scale_mm = depth_scale_mm

    # ------------------------------------------------------------------ public
    def fit(self, depth: np.ndarray, angles: np.ndarray, prev: np.ndarray | None = None,
            mask: np.ndarray | None = None) -> FitResult:
        """Fit one frame.

        Parameters
        ----------
        depth : (H, W) depth image (unit: see ``depth_scale_mm``), 0 = no reading.
        angles : (21,) joint angles from the glove (radians), the model's shape prior.
        prev : (27,) the previous frame's fitted pose (its wrist part initialises the fit), or None.
        mask : optional (H, W) hand mask; default the nearest silhouette.

        Returns
        -------
        FitResult (never raises for a bad frame: a failed frame carries flags and a message).
        """
        p = self.params
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        intr = self.intrinsics
        nan = FitResult(np.full(N_POSE, np.nan), np.full((20, 3), np.nan))
        ang = np.asarray(angles, dtype=np.float64)
        if ang.shape != (N_ANGLES,) or not np.all(np.isfinite(ang)):
            nan.flags, nan.message = FLAG_NO_ANGLES, "no finite joint angles for this frame"
            return nan
        d = _as_mm(depth, self.depth_scale_mm)
        if d.shape != (intr.height, intr.width):
            raise ValueError(f"depth is {d.shape[1]}x{d.shape[0]} but the intrinsics are "
                             f"{intr.width}x{intr.height}")
        try:
            m = self._segment(d) if mask is None else (np.asarray(mask) > 0).astype(np.uint8)
        except SegmentationError as e:
            nan.flags, nan.message = FLAG_NO_HAND, f"no hand: {e}"
            return nan
        if m.shape != d.shape:
            raise ValueError(f"mask is {m.shape[1]}x{m.shape[0]} but the depth is {d.shape[1]}x{d.shape[0]}")
        m = m & (d > 0)
        cloud = self._cloud(d, m, strided=mask is None)
        tm["segment"] = (time.perf_counter() - t0) * 1e3
        if len(cloud) < p.min_points:
            nan.flags, nan.message = FLAG_FEW_POINTS, f"only {len(cloud)} depth points on the hand"
            nan.n_points = len(cloud)
            return nan
        surf = HandSurface.from_angles(ang, self.model)
        pts, nrm, _ = surf.sample(p.spacing_mm)
        t1 = time.perf_counter()
        best = None
        if prev is not None and np.all(np.isfinite(prev[:6])):
            w = self._icp(cloud, pts, nrm, wrist_matrix(prev))
            best = self._score(w, surf, pts, nrm, cloud, d, "previous")
            best.hypotheses = 1
        if best is None or best.score < p.retry_score:
            hyps = initial_hypotheses(d, m, intr, self.model, p.inplane_deg)
            n_tried = best.hypotheses if best is not None else 0
            for name, w0 in hyps:
                w = self._icp(cloud, pts, nrm, w0, stages=p.stages[:2])
                r = self._score(w, surf, pts, nrm, cloud, d, name)
                n_tried += 1
                if best is None or r.score > best.score:
                    best = r
            if best is not None and best.init != "previous":
                w = self._icp(cloud, pts, nrm, wrist_matrix(best.pose), stages=p.stages[-1:])
                best = self._score(w, surf, pts, nrm, cloud, d, best.init)
            best.hypotheses = n_tried
        tm["icp"] = (time.perf_counter() - t1) * 1e3
        if p.refine:
            from dbtools.annotate.refine import refine_angles

            t2 = time.perf_counter()
            sel = self._select(cloud, wrist_matrix(best.pose))
            pose = refine_angles(best.pose, cloud[sel], m, intr, self.model, p.refine,
                                 np.deg2rad(p.refine_bound_deg))
            surf2 = HandSurface.from_angles(pose[6:], self.model)
            pts2, nrm2, _ = surf2.sample(p.spacing_mm)
            r = self._score(wrist_matrix(pose), surf2, pts2, nrm2, cloud, d, best.init, angles=pose[6:])
            r.hypotheses = best.hypotheses
            if r.score >= best.score - 0.02:
                best = r
            tm["refine"] = (time.perf_counter() - t2) * 1e3
        best.mask = m
        best.flags |= self._flags(best)
        if best.flags:
            best.message = "; ".join(flag_names(best.flags))
        tm["total"] = (time.perf_counter() - t0) * 1e3
        best.timings_ms = tm
        return best

    # ------------------------------------------------------------------ steps
    def _segment(self, d: np.ndarray) -> np.ndarray:
        """The nearest silhouette (uint8 0/1, full size), computed every ``seg_stride`` pixels."""
        k = max(1, int(self.params.seg_stride))
        small = nearest_silhouette(d[::k, ::k] * 1e-3, self.params.tau_m, fill_holes=False,
                                   min_pixels=max(1, 30 // (k * k)))
        if k == 1:
            return small
        out = np.zeros(d.shape, np.uint8)
        out[::k, ::k] = small
        return out

    def _cloud(self, d: np.ndarray, m: np.ndarray, strided: bool) -> np.ndarray:
        """Back-projected mask pixels (N, 3) mm, thinned on a pixel grid to <= max_points."""
        vs, us = np.nonzero(m)
        n = len(vs)
        k = max(1, int(self.params.seg_stride)) if strided else 1
        if n > self.params.max_points:
            step = k * int(np.ceil(np.sqrt(n / self.params.max_points)))
            keep = (vs % step == 0) & (us % step == 0)
            vs, us = vs[keep], us[keep]
        z = d[vs, us].astype(np.float64)
        intr = self.intrinsics
        return np.stack([(us - intr.cx) * z / intr.fx, (vs - intr.cy) * z / intr.fy, z], 1)

    def _select(self, cloud: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        """Data points kept for the fit at this wrist estimate: ahead of the wrist line, near the hand."""
        q = (cloud - wrist[:3, 3]) @ wrist[:3, :3]
        p = self.params
        return (q[:, 1] > p.wrist_cut_mm) & ((q * q).sum(1) < p.crop_mm**2)

    def _visible(self, pts: np.ndarray, nrm: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        pc = pts @ wrist[:3, :3].T + wrist[:3, 3]
        nc = nrm @ wrist[:3, :3].T
        return (nc * pc).sum(1) < 0.2 * np.linalg.norm(pc, axis=1)

    def _icp(self, cloud: np.ndarray, pts: np.ndarray, nrm: np.ndarray, wrist0: np.ndarray,
             stages=None) -> np.ndarray:
        """Coarse-to-fine point-to-plane ICP; returns the fitted 4x4 wrist (hand -> camera)."""
        p = self.params
        wrist = wrist0.copy()
        for dmax, k in stages or p.stages:
            sel = self._select(cloud, wrist)
            vis = self._visible(pts, nrm, wrist)
            if sel.sum() < p.min_points // 2 or vis.sum() < 50:
                break
            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[sel]))
            tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[vis]))
            tgt.normals = o3d.utility.Vector3dVector(nrm[vis])
            est = _reg.TransformationEstimationPointToPlane(_reg.TukeyLoss(k=float(k)))
            crit = _reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                               max_iteration=p.icp_iterations)
            res = _reg.registration_icp(src, tgt, float(dmax), _rigid_inverse(wrist), est, crit)
            if len(res.correspondence_set) < 10:
                break
            wrist = _rigid_inverse(np.asarray(res.transformation))
        return wrist

    def _score(self, wrist: np.ndarray, surf: HandSurface, pts: np.ndarray, nrm: np.ndarray,
               cloud: np.ndarray, d: np.ndarray, init: str, angles: np.ndarray | None = None) -> FitResult:
        p = self.params
        intr = self.intrinsics
        sel = self._select(cloud, wrist)
        q = (cloud[sel] - wrist[:3, 3]) @ wrist[:3, :3]
        dist = np.abs(surf.distance(q)) if len(q) else np.zeros(0)
        explained = float(np.mean(dist < p.inlier_mm)) if len(dist) else 0.0
        near = dist[dist < 2 * p.inlier_mm]
        residual = float(np.sqrt(np.mean(near**2))) if len(near) else float("inf")
        # model -> data: visible model surface against the observed depth
        vis = self._visible(pts, nrm, wrist)
        pc = pts[vis] @ wrist[:3, :3].T + wrist[:3, 3]
        coverage = 0.0
        if len(pc):
            uv = intr.project(pc)
            u = np.round(uv[:, 0]).astype(int)
            v = np.round(uv[:, 1]).astype(int)
            inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height) & (pc[:, 2] > 0)
            obs = np.zeros(len(pc))
            obs[inside] = d[v[inside], u[inside]]
            diff = obs - pc[:, 2]
            good = (obs > 0) & (np.abs(diff) < p.agree_mm)
            bad = ((obs > 0) & (diff > p.agree_mm)) | ~inside  # model floats in free space / off image
            n = good.sum() + bad.sum()
            coverage = float(good.sum() / n) if n else 0.0
        pose = pose_from_matrix(wrist, surf.angles if angles is None else angles)
        joints = surf.joints @ wrist[:3, :3].T + wrist[:3, 3]
        return FitResult(pose=pose, joints=joints, residual_mm=residual, coverage=coverage,
                         explained=explained, n_points=int(sel.sum()), init=init)

    def _flags(self, r: FitResult) -> int:
        p = self.params
        f = 0
        if r.n_points < p.min_points:
            f |= FLAG_FEW_POINTS
        if not (r.residual_mm <= p.max_residual_mm):
            f |= FLAG_HIGH_RESIDUAL
        if r.coverage < p.min_coverage:
            f |= FLAG_LOW_COVERAGE
        if r.explained < p.min_explained:
            f |= FLAG_LOW_EXPLAINED
        return f

    def with_params(self, **kw) -> "HandFitter":
        """A copy with some ``FitParams`` changed."""
        return HandFitter(self.intrinsics, self.model, replace(self.params, **kw), self.depth_scale_mm)

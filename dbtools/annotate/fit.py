"""Fit the global wrist pose (6 DoF) of the glove-posed hand model to one depth frame.

``HandFitter(intrinsics).fit(depth, angles, prev=None)`` runs:

1. segmentation: the shared nearest silhouette (``dbtools.silhouette``), or a
   mask given by the caller (e.g. ``dbtools.handseg.HandExtractor``);
2. the hand point cloud: the silhouette's pixels back-projected with the
   intrinsics (mm), thinned to at most ``max_points`` (zero depth is no reading
   and never becomes a point);
3. tracking: the previous frame's fitted pose, when given, initialises the
   ICP; when that fit scores below ``retry_score`` or is flagged (including
   ``implausible``), the initial search runs as well and the better one is
   kept (a search result far from the track must be clearly better);
4. the initial search: hypotheses from the silhouette
   (``dbtools.annotate.init``: palm centre from the inscribed circle and
   depth, orientation from principal axes, both palm facings, both ends of
   the arm blob, a few in-plane angles);
5. coarse-to-fine point-to-plane ICP (open3d ``registration_icp`` with
   ``TransformationEstimationPointToPlane(TukeyLoss)``) from the data to the
   model surface of that frame's joint angles.  Before every stage the data is
   re-selected in the current hand frame: points behind the wrist line (the
   forearm) and beyond ``crop_mm`` from the wrist are dropped, and the model
   target keeps only the surface facing the camera;
6. scoring: ``coverage`` (fraction of the visible model surface whose depth
   agrees with the observed depth, among the surface that the depth says
   anything about: model surface in front of farther depth, or off the
   image, counts against; a missing reading, wherever it is, and occlusion
   do not count, see ``depth_evidence``) times ``explained_wide`` (fraction
   of the points ahead of the wrist within ``wide_mm`` that lie within
   ``inlier_mm`` of the model); candidates of one frame are ranked
   plausible-first, then by that score weighted by the share of the frame's
   cloud they explain (``support``);
7. optional bounded refinement of a few joint angles around the glove's
   values (``dbtools.annotate.refine``);
8. quality flags (``FLAG_*``) from the residual, coverage, point count and the
   silhouette checks of ``dbtools.annotate.quality`` (``implausible``: the
   model's surface or fingertips leave the silhouette, or the arm leaves the
   image ahead of the hand).

All lengths are millimetres, camera optical frame.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from dbtools.annotate.init import initial_hypotheses, palm_centre_hand
from dbtools.annotate.quality import (
    SilhouetteMap,
    outside_evidence,
    outside_fraction,
    tip_distances_mm,
)
from dbtools.annotate.result import (  # noqa: F401  (re-exported: the fit's public names)
    EXCLUDE_FLAGS,
    FLAG_ALIGNED_EXCLUDED,
    FLAG_FEW_POINTS,
    FLAG_HIGH_RESIDUAL,
    FLAG_IMPLAUSIBLE,
    FLAG_LOW_COVERAGE,
    FLAG_LOW_EXPLAINED,
    FLAG_NAMES,
    FLAG_NO_ANGLES,
    FLAG_NO_HAND,
    FLAG_OUTLIER,
    FitParams,
    FitResult,
    flag_names,
    rank,
)
from dbtools.annotate.surface import HandSurface, palm_sample_count
from dbtools.camera import Intrinsics
from dbtools.fk import wrist_matrix
from dbtools.handmodel import DEFAULT_MODEL, N_ANGLES, N_POSE, HandModel
from dbtools.silhouette import SegmentationError, nearest_silhouette

_reg = o3d.pipelines.registration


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


def _far_side(d: np.ndarray, fatten_px: float, jump_mm: float):
    """``(band, far)``: the pixels within ``fatten_px`` of a surface more than ``jump_mm``
    farther, and the deepest reading within that radius; ``(None, None)`` below 1 px."""
    r = int(round(fatten_px))
    if r < 1:
        return None, None
    d = np.asarray(d, dtype=np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    far = cv2.dilate(d, k)
    return (d > 0) & (far > d + np.float32(jump_mm)), far


def fattened_edge(d: np.ndarray, fatten_px: float, jump_mm: float) -> np.ndarray:
    """Pixels (H, W) bool within ``fatten_px`` of a surface more than ``jump_mm`` farther.

    A stereo camera's matching window straddling a depth edge matches the nearer
    surface, so the nearer side bleeds about half the window into the farther side:
    these pixels carry the hand's depth where the background is (the hand's own edge
    pixels see only fattened, near pixels within the radius and are not found).  A
    missing reading is not a farther surface, so the band on the hand's left, which
    borders the occlusion shadow, is not found either: filling the shadow with the reading
    left of it, as a rectified pair would explain it, also takes lost fingertips for
    shadow (it shortened a simulated subject's little finger by 2 mm)."""
    band, _ = _far_side(d, fatten_px, jump_mm)
    return np.zeros(np.shape(d), bool) if band is None else band


def unfattened(d: np.ndarray, fatten_px: float, jump_mm: float) -> np.ndarray:
    """``d`` (H, W) mm with the fattened band (``fattened_edge``) given back the farther
    side's reading (the deepest within ``fatten_px``): what the camera would have read there
    without the matcher's bleeding.  Over the background that takes the band out of the hand
    (a model part there is outside it, in front of free space); over a farther part of the
    hand (a finger before the palm) it gives the band that part's depth, where the nearer
    finger's surface is not."""
    band, far = _far_side(d, fatten_px, jump_mm)
    return d if band is None else np.where(band, far, np.asarray(d, dtype=np.float32))


def _reproducible(wrist: np.ndarray) -> np.ndarray:
    """The ICP's wrist rounded to 1e-9 (rotation) and 1e-6 mm (translation).

    open3d sums the ICP's normal equations in threads, in an order that differs between runs,
    so the same frame's wrist differs in its last bits (~1e-13 mm); the steps after it (the
    angle refinement, the calibration's solve) can carry such differences into answers that
    differ by a tenth of a millimetre.  Rounded far below any physical size, the same session
    gives the same annotations on every run.
    """
    out = np.array(wrist, dtype=np.float64)
    out[:3, :3] = np.round(out[:3, :3], 9)
    out[:3, 3] = np.round(out[:3, 3], 6)
    return out


#: the least share of the visible model surface about which the depth must say something
#: (agree or disagree, ``depth_evidence``) for ``coverage`` to be the agreeing share of that
#: part alone; below it the shortfall counts as unconfirmed.  A right fit has about half its
#: visible samples measured (the rest: the far side of the fingers, hidden by their near
#: side, and holes); a model lying behind the hand's surface, all of it hidden, must not
#: score 1 on the few samples that happen to agree
MIN_EVIDENCE = 0.25


def coverage_fraction(
    good: np.ndarray, bad: np.ndarray, min_evidence: float = MIN_EVIDENCE
) -> float:
    """The share of model samples the depth confirms among those it says anything about.

    Parameters
    ----------
    good, bad : (N,) bool over the visible model samples: confirmed by the depth, contradicted
        by it (neither: unknown, e.g. no reading).
    min_evidence : the denominator is at least this share of N.

    Returns
    -------
    ``good / max(good + bad, min_evidence * N)`` in 0..1 (0 for no samples).
    """
    g, b = np.asarray(good, bool), np.asarray(bad, bool)
    if g.shape != b.shape or g.ndim != 1:
        raise ValueError(f"good and bad must be (N,) alike, got {g.shape} and {b.shape}")
    if np.any(g & b):
        raise ValueError("a sample cannot be both confirmed and contradicted")
    den = max(float(g.sum() + b.sum()), float(min_evidence) * len(g))
    return float(g.sum() / den) if den > 0 else 0.0


def depth_evidence(z_mm: np.ndarray, obs_mm: np.ndarray, agree_mm: float) -> np.ndarray:
    """What the observed depth says about model surface points: +1 there, -1 not there, 0 unknown.

    Parameters
    ----------
    z_mm : (N,) depth of the model's surface points along the camera's rays, mm.
    obs_mm : (N,) the reading at each point's pixel, mm (0 = no reading).
    agree_mm : tolerance of the depth agreement, mm.

    Returns
    -------
    (N,) int8: +1 where the reading lies within ``agree_mm`` of the point (the surface is
    seen there); -1 where it lies more than ``agree_mm`` behind the point (the camera
    sees through the place where the model puts the surface: measured free space);
    0 where there is no reading or the reading is more than ``agree_mm`` in front (the
    point is occluded).

    A missing reading is no measurement: a stereo camera reads 0 where its matching
    fails (occlusion shadows beside a nearer object, low-texture blobs, fingers too thin
    for the matching window, edge dropout), a structured-light one where the pattern
    does not come back (beyond range, dark or grazing surfaces).  Such a pixel may hold
    the hand as well as the background, so it counts neither way; only a reading
    behind the model is evidence against it.  Whether the model lies over nothing at
    all is the silhouette checks' question (``quality.outside_evidence``).
    """
    z = np.asarray(z_mm, dtype=np.float64)
    obs = np.asarray(obs_mm, dtype=np.float64)
    if z.shape != obs.shape or z.ndim != 1:
        raise ValueError(f"z_mm and obs_mm must be (N,) alike, got {z.shape} and {obs.shape}")
    read = obs > 0
    diff = obs - z
    out = np.zeros(z.shape, np.int8)
    out[read & (np.abs(diff) < agree_mm)] = 1
    out[read & (diff > agree_mm)] = -1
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

    def __init__(
        self,
        intrinsics: Intrinsics,
        model: HandModel = DEFAULT_MODEL,
        params: FitParams | None = None,
        depth_scale_mm: float | None = None,
    ) -> None:
        self.intrinsics = intrinsics
        self.model = model
        self.params = params if params is not None else FitParams()
        self.depth_scale_mm = depth_scale_mm

    # ------------------------------------------------------------------ public
    def fit(
        self,
        depth: np.ndarray,
        angles: np.ndarray,
        prev: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        search: bool = False,
    ) -> FitResult:
        """Fit one frame.

        Parameters
        ----------
        depth : (H, W) depth image (unit: see ``depth_scale_mm``), 0 = no reading.
        angles : (21,) joint angles from the glove (radians), the model's shape prior.
        prev : (27,) the previous frame's fitted pose (its wrist part initialises the fit), or None.
        mask : optional (H, W) hand mask; default the nearest silhouette.
        search : run the initial search even when the tracked fit is good (a periodic re-check
            that catches a plausible but wrong track; the jump margin still protects the track).

        Returns
        -------
        FitResult (never raises for a bad frame: a failed frame carries flags and a message).
        """
        p = self.params
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        intr = self.intrinsics
        ang = np.asarray(angles, dtype=np.float64)
        if ang.shape != (N_ANGLES,) or not np.all(np.isfinite(ang)):
            return FitResult.failed(FLAG_NO_ANGLES, "no finite joint angles for this frame")
        d = self.depth_mm(depth)
        if d.shape != (intr.height, intr.width):
            raise ValueError(
                f"depth is {d.shape[1]}x{d.shape[0]} but the intrinsics are "
                f"{intr.width}x{intr.height}"
            )
        try:
            m, sil = self._silhouette(d, mask)
        except SegmentationError as e:
            return FitResult.failed(FLAG_NO_HAND, f"no hand: {e}")
        m = m & (d > 0)
        cloud = self._cloud(d, m, strided=mask is None)
        tm["segment"] = (time.perf_counter() - t0) * 1e3
        if len(cloud) < p.min_points:
            msg = f"only {len(cloud)} depth points on the hand"
            return FitResult.failed(FLAG_FEW_POINTS, msg, len(cloud))
        surf = HandSurface.from_angles(ang, self.model)
        pts, nrm, _ = surf.sample(p.spacing_mm)
        t1 = time.perf_counter()
        ctx = (surf, pts, nrm, cloud, d, sil)
        tracked = None
        if prev is not None and np.all(np.isfinite(prev[:6])):
            w = self._icp(cloud, pts, nrm, wrist_matrix(prev))
            tracked = self._score(w, *ctx, "previous")
            tracked.flags = self._flags(tracked)
            tracked.hypotheses = 1
        best = tracked
        if search or tracked is None or tracked.score < p.retry_score or tracked.flags:
            best = self._search(ctx, m, tracked, prev)
        if p.polish_mm > 0 and np.all(np.isfinite(best.pose)):
            best = self._polish(best, ctx)
        tm["icp"] = (time.perf_counter() - t1) * 1e3
        if p.refine:
            from dbtools.annotate.refine import refine_angles

            t2 = time.perf_counter()
            sel = self._select(cloud, wrist_matrix(best.pose))
            pose = refine_angles(
                best.pose,
                cloud[sel],
                m,
                intr,
                self.model,
                p.refine,
                np.deg2rad(p.refine_bound_deg),
                common_abd_deg=p.refine_common_abd_deg,
                depth=d,
                surface_weight=p.refine_surface_weight,
                prior_sigma=np.deg2rad(p.refine_prior_deg) if p.refine_prior_deg > 0 else None,
                self_occlusion=p.refine_self_occlusion,
            )
            surf2 = HandSurface.from_angles(pose[6:], self.model)
            pts2, nrm2, _ = surf2.sample(p.spacing_mm)
            r = self._score(
                wrist_matrix(pose), surf2, pts2, nrm2, cloud, d, sil, best.init, angles=pose[6:]
            )
            r.hypotheses = best.hypotheses
            r.flags = self._flags(r)
            ref = max(r.support, best.support)
            # a refinement may not raise a quality flag the rigid fit did not have
            if rank(r, ref) >= rank(best, ref, -0.02) and not (r.flags & ~best.flags):
                best = r
            tm["refine"] = (time.perf_counter() - t2) * 1e3
        best.mask = m
        best.flags = self._flags(best)
        if best.flags:
            best.message = "; ".join(flag_names(best.flags))
        tm["total"] = (time.perf_counter() - t0) * 1e3
        best.timings_ms = tm
        return best

    def evaluate(
        self, depth: np.ndarray, pose: np.ndarray, mask: np.ndarray | None = None
    ) -> FitResult:
        """Score and flag a given pose (27,) on a frame without fitting it (checks annotations,
        e.g. a pose from another tool).  Same scores and flags as ``fit``'s result."""
        d = self.depth_mm(depth)
        pose = np.asarray(pose, dtype=np.float64)
        try:
            m, sil = self._silhouette(d, mask)
        except SegmentationError as e:
            return FitResult.failed(FLAG_NO_HAND, f"no hand: {e}")
        m = m & (d > 0)
        cloud = self._cloud(d, m, strided=mask is None)
        surf = HandSurface.from_angles(pose[6:], self.model)
        pts, nrm, _ = surf.sample(self.params.spacing_mm)
        r = self._score(wrist_matrix(pose), surf, pts, nrm, cloud, d, sil, "given")
        r.flags = self._flags(r)
        r.message = "; ".join(flag_names(r.flags))
        return r

    def _search(
        self, ctx, m: np.ndarray, tracked: FitResult | None, prev: np.ndarray | None
    ) -> FitResult:
        """The initial search (hypotheses from the silhouette), arbitrated against the tracked fit."""
        p = self.params
        surf, pts, nrm, cloud, d, sil = ctx
        hyps = initial_hypotheses(d, m, self.intrinsics, self.model, p.inplane_deg)
        cands = []
        for name, w0 in hyps:
            w = self._icp(cloud, pts, nrm, w0, stages=p.stages[:2], cut=p.score_cut_mm)
            r = self._score(w, *ctx, name)
            r.flags = self._flags(r)
            cands.append(r)
        n_tried = len(hyps) + (tracked is not None)
        ref = max(
            [c.support for c in cands] + ([tracked.support] if tracked is not None else []),
            default=0.0,
        )
        # the best few after the coarse stages get the fine stage too, then compete: a coarse
        # fit of the right hand can still be a finger's width off and score below a
        # self-consistent wrong one (the hand laid onto the forearm's far end)
        top = sorted(cands, key=lambda c: rank(c, ref), reverse=True)[: max(1, p.search_keep)]
        fine = []
        for c in top:
            w = self._icp(
                cloud, pts, nrm, wrist_matrix(c.pose), stages=p.stages[-1:], cut=p.score_cut_mm
            )
            r = self._score(w, *ctx, c.init)
            r.flags = self._flags(r)
            fine.append(r)
        found = None
        if fine:
            ref = max([ref] + [c.support for c in fine])
            found = max(fine, key=lambda c: rank(c, ref))
        best = found
        if tracked is not None:
            if found is None:
                best = tracked
            else:
                margin = 0.0
                jump = float(np.linalg.norm(found.pose[3:6] - prev[3:6]))
                if not tracked.flags & FLAG_IMPLAUSIBLE and jump > p.jump_mm:
                    # a jump away from the track must be clearly better, the more so the farther
                    margin = p.jump_margin * min(jump / p.jump_mm, 3.0)
                best = found if rank(found, ref) > rank(tracked, ref, margin) else tracked
        if best is None:  # no hypothesis at all (a degenerate silhouette)
            best = FitResult.failed(FLAG_NO_HAND, "no initial pose from the silhouette")
        best.hypotheses = n_tried
        return best

    def _polish(self, best: FitResult, ctx) -> FitResult:
        """Restarts around the chosen fit: the wrist shifted by +-``polish_mm`` along the
        hand's width and length and turned by +-``polish_deg`` about the palm normal, each
        refitted by the full ICP; the best-ranked one is kept.  ICP from one start stops in
        the nearest minimum, and a flexed hand's palm centre (where the hypotheses start)
        is uncertain by about a finger's width."""
        p = self.params
        surf, pts, nrm, cloud, d, sil = ctx
        w0 = wrist_matrix(best.pose)
        centre = w0[:3, :3] @ palm_centre_hand(self.model) + w0[:3, 3]
        cands = [best]
        starts = [np.array([s * p.polish_mm, 0, 0]) for s in (-1, 1)]
        starts += [np.array([0, s * p.polish_mm, 0]) for s in (-1, 1)]
        for off in starts:
            w = w0.copy()
            w[:3, 3] += w0[:3, :3] @ off
            cands.append((w, "shift"))
        for s in (-1, 1):
            rz = Rotation.from_rotvec(w0[:3, :3][:, 2] * np.deg2rad(s * p.polish_deg)).as_matrix()
            w = w0.copy()
            w[:3, :3] = rz @ w0[:3, :3]
            w[:3, 3] = rz @ (w0[:3, 3] - centre) + centre
            cands.append((w, "turn"))
        out = [best]
        for w, _k in cands[1:]:
            wf = self._icp(cloud, pts, nrm, w, stages=p.stages[1:])
            r = self._score(wf, *ctx, best.init)
            r.flags = self._flags(r)
            out.append(r)
        ref = max(c.support for c in out)
        pick = max(out, key=lambda c: rank(c, ref))
        pick.hypotheses = best.hypotheses
        return pick

    def depth_mm(self, depth: np.ndarray) -> np.ndarray:
        """The depth image as float32 mm (0 = no reading), with a stereo camera's fattened band
        given back the farther side's reading (``unfattened``, ``FitParams.edge_fatten_px``)."""
        d = _as_mm(depth, self.depth_scale_mm)
        p = self.params
        return unfattened(d, p.edge_fatten_px, p.edge_jump_mm) if p.edge_fatten_px > 0 else d

    def cloud_of(self, d: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The hand's points (N, 3) mm of a mask (as ``fit`` thins them) on mm depth ``d``."""
        return self._cloud(d, (np.asarray(mask) > 0) & (d > 0), strided=True)

    def select(self, cloud: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        """Boolean (N,): the points ``fit`` uses at this wrist (4x4): ahead of it, near the hand."""
        return self._select(cloud, wrist)

    # ------------------------------------------------------------------ steps
    def _silhouette(
        self, d: np.ndarray, mask: np.ndarray | None
    ) -> tuple[np.ndarray, SilhouetteMap]:
        """The hand mask (H, W) uint8 and its ``SilhouetteMap``: the nearest silhouette, or the
        caller's ``mask`` cleaned by depth.  Raises SegmentationError when there is no hand."""
        k = max(1, int(self.params.seg_stride))
        if mask is None:
            small = self._segment_small(d)
            return self._upsample(small, d.shape), SilhouetteMap(small, k, d.shape)
        m = self._given_mask(mask, d)
        return m, SilhouetteMap.from_full(m, k)

    def _segment_small(self, d: np.ndarray) -> np.ndarray:
        """The nearest silhouette (uint8 0/1) of the depth sampled every ``seg_stride`` pixels."""
        k = max(1, int(self.params.seg_stride))
        return nearest_silhouette(
            d[::k, ::k] * 1e-3,
            self.params.tau_m,
            fill_holes=False,
            min_pixels=max(1, 30 // (k * k)),
        )

    def _given_mask(self, mask: np.ndarray, d: np.ndarray) -> np.ndarray:
        """A caller's mask (H, W) as uint8 0/1, kept to its pixels within ``tau_m`` behind its nearest
        ones (a mask made on filtered depth can hold stray far pixels at the hand's edges)."""
        m = (np.asarray(mask) > 0).astype(np.uint8)
        if m.shape != d.shape:
            raise ValueError(
                f"mask is {m.shape[1]}x{m.shape[0]} but the depth is {d.shape[1]}x{d.shape[0]}"
            )
        z = d[(m > 0) & (d > 0)]
        if len(z) > 20:
            zmin = float(np.partition(z, 10)[10])
            m &= (d <= zmin + 1000.0 * self.params.tau_m).astype(np.uint8)
        return m

    def _upsample(self, small: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """A strided mask back on the full grid (only the sampled pixels set)."""
        k = max(1, int(self.params.seg_stride))
        if k == 1:
            return small
        out = np.zeros(shape, np.uint8)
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
        return self.intrinsics.backproject(us, vs, z)

    def _select(self, cloud: np.ndarray, wrist: np.ndarray, cut: float | None = None) -> np.ndarray:
        """Data points kept for the fit at this wrist estimate: ahead of the wrist line (``cut``,
        default ``wrist_cut_mm``), near the hand."""
        q = (cloud - wrist[:3, 3]) @ wrist[:3, :3]
        p = self.params
        c = p.wrist_cut_mm if cut is None else cut
        return (q[:, 1] > c) & ((q * q).sum(1) < p.crop_mm**2)

    def _visible(self, pts: np.ndarray, nrm: np.ndarray, wrist: np.ndarray) -> np.ndarray:
        pc = pts @ wrist[:3, :3].T + wrist[:3, 3]
        nc = nrm @ wrist[:3, :3].T
        return (nc * pc).sum(1) < 0.2 * np.linalg.norm(pc, axis=1)

    def _icp(
        self,
        cloud: np.ndarray,
        pts: np.ndarray,
        nrm: np.ndarray,
        wrist0: np.ndarray,
        stages=None,
        cut: float | None = None,
    ) -> np.ndarray:
        """Coarse-to-fine point-to-plane ICP; returns the fitted 4x4 wrist (hand -> camera)."""
        p = self.params
        wrist = wrist0.copy()
        centre = palm_centre_hand(self.model)
        for dmax, k in stages or p.stages:
            sel = self._select(cloud, wrist, cut)
            vis = self._visible(pts, nrm, wrist)
            if sel.sum() < p.min_points // 2 or vis.sum() < 50:
                break
            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud[sel]))
            tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[vis]))
            tgt.normals = o3d.utility.Vector3dVector(nrm[vis])
            est = _reg.TransformationEstimationPointToPlane(_reg.TukeyLoss(k=float(k)))
            crit = _reg.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=p.icp_iterations
            )
            res = _reg.registration_icp(src, tgt, float(dmax), _rigid_inverse(wrist), est, crit)
            if len(res.correspondence_set) < max(10, int(sel.sum()) // 4):
                break  # too few correspondences: the point-to-plane step is ill-conditioned
            new = _reproducible(_rigid_inverse(np.asarray(res.transformation)))
            if (
                np.linalg.norm((new[:3, :3] - wrist[:3, :3]) @ centre + new[:3, 3] - wrist[:3, 3])
                > 3.0 * dmax + 20.0
            ):
                break  # a stage cannot move the palm this far: a degenerate solve, keep the estimate
            wrist = new
        return wrist

    def _score(
        self,
        wrist: np.ndarray,
        surf: HandSurface,
        pts: np.ndarray,
        nrm: np.ndarray,
        cloud: np.ndarray,
        d: np.ndarray,
        sil: SilhouetteMap,
        init: str,
        angles: np.ndarray | None = None,
    ) -> FitResult:
        p = self.params
        intr = self.intrinsics
        if sil.border is None:
            sil.border = sil.border_points(d, intr)
        border = sil.border
        q = (cloud - wrist[:3, 3]) @ wrist[:3, :3]
        r2 = (q * q).sum(1)
        ahead = q[:, 1] > p.score_cut_mm
        wide = ahead & (r2 < p.wide_mm**2)
        sel = wide & (r2 < p.crop_mm**2)
        dist_w = np.abs(surf.distance(q[wide])) if wide.any() else np.zeros(0)
        dist = dist_w[sel[wide]]
        explained = float(np.mean(dist < p.inlier_mm)) if len(dist) else 0.0
        explained_wide = float(np.mean(dist_w < p.inlier_mm)) if len(dist_w) else 0.0
        support = float(np.sum(dist_w < p.inlier_mm) / max(1, len(cloud)))
        near = dist[dist < 2 * p.inlier_mm]
        residual = float(np.sqrt(np.mean(near**2))) if len(near) else float("inf")
        # model -> data: visible model surface against the observed depth and silhouette
        vis = self._visible(pts, nrm, wrist)
        palm = np.arange(len(pts))[vis] < palm_sample_count(surf.model, p.spacing_mm)
        pc = pts[vis] @ wrist[:3, :3].T + wrist[:3, 3]
        coverage, coverage_palm, outside = 0.0, 0.0, 1.0
        if len(pc):
            uv = intr.project(pc)
            u = np.round(uv[:, 0]).astype(int)
            v = np.round(uv[:, 1]).astype(int)
            inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height) & (pc[:, 2] > 0)
            obs = np.zeros(len(pc))
            obs[inside] = d[v[inside], u[inside]]
            hole = np.zeros(len(pc))
            hole[inside] = sil.holes(d)[v[inside], u[inside]]
            sil_ev = outside_evidence(
                sil.distance_px(uv), pc[:, 2], obs, hole, intr, p.free_tol_mm, p.agree_mm, p.hole_px
            )
            ev = depth_evidence(pc[:, 2], obs, p.agree_mm)
            good = inside & (ev > 0)
            # model floats in front of farther depth, or off the image; no reading is no evidence
            # (a stereo hole or a lost fingertip beside the silhouette is not free space)
            bad = (inside & (ev < 0)) | ~inside
            coverage = coverage_fraction(good, bad)
            coverage_palm = coverage_fraction(good[palm], bad[palm])
            # over the hand, or free space (a reading behind, deep in a no-reading area, off the
            # image); a missing reading beside what the camera sees is no evidence either way
            outside = outside_fraction(inside & (sil_ev > 0), ~inside | (sil_ev < 0))
        pose = pose_from_matrix(wrist, surf.angles if angles is None else angles)
        joints = surf.joints @ wrist[:3, :3].T + wrist[:3, 3]
        tips = tip_distances_mm(joints, sil, intr, d, p.agree_mm, p.hole_px)
        exit_ahead = 0.0
        if len(border):
            exit_ahead = float(
                np.mean(((border - wrist[:3, 3]) @ wrist[:3, :3])[:, 1] > p.score_cut_mm)
            )
        return FitResult(
            pose=pose,
            joints=joints,
            residual_mm=residual,
            coverage=coverage,
            explained=explained,
            explained_wide=explained_wide,
            coverage_palm=coverage_palm,
            support=support,
            outside=outside,
            tip_out_mm=float(np.max(tips)),
            exit_ahead=exit_ahead,
            n_points=int(sel.sum()),
            init=init,
        )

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
        if (
            r.outside > p.max_outside
            or not (r.tip_out_mm <= p.max_tip_out_mm)
            or r.exit_ahead > 0.5
        ):
            f |= FLAG_IMPLAUSIBLE
        return f

"""Flags, settings and results of the annotation fit (``dbtools.annotate.fit``).

``FLAG_*`` bits (every one makes a frame a failed fit, excluded from database
builds by default), ``FitParams`` (all settings, lengths in mm), ``FitResult``
(one frame's fit with its quality measures) and ``rank`` (how candidate fits
of one frame are compared).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dbtools.handmodel import N_POINTS, N_POSE

FLAG_NO_HAND = 1  # segmentation found no hand (no fit)
FLAG_FEW_POINTS = 2  # too few depth points on the hand
FLAG_HIGH_RESIDUAL = 4  # data-to-model residual above max_residual_mm
FLAG_LOW_COVERAGE = 8  # the model's visible surface disagrees with the depth
FLAG_LOW_EXPLAINED = 16  # too few silhouette points explained by the model
FLAG_NO_ANGLES = 32  # no (finite) joint angles for this frame
FLAG_ALIGNED_EXCLUDED = 64  # the aligned glove row is unusable (glove gap, outside glove)
FLAG_IMPLAUSIBLE = 128  # the model leaves the silhouette (flipped / rotated / on the forearm)
FLAG_OUTLIER = 256  # a wrong fit by the session's standard (``outliers``: residual, coverage, jump)
FLAG_NAMES = {
    FLAG_NO_HAND: "no_hand",
    FLAG_FEW_POINTS: "few_points",
    FLAG_HIGH_RESIDUAL: "high_residual",
    FLAG_LOW_COVERAGE: "low_coverage",
    FLAG_LOW_EXPLAINED: "low_explained",
    FLAG_NO_ANGLES: "no_angles",
    FLAG_ALIGNED_EXCLUDED: "aligned_excluded",
    FLAG_IMPLAUSIBLE: "implausible",
    FLAG_OUTLIER: "outlier",
}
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

    Tracking: the fit from the previous frame's pose is kept unless it scores
    below ``retry_score`` or is flagged; then the initial search runs too, and a
    search result whose wrist is more than ``jump_mm`` from the previous pose
    must score ``jump_margin`` better than the tracked fit (unless the tracked
    fit is implausible).  Silhouette checks (``quality``): a model point more
    than ``free_tol_mm`` outside the silhouette over free space (a reading
    behind it, or deep inside a no-reading area; a missing reading beside what
    the camera sees is unknown) is ``outside``; more than ``max_outside`` of the
    visible surface that the camera says anything about outside (at least
    ``quality.MIN_SILHOUETTE_EVIDENCE`` of it counted), or a fingertip more than
    ``max_tip_out_mm`` outside over free space, flags the fit ``implausible``.
    ``wide_mm`` is the radius (from the wrist) of the points that the model
    must explain for the score (``explained_wide``), wider than ``crop_mm`` so
    that a fit sitting on the forearm leaves the forearm's far part unexplained.
    """

    tau_m: float = 0.15
    seg_stride: int = 2
    max_points: int = 1200
    spacing_mm: float = 4.0
    crop_mm: float = 215.0
    wide_mm: float = 330.0
    #: data points behind this line (hand-frame y, mm) are the forearm and are left out: the
    #: model ends at the wrist joint (y = 0), so points it cannot represent, if kept, pull a
    #: short hand (a fist) down the arm, where they are explained by the palm's lower edge
    wrist_cut_mm: float = 0.0
    #: the same line for the score (which points the fit must explain, where the arm leaves
    #: the image) and for the initial search's ICP: a band of the wrist beyond the joint, so
    #: that a hand fitted onto the forearm, or facing the wrong way, leaves it unexplained,
    #: and a start from the silhouette far off keeps the hand's base (on the real SR305
    #: frames a search on the joint line alone loses it); tracking then fits from the joint
    score_cut_mm: float = -12.0
    stages: tuple[tuple[float, float], ...] = ((40.0, 25.0), (20.0, 12.0), (10.0, 6.0))
    icp_iterations: int = 12
    inlier_mm: float = 10.0
    agree_mm: float = 15.0
    free_tol_mm: float = 6.0
    max_residual_mm: float = 7.0
    min_coverage: float = 0.7
    min_explained: float = 0.8
    max_outside: float = 0.15
    max_tip_out_mm: float = 30.0
    #: how deep (px of the depth image, between pixel centres) inside a no-reading area a
    #: missing reading may hide the hand (``quality.outside_evidence``: unknown, not free
    #: space; deeper: free): 1.5 takes the pixels that touch a reading (the edge of what a
    #: stereo camera loses, a structured-light sensor's outline dropout); the SR305's
    #: beyond-range background between spread fingers is only a few pixels deep
    hole_px: float = 1.5
    min_points: int = 120
    retry_score: float = 0.6
    jump_mm: float = 60.0
    jump_margin: float = 0.1
    inplane_deg: tuple[float, ...] = (-30.0, 0.0, 30.0)
    #: initial-search hypotheses that get the fine ICP stage before the best is chosen
    search_keep: int = 3
    refine: tuple[str, ...] = ()
    refine_bound_deg: float = 15.0
    #: bound (deg) of the common MCP abduction turn the refinement may add (0: none)
    refine_common_abd_deg: float = 0.0
    #: the glove's expected error (deg), the prior of the refined angles (0: refine_bound_deg / 2)
    refine_prior_deg: float = 0.0
    #: weight of the visible-surface-against-depth term of the refinement (0: off; 0.5 helps
    #: on simulated depth but upsets the track on the SR305 open-palm frames)
    refine_surface_weight: float = 0.0
    #: the refinement's surface term leaves out model parts hidden by another part of the
    #: model (a fist's fingers under the palm): they carry no depth evidence
    refine_self_occlusion: bool = False
    #: restarts around the chosen fit (``HandFitter._polish``): wrist shifts (mm) and turns (deg)
    #: about the palm normal, each refitted; 0 = off
    polish_mm: float = 0.0
    polish_deg: float = 20.0
    #: the depth sensor's edge fattening (px of the depth image; stereo block matching bleeds
    #: the nearer side about half its window into the farther one, 0 for time-of-flight and
    #: structured light; ``dbtools.annotate.sensor``): pixels this close to a surface
    #: ``edge_jump_mm`` farther get that surface's reading before the fit (``fit.unfattened``)
    edge_fatten_px: float = 0.0
    edge_jump_mm: float = 25.0


@dataclass
class FitResult:
    """The fit of one frame.  ``pose`` (27,) is NaN when no fit was possible.

    ``joints`` (20, 3) mm camera frame; ``residual_mm`` RMS data-to-model distance of the
    points within 2 x inlier_mm; ``coverage``, ``explained``, ``explained_wide`` (the points
    ahead of the wrist within ``wide_mm``) and ``outside`` (visible model surface over free
    space) in 0..1; ``tip_out_mm`` the largest fingertip distance outside the silhouette;
    ``exit_ahead`` the fraction of the silhouette's image-border pixels ahead of the wrist
    (the arm leaves the picture ahead of the hand: the fit faces the wrong way);
    ``flags`` bit set of ``FLAG_*``; ``message`` says why a frame failed; ``timings_ms`` per stage.
    """

    pose: np.ndarray
    joints: np.ndarray
    residual_mm: float = float("nan")
    coverage: float = 0.0
    explained: float = 0.0
    explained_wide: float = 0.0
    coverage_palm: float = 0.0
    support: float = 0.0
    outside: float = 1.0
    exit_ahead: float = 0.0
    tip_out_mm: float = float("inf")
    n_points: int = 0
    flags: int = 0
    message: str = ""
    hypotheses: int = 0
    init: str = ""
    mask: np.ndarray | None = None
    timings_ms: dict = field(default_factory=dict)

    @classmethod
    def failed(cls, flags: int, message: str, n_points: int = 0) -> "FitResult":
        """A frame without a fit: NaN pose and joints, with its flags and the reason."""
        return cls(
            np.full(N_POSE, np.nan),
            np.full((N_POINTS, 3), np.nan),
            flags=flags,
            message=message,
            n_points=n_points,
        )

    @property
    def ok(self) -> bool:
        return (self.flags & EXCLUDE_FLAGS) == 0

    @property
    def score(self) -> float:
        """coverage x explained_wide, 0..1 (the hypothesis ranking)."""
        return self.coverage * self.explained_wide


def rank(r: FitResult, support_ref: float, margin: float = 0.0) -> tuple[bool, float]:
    """Ranking key of candidate fits of one frame: plausible ones first, then by
    ``score x sqrt(support / support_ref)`` (+ ``margin``).

    A fit on too few points (``FLAG_FEW_POINTS``) ranks with the implausible ones.
    ``support_ref`` is the largest support among the frame's candidates: a fit
    explaining only part of the hand cloud (a hand model over the forearm's
    tip, say) ranks below one explaining all of it, at equal score.
    """
    rel = np.sqrt(min(1.0, r.support / support_ref)) if support_ref > 0 else 0.0
    return (not (r.flags & (FLAG_IMPLAUSIBLE | FLAG_FEW_POINTS)), r.score * rel + margin)

"""Silhouette signatures (SIG paper, section 5): depth frame -> list of boundary segments.

Pipeline, every stage kept in ``SigResult`` for the debug view:
silhouette (``dbtools.silhouette``) -> inscribed circle -> boundary + polar
coordinates -> Algorithm 1 -> segments (φa, φb, φm, ρm, π, w) -> the arm (largest
w) removed, the wrist (middle of the arm segment) used as φ = 0, segments whose
peak lies within 0.2 of the wrist removed.

Cropped images: where the forearm leaves the frame, the boundary runs along the
image border. That straight cut is not a silhouette feature (its two corners
would become two local maxima and split the arm), so its pixels are given the
largest radius of the cut: the cut becomes one plateau and one arm segment.
When the longest cut is at least ``min_arm_cut`` radii long, the segment holding
it is the arm (the largest-w rule would pick two fingers cut by the top of a
tight crop instead) and the wrist is the middle of the cut; otherwise the
paper's rule (largest w) applies.

A signature is a float64 array (k, 7) with the columns ``SIG_COLUMNS``; φ are
fractions of a turn measured from the wrist, ρm and π in radii, w in turn·radii
(by default the measured area between the segment and the palm circle, ``SigParams.weight``),
z (depth-aware variant only) relative to the palm, negative = nearer, in palm radii or mm
(``SigParams.z_units``, ``z_ref``). ``docs/sig-ntu.md`` gives the evidence for each departure
from the paper and its measured effect.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from dbtools.handloc import HandLocParams, locate_hand, nominal_focal_px
from dbtools.silhouette import (
    SegmentationError,
    depth_to_metres,
    inscribed_circle,
    nearest_silhouette,
)
from recognizers.base import FrameError

from .boundary import Boundary, circ_diff, trace_boundary
from .persistence import segment_boundary, segments_from_labels

__all__ = [
    "SIG_COLUMNS",
    "SigParams",
    "Segment",
    "SigResult",
    "extract_signature",
    "empty_signature",
]

SIG_COLUMNS = ("phi_a", "phi_b", "phi_m", "rho_m", "pers", "w", "z")
PHI_A, PHI_B, PHI_M, RHO_M, PERS, W, Z = range(7)


@dataclass(frozen=True)
class SigParams:
    """Parameters of signature extraction (defaults: the paper's values)."""

    tau_m: float = 0.25  #: τD, depth band above Dmin, metres
    #: hand localisation: "paper" (largest component of the band, largest inscribed circle) or
    #: "geodesic" (``dbtools.handloc``: wrist-band gaps bridged, arm root found, palm centre within
    #: a hand length of the tip, forearm cut to a stub; its metric rules in ``handloc``)
    localise: str = "geodesic"
    handloc: HandLocParams = field(default_factory=HandLocParams)
    #: beyond the paper: where the localiser cut the forearm to a stub, the cut is treated like a
    #: crop's cut by the image border (one plateau; the segment holding it is the arm, the wrist
    #: is its middle) instead of taking the largest-w segment as the arm
    stub_cut_is_arm: bool = True
    #: beyond the paper (0 = the paper: a segment runs from valley to valley): a segment's angular
    #: support (φa, φb), and so its weight w, covers only its pixels that stand out of the palm
    #: circle by at least this many radii; the flat stretches of palm outline between fingers,
    #: whose valley position is arbitrary, no longer decide the EMD's angular distances
    support_above: float = 0.0
    #: how a segment's mass w is measured: "paper" (the rectangle (φb ⊖ φa)(ρm - 1) the paper
    #: uses to approximate the area between the segment and the palm circle) or "area" (that
    #: area itself, the sum over the segment's pixels of (ρ - 1)⁺ times their step in φ, in
    #: turn·radii like the rectangle): a thin finger beside a long flat stretch of palm outline
    #: is not given the mass of the whole stretch
    weight: str = "area"
    #: beyond the paper: the palm centre is searched only among silhouette pixels within this
    #: depth (m) of the nearest ones, so a wide forearm receding from the camera cannot take the
    #: inscribed circle (0 = the paper's plain maximum)
    palm_tau_m: float = 0.12
    tau_size: int = 5  #: pixels
    tau_pi: float = 0.1  #: radii
    tau_value: float = 0.1  #: radii
    wrist_exclusion: float = 0.2  #: turns; segments this close to the wrist are dropped
    min_boundary: int = 40  #: pixels; a shorter boundary cannot be segmented
    max_border_fraction: float = 0.45  #: outline on the image border beyond this = hand cut off
    min_arm_cut: float = (
        0.5  #: radii; a border cut at least this long is the forearm leaving the frame
    )
    depth_features: bool = False  #: fill column z (the depth-aware variant)
    #: units of column z: "mm" (depth offset from the palm in millimetres, compared in the EMD
    #: after division by ``EmdParams.z_scale``) or "radii" (the offset divided by the palm
    #: radius in metres at the palm's depth, r·Z/f: the units of ρ and π, so the depth term of
    #: the extra cost weighs a finger's reach towards the camera like its reach out of the palm
    #: in the image plane, at any distance and resolution)
    z_units: str = "radii"
    #: what column z is measured from: "median" (the median depth inside the palm circle),
    #: "plane" (the plane fitted by least squares to the depth inside the palm circle, so that
    #: a finger extended in the palm's plane has z = 0 however the whole hand is tilted) or
    #: "base" (z is the depth of the outer half of the segment's protrusion less the depth of
    #: its quarter next to the circle: how far the finger leans towards the camera along its
    #: own length; fingers folded in front of the palm, which fill the palm circle in most
    #: digit signs and pull the palm references nearer, do not enter it)
    z_ref: str = "base"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Segment:
    """One boundary segment (indices into the boundary, φ in the image frame)."""

    peak: int
    start: int
    end: int
    phi_a: float
    phi_b: float
    phi_m: float
    rho_m: float
    pers: float
    w: float
    on_border: bool = False


@dataclass
class SigResult:
    """Every intermediate of one extraction, for matching and for drawing."""

    mask: np.ndarray
    circle: tuple[float, float, float]
    boundary: Boundary
    labels: np.ndarray
    segments: list[Segment]
    arm: int  #: index into ``segments``
    wrist_phi: float  #: image-frame φ of the wrist
    kept: list[int] = field(default_factory=list)  #: indices into ``segments``, in signature order
    signature: np.ndarray = field(default_factory=lambda: empty_signature())


def empty_signature() -> np.ndarray:
    return np.zeros((0, len(SIG_COLUMNS)), np.float64)


def _border_runs(b: Boundary) -> list[np.ndarray]:
    """Runs of consecutive boundary pixels on the image border (index arrays, traversal order)."""
    ob = b.on_border
    if not ob.any() or ob.all():
        return []
    n = ob.size
    start = int(np.flatnonzero(~ob)[0])  # rotate so that index 0 is off the border
    idx = (np.arange(n) + start) % n
    o = ob[idx]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], o.astype(np.int8), [0]])))
    return [idx[a:e] for a, e in zip(edges[::2], edges[1::2], strict=True)]


def _flatten_border_runs(b: Boundary, runs: list[np.ndarray]) -> np.ndarray:
    """ρ with each run of border pixels set to the run's largest ρ (one plateau per cut)."""
    rho = b.rho.copy()
    for run in runs:
        rho[run] = rho[run].max()
    return rho


def _segment_depths(
    depth_m, mask, circle, segs, focal_px=None, plane=False, base=False
) -> np.ndarray:
    """Median depth (mm) of the silhouette pixels in each segment's sector outside the palm circle,
    relative to the median depth inside the circle (``plane``: to the plane fitted there;
    ``base``: the median over the outer half of the segment's protrusion relative to the median
    over its quarter next to the circle); with ``focal_px``, in palm radii instead (divided by
    the circle's metric radius r·Z/f at the palm's depth Z)."""
    cx, cy, r = circle
    ys, xs = np.nonzero(mask)
    z = depth_m[ys, xs].astype(np.float64) * 1000.0
    ok = z > 0
    ys, xs, z = ys[ok], xs[ok], z[ok]
    dx, dy = (xs - cx) / r, (ys - cy) / r
    rr = np.hypot(dx, dy)
    ph = ((np.arctan2(dy, dx) + np.pi) / (2 * np.pi)) % 1.0
    inside = rr <= 1.0
    palm = float(np.median(z[inside])) if inside.any() else float(np.median(z))
    if plane and np.count_nonzero(inside) >= 3:  # z - (a dx + b dy + c), fitted inside the circle
        a = np.stack([dx[inside], dy[inside], np.ones(np.count_nonzero(inside))], 1)
        coef = np.linalg.lstsq(a, z[inside], rcond=None)[0]
        z = z - (coef[0] * dx + coef[1] * dy + coef[2]) + palm
    out = np.zeros(len(segs))
    for k, s in enumerate(segs):
        ext = (s.phi_b - s.phi_a) % 1.0
        sel = (((ph - s.phi_a) % 1.0) <= ext) & (rr > 1.0)
        if base and s.rho_m > 1.0:  # outer half of the protrusion against its base quarter
            lift = s.rho_m - 1.0
            far, near = sel & (rr >= 1.0 + 0.5 * lift), sel & (rr < 1.0 + 0.25 * lift)
            if far.any() and near.any():
                out[k] = float(np.median(z[far]) - np.median(z[near]))
        elif sel.any():
            out[k] = float(np.median(z[sel])) - palm
    if focal_px is not None:
        out /= r * palm / focal_px
    return out


def _localise(d: np.ndarray, params: SigParams, focal_px: float | None):
    """(mask, (cx, cy, r), cut mask or None, bbox or None) by the chosen localisation rule;
    ``d`` is the raw frame (mm or metres) for "geodesic", metres for "paper"."""
    if params.localise == "geodesic":
        hp = replace(params.handloc, tau_m=params.tau_m, palm_tau_m=params.palm_tau_m)
        loc = locate_hand(d, focal_px, hp)
        return loc.mask, loc.circle, (loc.cut if params.stub_cut_is_arm else None), loc.bbox
    if params.localise != "paper":
        raise ValueError(
            f"SigParams.localise must be 'paper' or 'geodesic', got {params.localise!r}"
        )
    mask = nearest_silhouette(d, params.tau_m)
    search = None
    if params.palm_tau_m:
        hand = d[mask > 0]
        near = mask.astype(bool) & (
            d
            < np.partition(hand, min(10, hand.size - 1))[min(10, hand.size - 1)] + params.palm_tau_m
        )
        search = near if near.sum() >= 0.2 * hand.size else None
    return mask, inscribed_circle(mask, search), None, None


def extract_signature(
    depth, params: SigParams = SigParams(), focal_px: float | None = None
) -> SigResult:
    """Signature of one depth frame.

    Parameters
    ----------
    depth : (H, W) float metres (0 = no reading) or integer millimetres.
    params : SigParams

    Returns
    -------
    SigResult with ``signature`` (k, 7).

    Raises
    ------
    FrameError
        One-line reason: no silhouette, hand cut off by the image border,
        boundary too short, no arm segment.
    """
    try:
        geo = params.localise == "geodesic"
        d = None if geo else depth_to_metres(depth)
        mask, (cx, cy, r), cut_mask, bbox = _localise(depth if geo else d, params, focal_px)
        if params.depth_features and d is None:
            d = depth_to_metres(depth)
    except SegmentationError as e:
        raise FrameError(str(e)) from None
    b = trace_boundary(mask, cx, cy, r, bbox)
    n = len(b)
    if n < params.min_boundary:
        raise FrameError(f"boundary too short to segment: {n} px < {params.min_boundary}")
    frac = float(np.count_nonzero(b.on_border)) / n
    if frac > params.max_border_fraction:
        raise FrameError(
            f"silhouette touches the image border along {frac:.0%} of its outline (hand cut off)"
        )
    if cut_mask is not None:  # the localiser's cut across the forearm counts like a crop's cut
        b.on_border = b.on_border | (cut_mask[b.points[:, 1], b.points[:, 0]] > 0)
    runs = _border_runs(b)
    rho_seg = _flatten_border_runs(b, runs)
    labels, pers = segment_boundary(rho_seg, params.tau_size, params.tau_pi, params.tau_value)
    if params.weight not in ("paper", "area"):
        raise ValueError(f"SigParams.weight must be 'paper' or 'area', got {params.weight!r}")
    if params.weight == "area":  # (ρ - 1)⁺ times the pixel's share of the turn, summed per arc
        dphi = np.abs(circ_diff(np.roll(b.phi, -1), np.roll(b.phi, 1))) / 2.0
        cum = np.concatenate([[0.0], np.cumsum(np.maximum(rho_seg - 1.0, 0.0) * dphi)])
    segs: list[Segment] = []
    for peak, st, en in segments_from_labels(labels):
        if params.support_above > 0:
            st, en = _trim(rho_seg, peak, st, en, 1.0 + params.support_above)
        pa, pb = float(b.phi[st]), float(b.phi[en])
        if st <= en:
            ob = bool(b.on_border[st : en + 1].any())
        else:
            ob = bool(b.on_border[st:].any() or b.on_border[: en + 1].any())
        rho_m = float(rho_seg[peak])
        if params.weight == "area":
            w = cum[en + 1] - cum[st] if st <= en else cum[-1] - cum[st] + cum[en + 1]
        else:
            w = ((pb - pa) % 1.0) * max(rho_m - 1.0, 0.0)
        segs.append(
            Segment(
                peak,
                st,
                en,
                pa,
                pb,
                float(b.phi[peak]),
                rho_m,
                float(pers[peak]),
                float(w),
                ob,
            )
        )
    if len(segs) < 2:
        raise FrameError(f"boundary has {len(segs)} segment: no arm/hand split")
    cut = max(runs, key=len) if runs else None
    if cut is not None and len(cut) >= params.min_arm_cut * r:
        # cropped image: the forearm is the widest cut by the image border
        mid = int(cut[len(cut) // 2])
        arm = int(next(k for k, s in enumerate(segs) if labels[mid] == s.peak))
        rel = (b.phi[cut] - b.phi[cut[0]]) % 1.0
        wrist = float((b.phi[cut[0]] + np.median(rel)) % 1.0)
    else:
        arm = int(np.argmax([s.w for s in segs]))
        wrist = _wrist_phi(b, segs[arm])
    kept = []
    for k, s in enumerate(segs):
        if k == arm or s.w <= 0:
            continue
        if abs(float(circ_diff(s.phi_m, wrist))) < params.wrist_exclusion:
            continue
        kept.append(k)
    kept.sort(key=lambda k: (segs[k].phi_a - wrist) % 1.0)
    sig = np.zeros((len(kept), len(SIG_COLUMNS)), np.float64)
    for row, k in enumerate(kept):
        s = segs[k]
        sig[row] = (
            (s.phi_a - wrist) % 1.0,
            (s.phi_b - wrist) % 1.0,
            (s.phi_m - wrist) % 1.0,
            s.rho_m,
            s.pers,
            s.w,
            0.0,
        )
    if params.depth_features and kept:
        if params.z_units not in ("mm", "radii"):
            raise ValueError(f"SigParams.z_units must be 'mm' or 'radii', got {params.z_units!r}")
        f = None
        if params.z_units == "radii":
            f = float(focal_px) if focal_px else nominal_focal_px(mask.shape[1])
        if params.z_ref not in ("median", "plane", "base"):
            raise ValueError(
                f"SigParams.z_ref must be 'median', 'plane' or 'base', got {params.z_ref!r}"
            )
        sig[:, Z] = _segment_depths(
            d,
            mask,
            (cx, cy, r),
            [segs[k] for k in kept],
            f,
            plane=params.z_ref == "plane",
            base=params.z_ref == "base",
        )
    return SigResult(
        mask=mask,
        circle=(cx, cy, r),
        boundary=b,
        labels=labels,
        segments=segs,
        arm=arm,
        wrist_phi=wrist,
        kept=kept,
        signature=sig,
    )


def _trim(rho: np.ndarray, peak: int, st: int, en: int, level: float) -> tuple[int, int]:
    """(start, end) of the arc st..en (cyclic) narrowed to its first and last sample with
    ``rho >= level``; unchanged if no sample but the peak reaches it."""
    n = rho.size
    idx = (
        np.arange(st, en + 1)
        if st <= en
        else np.concatenate([np.arange(st, n), np.arange(0, en + 1)])
    )
    hi = np.flatnonzero(rho[idx] >= level)
    if hi.size < 2:
        return st, en
    return int(idx[hi[0]]), int(idx[hi[-1]])


def _wrist_phi(b: Boundary, arm: Segment) -> float:
    """φ of the wrist: the angular median of the arm segment's pixels in the outer half of
    the arm lobe (ρ above halfway between the circle and the peak), which lie symmetrically
    about the arm's axis; border pixels only if the arm contains a cut by the image border."""
    n = len(b)
    if arm.start <= arm.end:
        idx = np.arange(arm.start, arm.end + 1)
    else:
        idx = np.concatenate([np.arange(arm.start, n), np.arange(0, arm.end + 1)])
    cut = idx[b.on_border[idx]]
    if cut.size:
        sel = cut
    else:  # the outer half of the arm lobe lies symmetrically about the arm's axis
        sel = idx[b.rho[idx] >= 1.0 + 0.5 * max(arm.rho_m - 1.0, 0.0)]
        sel = sel if sel.size else idx
    # the angular median of the selected pixels, unwrapped from the start of the arm arc
    rel = (b.phi[sel] - arm.phi_a) % 1.0
    return float((arm.phi_a + np.median(rel)) % 1.0)

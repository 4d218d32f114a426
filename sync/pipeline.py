"""``sync_streams``: find the gesture in both streams, fit the clock, refine it, judge it.

Array in, :class:`SyncResult` out; ``sync.align`` turns the result into the
aligned table and ``sync.report`` into sync.json / sync.png.  The steps, in
order (each a function below):

1. ``_check_inputs``: enough samples, strictly increasing times.
2. ``_find_gestures``: the opening gesture (and the closing one, if the
   session has it) in both streams (``sync.gestures``).
3. ``_camera_scale``: the camera openness over the whole session, put on the
   0..1 scale by the gestures' fist and open levels.
4. ``_fit_gestures``: the coarse clock, offset by correlation around each
   gesture, drift from the two gestures or from the clock mapping.
5. ``_refine``: offset and drift from every transition of the session
   (``sync.refine``), the clock-mapping drift as prior, outliers rejected.
6. ``_edge_consistency`` and ``_judge``: each gesture edge fitted on its own
   against the final clock, the openness residual, the confidence, warnings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .clockfit import ClockModel, PeakInfo, fit_offset, interp_nan
from .events import Gesture, NoGestureError
from .gestures import CameraSignal, find_gesture_pair, gesture_levels
from .openness import glove_hull_openness, glove_openness, normalise
from .prior import DriftPrior, mapping_drift_ppm, mapping_prior
from .refine import SessionFit, refine_clock
from .streams import CameraStream, GloveStream, SyncParams

__all__ = ["SyncResult", "sync_streams", "mapping_drift_ppm", "SYNC_VERSION"]

SYNC_VERSION = "5"  # 3: glove hull twin, glove band-limited to the frames (timing only);
# 4: the drift prior from the best of several low quantiles of the clock mapping;
# 5: each timing unit weighted by its own timing error from the signal, no shared floor
_HINT_START = (
    "re-record with a clear fist, open hand, fist at the start facing the camera, "
    "or pass --window START:END (seconds) where it is, or --offset-ms"
)
_HINT_END = "the offset comes from the opening gesture alone"


@dataclass
class SyncResult:
    """Everything sync found.  Times are ns; ``origin_ns`` is the first frame's time.

    ``edge_offsets_ns``: (edge name, camera time, offset) of each gesture edge fitted on its
    own; ``mapping_drift``: the clock-mapping drift (ppm) if known; ``session_fit``: the
    whole-session refinement (None when it was not run or found too few events);
    ``mapping_cov``: covariance of (offset ns, drift ppm) of ``clock``.
    """

    clock: ClockModel
    origin_ns: int
    frame_period_ns: float
    gestures: dict[str, dict[str, Gesture]]
    peaks: dict[str, PeakInfo]
    edge_offsets_ns: list[tuple[str, float, float]]
    residual_ms: float | None
    residual_openness: float | None
    confidence: float | None
    warnings: list[str]
    drift_source: str
    mapping_drift: float | None
    camera_open: np.ndarray  # (N,) normalised, NaN where not computed
    camera_raw: np.ndarray
    glove_open: np.ndarray  # (M,)
    max_gap_ns: float
    override: dict = field(default_factory=dict)
    session_fit: SessionFit | None = None
    mapping_cov: np.ndarray | None = None
    mapping_drift_se: float | None = None
    frame_times_ns: np.ndarray | None = field(default=None, repr=False)

    @property
    def low_confidence(self) -> bool:
        return (
            self.confidence is None
            or self.confidence < 0.5
            or any(w.startswith("low confidence") for w in self.warnings)
        )

    def uncertainty_ns(self, t_ns: np.ndarray | float) -> np.ndarray | None:
        """1-sigma uncertainty (ns) of the mapped glove time at camera times, None if unknown."""
        if self.mapping_cov is None:
            return None
        x = (np.asarray(t_ns, np.float64) - self.clock.ref_ns) * 1e-6
        c = self.mapping_cov
        return np.sqrt(np.maximum(c[0, 0] + x * x * c[1, 1] + 2 * x * c[0, 1], 0.0))


@dataclass
class _Coarse:
    """What the gestures alone give: the peaks, the clock, where its drift came from."""

    peaks: dict[str, PeakInfo]
    clock: ClockModel
    drift_source: str
    cov: np.ndarray | None


def _check_inputs(cam: CameraStream, glove: GloveStream) -> tuple[np.ndarray, np.ndarray]:
    from dbtools.errors import DataError

    t_c = cam.t_ns.astype(np.float64)
    t_g = glove.t_ns.astype(np.float64)
    if len(t_c) < 10 or len(t_g) < 10:
        raise DataError(
            f"too little data to sync: {len(t_c)} camera frames, {len(t_g)} glove samples"
        )
    if np.any(np.diff(t_c) <= 0) or np.any(np.diff(t_g) <= 0):
        raise DataError("sync needs strictly increasing frame and glove times (clean them first)")
    return t_c, t_g


def _find_gestures(
    cam: CameraStream,
    sig: CameraSignal,
    t_g: np.ndarray,
    go: np.ndarray,
    p: SyncParams,
    offset_ms: float | None,
    warnings: list[str],
) -> dict[str, dict[str, Gesture]]:
    """{"start"/"end": {"camera": g, "glove": g}}: the gestures found; raises when none is usable.

    Invariant: without --offset-ms the result holds at least one gesture; the closing one is
    searched only after the opening one's end (never the same gesture twice).
    """
    t_c = cam.t_ns.astype(np.float64)
    origin = float(t_c[0])
    gestures: dict[str, dict[str, Gesture]] = {}
    w0 = origin + p.window_s[0] * 1e9
    w1 = min(origin + p.window_s[1] * 1e9, t_c[-1])
    start_error = None
    try:
        g1, c1 = find_gesture_pair(cam, sig, t_g, go, (w0, w1), "first", p, origin, _HINT_START)
        gestures["start"] = {"camera": c1, "glove": g1}
    except NoGestureError as e:
        start_error = e
        if offset_ms is not None:
            warnings.append(f"opening gesture not found ({e}); using --offset-ms {offset_ms:g}")
    if p.end_window_s > 0:
        e0 = t_c[-1] - p.end_window_s * 1e9
        if "start" in gestures:
            e0 = max(e0, gestures["start"]["camera"].end + 1e9)
        if e0 < t_c[-1] - 2e9:
            try:
                g2, c2 = find_gesture_pair(
                    cam, sig, t_g, go, (e0, float(t_c[-1])), "last", p, origin, _HINT_END
                )
                gestures["end"] = {"camera": c2, "glove": g2}
            except NoGestureError as e:
                if start_error is not None and offset_ms is None:
                    raise NoGestureError(
                        f"{start_error} (and no closing gesture either: {e})", start_error.stream
                    ) from None
                warnings.append(f"no closing gesture: {e}")
    if start_error is not None and offset_ms is None:
        if "end" not in gestures:
            raise start_error
        warnings.append(
            f"opening gesture not found, offset from the closing gesture alone: {start_error}"
        )
    return gestures


def _camera_scale(
    sig: CameraSignal,
    gestures: dict[str, dict[str, Gesture]],
    whole_session: bool,
    signal: np.ndarray | None = None,
) -> np.ndarray:
    """Camera openness (N,) on the gestures' 0 (fist) .. 1 (open) scale, NaN where unknown
    (``signal``: the channel of ``sig`` to scale, default the hull deficit ``sig.raw``)."""
    n = len(sig.raw)
    if not gestures:
        return np.full(n, np.nan)
    if whole_session:
        sig.ensure(-np.inf, np.inf)
    raw = sig.raw if signal is None else signal
    levels = [gesture_levels(sig, pair["camera"], raw) for pair in gestures.values()]
    with np.errstate(all="ignore"):
        fist = float(np.nanmean([lv[0] for lv in levels]))
        opn = float(np.nanmean([lv[1] for lv in levels]))
    if not (np.isfinite(fist) and np.isfinite(opn) and opn != fist):
        return np.full(n, np.nan)
    return normalise(raw, fist, opn)


def _coarse_offset(c: Gesture, g: Gesture) -> float:
    """Camera minus glove time of the gesture's two 0.5-crossings, averaged (ns)."""
    return 0.5 * ((c.t_rise - g.t_rise) + (c.t_fall - g.t_fall))


def _fit_gestures(
    t_c: np.ndarray,
    cam_open: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    sig: CameraSignal,
    gestures: dict[str, dict[str, Gesture]],
    prior: DriftPrior | None,
    p: SyncParams,
    max_gap: float,
    offset_ms: float | None,
    warnings: list[str],
) -> _Coarse:
    """The coarse clock from the gestures (see the module docs, step 4).

    Invariant: the clock's reference is the centre of the gesture its offset comes from, so the
    reported offset is the one measured there.
    """
    from dbtools.errors import DataError

    origin = float(t_c[0])

    def fit(key: str, drift: float, coarse: float) -> PeakInfo:
        c = gestures[key]["camera"]
        win = (max(c.start, c.t_rise - p.pad_s * 1e9), min(c.end, c.t_fall + p.pad_s * 1e9))
        sig.ensure(win[0] - 0.1e9, win[1] + 0.1e9)
        return fit_offset(
            t_c,
            cam_open,
            t_g,
            go,
            win,
            coarse,
            search_ns=p.search_s * 1e9,
            drift_ppm=drift,
            ref_ns=c.centre,
            max_gap_ns=max_gap,
        )

    drift = prior.drift_ppm if prior is not None else 0.0
    drift_source = (
        prior.source if prior is not None else "assumed 0 (no closing gesture, no clock mapping)"
    )
    peaks: dict[str, PeakInfo] = {}
    for key, pair in gestures.items():
        c, g = pair["camera"], pair["glove"]
        coarse = _coarse_offset(c, g)
        if abs(coarse) > p.max_offset_s * 1e9 and offset_ms is None:
            raise DataError(
                f"the {key} gesture is at {(c.centre - origin) / 1e9:.2f} s in the camera but "
                f"{(g.centre - origin) / 1e9:.2f} s in the glove: an offset of {coarse / 1e6:.0f} ms "
                f"exceeds {p.max_offset_s:g} s; check the recording or pass --offset-ms"
            )
        peaks[key] = fit(key, drift, coarse)
    if "start" in peaks and "end" in peaks:
        ref1, ref2 = gestures["start"]["camera"].centre, gestures["end"]["camera"].centre
        for _ in range(2):  # drift from the two gestures, then both refitted with it
            drift = (peaks["end"].offset_ns - peaks["start"].offset_ns) / (ref2 - ref1) * 1e6
            peaks = {k: fit(k, drift, peaks[k].offset_ns) for k in peaks}
        drift = (peaks["end"].offset_ns - peaks["start"].offset_ns) / (ref2 - ref1) * 1e6
        drift_source = "closing gesture"
        if prior is not None and abs(drift - prior.drift_ppm) > 100:
            warnings.append(
                f"drift from the gestures ({drift:.0f} ppm) and from the {prior.source} "
                f"({prior.drift_ppm:.0f} ppm) disagree"
            )
    elif peaks:
        warnings.append(f"offset from one gesture only; drift {drift:.1f} ppm from {drift_source}")

    if offset_ms is not None:
        ref = gestures["start"]["camera"].centre if "start" in gestures else origin
        if "start" in peaks:
            warnings.append(
                f"--offset-ms {offset_ms:g} overrides the detected "
                f"{peaks['start'].offset_ns / 1e6:.2f} ms"
            )
        d = drift if "end" in peaks else (prior.drift_ppm if prior else 0.0)
        return _Coarse(peaks, ClockModel(offset_ms * 1e6, d, ref), drift_source, None)
    key0 = "start" if "start" in peaks else "end"
    clock = ClockModel(peaks[key0].offset_ns, drift, gestures[key0]["camera"].centre)
    return _Coarse(peaks, clock, drift_source, _gesture_cov(gestures, prior, key0, p))


def _gesture_cov(
    gestures: dict[str, dict[str, Gesture]], prior: DriftPrior | None, key0: str, p: SyncParams
) -> np.ndarray:
    """Covariance of (offset ns, drift ppm) of a gesture-only clock: a sub-frame timing error
    (an eighth of a 30 fps frame) per gesture, the drift from two gestures or the prior."""
    s = 1e9 / 30 / 8
    if "start" in gestures and "end" in gestures:
        dt = (gestures["end"]["camera"].centre - gestures["start"]["camera"].centre) * 1e-6
        var_d = 2 * s * s / (dt * dt)
        if prior is not None:
            var_d = 1.0 / (1.0 / var_d + 1.0 / prior.se_ppm**2)
    else:
        var_d = (prior.se_ppm if prior is not None else 200.0) ** 2
    return np.array([[s * s, 0.0], [0.0, var_d]])


def _level_rms(
    t_c: np.ndarray,
    cam_open: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    gestures: dict[str, dict[str, Gesture]],
    peaks: dict[str, PeakInfo],
    clock: ClockModel,
    max_gap: float,
) -> float | None:
    """RMS of the camera openness minus each gesture's map of the glove openness, over the
    gestures' frames under ``clock`` (None without a fitted map)."""
    rs = []
    for key, pair in gestures.items():
        c = pair["camera"]
        h = peaks[key].map if key in peaks else None
        if h is None:
            continue
        sel = (t_c >= c.start) & (t_c <= c.end) & np.isfinite(cam_open)
        rs.append(cam_open[sel] - h(interp_nan(t_g, go, clock.glove_time(t_c[sel]), max_gap)))
    rr = np.concatenate(rs) if rs else np.array([np.nan])
    return float(np.sqrt(np.nanmean(rr**2))) if np.isfinite(rr).any() else None


def _refine(
    t_c: np.ndarray,
    cam_open: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    gestures: dict[str, dict[str, Gesture]],
    coarse: _Coarse,
    prior: DriftPrior | None,
    p: SyncParams,
    max_gap: float,
    warnings: list[str],
    timing: np.ndarray | None = None,
) -> tuple[ClockModel, str, SessionFit | None, np.ndarray | None]:
    """(clock, drift source, session fit, covariance) after the whole-session refinement.

    Invariant: the refined clock keeps the coarse clock's reference instant; when the session
    offers too few timing events the coarse clock is kept unchanged.
    """
    key = next((k for k, pk in coarse.peaks.items() if pk.map is not None), None)
    hmap = None if key is None else coarse.peaks[key].map
    fit = refine_clock(
        t_c,
        cam_open,
        t_g,
        go,
        coarse.clock,
        prior=None if prior is None else (prior.drift_ppm, prior.se_ppm),
        hmap=hmap,
        gesture_edges=[
            t for pair in gestures.values() for t in (pair["camera"].t_rise, pair["camera"].t_fall)
        ],
        max_gap_ns=max_gap,
        params=p.refine,
        glove_timing=timing,
    )
    if fit is None:
        warnings.append(
            "whole-session refinement found too few timing events; clock from the gestures"
        )
        return coarse.clock, coarse.drift_source, None, coarse.cov
    src = f"whole session: {fit.n_inliers} of {len(fit.events)} transitions"
    if prior is not None:
        src += f" + {prior.source}"
        free = _free_drift(fit)
        if free is not None:
            d, se = free
            z = abs(d - prior.drift_ppm) / np.hypot(se, prior.se_ppm)
            if z > 4:
                warnings.append(
                    f"drift from the openness events ({d:.1f} +- {se:.1f} ppm) and from the "
                    f"{prior.source} ({prior.drift_ppm:.1f} ppm) disagree"
                )
    return fit.clock, src, fit, fit.cov


def _second_channel(
    t_c: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    sig: CameraSignal,
    gestures: dict[str, dict[str, Gesture]],
    prior: DriftPrior | None,
    p: SyncParams,
    max_gap: float,
    fit1: SessionFit,
    src1: str,
    go_hull: np.ndarray | None = None,
) -> tuple[ClockModel, str, SessionFit, np.ndarray] | None:
    """The gestures and the whole-session refinement again on the hull-area channel
    (``sig.hull``), averaged with the hull-deficit fit ``fit1`` (None: no usable second channel).

    The two channels see the same transitions through different silhouette measures, so their
    timing errors are partly independent and their weighted mean (inverse offset variances) is
    the better clock.  Their errors are correlated by an unknown amount (the glove's own noise
    is common to both), so its covariance is taken as the same weighted mean of the two
    covariances, which bounds it for any correlation, plus the covariance their disagreement
    shows (a per-gesture error one channel's own events cannot see: both edges share it).
    """
    from dbtools.errors import DataError

    if not np.isfinite(sig.hull).any():
        return None
    hull_open = _camera_scale(sig, gestures, True, sig.hull)
    if not np.isfinite(hull_open).any():
        return None
    scratch: list[str] = []  # the first channel has already said what there is to say
    gh = go if go_hull is None else go_hull  # the glove's own hull area times this channel
    try:
        coarse = _fit_gestures(
            t_c, hull_open, t_g, gh, sig, gestures, prior, p, max_gap, None, scratch
        )
    except DataError:
        return None
    if not coarse.peaks:
        return None
    _clock, _src, fit2, _cov = _refine(
        t_c, hull_open, t_g, go, gestures, coarse, prior, p, max_gap, scratch, timing=gh
    )
    if fit2 is None:
        return None
    ref = fit1.clock.ref_ns
    x = (ref - fit2.clock.ref_ns) * 1e-6
    jac = np.array([[1.0, x], [0.0, 1.0]])  # fit2's (offset, drift) moved to fit1's reference
    cov2 = jac @ fit2.cov @ jac.T
    # weighted by the inverse of each channel's own offset variance (a channel whose events
    # scatter more about its line is the worse clock), the weights' covariance mean as the bound
    # for any correlation, plus the covariance the channels' disagreement shows (a two-point
    # spread with weights a, 1 - a: a (1 - a) diff diff^T; for a mean of two equal channels a
    # quarter of the difference squared, whose expectation is the mean's variance)
    a = cov2[0, 0] / (fit1.cov[0, 0] + cov2[0, 0])
    clock = ClockModel(
        a * fit1.clock.offset_ns + (1 - a) * fit2.clock.offset_at(ref),
        a * fit1.clock.drift_ppm + (1 - a) * fit2.clock.drift_ppm,
        ref,
    )
    diff = np.array(
        [
            fit1.clock.offset_ns - fit2.clock.offset_at(ref),
            fit1.clock.drift_ppm - fit2.clock.drift_ppm,
        ]
    )
    cov = a * fit1.cov + (1 - a) * cov2 + a * (1 - a) * np.outer(diff, diff)
    for e in fit2.events:
        e.channel = "hull_area"
    fit = SessionFit(
        clock,
        cov,
        fit1.events + fit2.events,
        max(fit1.sigma_ns, fit2.sigma_ns),
        fit1.prior,
        fit1.notes + fit2.notes,
    )
    src = (
        f"{src1}; averaged with the hull-area channel "
        f"({fit2.n_inliers} of {len(fit2.events)} transitions, weight {1 - a:.2f})"
    )
    return clock, src, fit, cov


def _lowpass(t_ns: np.ndarray, x: np.ndarray, sigma_ns: float, max_gap_ns: float) -> np.ndarray:
    """``x`` (M, ...) smoothed by a Gaussian of ``sigma_ns`` in time: a local linear fit at
    each sample, so zero phase (no lag) and no bias on a ramp where samples are missing or
    unevenly spaced; never across a gap longer than ``max_gap_ns``."""
    t = np.asarray(t_ns, np.float64)
    x = np.asarray(x, np.float64)
    col = (slice(None),) + (None,) * (x.ndim - 1)
    seg = np.r_[0, np.cumsum(np.diff(t) > max_gap_ns)]
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    # neighbours up to 3 sigma away, and never farther than the series reaches (one sample, or
    # repeated stamps, would otherwise ask for millions of empty passes or divide by zero)
    k_max = n - 1 if dt <= 0 else min(n - 1, int(np.ceil(3 * sigma_ns / dt)) + 1)
    s0, s1, s2 = np.ones(len(t)), np.zeros(len(t)), np.zeros(len(t))
    sx, stx = x.copy(), np.zeros_like(x)
    for k in range(1, k_max + 1):
        for i, j in ((slice(k, None), slice(None, -k)), (slice(None, -k), slice(k, None))):
            u = (t[j] - t[i]) / sigma_ns  # neighbour j's time from sample i, in sigmas
            w = np.exp(-0.5 * u * u) * (seg[i] == seg[j])
            s0[i] += w
            s1[i] += w * u
            s2[i] += w * u * u
            sx[i] += w[col] * x[j]
            stx[i] += (w * u)[col] * x[j]
    det = s0 * s2 - s1 * s1
    # a lone sample, or samples sharing one stamp, keep the weighted mean (no slope to fit);
    # with one neighbour the line through the two gives the sample back
    ok = det > 1e-9 * s0 * s0
    out = sx / s0[col]
    with np.errstate(divide="ignore", invalid="ignore"):  # det 0 where not ok: masked out
        out[ok] = ((s2[col] * sx - s1[col] * stx) / det[col])[ok]
    return out


def _band_limit(t_g: np.ndarray, angles: np.ndarray, period: float, max_gap: float) -> np.ndarray:
    """The glove angles low-passed at the camera frames' Nyquist frequency: a zero-phase
    Gaussian, -3 dB at 1 / (2 period) (sigma = 0.265 period, 8.8 ms at 30 fps).

    Each frame is compared with the glove interpolated at its instant; glove noise above the
    frames' Nyquist carries no timing a frame could match, and passed through the nonlinear
    openness it moves a gesture's fitted shift (on simulated gestures with the camera's own
    hull model, 0.5 deg of angle noise gave up to 0.9 ms per gesture, 0.25 ms low-passed).
    """
    return _lowpass(t_g, angles, 0.265 * period, max_gap)


def _free_drift(fit: SessionFit) -> tuple[float, float] | None:
    """(drift ppm, se) of the inlier events alone, without the prior (None if under 3 inliers)."""
    from .refine import _weighted_line

    ev = [e for e in fit.events if e.inlier]
    if len(ev) < 3:
        return None
    x = (np.array([e.t_ns for e in ev]) - fit.clock.ref_ns) * 1e-6
    y = np.array([e.offset_ns for e in ev])
    try:
        sol, cov = _weighted_line(x, y, fit.sigma_ns, None)
    except np.linalg.LinAlgError:
        return None
    return float(sol[1]), float(np.sqrt(cov[1, 1]))


def _edge_consistency(
    t_c: np.ndarray,
    cam_open: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    sig: CameraSignal,
    gestures: dict[str, dict[str, Gesture]],
    peaks: dict[str, PeakInfo],
    clock: ClockModel,
    max_gap: float,
) -> tuple[list[tuple[str, float, float]], float | None]:
    """Each gesture edge fitted on its own (the gesture's openness map held fixed) against the
    clock: ((edge name, camera time, offset) list, RMS disagreement in ms or None)."""
    edges = []
    for key, pair in gestures.items():
        c = pair["camera"]
        for name, te in (("rise", c.t_rise), ("fall", c.t_fall)):
            win = (te - 0.5e9, te + 0.5e9)
            sig.ensure(*win)
            pk = fit_offset(
                t_c,
                cam_open,
                t_g,
                go,
                win,
                clock.offset_at(te),
                search_ns=0.2e9,
                drift_ppm=clock.drift_ppm,
                ref_ns=te,
                step_ns=2e6,
                max_gap_ns=max_gap,
                fixed_map=peaks[key].map if key in peaks else None,
            )
            if np.isfinite(pk.r):
                edges.append((f"{key}_{name}", te, pk.offset_ns))
    if not edges:
        return edges, None
    rms = np.sqrt(np.mean([(o - clock.offset_at(te)) ** 2 for _, te, o in edges]))
    return edges, float(rms) / 1e6


def _judge(
    t_c: np.ndarray,
    cam_open: np.ndarray,
    t_g: np.ndarray,
    go: np.ndarray,
    gestures: dict[str, dict[str, Gesture]],
    peaks: dict[str, PeakInfo],
    clock: ClockModel,
    residual_ms: float | None,
    period: float,
    p: SyncParams,
    max_gap: float,
    warnings: list[str],
) -> tuple[float | None, float | None]:
    """(openness residual RMS, confidence in 0..1); appends the low-confidence warnings.

    Confidence = r^2 (weakest gesture correlation) x a penalty for a runner-up peak of similar
    height x exp(-(edge residual / half a frame)^2).
    """
    if not peaks:
        return None, None
    res_open = _level_rms(t_c, cam_open, t_g, go, gestures, peaks, clock, max_gap)
    r = min(pk.r for pk in peaks.values())
    amb = max(pk.ambiguity for pk in peaks.values())
    confidence = float(
        np.clip(r, 0, 1) ** 2
        * (1 - np.clip((amb - 0.5) / 0.5, 0, 1))
        * np.exp(-(((residual_ms or 0.0) * 1e6 / (0.5 * period)) ** 2))
    )
    for key, pk in peaks.items():
        if pk.ambiguity >= p.ambiguity_warn:
            warnings.append(
                f"low confidence: two correlation peaks of similar height in the {key} gesture, "
                f"{pk.offset_ns / 1e6:.1f} ms (r={pk.r:.3f}) and {pk.second_offset_ns / 1e6:.1f} ms "
                f"(r={pk.second_r:.3f}); check sync.png or pass --offset-ms"
            )
        if not pk.r >= p.min_r:
            warnings.append(
                f"low confidence: the {key} gesture's openness signals correlate only "
                f"r={pk.r:.3f} (< {p.min_r:g})"
            )
    if residual_ms is not None and residual_ms * 1e6 > 0.5 * period:
        warnings.append(
            f"low confidence: the gesture's edges disagree by {residual_ms:.1f} ms RMS "
            f"(more than half a frame period)"
        )
    return res_open, confidence


def sync_streams(
    cam: CameraStream,
    glove: GloveStream,
    params: SyncParams | None = None,
    offset_ms: float | None = None,
) -> SyncResult:
    """Fit the glove clock to the camera clock (steps: see the module docs).

    Raises NoGestureError (exit 3) when the opening gesture is missing from a stream, or
    DataError-derived errors with a one-line reason for inconsistent detections.
    """
    p = params or SyncParams()
    t_c, t_g = _check_inputs(cam, glove)
    origin = float(t_c[0])
    period = float(np.median(np.diff(t_c)))
    max_gap = (
        p.max_gap_ms * 1e6 if p.max_gap_ms else max(2.5 * float(np.median(np.diff(t_g))), 25e6)
    )
    go = glove_openness(glove.angles)  # gestures and transitions are found in this
    # and timed against the angles band-limited to what the frames can see (``_band_limit``)
    seen = _band_limit(t_g, glove.angles, period, max_gap) if p.glove_lowpass else glove.angles
    gt = glove_openness(seen) if p.glove_lowpass else go
    sig = CameraSignal(cam)
    warnings: list[str] = []
    prior = mapping_prior(glove, p.prior_bins, p.prior_quantiles)

    gestures = _find_gestures(cam, sig, t_g, go, p, offset_ms, warnings)
    refine = p.whole_session and offset_ms is None
    cam_open = _camera_scale(sig, gestures, refine)
    coarse = _fit_gestures(
        t_c, cam_open, t_g, gt, sig, gestures, prior, p, max_gap, offset_ms, warnings
    )
    clock, drift_source, fit, cov = coarse.clock, coarse.drift_source, None, coarse.cov
    if refine and coarse.peaks:
        clock, drift_source, fit, cov = _refine(
            t_c, cam_open, t_g, go, gestures, coarse, prior, p, max_gap, warnings, timing=gt
        )
        if fit is not None:
            both = _second_channel(
                t_c,
                t_g,
                go,
                sig,
                gestures,
                prior,
                p,
                max_gap,
                fit,
                drift_source,
                go_hull=glove_hull_openness(seen) if p.hull_twin else None,
            )
            if both is not None:
                clock, drift_source, fit, cov = both
            cov = cov + np.diag([(p.refine.shared_floor_frames * period) ** 2, 0.0])
            fit.cov = cov
    edges, residual_ms = _edge_consistency(
        t_c, cam_open, t_g, gt, sig, gestures, coarse.peaks, clock, max_gap
    )
    res_open, confidence = _judge(
        t_c,
        cam_open,
        t_g,
        gt,
        gestures,
        coarse.peaks,
        clock,
        residual_ms,
        period,
        p,
        max_gap,
        warnings,
    )
    return SyncResult(
        clock=clock,
        origin_ns=int(origin),
        frame_period_ns=period,
        gestures=gestures,
        peaks=coarse.peaks,
        edge_offsets_ns=edges,
        residual_ms=residual_ms,
        residual_openness=res_open,
        confidence=confidence,
        warnings=warnings,
        drift_source=drift_source,
        mapping_drift=None if prior is None else prior.drift_ppm,
        mapping_drift_se=None if prior is None else prior.se_ppm,
        camera_open=cam_open,
        camera_raw=sig.raw,
        glove_open=go,
        max_gap_ns=max_gap,
        override={"offset_ms": offset_ms} if offset_ms is not None else {},
        session_fit=fit,
        mapping_cov=cov,
        frame_times_ns=cam.t_ns,
    )

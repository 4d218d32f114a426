"""Whole-session clock refinement: every fist/open transition is a timing event.

The gestures give a coarse clock.  Over the whole session the glove openness
rises and falls many more times (every change of posture); each such
transition, seen in both streams, measures the offset at its own instant.

1. ``transition_windows``: spans of the glove openness where it moves (at
   least ``min_rate`` per second), padded by ``pad_s`` so that both plateaus
   are in the window; a span is a fist/open transition when the openness goes
   below ``low`` and above ``high`` within it.
2. ``event_offsets``: in each window, the shift that maximises the
   correlation of the camera openness with ``h`` of the glove openness, ``h``
   held fixed at the gestures' camera-vs-glove openness map (a single edge
   cannot pin a shift against a free map).  Only where the hand goes from fist
   to open hand, or back, is ``h`` the map that was calibrated, so a window
   counts only if the camera also spans ``min_camera_span`` of its fist-open
   scale and stays as close to ``h`` at the best shift as the gestures do (a
   flat hand closing to a fist, whose silhouette stays convex, does not; nor
   a posture change whose silhouette follows another map).
3. Gestures: an opening directly followed by a closing is one gesture; its openness map is
   fitted over both edges (hand distance and pose differ per gesture) and each edge is timed
   again with it (``RefineParams.own_map``).  The two edges share that map and its errors.
4. ``robust_clock_fit``: ``offset(t) = offset + drift * (t - ref)`` through the event
   offsets, a gesture's two edges one unit (its mean; kept or rejected together), with the
   driver's clock-mapping drift as a Gaussian prior.  Units farther than ``reject_k`` robust
   sigmas (1.4826 MAD) from the line are rejected as outliers, judged first against a
   Theil-Sen line (high breakdown), then against the least-squares line of those kept.

The covariance of (offset, drift) gives the per-frame mapping uncertainty
``sqrt(var_o + (t - ref)^2 var_d + 2 (t - ref) cov_od)``; each gesture's error is a random
effect (the scatter of the unit means, pooled with the gestures' half rise-fall differences).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .clockfit import ClockModel, OpennessMap, PeakInfo, fit_offset, interp_nan

__all__ = [
    "RefineParams",
    "TimingEvent",
    "SessionFit",
    "transition_windows",
    "event_offsets",
    "calibrated_events",
    "robust_clock_fit",
    "refine_clock",
]


@dataclass(frozen=True)
class RefineParams:
    """Thresholds of the whole-session refinement (openness units 0..1, seconds, ms, ppm).

    ``low`` / ``high``: the glove openness a fist/open transition must go below / above;
    ``min_rate``: per second, what counts as moving; ``pad_s``: plateau kept on each side;
    ``max_event_s``: longer movements are cut into pieces this long; ``search_ms``: the shift
    searched around the coarse clock; ``min_r``: the correlation an event needs;
    ``min_camera_span``: the part of the camera's fist..open scale the window must cover;
    ``max_level_ratio``: how far (RMS) the camera may stay from ``h`` at the best shift, as a
    multiple of the gestures' own RMS (``level_rms``), never below ``min_level_rms``;
    ``reject_k``: outlier threshold in robust sigmas; ``reject_min_ms``: events closer than this
    to the line are never rejected (a single edge's sub-frame timing scatters by a few ms on a
    small silhouette, and too few events make the robust sigma itself uncertain); ``floor_ms``: the smallest event
    scatter assumed (sub-frame timing is not better than this);
    ``prior_floor_ppm``: the smallest standard error granted to the clock-mapping drift prior;
    ``own_map``: time the rise and fall of each gesture (an opening followed by a closing, the
    open hand held at most ``max_hold_s`` between them) with that gesture's own openness map,
    fitted over both edges (hand distance and pose differ per gesture); ``max_split_ms``: a
    gesture whose rise and fall disagree by more than this is rejected whole;
    ``shared_floor_frames``: the timing error (in camera frames) that every event of a session
    shares and so none of them shows (the silhouette's openness and the glove's follow the
    fingers a little differently; the clock fit never knows the offset better than this; 0:
    none, SYNC_VERSION 3 had 1/80, which covered the per-gesture error its unit scatter could not
    see and which ``signal_se`` now states; over 89 simulated two-gesture sessions the two
    gestures' errors were uncorrelated, -0.01);
    ``signal_se``: each unit's standard error is its own timing error from the signal
    (``TimingEvent.se_ns``: the frames' scatter about the map over the slope of the map's
    prediction, ``_timing_se``; a gesture's two edges count once, the mean of their variances:
    they share the map fitted to both and their errors, 0.95 correlated on simulated sessions),
    rather than one scatter for all units from their spread about the line.
    """

    low: float = 0.3
    high: float = 0.7
    min_rate: float = 0.6
    pad_s: float = 0.35
    max_event_s: float = 1.6
    search_ms: float = 60.0
    min_r: float = 0.95
    min_camera_span: float = 0.5
    max_level_ratio: float = 3.0
    min_level_rms: float = 0.03
    reject_k: float = 3.0
    reject_min_ms: float = 5.0
    floor_ms: float = 0.3
    prior_floor_ppm: float = 1.0
    own_map: bool = True
    max_hold_s: float = 6.0
    max_split_ms: float = 20.0
    shared_floor_frames: float = 0.0
    signal_se: bool = True


@dataclass
class TimingEvent:
    """One transition: camera time (ns) of its centre, the offset fitted there (ns), its correlation."""

    t_ns: float
    offset_ns: float
    r: float
    change: float  # glove openness change across the window
    level: float = 0.0  # RMS of camera openness minus h(glove openness) at the best shift
    inlier: bool = True
    channel: str = "hull_deficit"  # the camera signal it was timed in
    group: int | None = None  # the gesture (rise + fall) it belongs to; None: an edge on its own
    edge: str = ""  # "rise" (opening) or "fall" (closing), "" if unknown
    se_ns: float = float("nan")  # its timing error from the signal (``_timing_se``), ns


@dataclass
class SessionFit:
    """The clock refined over the session and how well it is known.

    ``cov`` is the covariance of (offset ns, drift ppm); ``sigma_ns`` the per-event scatter used.
    """

    clock: ClockModel
    cov: np.ndarray
    events: list[TimingEvent]
    sigma_ns: float
    prior: tuple[float, float] | None = None  # (drift ppm, standard error ppm)
    notes: list[str] = field(default_factory=list)

    @property
    def n_inliers(self) -> int:
        return sum(e.inlier for e in self.events)

    @property
    def drift_se_ppm(self) -> float:
        return float(np.sqrt(self.cov[1, 1]))

    def uncertainty_ns(self, t_ns: np.ndarray | float) -> np.ndarray:
        """1-sigma uncertainty (ns) of the mapped glove time at camera times ``t_ns``."""
        x = (np.asarray(t_ns, np.float64) - self.clock.ref_ns) * 1e-6
        c = self.cov
        return np.sqrt(np.maximum(c[0, 0] + x * x * c[1, 1] + 2 * x * c[0, 1], 0.0))

    def residuals_ns(self) -> np.ndarray:
        """Event offset minus the fitted line at each event (ns)."""
        return np.array([e.offset_ns - self.clock.offset_at(e.t_ns) for e in self.events])


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or len(x) < k:
        return x
    return np.convolve(np.pad(x, k // 2, mode="edge"), np.ones(k) / k, mode="valid")[: len(x)]


def transition_windows(
    t_ns: np.ndarray, s: np.ndarray, params: RefineParams = RefineParams()
) -> list[tuple[float, float, float]]:
    """(start, end, change) spans (ns, the signal's clock) of the fist/open transitions of an
    openness signal (``change``: its range within the span).

    Parameters
    ----------
    t_ns : (M,) sample times, ns, increasing.
    s : (M,) openness, 0 fist .. 1 open.
    """
    t = np.asarray(t_ns, np.float64)
    v = np.asarray(s, np.float64)
    if len(t) < 5:
        return []
    dt = float(np.median(np.diff(t)))
    v = _smooth(v, max(1, int(round(0.05e9 / dt)) | 1))
    rate = np.abs(np.gradient(v, t / 1e9))
    moving = rate >= params.min_rate
    # runs of movement; pauses shorter than 0.1 s do not split a run
    idx = np.flatnonzero(moving)
    if len(idx) == 0:
        return []
    breaks = np.flatnonzero(np.diff(t[idx]) > 0.1e9)
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    pad = params.pad_s * 1e9
    out = []
    for a, b in zip(starts, ends, strict=True):
        t0, t1 = t[a], t[b]
        n_cut = max(1, int(np.ceil((t1 - t0) / (params.max_event_s * 1e9))))
        edges = np.linspace(t0, t1, n_cut + 1)
        for c0, c1 in zip(edges[:-1], edges[1:], strict=True):
            w0, w1 = c0 - pad, c1 + pad
            sel = (t >= w0) & (t <= w1)
            if sel.any() and v[sel].min() < params.low and v[sel].max() > params.high:
                out.append((float(w0), float(w1), float(v[sel].max() - v[sel].min())))
    return out


def event_offsets(
    t_cam: np.ndarray,
    cam_open: np.ndarray,
    t_glove: np.ndarray,
    glove_open: np.ndarray,
    windows: list[tuple[float, float, float]],
    coarse: ClockModel,
    *,
    hmap: OpennessMap | None = None,
    max_gap_ns: float | None = None,
    params: RefineParams = RefineParams(),
) -> list[TimingEvent]:
    """The offset at each transition window (glove clock), fitted around the coarse clock.

    ``hmap``: the gestures' camera-vs-glove openness map (no events without one).  Each
    event's ``level`` is left for ``calibrated_events`` to judge.
    """
    if hmap is None:
        return []  # no calibrated map: a single edge cannot be timed
    search = params.search_ms * 1e6
    tc = np.asarray(t_cam, np.float64)
    co = np.asarray(cam_open, np.float64)
    tg = np.asarray(t_glove, np.float64)
    go = np.asarray(glove_open, np.float64)

    def timed(c0: float, c1: float, guess: float, fixed: OpennessMap | None) -> PeakInfo | None:
        """The shift in camera span (c0, c1) by correlation; None if weak or on the border."""
        centre = 0.5 * (c0 + c1)
        pk = fit_offset(
            tc,
            co,
            tg,
            go,
            (c0, c1),
            guess,
            search_ns=search,
            drift_ppm=coarse.drift_ppm,
            ref_ns=centre,
            step_ns=2e6,
            exclusion_ns=0.5 * search,
            max_gap_ns=max_gap_ns,
            fixed_map=fixed,
        )
        if not (np.isfinite(pk.r) and pk.r >= params.min_r):
            return None
        if abs(pk.offset_ns - guess) >= search - 2e6:
            return None  # optimum on the border: the true shift is not inside the search
        return pk

    def se_of(span: tuple[float, float], offset_ns: float, h: OpennessMap) -> float:
        return _timing_se(tc, co, tg, go, span, offset_ns, coarse.drift_ppm, h, max_gap_ns)

    events = []
    spans = []  # (camera span, window index, direction) of each event
    for i, (w0, w1, change) in enumerate(windows):
        c0, c1 = (float(x) for x in coarse.camera_time(np.array([w0, w1])))
        centre = 0.5 * (c0 + c1)
        sel = (tc >= c0) & (tc <= c1) & np.isfinite(co)
        if sel.sum() < 8:
            continue
        lo, hi = np.percentile(co[sel], [5, 95])
        if hi - lo < params.min_camera_span:
            continue  # the camera does not see a fist/open change here
        pk = timed(c0, c1, coarse.offset_at(centre), hmap)
        if pk is None:
            continue
        h = pk.map if pk.map is not None else (lambda x: x)
        q = ClockModel(pk.offset_ns, coarse.drift_ppm, centre).glove_time(tc[sel])
        gq = interp_nan(tg, go, q)
        level = float(np.sqrt(np.nanmean((co[sel] - h(gq)) ** 2)))
        edge = _direction(tg, go, w0, w1)
        events.append(TimingEvent(centre, pk.offset_ns, pk.r, change, level, edge=edge))
        spans.append(((c0, c1), i))
    if params.own_map:
        _time_gestures(events, spans, timed, params, se_of)
    for ev, (span, _i) in zip(events, spans, strict=True):
        if ev.group is None:  # a gesture's edges got theirs with the gesture's own map
            ev.se_ns = se_of(span, ev.offset_ns, hmap)
    return events


def _direction(t: np.ndarray, s: np.ndarray, w0: float, w1: float) -> str:
    """ "rise" if the openness ends the window (w0, w1) higher than it starts, else "fall"."""
    v = s[(t >= w0) & (t <= w1)]
    k = max(1, len(v) // 5)
    if len(v) < 2:
        return ""
    return "rise" if float(np.mean(v[-k:])) > float(np.mean(v[:k])) else "fall"


def _timing_se(
    t_cam: np.ndarray,
    cam_open: np.ndarray,
    t_glove: np.ndarray,
    glove_open: np.ndarray,
    span: tuple[float, float],
    offset_ns: float,
    drift_ppm: float,
    h: OpennessMap,
    max_gap_ns: float | None,
) -> float:
    """The standard error (ns) of the shift fitted in camera ``span``: the least-squares timing
    error of a known waveform in white noise, ``s / sqrt(sum (dp/dt - mean)^2)``, where ``p`` is
    the prediction ``a h(g(t)) + b`` the correlation compares the frames with, ``s`` the frames'
    RMS residual about it (3 parameters: shift, gain, level) and ``dp/dt`` its slope at each
    frame.  NaN when fewer than 8 frames or no slope."""
    c0, c1 = span
    sel = (t_cam >= c0) & (t_cam <= c1) & np.isfinite(cam_open)
    t, c = t_cam[sel], cam_open[sel]
    clock = ClockModel(offset_ns, drift_ppm, 0.5 * (c0 + c1))
    q = clock.glove_time(t)
    dq = 2e6
    f, f1, f2 = (h(interp_nan(t_glove, glove_open, q + d, max_gap_ns)) for d in (0.0, -dq, dq))
    ok = np.isfinite(f) & np.isfinite(f1) & np.isfinite(f2)
    if ok.sum() < 8:
        return float("nan")
    a = np.stack([f[ok], np.ones(int(ok.sum()))], 1)
    coef, *_ = np.linalg.lstsq(a, c[ok], rcond=None)
    res = c[ok] - a @ coef
    slope = coef[0] * (f1[ok] - f2[ok]) / (2 * dq)  # d prediction / d shift (per ns)
    ss = float(np.sum((slope - slope.mean()) ** 2))
    if not ss > 0:
        return float("nan")
    return float(np.sqrt(np.sum(res**2) / (ok.sum() - 3) / ss))


def _time_gestures(
    events: list[TimingEvent], spans: list, timed, params: RefineParams, se_of=None
) -> None:
    """Each opening directly followed by a closing (windows next to each other, the open hand
    held at most ``max_hold_s``) is one gesture: its openness map is fitted over both edges at
    the shift where they agree, and each edge is timed again with that map (in place).  The
    events of a gesture get its ``group`` number; an edge whose gesture fit fails keeps its
    timing with the shared map and stays on its own."""
    group = 0
    k = 0
    while k + 1 < len(events):
        a, b = events[k], events[k + 1]
        (sa, ia), (sb, ib) = spans[k], spans[k + 1]
        if not (
            a.edge == "rise"
            and b.edge == "fall"
            and ib == ia + 1
            and sb[0] - sa[1] <= params.max_hold_s * 1e9
        ):
            k += 1
            continue
        guess = 0.5 * (a.offset_ns + b.offset_ns)
        pk = timed(sa[0], sb[1], guess, None)
        if pk is not None and pk.map is not None and pk.map.increasing:
            edges = [timed(sp[0], sp[1], pk.offset_ns, pk.map) for sp in (sa, sb)]
            if all(e is not None for e in edges):
                for ev, e, sp in zip((a, b), edges, (sa, sb), strict=True):  # at their centres
                    ev.offset_ns, ev.r, ev.group = e.offset_ns, e.r, group
                    if se_of is not None:  # each edge with the gesture's map held fixed
                        ev.se_ns = se_of(sp, e.offset_ns, pk.map)
                group += 1
                k += 2
                continue
        k += 1


def calibrated_events(
    events: list[TimingEvent],
    gesture_edges: list[float],
    params: RefineParams = RefineParams(),
) -> list[TimingEvent]:
    """The events whose camera openness follows ``h`` as closely as the gestures' own edges do.

    The reference is the median ``level`` of the events centred within ``pad_s`` of a gesture
    edge (``gesture_edges``: camera times of the gestures' 0.5-crossings); an event is kept if
    its level is at most ``max_level_ratio`` times that, or under ``min_level_rms``.  Without an
    event at a gesture edge, ``min_level_rms`` alone decides.
    """
    near = params.pad_s * 1e9
    at_edge = [e.level for e in events if any(abs(e.t_ns - t) <= near for t in gesture_edges)]
    ref = float(np.median(at_edge)) if at_edge else 0.0
    limit = max(params.max_level_ratio * ref, params.min_level_rms)
    return [e for e in events if e.level <= limit]


def _weighted_line(
    x: np.ndarray, y: np.ndarray, sigma: float, prior: tuple[float, float] | None
) -> tuple[np.ndarray, np.ndarray]:
    """(offset ns, drift ppm) and covariance of ``y = o + d * x`` (x in s*1e3 = ns*1e-6) + prior on d.

    ``sigma``: the standard error of every ``y`` (ns), one for all or one each.
    """
    sig = np.asarray(sigma, np.float64)
    a = np.stack([np.ones_like(x), x], 1) / (sig[:, None] if sig.ndim else sig)
    b = y / sig
    if prior is not None:
        a = np.vstack([a, [0.0, 1.0 / prior[1]]])
        b = np.r_[b, prior[0] / prior[1]]
    scale = np.linalg.norm(a, axis=0)  # columns scaled to unit norm before judging the rank
    if np.any(scale == 0):
        raise np.linalg.LinAlgError("degenerate clock fit")
    an = a / scale
    ata = an.T @ an
    if np.linalg.cond(ata) > 1e10:
        raise np.linalg.LinAlgError("degenerate clock fit")
    cov = np.linalg.inv(ata) / np.outer(scale, scale)
    return cov @ (a.T @ b), cov


def _units(events: list[TimingEvent]) -> list[np.ndarray]:
    """Indices of the events judged and fitted together: the two edges of a gesture (same
    ``group``), every other event on its own."""
    out: dict[object, list[int]] = {}
    for i, e in enumerate(events):
        out.setdefault(("g", e.group) if e.group is not None else ("e", i), []).append(i)
    return [np.array(v) for v in out.values()]


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(intercept, slope) of the Theil-Sen line: the median of the pairwise slopes, then the
    median intercept.  Unlike least squares it is not pulled by a minority of far points."""
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    ok = dx != 0
    if not ok.any():
        raise np.linalg.LinAlgError("degenerate clock fit")
    slope = float(np.median((y[j] - y[i])[ok] / dx[ok]))
    return float(np.median(y - slope * x)), slope


def robust_clock_fit(
    events: list[TimingEvent],
    ref_ns: float,
    prior: tuple[float, float] | None = None,
    params: RefineParams = RefineParams(),
) -> SessionFit | None:
    """Offset and drift through the event offsets, outliers rejected, drift prior applied.

    The two edges of a gesture (events sharing a ``group``) share its openness map and its
    errors, so they are one unit: judged by their mean offset (at their mean time), kept or
    rejected together, and the line goes through the units' means.  A gesture whose edges
    disagree by more than ``max_split_ms`` is rejected whole.  Outliers are judged against a
    Theil-Sen start line through the units (a high-breakdown start: two far events of ten on
    one side, or on opposite sides, neither pull it nor inflate the scatter they are judged
    by), then against the least-squares line of the units kept, iterated.

    With ``params.signal_se`` (and every kept unit's ``se_ns`` known) each unit is weighted by
    its own timing error from the signal (a gesture's edges count once: the mean of their
    variances), never below ``floor_ms``; ``sigma_ns`` is then the median of those.  Otherwise
    the unit scatter ``sigma_ns`` is a random effect per unit: the residual RMS of the unit
    means over their degrees of freedom, pooled with each gesture's half rise-fall difference
    (which measures the same per-edge error the mean of two edges carries), never below
    ``floor_ms``; so a one-gesture session is not granted the agreement of its two edges as
    its accuracy.

    Returns None when fewer than three events (or two with a prior) remain, or fewer than two
    units (one with a prior): the line is not determined by the events and the caller keeps
    its coarse clock.
    """
    n_min = 2 if prior is not None else 3
    if len(events) < n_min:
        return None
    t = np.array([e.t_ns for e in events], np.float64)
    y = np.array([e.offset_ns for e in events], np.float64)
    units = _units(events)
    ut = np.array([t[u].mean() for u in units])
    uy = np.array([y[u].mean() for u in units])
    split = np.array([np.ptp(y[u]) if len(u) > 1 else 0.0 for u in units])
    m = np.array([len(u) for u in units], np.float64)  # a unit mean of m edges: weight m
    x = (ut - ref_ns) * 1e-6  # drift in ppm times x gives ns
    agree = split <= params.max_split_ms * 1e6  # a gesture's edges agree: it may be kept
    keep = agree
    floor = params.floor_ms * 1e6

    def line(sel: np.ndarray, sigma: float, pr) -> tuple[np.ndarray, np.ndarray]:
        # a unit mean of m edges: 1/m of an edge's variance, never below the floor
        return _weighted_line(x[sel], uy[sel], np.maximum(sigma / np.sqrt(m[sel]), floor), pr)

    # outliers are judged against the units' own line when they determine one (a wrong prior
    # must not turn good events into outliers); the prior joins in the final fit
    if len(units) >= 4 and keep.sum() >= 3:
        try:
            sol = np.array(_theil_sen(x[keep], uy[keep]))
        except np.linalg.LinAlgError:
            return None
        for it in range(10):
            res = uy - (sol[0] + sol[1] * x)
            mad = float(np.median(np.abs(res[keep] - np.median(res[keep]))))
            sigma = max(1.4826 * mad, floor)
            new = (np.abs(res) <= max(params.reject_k * sigma, params.reject_min_ms * 1e6)) & agree
            if new.sum() < 3:
                return None
            if it > 0 and np.array_equal(new, keep):
                break
            keep = new
            try:
                sol, _cov = line(keep, floor, None)
            except np.linalg.LinAlgError:
                return None
    if m[keep].sum() < n_min or keep.sum() < (1 if prior is not None else 2):
        return None
    try:
        sol, _cov = line(keep, floor, prior)
    except np.linalg.LinAlgError:
        return None
    xe = (t - ref_ns) * 1e-6
    ev_res = y - (sol[0] + sol[1] * xe)  # each edge's: the line's slope within a gesture removed
    sigma = _unit_sigma(ev_res, units, keep, uy - (sol[0] + sol[1] * x), prior is not None, floor)
    # each unit's own timing error from the signal: a gesture's edges share the map fitted to
    # both, so their errors are one (the mean of their variances, no averaging credit)
    use = np.array([np.sqrt(np.mean([events[i].se_ns ** 2 for i in u])) for u in units])
    signal = params.signal_se and bool(np.all(np.isfinite(use[keep])))
    try:
        if signal:
            sol, cov = _weighted_line(x[keep], uy[keep], np.maximum(use[keep], floor), prior)
            sigma = float(np.median(np.maximum(use[keep], floor)))
        else:
            sol, cov = line(keep, sigma, prior)
    except np.linalg.LinAlgError:
        return None
    for k, u in zip(keep, units, strict=True):
        for i in u:
            events[i].inlier = bool(k)
    return SessionFit(
        ClockModel(float(sol[0]), float(sol[1]), float(ref_ns)), cov, events, sigma, prior
    )


def _unit_sigma(
    ev_res: np.ndarray,
    units: list[np.ndarray],
    keep: np.ndarray,
    res: np.ndarray,
    with_prior: bool,
    floor: float,
) -> float:
    """The scatter (ns) of one edge about the line (``ev_res``: each event's residual, ``res``:
    each unit mean's), a unit mean of m edges having 1/m of its
    variance: the weighted residual sum of squares of the unit means over their degrees of
    freedom (the prior counts as one observation), pooled with twice the squared half rise-fall
    difference of each gesture kept (one degree of freedom each; the mean and the half
    difference of two edges have the same variance), at least ``floor``."""
    m = np.array([len(u) for u in units], np.float64)
    dof = int(keep.sum()) + with_prior - 2
    ss = float(np.sum(m[keep] * res[keep] ** 2)) if dof > 0 else 0.0
    halves = [0.5 * np.ptp(ev_res[u]) for k, u in zip(keep, units, strict=True) if k and len(u) > 1]
    n = max(dof, 0) + len(halves)
    if n == 0:
        return floor
    return max(float(np.sqrt((ss + 2.0 * float(np.sum(np.square(halves)))) / n)), floor)


def refine_clock(
    t_cam: np.ndarray,
    cam_open: np.ndarray,
    t_glove: np.ndarray,
    glove_open: np.ndarray,
    coarse: ClockModel,
    *,
    prior: tuple[float, float] | None = None,
    hmap: OpennessMap | None = None,
    gesture_edges: list[float] = (),
    max_gap_ns: float | None = None,
    params: RefineParams = RefineParams(),
    glove_timing: np.ndarray | None = None,
) -> SessionFit | None:
    """Transitions found in the glove, timed in both streams, fitted by one robust line.

    The transitions are found in ``glove_open`` (the 0 fist .. 1 open scale its thresholds
    are on) and timed against ``glove_timing`` (M,) when given: the glove signal that
    measures what this camera channel measures (``hmap`` maps it onto ``cam_open``).

    Runs twice: the second pass searches around the first pass's clock, so a drift the
    coarse clock got wrong cannot push far events to the border of their search.
    """
    if prior is not None:
        prior = (float(prior[0]), max(float(prior[1]), params.prior_floor_ppm))
    windows = transition_windows(t_glove, glove_open, params)
    clock = coarse
    fit = None
    for _ in range(2):
        events = event_offsets(
            t_cam,
            cam_open,
            t_glove,
            glove_open if glove_timing is None else glove_timing,
            windows,
            clock,
            hmap=hmap,
            max_gap_ns=max_gap_ns,
            params=params,
        )
        events = calibrated_events(events, list(gesture_edges), params)
        new = robust_clock_fit(events, coarse.ref_ns, prior, params)
        if new is None:
            break
        fit, clock = new, new.clock
    return fit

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
3. ``robust_clock_fit``: ``offset(t) = offset + drift * (t - ref)`` through
   the event offsets by iterated least squares with the driver's
   clock-mapping drift as a Gaussian prior; events farther than ``reject_k``
   robust sigmas (1.4826 MAD) from the line are rejected as outliers.

The covariance of (offset, drift) gives the per-frame mapping uncertainty
``sqrt(var_o + (t - ref)^2 var_d + 2 (t - ref) cov_od)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .clockfit import ClockModel, OpennessMap, fit_offset, interp_nan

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
    ``prior_floor_ppm``: the smallest standard error granted to the clock-mapping drift prior.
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
    events = []
    for w0, w1, change in windows:
        c0, c1 = (float(x) for x in coarse.camera_time(np.array([w0, w1])))
        centre = 0.5 * (c0 + c1)
        sel = (tc >= c0) & (tc <= c1) & np.isfinite(co)
        if sel.sum() < 8:
            continue
        lo, hi = np.percentile(co[sel], [5, 95])
        if hi - lo < params.min_camera_span:
            continue  # the camera does not see a fist/open change here
        pk = fit_offset(
            tc,
            co,
            t_glove,
            glove_open,
            (c0, c1),
            coarse.offset_at(centre),
            search_ns=search,
            drift_ppm=coarse.drift_ppm,
            ref_ns=centre,
            step_ns=2e6,
            exclusion_ns=0.5 * search,
            max_gap_ns=max_gap_ns,
            fixed_map=hmap,
        )
        if not (np.isfinite(pk.r) and pk.r >= params.min_r):
            continue
        if abs(pk.offset_ns - coarse.offset_at(centre)) >= search - 2e6:
            continue  # optimum on the border: the true shift is not inside the search
        h = pk.map if pk.map is not None else (lambda x: x)
        q = ClockModel(pk.offset_ns, coarse.drift_ppm, centre).glove_time(tc[sel])
        gq = interp_nan(np.asarray(t_glove, np.float64), np.asarray(glove_open, np.float64), q)
        level = float(np.sqrt(np.nanmean((co[sel] - h(gq)) ** 2)))
        events.append(TimingEvent(centre, pk.offset_ns, pk.r, change, level))
    return events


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
    """(offset ns, drift ppm) and covariance of ``y = o + d * x`` (x in s*1e3 = ns*1e-6) + prior on d."""
    a = np.stack([np.ones_like(x), x], 1) / sigma
    b = y / sigma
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


def robust_clock_fit(
    events: list[TimingEvent],
    ref_ns: float,
    prior: tuple[float, float] | None = None,
    params: RefineParams = RefineParams(),
) -> SessionFit | None:
    """Offset and drift through the event offsets, outliers rejected, drift prior applied.

    Returns None when fewer than three events (or two with a prior) remain: the line is not
    determined by the events and the caller keeps its coarse clock.
    """
    n_min = 2 if prior is not None else 3
    if len(events) < n_min:
        return None
    t = np.array([e.t_ns for e in events])
    y = np.array([e.offset_ns for e in events])
    x = (t - ref_ns) * 1e-6  # drift in ppm times x gives ns
    keep = np.ones(len(t), bool)
    floor = params.floor_ms * 1e6
    sigma = floor
    # outliers are judged against the events' own line when they determine one (a wrong prior
    # must not turn good events into outliers); the prior joins in the final fit
    loop_prior = None if len(t) >= 4 else prior
    for _ in range(10):
        if keep.sum() < (3 if loop_prior is None else 2):
            return None
        try:
            sol, _cov = _weighted_line(x[keep], y[keep], sigma, loop_prior)
        except np.linalg.LinAlgError:
            return None
        res = y - (sol[0] + sol[1] * x)
        mad = float(np.median(np.abs(res[keep] - np.median(res[keep]))))
        sigma = max(1.4826 * mad, floor)
        new = np.abs(res) <= max(params.reject_k * sigma, params.reject_min_ms * 1e6)
        if len(t) < 4 or np.array_equal(new, keep):
            break
        keep = new
    if keep.sum() < n_min:
        return None
    try:
        sol, _cov = _weighted_line(x[keep], y[keep], sigma, prior)
    except np.linalg.LinAlgError:
        return None
    # the event scatter for the covariance: residual RMS over the degrees of freedom (the prior
    # counts as one observation), never below the floor
    res = y[keep] - (sol[0] + sol[1] * x[keep])
    dof = int(keep.sum()) + (prior is not None) - 2
    sigma = max(float(np.sqrt(np.sum(res**2) / max(dof, 1))), floor)
    try:
        sol, cov = _weighted_line(x[keep], y[keep], sigma, prior)
    except np.linalg.LinAlgError:
        return None
    for e, k in zip(events, keep, strict=True):
        e.inlier = bool(k)
    return SessionFit(
        ClockModel(float(sol[0]), float(sol[1]), float(ref_ns)), cov, events, sigma, prior
    )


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
) -> SessionFit | None:
    """Transitions found in the glove, timed in both streams, fitted by one robust line.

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
            glove_open,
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

"""Each timing unit's standard error from its own signal (``RefineParams.signal_se``).

A transition's shift is fitted by correlating the camera openness with ``h`` of the glove
openness; its least-squares timing error is the frames' scatter about that prediction over the
root sum of squares of the prediction's slope (``sync.refine._timing_se``).  The clock line
weights each unit by it (a gesture's two edges count once: they share the map fitted to both)
instead of giving every unit one scatter, and the stated uncertainty is built from it.
"""

from __future__ import annotations

import numpy as np
from _sync_synth import synthetic_streams

from capture.sim_motion import session_motion
from sync.clockfit import ClockModel, OpennessMap, fit_offset
from sync.pipeline import sync_streams
from sync.refine import RefineParams, TimingEvent, _timing_se, robust_clock_fit
from sync.simulate import SimGlove
from sync.streams import SyncParams

OLD = RefineParams(signal_se=False, shared_floor_frames=1 / 80)  # SYNC_VERSION 3's rule


def _edge(noise: float, seed: int):
    """A 0.45 s cosine-eased opening, glove at 90 Hz, camera at 30 fps with white noise."""
    rng = np.random.default_rng(seed)
    tg = np.arange(0, 1.6e9, 1e9 / 90)
    ease = lambda t: 0.5 - 0.5 * np.cos(np.pi * np.clip((t - 0.55e9) / 0.45e9, 0, 1))  # noqa: E731
    tc = np.arange(0, 1.6e9, 1e9 / 30) + rng.uniform(0, 1e9 / 30)
    cam = ease(tc) + rng.normal(0, noise, len(tc))
    return tc, cam, tg, ease(tg)


def test_timing_se_matches_the_scatter_of_fitted_shifts():
    """Over 120 noise draws the fitted shifts of one edge scatter as ``_timing_se`` says
    (measured 1.48 vs 1.37 ms at 1 % noise, 5.91 vs 5.46 at 4 %; bound: ratio within
    0.75..1.33), and the error grows in proportion to the camera noise (x3.98 for x4)."""
    h = OpennessMap(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    for noise in (0.01, 0.04):
        shifts, ses = [], []
        for seed in range(120):
            tc, cam, tg, go = _edge(noise, seed)
            span = (0.35e9, 1.25e9)
            pk = fit_offset(tc, cam, tg, go, span, 0.0, search_ns=40e6, step_ns=2e6, fixed_map=h)
            shifts.append(pk.offset_ns)
            ses.append(_timing_se(tc, cam, tg, go, span, pk.offset_ns, 0.0, h, None))
        ratio = np.std(shifts) / np.sqrt(np.mean(np.square(ses)))
        assert 0.75 < ratio < 1.33, (noise, ratio)
        if noise == 0.01:
            se_low = np.median(ses)
    assert 3.0 < np.median(ses) / se_low < 5.0


def test_units_weighted_by_their_own_timing_error():
    """Two gestures, one timed to 0.3 ms at the true offset, one to 3 ms and 3 ms off, the drift
    from a tight prior: the line follows the precise one (the old rule, one scatter for both
    units, takes nearly their mean: 1.50 ms) and states about its error (0.30 ms)."""
    ev = []
    for g, (t, off, se) in enumerate(((2e9, 0.0, 0.3e6), (18e9, 3e6, 3e6))):
        for d in (-0.6e9, 0.6e9):
            ev.append(TimingEvent(t + d, off, 1.0, 1.0, group=g, se_ns=se))
    new = robust_clock_fit([TimingEvent(**vars(e)) for e in ev], 2e9, (0.0, 1.0))
    old = robust_clock_fit([TimingEvent(**vars(e)) for e in ev], 2e9, (0.0, 1.0), OLD)
    assert abs(new.clock.offset_ns) < 0.2e6 and 0.25e6 < np.sqrt(new.cov[0, 0]) < 0.35e6
    assert abs(old.clock.offset_ns) > 1.0e6


def test_one_gesture_sessions_closer_with_their_own_weights():
    """Synthetic sessions without the closing gesture (camera openness a known map of the
    glove's plus 1.2 % noise): weighting each unit by its own timing error puts the offset at the
    reference 2.05 ms RMS off over 8 sessions, the old rule 3.00 (bound: under 0.8 of it)."""
    err = {"new": [], "old": []}
    for seed in range(8):
        m = session_motion(14.0, seed=seed, closing_init=False)
        glove = SimGlove(offset_ms=30.0 + seed, drift_ppm=40.0 * np.sin(seed))
        cam, g, truth = synthetic_streams(m, glove, seed=seed, noise=0.012)
        for rule, p in (("new", SyncParams()), ("old", SyncParams(refine=OLD))):
            r = sync_streams(cam, g, p)
            ref = r.clock.ref_ns
            err[rule].append((r.clock.offset_at(ref) - truth.clock.offset_at(ref)) / 1e6)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    assert rms["new"] < 0.8 * rms["old"], rms


def test_clock_model_reference_unchanged():
    """The refined clock keeps the coarse clock's reference instant under both rules."""
    ev = [TimingEvent(t, 1e6, 1.0, 1.0, se_ns=0.5e6) for t in (1e9, 5e9, 9e9, 13e9)]
    for p in (RefineParams(), OLD):
        fit = robust_clock_fit([TimingEvent(**vars(e)) for e in ev], 3e9, (0.0, 5.0), p)
        assert isinstance(fit.clock, ClockModel) and fit.clock.ref_ns == 3e9
        assert abs(fit.clock.offset_ns - 1e6) < 1e3

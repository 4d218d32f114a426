"""Wrong fits found against the session: the per-frame checks judged by the session's own fits.

A frame's fit can be wrong (ICP stopped in a wrong minimum: the wrist a finger's
width off, or the hand flipped) and still pass the fixed checks of ``fit``,
because on a real person with stereo depth every fit has some residual.  What
marks the wrong ones is that they stand out from the session's other fits,
which see the same camera, the same depth noise at about the same distance and
the same hand-model mismatch.  ``outlier_frames`` flags a fitted, so far
unflagged frame when

- its residual is more than ``OUTLIER_SIGMAS`` robust standard deviations
  (1.4826 x the median absolute deviation) above the session's median, or
  its coverage as many below (the spread is floored so that a session of
  near-identical fits does not flag its ordinary scatter: ``RESIDUAL_FLOOR``
  of the median residual, ``COVERAGE_FLOOR`` of coverage); these need at least
  ``MIN_FRAMES`` fitted frames; with capture times, by as much from the fits
  within ``LOCAL_S`` (the same held pose) as well;
- it jumps away from both neighbours: its wrist and fingertips lie farther
  from the straight interpolation between the neighbouring fits than a hand
  can get with ``MAX_HAND_ACCEL`` (a path with acceleration at most ``a``
  deviates from the chord between times ``t-`` and ``t+`` by at most
  ``a (t - t-) (t+ - t) / 2``) plus ``JUMP_TOL_MM`` of fit noise, and more
  than the neighbours themselves deviate.

The flag is ``result.FLAG_OUTLIER``; such a frame is not ground truth.
"""

from __future__ import annotations

import numpy as np

from dbtools.annotate.result import FLAG_OUTLIER

#: robust standard deviations away from the session's median that make a fit an outlier
OUTLIER_SIGMAS = 4.0
#: floor of the residual's robust spread, as a fraction of the session's median residual (the
#: residual of a right fit is a share of the points on surfaces the model does not match, and
#: moves with the pose by about this much; a wrong fit's grows by a finger's radius)
RESIDUAL_FLOOR = 0.25
#: floor of the coverage's robust spread (coverage is a fraction of a few hundred samples)
COVERAGE_FLOOR = 0.02
#: fewest fitted frames for the session statistics
MIN_FRAMES = 20
#: largest acceleration (mm/s^2) of the hand: fast gestures stay well below 50 m/s^2
MAX_HAND_ACCEL = 50_000.0
#: fit noise allowed on top of the motion bound (mm)
JUMP_TOL_MM = 10.0
#: with capture times, a residual or coverage outlier must stand out from the fits within
#: this many seconds too (the same held pose): how well a right fit's surface matches
#: depends on the pose (a thumb pose of a hand unlike the model's covers less), so a run
#: of right fits of one pose is not judged by the session's other poses alone
LOCAL_S = 1.0
#: fewest fits within ``LOCAL_S`` for the local test (fewer: the session test alone)
MIN_LOCAL = 10


def _robust(x: np.ndarray) -> tuple[float, float]:
    med = float(np.median(x))
    return med, 1.4826 * float(np.median(np.abs(x - med)))


def outlier_frames(
    residual: np.ndarray,
    coverage: np.ndarray,
    ok: np.ndarray,
    time_s: np.ndarray | None = None,
    points: np.ndarray | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Which frames are wrong fits by the session's standard (see the module docstring).

    Parameters
    ----------
    residual, coverage : (N,) per-frame fit measures (NaN where no fit).
    ok : (N,) bool, frames without any flag so far (the only ones judged and used as reference).
    time_s : (N,) frame times (seconds), for the jump check (None: no jump check).
    points : (N, K, 3) mm, camera frame: the wrist and fingertips of each fit (NaN: no fit).

    Returns
    -------
    (N,) bool and a reason per frame ("" where not flagged).
    """
    res = np.asarray(residual, float)
    cov = np.asarray(coverage, float)
    ok = np.asarray(ok, bool) & np.isfinite(res) & np.isfinite(cov)
    n = len(res)
    out = np.zeros(n, bool)
    why = [""] * n
    if ok.sum() >= MIN_FRAMES:
        med_r, sd_r = _robust(res[ok])
        med_c, sd_c = _robust(cov[ok])
        lim_r = med_r + OUTLIER_SIGMAS * max(sd_r, RESIDUAL_FLOOR * med_r)
        lim_c = med_c - OUTLIER_SIGMAS * max(sd_c, COVERAGE_FLOOR)
        t_loc = None if time_s is None else np.asarray(time_s, float)

        def local(i, x, floor, sign):
            """Whether frame i also stands out from the fits of the same held pose."""
            if t_loc is None:
                return True
            near = ok & (np.abs(t_loc - t_loc[i]) <= LOCAL_S)
            near[i] = False
            if near.sum() < MIN_LOCAL:
                return True
            m, sd = _robust(x[near])
            return bool(sign * (x[i] - m) > OUTLIER_SIGMAS * max(sd, floor))

        for i in np.flatnonzero(ok & (res > lim_r)):
            if local(i, res, RESIDUAL_FLOOR * med_r, 1.0):
                out[i], why[i] = True, f"residual {res[i]:.1f} mm > session {lim_r:.1f}"
        for i in np.flatnonzero(ok & (cov < lim_c) & ~out):
            if local(i, cov, COVERAGE_FLOOR, -1.0):
                out[i], why[i] = True, f"coverage {cov[i]:.2f} < session {lim_c:.2f}"
    if time_s is not None and points is not None and n >= 3:
        t = np.asarray(time_s, float)
        p = np.asarray(points, float)
        fitted = ok & np.all(np.isfinite(p.reshape(n, -1)), axis=1)
        dev = np.full(n, np.nan)
        bound = np.full(n, np.inf)
        for i in range(1, n - 1):
            a, b = i - 1, i + 1
            if not (fitted[a] and fitted[i] and fitted[b]) or not t[a] < t[i] < t[b]:
                continue
            w = (t[i] - t[a]) / (t[b] - t[a])
            chord = (1 - w) * p[a] + w * p[b]
            dev[i] = float(np.max(np.linalg.norm(p[i] - chord, axis=1)))
            bound[i] = MAX_HAND_ACCEL * (t[i] - t[a]) * (t[b] - t[i]) / 2 + JUMP_TOL_MM
        for i in range(1, n - 1):
            if not dev[i] > bound[i] or out[i]:
                continue
            nb = [dev[j] for j in (i - 1, i + 1) if np.isfinite(dev[j])]
            if all(dev[i] > v for v in nb):
                out[i], why[i] = True, f"jump {dev[i]:.0f} mm from its neighbours > {bound[i]:.0f}"
    return out, why


#: the points the jump check follows in a row: the wrist and the five fingertips
_JUMP_POINTS = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")


def flag_outlier_rows(rows: list[dict]) -> int:
    """Set ``FLAG_OUTLIER`` on the rows of ``annotations.parquet`` (dicts, in stream order)
    that are wrong fits by the session's standard; returns how many were flagged."""
    if not rows:
        return 0
    # not at import: the table module loads pandas, OpenCV and the hand model (numba)
    from dbtools.annotate.table import row_times_s, set_flags

    res = np.array([r.get("residual_mm", np.nan) for r in rows], float)
    cov = np.array([r.get("coverage", np.nan) for r in rows], float)
    ok = np.array([bool(r.get("ok")) for r in rows])
    t = row_times_s(rows)
    cols = [("w_tx", "w_ty", "w_tz")] + [(f"c_{n}_x", f"c_{n}_y", f"c_{n}_z") for n in _JUMP_POINTS]
    pts = np.array([[[r.get(c, np.nan) for c in trio] for trio in cols] for r in rows], dtype=float)
    dt = np.diff(t)
    timed = len(dt) > 0 and float(np.median(dt)) > 1e-3  # real capture times, not frame indices
    out, _why = outlier_frames(res, cov, ok, t if timed else None, pts if timed else None)
    for i in np.flatnonzero(out):
        set_flags(rows[i], int(rows[i]["flags"]) | FLAG_OUTLIER)
    return int(out.sum())

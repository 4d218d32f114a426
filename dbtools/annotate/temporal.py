"""Smoothing a session's fits over time: a robust constant-velocity RTS smoother.

Per frame, the fit's errors (the glove's angle noise, the depth fit's scatter)
are nearly independent from one frame to the next, while the hand moves
smoothly: its accelerations are bounded.  ``smooth_poses`` therefore smooths
the 27 pose parameters of consecutive fits jointly over time:

- model: every parameter (the wrist rotation as a rotation vector relative to
  the track's mean rotation, the wrist position, the 21 joint angles) follows a
  constant-velocity model driven by white acceleration noise whose scale is the
  acceleration of a hand that holds a pose or moves slowly (``HOLD_ACCEL``);
  each frame measures the parameters with its own noise (``measurement_sigma``:
  from the session's second differences, the part that smooth motion does not
  explain, or given, e.g. the glove's stated error);
- fast real motion (a fist closing in a few hundred ms) is not smeared: the
  process noise of each time step and group of parameters (the wrist rotation,
  the wrist position, each digit's angles) is re-estimated from the smoothed
  track (expectation-maximisation of a per-step variance scale, floored at 1):
  where a group accelerates faster than a held hand, its step's variance grows
  until the motion fits; likewise a frame whose measurement disagrees with the
  track more than its noise allows weighs less (a robust measurement model);
- frames flagged by the fit or the session checks are not measurements; gaps
  longer than ``MAX_GAP_S`` split the track.

A Rauch-Tung-Striebel smoother is the exact posterior of that linear-Gaussian
model, so with a held pose and ``n`` frames within the smoother's reach the
noise falls about as ``1 / sqrt(n)``; ``SmoothResult.sigma`` is the posterior
standard deviation per frame and parameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dbtools.handmodel import DIGITS, DOF_INDEX, N_POSE, N_WRIST

#: RMS acceleration of a hand holding a pose or moving slowly: wrist rotation (rad/s^2),
#: wrist position (mm/s^2), joint angles (rad/s^2).  Faster motion is found from the data
#: (the per-step variance scale), so these set how much a held pose is smoothed.
HOLD_ACCEL = {"rotation": 3.0, "position": 300.0, "angles": 6.0}
#: the most a hand accelerates (same units): the wrist well below 50 m/s^2 (as the session
#: checks of ``outliers`` assume), a turn of the hand or a finger closing into a fist in
#: 0.2 s well below these; the per-step variance scale stops there, so the track does
#: not follow a run of wrong fits that would need more
MAX_ACCEL = {"rotation": 150.0, "position": 50_000.0, "angles": 300.0}
#: a fit farther than this (mm, the wrist; a turn counts at ``LEVER_MM``) from the track
#: that the physically possible motion allows is a wrong fit (``off_track``): fit noise
#: allowance as in ``outliers.JUMP_TOL_MM``
OFF_TRACK_MM = 10.0
#: lever arm (mm) that converts a wrist turn to a displacement: about the palm's length
LEVER_MM = 90.0
#: a gap (s) without a measurement longer than this splits the track: over a longer one a
#: moving hand is not predictable to within the fit noise, and a wrong fit that no check
#: caught would pull the fits across it
MAX_GAP_S = 0.25
#: fewest consecutive-frame second differences for a parameter's noise estimate
MIN_DIFFS = 10
#: floors of the estimated measurement noise: rotation (rad), position (mm), angles (rad)
SIGMA_FLOOR = {"rotation": 1e-3, "position": 0.2, "angles": 2e-3}
#: expectation-maximisation rounds of the per-step process and measurement variance scales
EM_ROUNDS = 10


def parameter_groups() -> list[np.ndarray]:
    """Index groups of the pose vector that move together: wrist rotation, wrist position,
    and each digit's joint angles."""
    groups = [np.arange(0, 3), np.arange(3, 6)]
    for d in DIGITS:
        groups.append(np.array(sorted(i for n, i in DOF_INDEX.items() if n.startswith(d + "_"))))
    return groups


def _kind(i: int) -> str:
    return "rotation" if i < 3 else "position" if i < N_WRIST else "angles"


def _mean_rotation(rv: np.ndarray) -> Rotation:
    return Rotation.from_rotvec(rv).mean()


def to_local(poses: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """Poses (N, 27) -> parameters with the wrist rotation as a rotation vector relative to
    the track's mean rotation (continuous while the hand turns less than ~pi from it)."""
    x = np.array(poses, dtype=np.float64)
    ref = _mean_rotation(x[:, :3])
    x[:, :3] = (ref.inv() * Rotation.from_rotvec(x[:, :3])).as_rotvec()
    return x, ref


def from_local(x: np.ndarray, ref: Rotation) -> np.ndarray:
    out = np.array(x, dtype=np.float64)
    out[:, :3] = (ref * Rotation.from_rotvec(out[:, :3])).as_rotvec()
    return out


def measurement_sigma(t_s: np.ndarray, x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(D,) noise of each parameter of ``x`` (N, D) from the second differences of valid,
    evenly spaced consecutive frames: for white noise of s.d. s on a smooth path,
    ``x[i-1] - 2 x[i] + x[i+1]`` has s.d. ``sqrt(6) s`` (robust: 1.4826 MAD); NaN where
    there are fewer than ``MIN_DIFFS`` of them."""
    t = np.asarray(t_s, float)
    v = np.asarray(valid, bool)
    n, d = x.shape
    out = np.full(d, np.nan)
    if n < 3:
        return out
    dt = np.diff(t)
    pos = dt[dt > 0]
    if not len(pos):
        return out
    step = float(np.median(pos))
    even = np.abs(dt - step) < 0.25 * step
    i = np.arange(1, n - 1)
    keep = v[i - 1] & v[i] & v[i + 1] & even[i - 1] & even[i]
    if keep.sum() < MIN_DIFFS:
        return out
    d2 = x[i[keep] - 1] - 2 * x[i[keep]] + x[i[keep] + 1]
    med = np.median(d2, axis=0)
    return 1.4826 * np.median(np.abs(d2 - med), axis=0) / np.sqrt(6.0)


@dataclass
class SmoothResult:
    """``poses`` (N, 27) smoothed; ``sigma`` (N, 27) posterior s.d. (NaN outside any track);
    ``smoothed`` (N,) bool, frames inside a track of at least 2 measured frames;
    ``process_scale`` (N, G) the per-step variance scale of each group (1: a held hand);
    ``measurement_sigma`` (27,) the noise used."""

    poses: np.ndarray
    sigma: np.ndarray
    smoothed: np.ndarray
    process_scale: np.ndarray
    measurement_sigma: np.ndarray


def _segments(t: np.ndarray, valid: np.ndarray, max_gap_s: float) -> list[np.ndarray]:
    """Index runs (from the first to the last valid frame) without a measurement gap
    longer than ``max_gap_s``."""
    idx = np.flatnonzero(valid)
    if not len(idx):
        return []
    runs, start = [], 0
    for k in range(1, len(idx) + 1):
        if k == len(idx) or t[idx[k]] - t[idx[k - 1]] > max_gap_s:
            runs.append(np.arange(idx[start], idx[k - 1] + 1))
            start = k
    return runs


def rts_smooth(
    t: np.ndarray,
    z: np.ndarray,
    valid: np.ndarray,
    r: np.ndarray,
    q: np.ndarray,
    q_scale: np.ndarray,
    r_scale: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant-velocity RTS smoother, independent per parameter, vectorised over them.

    ``t`` (N,), ``z`` (N, D) measurements, ``valid`` (N,), ``r`` (D,) measurement s.d.,
    ``q`` (D,) acceleration spectral density, ``q_scale`` (N, D) variance scale of the step
    into each frame (row 0 unused), ``r_scale`` (N, D) of each measurement.
    Returns the smoothed means (N, D, 2) (position, velocity), covariances (N, D, 2, 2) and
    the lag-one cross covariances (N, D, 2, 2): entry k is cov(s[k], s[k-1])."""
    n, d = z.shape
    mf = np.zeros((n, d, 2))
    pf = np.zeros((n, d, 2, 2))
    mp = np.zeros((n, d, 2))
    pp = np.zeros((n, d, 2, 2))
    first = int(np.flatnonzero(valid)[0])
    span = max(float(t[-1] - t[0]), 1e-3)
    m = np.stack([z[first], np.zeros(d)], 1)
    p = np.zeros((d, 2, 2))  # a diffuse start: the data decide
    p[:, 0, 0], p[:, 1, 1] = (1e3 * r) ** 2, (1e3 * r / span) ** 2 + (1e3 * r) ** 2
    fs = []
    for k in range(n):
        if k > 0:
            dt = t[k] - t[k - 1]
            f = np.array([[1.0, dt], [0.0, 1.0]])
            qk = (q * q_scale[k])[:, None, None] * np.array(
                [[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]
            )
            m = m @ f.T
            p = f @ p @ f.T + qk
            fs.append(f)
        mp[k], pp[k] = m, p
        if valid[k]:
            s = p[:, 0, 0] + (r**2) * r_scale[k]
            g = p[:, :, 0] / s[:, None]  # (D, 2)
            m = m + g * (z[k] - m[:, 0])[:, None]
            p = p - g[:, :, None] * p[:, 0, :][:, None, :]
        mf[k], pf[k] = m, p
    ms = mf.copy()
    ps = pf.copy()
    cross = np.zeros((n, d, 2, 2))
    for k in range(n - 2, -1, -1):
        f = fs[k]
        c = pf[k] @ f.T @ np.linalg.inv(pp[k + 1])  # (D, 2, 2)
        ms[k] = mf[k] + np.einsum("dij,dj->di", c, ms[k + 1] - mp[k + 1])
        ps[k] = pf[k] + c @ (ps[k + 1] - pp[k + 1]) @ np.transpose(c, (0, 2, 1))
        cross[k + 1] = ps[k + 1] @ np.transpose(c, (0, 2, 1))
    return ms, ps, cross


def _em_scales(t, ms, ps, cross, z, valid, r, q, groups):
    """Per-step process and per-frame measurement variance scales (>= 1) from the smoothed
    track: the expected squared process noise (and measurement residual) over its nominal
    variance, pooled over each group's parameters."""
    n, d = z.shape
    qs = np.ones((n, d))
    rs = np.ones((n, d))
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q0 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        q0i = np.linalg.inv(q0)
        w = ms[k] - ms[k - 1] @ f.T  # (D, 2)
        ew = (
            w[:, :, None] * w[:, None, :]
            + ps[k]
            + f @ ps[k - 1] @ f.T
            - cross[k] @ f.T
            - f @ np.transpose(cross[k], (0, 2, 1))
        )
        lam = np.einsum("ij,dji->d", q0i, ew) / (2.0 * q)
        for g in groups:
            qs[k, g] = max(1.0, float(np.mean(lam[g])))
    res2 = (z - ms[:, :, 0]) ** 2 + ps[:, :, 0, 0]
    lam_r = res2 / r[None, :] ** 2
    for g in groups:
        rs[:, g] = np.maximum(1.0, lam_r[:, g].mean(1))[:, None]
    rs[~valid] = 1.0
    return qs, rs


def smooth_poses(
    t_s: np.ndarray,
    poses: np.ndarray,
    valid: np.ndarray,
    sigma: np.ndarray | None = None,
    hold_accel: dict | None = None,
    max_gap_s: float = MAX_GAP_S,
    max_accel: dict | None = None,
    rounds: int = EM_ROUNDS,
) -> SmoothResult:
    """Smooth a session's fitted poses over time (see the module docstring).

    Parameters
    ----------
    t_s : (N,) frame times (s), increasing.
    poses : (N, 27) fitted poses (NaN allowed where not ``valid``).
    valid : (N,) bool, the frames that are measurements (fitted, not flagged).
    sigma : (27,) measurement noise per parameter (rad, mm); NaN entries (or None) are
        estimated from the session (``measurement_sigma``), floored by ``SIGMA_FLOOR``.
    hold_accel, max_accel : overrides of ``HOLD_ACCEL``, ``MAX_ACCEL``.
    """
    t = np.asarray(t_s, float)
    x = np.asarray(poses, float)
    v = np.asarray(valid, bool) & np.all(np.isfinite(x), axis=1)
    n = len(t)
    if x.shape != (n, N_POSE):
        raise ValueError(f"poses must be ({n}, {N_POSE}), got {x.shape}")
    if n > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("frame times must increase")
    acc = {**HOLD_ACCEL, **(hold_accel or {})}
    groups = parameter_groups()
    out = x.copy()
    sd = np.full((n, N_POSE), np.nan)
    done = np.zeros(n, bool)
    scale = np.ones((n, len(groups)))
    if v.sum() < 2:
        return SmoothResult(out, sd, done, scale, np.full(N_POSE, np.nan))
    loc = np.full_like(x, np.nan)
    loc[v], ref = to_local(x[v])
    est = measurement_sigma(t, loc, v)
    given = np.full(N_POSE, np.nan) if sigma is None else np.asarray(sigma, float)
    r = np.where(np.isfinite(given), given, est)
    floor = np.array([SIGMA_FLOOR[_kind(i)] for i in range(N_POSE)])
    r = np.where(np.isfinite(r), np.maximum(r, floor), np.nan)
    dt0 = float(np.median(np.diff(t)))
    # white acceleration of RMS a over a frame: the velocity changes by about a dt per frame
    q = np.array([acc[_kind(i)] ** 2 * dt0 for i in range(N_POSE)])
    top = {**MAX_ACCEL, **(max_accel or {})}
    cap = np.array([max(1.0, (top[_kind(i)] / acc[_kind(i)]) ** 2) for i in range(N_POSE)])
    for seg in _segments(t, v, max_gap_s):
        if v[seg].sum() < 2:
            continue
        cols = np.flatnonzero(np.isfinite(r))
        ts, zs, vs = t[seg], np.nan_to_num(loc[seg][:, cols]), v[seg]
        rr, qq = r[cols], q[cols]
        gl = [np.flatnonzero(np.isin(cols, g)) for g in groups]
        gl = [g for g in gl if len(g)]
        qs = np.ones((len(seg), len(cols)))
        rs = np.ones((len(seg), len(cols)))
        for _ in range(max(1, rounds)):
            ms, ps, cr = rts_smooth(ts, zs, vs, rr, qq, qs, rs)
            qn, rn = _em_scales(ts, ms, ps, cr, zs, vs, rr, qq, gl)
            # over-relaxed where a scale grows (plain EM creeps up to a maneuver's variance,
            # since the smoothed track it judges by is itself shrunk towards a held pose)
            qs = np.minimum(np.where(qn > qs, qn * qn / qs, qn), cap[cols][None, :])
            rs = np.where(rn > rs, rn * rn / rs, rn)
        ms, ps, _ = rts_smooth(ts, zs, vs, rr, qq, qs, rs)
        sm = loc[seg].copy()
        sm[:, cols] = ms[:, :, 0]
        rows = np.all(np.isfinite(sm), axis=1)
        out[seg[rows]] = from_local(sm[rows], ref)
        s = np.full((len(seg), N_POSE), np.nan)
        s[:, cols] = np.sqrt(ps[:, :, 0, 0])
        sd[seg] = s
        done[seg] = True
        for j, g in enumerate(groups):
            sel = np.flatnonzero(np.isin(cols, g))
            if len(sel):
                scale[seg, j] = qs[:, sel].max(1)
    return SmoothResult(out, sd, done, scale, r)


def off_track(
    poses: np.ndarray, result: SmoothResult, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Which valid fits lie off the smoothed track by more than ``OFF_TRACK_MM``: the track
    follows any motion up to ``MAX_ACCEL``, so a fit it cannot reach (a run of a few
    frames away and back, which the neighbour check of ``outliers`` misses when the wrong
    frames are each other's neighbours) would need a faster hand.  Returns (N,) bool and
    the deviation (N,) mm (the wrist's displacement, or its turn at ``LEVER_MM``)."""
    x = np.asarray(poses, float)
    dev = np.full(len(x), np.nan)
    use = np.asarray(valid, bool) & result.smoothed & np.all(np.isfinite(x), axis=1)
    if use.any():
        dp = np.linalg.norm(x[use, 3:6] - result.poses[use, 3:6], axis=1)
        turn = (
            Rotation.from_rotvec(result.poses[use, :3]).inv() * Rotation.from_rotvec(x[use, :3])
        ).magnitude()
        dev[use] = np.maximum(dp, LEVER_MM * turn)
    return use & (dev > OFF_TRACK_MM), dev


def smooth_rows(
    rows: list[dict],
    model,
    intrinsics,
    color_intrinsics=None,
    color_extrinsic=None,
    sigma: np.ndarray | None = None,
) -> SmoothResult | None:
    """Smooth the usable rows of ``annotations.parquet`` (dicts in stream order) in place:
    their wrist and angle columns, the joints (forward kinematics with ``model``, the
    fitter's hand), their pixel coordinates and the rendered model mask.  Flagged rows keep
    their own fit (they are not measurements and stay excluded); usable rows ``off_track``
    are flagged ``outlier`` and keep theirs too.  Returns the
    ``SmoothResult``, or None when the rows carry no capture times (frame indices only)."""
    from dbtools.annotate.render import render_mask
    from dbtools.annotate.result import FLAG_OUTLIER
    from dbtools.annotate.surface import HandSurface
    from dbtools.annotate.table import (
        ANGLE_COLUMNS,
        WRIST_COLUMNS,
        encode_mask,
        pose_columns,
        row_times_s,
        set_flags,
    )
    from dbtools.fk import forward_kinematics

    if len(rows) < 3:
        return None
    t = row_times_s(rows)
    dt = np.diff(t)
    if not np.all(dt > 0) or float(np.median(dt)) <= 1e-3:  # frame indices, not capture times
        return None
    cols = WRIST_COLUMNS + ANGLE_COLUMNS
    poses = np.array([[r.get(c, np.nan) for c in cols] for r in rows], float)
    ok = np.array([bool(r.get("ok")) for r in rows])
    res = smooth_poses(t, poses, ok, sigma=sigma)
    bad, _dev = off_track(poses, res, ok)
    for i in np.flatnonzero(bad):
        set_flags(rows[i], int(rows[i]["flags"]) | FLAG_OUTLIER)
    for i in np.flatnonzero(ok & ~bad & res.smoothed):
        p = res.poses[i]
        r = rows[i]
        joints = forward_kinematics(p, model)
        # keypoints only for joints in front of the camera; otherwise the row keeps its own
        r.update(pose_columns(p, joints, intrinsics, color_intrinsics, color_extrinsic))
        surf = HandSurface.from_angles(p[N_WRIST:], model)
        r["mask_png"] = encode_mask(render_mask(p, intrinsics, surf))
    return res

"""Which frames of a session calibrate the hand, and which glove angles go with them.

The calibration (``dbtools.annotate.calibrate``) explains a few frames' depth by
one hand model and each frame's joint angles, with the glove reading as the
angles' prior.  Two choices made here decide how much of the glove's error ends up
in the bone lengths:

- **which frames**: open, flat hands (each digit's full length,
  ``open_hand_frames``) and the postures farthest from them and from each other
  (``flexed_frames``: where the phalanges are told apart);
- **which angles**: a single glove reading carries the glove's whole error, and
  choosing frames by their readings favours the readings whose error is largest
  (the most flexed-looking of a held fist is the one the glove over-reads).
  Where the hand holds a posture, the readings of the neighbouring frames
  measure the same angles: ``held_glove`` averages them, and tells which frames
  lie in such a stretch.

A stretch is *held* when its readings are explained by one posture and the
glove's stated error (``sigma_deg``): the readings' scatter about their mean,
over every angle and frame of the window, is within what that error makes
(a chi-square bound at about 3 sigma).  The test needs no threshold of its own:
a glove noisier than stated finds fewer held frames (and falls back to all),
a glove steadier than stated finds more.  A frame with any non-finite angle
breaks the stretches it would belong to.
"""

from __future__ import annotations

import numpy as np

from dbtools.handmodel import ANGLE_DOF

#: flexion angles that must be small for a frame to count as an open hand
FLEX = tuple(i for i, n in enumerate(ANGLE_DOF) if n.endswith("_flex") and "thumb_tm" not in n)
#: frames on each side of a calibration frame whose glove readings are averaged with it
HALF_WINDOW = 3


def held_glove(
    angles: np.ndarray,
    sigma_deg: float,
    times_s: np.ndarray | None = None,
    half_window: int = HALF_WINDOW,
) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, held)``: per frame the mean (N, 21) of the glove readings of the frame and its
    ``half_window`` neighbours on each side, and whether that stretch is held (the module
    docstring): all ``2 * half_window + 1`` frames finite, consecutive in time (``times_s``:
    no gap over 1.5 frame intervals) and their scatter within the glove's ``sigma_deg``.

    Frames that are not held keep their own reading as the mean.  ``sigma_deg`` <= 0 or
    ``half_window`` < 1: every frame its own reading, none held."""
    a = np.asarray(angles, dtype=np.float64)
    n, k = len(a), int(half_window)
    mean, held = a.copy(), np.zeros(n, bool)
    w = 2 * k + 1
    if sigma_deg <= 0 or k < 1 or n < w:
        return mean, held
    ok = np.all(np.isfinite(a), axis=1)
    if times_s is not None:
        t = np.asarray(times_s, dtype=np.float64)
        dt = np.diff(t)
        step = float(np.median(dt)) if len(dt) else 0.0
        joined = dt <= 1.5 * step if step > 0 else np.zeros(len(dt), bool)
    else:
        joined = np.ones(max(n - 1, 0), bool)
    # windows of w frames: every frame finite, every step joined
    win_ok = np.lib.stride_tricks.sliding_window_view(ok, w).all(1)
    win_ok &= np.lib.stride_tricks.sliding_window_view(joined, w - 1).all(1)
    z = np.where(ok[:, None], a, 0.0)
    c1 = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(z, axis=0)])
    c2 = np.concatenate([np.zeros((1, a.shape[1])), np.cumsum(z * z, axis=0)])
    s1, s2 = c1[w:] - c1[:-w], c2[w:] - c2[:-w]
    m = s1 / w
    scatter = np.sum(s2 - w * m * m, axis=1) / np.deg2rad(sigma_deg) ** 2
    dof = (w - 1) * a.shape[1]
    still = win_ok & (scatter <= dof + 3.0 * np.sqrt(2.0 * dof))
    centre = np.arange(k, n - k)
    mean[centre[still]] = m[still]
    held[centre[still]] = True
    return mean, held


def open_hand_frames(
    angles: np.ndarray, usable: np.ndarray | None = None, max_flex_deg: float = 20.0, n: int = 10
) -> np.ndarray:
    """Indices of up to ``n`` frames, spread in time, whose glove flexions are all below
    ``max_flex_deg`` (the thumb's TM joint excepted): the hand is open and flat."""
    a = np.asarray(angles, dtype=np.float64)
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.abs(a[:, FLEX]) < np.deg2rad(max_flex_deg), 1)
    if usable is not None:
        ok &= np.asarray(usable, bool)
    idx = np.flatnonzero(ok)
    if len(idx) <= n:
        return idx
    return idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]


def flexed_frames(
    angles: np.ndarray,
    usable: np.ndarray | None = None,
    n: int = 10,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Indices of up to ``n`` frames whose glove postures differ most from each other and
    from the open hand (farthest-point sampling over the flexion angles, from the flat hand):
    fists, half-closed hands, single fingers bent.  ``exclude``: frames already chosen."""
    a = np.asarray(angles, dtype=np.float64)
    ok = np.all(np.isfinite(a), axis=1)
    if usable is not None:
        ok &= np.asarray(usable, bool)
    if exclude is not None:
        ok[np.asarray(exclude, int)] = False
    idx = np.flatnonzero(ok)
    if len(idx) == 0 or n <= 0:
        return np.zeros(0, int)
    f = a[idx][:, list(FLEX)]
    d = np.linalg.norm(f, axis=1)  # distance to the flat hand (all flexions 0)
    out = []
    for _ in range(min(n, len(idx))):
        j = int(np.argmax(d))
        if d[j] <= 0:
            break
        out.append(idx[j])
        d = np.minimum(d, np.linalg.norm(f - f[j], axis=1))
    return np.sort(np.array(out, int))


def calibration_frames(
    angles: np.ndarray, usable: np.ndarray | None = None, n_open: int = 6, n_flexed: int = 10
) -> np.ndarray:
    """The frames a per-bone calibration uses: ``n_open`` open-hand frames (``open_hand_frames``:
    each digit's full length) and ``n_flexed`` flexed ones (``flexed_frames``: where the
    phalanges are told apart), sorted."""
    op = open_hand_frames(angles, usable, n=n_open)
    fl = flexed_frames(angles, usable, n=n_flexed, exclude=op)
    return np.unique(np.concatenate([op, fl]).astype(int))


def held_calibration_frames(
    angles: np.ndarray,
    sigma_deg: float,
    usable: np.ndarray | None = None,
    times_s: np.ndarray | None = None,
    per_bone: bool = True,
    n_open: int = 6,
    n_flexed: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, angles)``: the calibration frames (``calibration_frames``, or with
    ``per_bone=False`` ``open_hand_frames``) chosen among the held frames by their averaged
    readings (``held_glove``), and those averaged readings (len(frames), 21).

    Where fewer held frames than wanted exist, the rest are chosen among the others by
    their own readings, as without the averaging."""
    a = np.asarray(angles, dtype=np.float64)
    ok = np.ones(len(a), bool) if usable is None else np.asarray(usable, bool).copy()
    mean, held = held_glove(a, sigma_deg, times_s)
    chosen = np.zeros(0, int)

    def more(select, n):  # held frames first, by their averaged readings; then the others
        got = select(mean, ok & held, n, chosen)
        if len(got) < n:
            rest = select(a, ok & ~held, n - len(got), np.concatenate([chosen, got]))
            got = np.concatenate([got, rest])
        return np.asarray(got, int)

    def open_sel(src, use, n, excl):
        use = use.copy()
        use[excl] = False
        return open_hand_frames(src, use, n=n)

    def flexed_sel(src, use, n, excl):
        return flexed_frames(src, use, n=n, exclude=excl)

    chosen = more(open_sel, n_open)
    if per_bone:
        chosen = np.concatenate([chosen, more(flexed_sel, n_flexed)])
    idx = np.unique(chosen)
    return idx, mean[idx]

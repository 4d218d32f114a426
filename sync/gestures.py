"""The fist-open-fist gesture found in both streams, and the camera openness sync reads.

``CameraSignal`` computes the raw camera openness lazily, only for the frames
sync looks at; ``find_gesture_pair`` finds one gesture in the glove and the
camera within a span of camera time and says which stream lacks it when one
does; ``gesture_levels`` gives the camera's fist and open levels of a found
gesture (the camera's scale is normalised by them).
"""

from __future__ import annotations

import numpy as np

from .events import Gesture, NoGestureError, describe_window, detect_gesture
from .openness import camera_channels, normalise
from .streams import CameraStream, SyncParams

__all__ = ["CameraSignal", "find_gesture_pair", "gesture_levels"]


class CameraSignal:
    """Raw camera openness (N,), computed frame by frame only where sync looks (NaN elsewhere).

    ``raw`` is the hull deficit (the channel the gestures are found in); ``hull`` the second
    timing channel, the hull area x depth^2 (``sync.openness.camera_channels``), computed in
    the same pass from depth frames or taken from ``cam.hull_area`` (all NaN when neither).
    """

    def __init__(self, cam: CameraStream) -> None:
        self.cam = cam
        n = len(cam.t_ns)
        self.raw = (
            np.asarray(cam.openness, np.float64).copy()
            if cam.openness is not None
            else np.full(n, np.nan)
        )
        self.hull = (
            np.asarray(cam.hull_area, np.float64).copy()
            if cam.hull_area is not None
            else np.full(n, np.nan)
        )
        self.done = np.ones(n, bool) if cam.openness is not None else np.zeros(n, bool)

    def ensure(self, t0: float, t1: float) -> np.ndarray:
        """Compute the frames within camera times [t0, t1]; returns their mask."""
        sel = (self.cam.t_ns >= t0) & (self.cam.t_ns <= t1)
        todo = np.flatnonzero(sel & ~self.done)
        if len(todo):
            d = self.cam.depth
            ch = np.array(
                [camera_channels(d(int(i)) if callable(d) else d[i]) for i in todo], np.float64
            ).reshape(-1, 2)
            self.raw[todo], self.hull[todo] = ch[:, 0], ch[:, 1]
            self.done[todo] = True
        return sel


def _camera_gesture(
    cam: CameraStream,
    sig: CameraSignal,
    cspan: tuple[float, float],
    where: str,
    which: str,
    p: SyncParams,
    hint: str,
) -> Gesture:
    """The gesture in the camera openness within ``cspan``; NoGestureError says what was seen."""
    csel = sig.ensure(*cspan)
    raw = sig.raw[csel]
    n_ok = int(np.isfinite(raw).sum())
    if n_ok < max(5, 0.5 * csel.sum()):
        raise NoGestureError(
            f"camera: no hand silhouette in {csel.sum() - n_ok} of {csel.sum()} frames "
            f"{where} (is the hand in view and nearest to the camera?); {hint}",
            "camera",
        )
    lo, hi = np.nanpercentile(raw, [3, 97])
    if hi - lo < p.min_camera_contrast:
        raise NoGestureError(
            f"camera: no fist-open-fist gesture {where}: the silhouette's hull deficit varied only "
            f"{lo:.2f}..{hi:.2f} (< {p.min_camera_contrast:g} apart: no opening hand seen); {hint}",
            "camera",
        )
    return detect_gesture(
        cam.t_ns[csel],
        normalise(raw, lo, hi),
        stream="camera",
        where=where,
        which=which,
        params=p.detect,
        hint=hint,
    )


def find_gesture_pair(
    cam: CameraStream,
    sig: CameraSignal,
    t_g: np.ndarray,
    go: np.ndarray,
    span: tuple[float, float],
    which: str,
    p: SyncParams,
    origin: float,
    hint: str,
) -> tuple[Gesture, Gesture]:
    """(glove gesture, camera gesture) within camera-time ``span``.

    The glove is searched first (``span`` widened by the largest offset, as the glove's
    clock may be that far off); the camera then only around the glove's gesture.

    Raises
    ------
    NoGestureError
        Naming the stream that lacks the gesture ("glove", "camera" or "both").
    """
    where = describe_window(span[0], span[1], origin)
    mo = p.max_offset_s * 1e9
    gsel = (t_g >= span[0] - mo) & (t_g <= span[1] + mo)
    g = c = None
    g_err = c_err = None
    try:
        g = detect_gesture(
            t_g[gsel],
            go[gsel],
            stream="glove",
            where=where,
            which=which,
            params=p.detect,
            hint=hint,
        )
        cspan = (max(span[0], g.start - mo - 0.5e9), min(span[1], g.end + mo + 0.5e9))
    except NoGestureError as e:
        g_err, cspan = e, span
    try:
        c = _camera_gesture(cam, sig, cspan, where, which, p, hint)
    except NoGestureError as e:
        c_err = e
    if g_err and c_err:
        raise NoGestureError(
            f"no fist-open-fist in either stream {where}: {g_err}; {c_err}", "both"
        )
    if g_err:
        raise NoGestureError(
            f"motion found only in the camera (at {(c.centre - origin) / 1e9:.2f} s): {g_err}",
            "glove",
        )
    if c_err:
        raise NoGestureError(
            f"motion found only in the glove (at {(g.centre - origin) / 1e9:.2f} s): {c_err}",
            "camera",
        )
    return g, c


def gesture_levels(
    sig: CameraSignal, c: Gesture, signal: np.ndarray | None = None
) -> tuple[float, float]:
    """(fist, open) raw camera openness of a camera gesture: medians over its holds
    (of ``signal``, a channel of ``sig`` such as ``sig.hull``; default ``sig.raw``)."""
    r, t = (sig.raw if signal is None else signal), sig.cam.t_ns

    def med(a: float, b: float) -> float:
        return float(np.nanmedian(r[(t >= a) & (t <= b)]))

    return float(np.nanmean([med(*c.fist1), med(*c.fist2)])), med(*c.open)

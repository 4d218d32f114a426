"""Camera + glove streams for sync tests without rendering: the camera openness is a known,
non-linear function of the true hand's glove openness at each frame's true instant.

Every fist/open transition then follows the same camera-vs-glove map, as the
gestures do, so every one is a timing event; ``delay_windows`` makes the camera
see chosen spans late (a transition whose silhouette disagrees with the glove:
what the refinement must reject as an outlier).
"""

from __future__ import annotations

import numpy as np

from sync.openness import glove_openness
from sync.simulate import SimCamera, SimGlove, motion_angles, simulate_streams
from sync.streams import CameraStream

FAST_CAM = SimCamera(width=160, height=120)


def four_gesture_motion(seed: int = 2):
    """A ``capture.sim_motion`` motion of four fist-open-fist gestures 2.5 s apart (11 s, all
    of them inside the opening gesture's search window of 0-12 s)."""
    from capture.sim_motion import Keyframe, render_keyframes
    from dbtools.refposes import reference_angles

    fist, open_ = reference_angles("fist"), reference_angles("open")
    return render_keyframes(
        [Keyframe(0.0, fist, "init_fist1", hold=0.8)]
        + [
            Keyframe(0.8 + 2.5 * k + d, a, lab, hold=0.8)
            for k in range(4)
            for d, a, lab in ((0.45, open_, "init_open"), (1.7, fist, "init_fist2"))
        ],
        seed=seed,
    )


def camera_scale(s: np.ndarray) -> np.ndarray:
    """Raw hull deficit of a hand of openness ``s``: 0.1 (fist) .. 0.45 (open), convex curve."""
    return 0.1 + 0.35 * np.clip(s, 0.0, 1.3) ** 1.6


def synthetic_streams(
    motion,
    glove: SimGlove,
    seed: int = 0,
    noise: float = 0.004,
    delay_windows: tuple[tuple[float, float, float], ...] = (),
):
    """(camera stream with precomputed openness, glove stream, truth) of ``motion``.

    ``delay_windows``: (start s, end s, delay ms) spans of motion time the camera sees late.
    """
    cam, g, truth = simulate_streams(motion, glove, FAST_CAM, seed=seed)
    rel = (truth.frame_true_ns - truth.t0_ns).astype(np.float64)
    seen = rel.copy()
    for a, b, d in delay_windows:
        sel = (rel >= a * 1e9) & (rel <= b * 1e9)
        seen[sel] -= d * 1e6
    a, _ = motion_angles(motion, seen)
    rng = np.random.default_rng(seed + 17)
    raw = camera_scale(glove_openness(a)) + rng.normal(0.0, noise, len(rel))
    return CameraStream(cam.t_ns, cam.seq, openness=raw, labels=cam.labels), g, truth


def mapping_error_ms(result, truth, t_ns: np.ndarray) -> np.ndarray:
    """Fitted minus true glove time (ms) at camera times ``t_ns``."""
    t = np.asarray(t_ns, np.float64)
    return (result.clock.glove_time(t) - truth.clock.glove_time(t)) / 1e6

"""A small recorded session folder for sync's session-folder functions (``sync.session_io``),
written with the real MCAP writer and messages the camera and glove daemons write, in a second
or two and without rendering.

The hand follows a ``capture.sim_motion`` motion.  Each depth frame (96 x 72, a hand at
``HAND_MM``) is a palm block with four finger bars whose length grows with the true hand's glove
openness at that frame's true instant, so the camera's hull deficit and hull area open and close
with the glove, as a real hand's do.  The glove samples carry the model angles (plus wrist and
palm-arch joints) with a known clock (``SimGlove``); the supervisor file carries one prompt per
motion step; frames carry ``/sim/ground_truth`` (the true pose) and the manifest a
``ground_truth`` entry, as a simulated recording's do.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture import messages as M
from capture.mcap_writer import McapDeviceWriter
from capture.session import FORMAT, FORMAT_VERSION, write_manifest
from dbtools.camera import Intrinsics
from dbtools.handmodel import ANGLE_DOF, N_WRIST
from sync.openness import glove_openness
from sync.simulate import SimCamera, SimGlove, SimTruth, motion_angles, simulate_streams
from sync.streams import CameraStream, GloveStream

W, H = 96, 72
HAND_MM = 500
GLOVE_NAMES = (*ANGLE_DOF, "wrist_flex", "wrist_abd", "palm_arch")
PALM_ARCH = 0.125  # rad, the palm-arch joint of every sample (a known column value)
GLOVE = SimGlove(offset_ms=-40.0, drift_ppm=60.0)  # the recorded glove clock


def hand_depth(s: float) -> np.ndarray:
    """Depth frame (mm) of a hand of openness ``s``: palm block + 4 finger bars 4 + 30 s px long."""
    d = np.zeros((H, W), np.uint16)
    d[40:62, 30:62] = HAND_MM  # palm
    length = int(round(4 + 30 * float(np.clip(s, 0.0, 1.2))))
    for k in range(4):
        x = 30 + 8 * k + 1
        d[40 - length : 40, x : x + 6] = HAND_MM
    return d


@dataclass
class RecordedSession:
    path: Path
    camera: CameraStream  # what was recorded (frame stamps, seq; labels of the prompts)
    glove: GloveStream  # the samples as written (stamps, angles, wrist, recv times)
    truth: SimTruth
    frame_openness: np.ndarray  # (N,) glove openness the depth frames were drawn from


def write_session(
    folder: Path,
    frames: list[tuple[int, int, np.ndarray]],
    glove: list[tuple[int, int, tuple[str, ...], list[float]]],
    prompts: list[tuple[str, int, int]] = (),
    truth: list[np.ndarray] | None = None,
    labels: list[str] | None = None,
) -> Path:
    """A session folder as the daemons write it: ``frames`` (seq, capture ns, depth mm) in
    file order, ``glove`` (stamp ns, receive ns, joint names, values) in file order, ``prompts``
    (label, start ns, end ns); with ``truth`` (a pose per frame) also ``/sim/ground_truth``
    and the manifest's ``ground_truth``."""
    folder.mkdir(parents=True)
    intr = Intrinsics.default(W, H)
    opts = {"background_flush": False, "fsync_interval_s": None}
    with McapDeviceWriter(folder / "camera.mcap", "camera", **opts) as w:
        for i, (q, t, depth) in enumerate(frames):
            recv, mseq = t + 2_000_000, q + 1  # MCAP sequence 0 means none
            w.write_proto(M.TOPIC_DEPTH, M.depth_image(depth, t), recv, t, mseq)
            w.write_proto(M.TOPIC_CALIBRATION, M.camera_calibration(intr, t), recv, t, mseq)
            if truth is not None:
                info = {"seq": q, "pose": np.asarray(truth[i]).tolist(), "forearm_dir": [0, 1, 0]}
                info["label"] = labels[i] if labels is not None else ""
                w.write_json(M.TOPIC_GROUND_TRUTH, info, recv, t, mseq)
            info = {"seq": q, "host_ns": t, "device_ns": None, "width": W, "height": H}
            w.write_json(M.TOPIC_FRAME_INFO, info, recv, t, mseq)
    with McapDeviceWriter(folder / "glove.mcap", "glove", **opts) as w:
        for k, (t, recv, names, vals) in enumerate(glove):
            w.write_proto(M.TOPIC_GLOVE_JOINTS, M.joint_states(names, vals, t), recv, t, k + 1)
    with McapDeviceWriter(folder / "supervisor.mcap", "supervisor", **opts) as w:
        for label, a, b in prompts:
            ev = M.event("prompt", label, label=label, t_start_ns=a, t_end_ns=b, shown=True)
            w.write_json(M.TOPIC_EVENTS, ev, a, a)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "supervisor_file": "supervisor.mcap",
        "devices": {"camera": {"files": ["camera.mcap"]}, "glove": {"files": ["glove.mcap"]}},
    }
    if truth is not None:
        manifest["ground_truth"] = {"glove_clock": {}}
    write_manifest(folder, manifest)
    return folder


def record_session(
    folder: Path,
    motion,
    glove: SimGlove = GLOVE,
    seed: int = 0,
    ground_truth: bool = True,
) -> RecordedSession:
    """Write ``folder`` (created) as a session of ``motion`` (see the module docs)."""
    cam, g, truth = simulate_streams(motion, glove, SimCamera(width=W, height=H), seed=seed)
    rel = (truth.frame_true_ns - truth.t0_ns).astype(np.float64)
    ang, _wr = motion_angles(motion, rel)
    s = glove_openness(ang)
    frames = [
        (q, t, hand_depth(s[i]))
        for i, (q, t) in enumerate(zip(cam.seq.tolist(), cam.t_ns.tolist(), strict=True))
    ]
    palm = np.full(len(g.t_ns), PALM_ARCH)
    samples = [
        (t, r, GLOVE_NAMES, [*g.angles[k], *g.wrist[k], palm[k]])
        for k, (t, r) in enumerate(zip(g.t_ns.tolist(), g.recv_ns.tolist(), strict=True))
    ]
    poses = None
    if ground_truth:
        poses = np.zeros((len(frames), N_WRIST + len(ANGLE_DOF)))
        poses[:, N_WRIST:] = ang
        poses[:, 2] = HAND_MM
    labels = [str(x) for x in cam.labels]
    write_session(folder, frames, samples, _steps(cam.labels, cam.t_ns), poses, labels)
    return RecordedSession(
        folder, cam, GloveStream(g.t_ns, g.angles, g.wrist, palm, g.recv_ns), truth, s
    )


def _steps(labels: np.ndarray, t_ns: np.ndarray) -> list[tuple[str, int, int]]:
    """(label, start ns, end ns) of the runs of equal labels (a prompt per run)."""
    cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, len(labels)]
    out = []
    for a, b in zip(starts, ends, strict=True):
        end = int(t_ns[b]) if b < len(t_ns) else int(t_ns[-1]) + 1
        out.append((str(labels[a]), int(t_ns[a]), end))
    return out

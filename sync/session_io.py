"""``handdb sync SESSION``: read a session folder, sync it, write aligned.parquet, sync.json, sync.png.

A thin layer over ``sync.pipeline``: the camera's frame times come from the
frame_info records, the raw camera openness (both timing channels, ``sync.openness.camera_channels``) is
computed in one streaming pass over the depth frames (all of them for the whole-session refinement, else only
those inside the gesture search windows); glove samples
come from ``/glove/joints`` (publish time = the driver's mapped sampling
instant, log time = host receive time, which gives the clock-mapping drift);
frame labels from the supervisor's prompt events.  A simulated session also gets
``sync_truth_error.json`` (``sync.truth``).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from capture.sync_mcap import FILENAME as SYNC_MCAP
from capture.sync_mcap import write_sync_mcap
from dbtools.errors import DataError
from dbtools.handmodel import ANGLE_DOF

from .align import aligned_table
from .openness import camera_channels
from .pipeline import SyncResult, sync_streams
from .report import plot_sync, sync_summary, write_sync_json
from .streams import CameraStream, GloveStream, SyncParams
from .truth import write_truth_report

__all__ = ["load_session_streams", "sync_session", "write_outputs"]

_WRIST_FLEX = ("wrist_flex", "wrist_pitch")
_WRIST_ABD = ("wrist_abd", "wrist_yaw")


def _prompt_labels(events: list[dict], t: np.ndarray) -> np.ndarray:
    labels = np.full(len(t), "", dtype=object)
    for e in events:
        if e.get("kind") != "prompt" or "t_start_ns" not in e:
            continue
        sel = (t >= int(e["t_start_ns"])) & (t < int(e.get("t_end_ns", e["t_start_ns"])))
        labels[sel] = str(e.get("label", ""))
    return labels


def _glove(reader) -> GloveStream:
    from capture import messages as M
    from capture.session import TOPIC_GLOVE_JOINTS, iter_messages

    stamps, recv, rows, names = [], [], [], None
    for path in reader.device_files("glove"):
        for _topic, msg, dec in iter_messages(path, topics={TOPIC_GLOVE_JOINTS}):
            n, a = M.decode_joint_states(dec)
            if names is None:
                names = n
            elif n != names:
                raise DataError(f"{path}: glove joint names change within the session")
            stamps.append(msg.publish_time)
            recv.append(msg.log_time)
            rows.append(a)
    if not rows:
        raise DataError(f"{reader.path}: no glove samples (/glove/joints) in the session")
    idx = {n: i for i, n in enumerate(names)}
    missing = [n for n in ANGLE_DOF if n not in idx]
    if missing:
        raise DataError(
            f"{reader.path}: glove joints lack {', '.join(missing[:3])} (not model angles)"
        )
    a = np.asarray(rows)
    t = np.asarray(stamps, np.int64)
    order = np.argsort(t, kind="stable")
    keep = order[np.r_[True, np.diff(t[order]) > 0]]  # drop duplicate stamps

    def col(options):
        for o in options:
            if o in idx and not np.isnan(a[keep, idx[o]]).all():  # NaN: glove has no such sensor
                return a[keep, idx[o]]
        return np.zeros(len(keep))

    wrist = np.stack([col(_WRIST_FLEX), col(_WRIST_ABD)], 1)
    palm = a[keep, idx["palm_arch"]] if "palm_arch" in idx else None
    return GloveStream(
        t[keep],
        a[keep][:, [idx[n] for n in ANGLE_DOF]],
        wrist,
        palm,
        np.asarray(recv, np.int64)[keep],
    )


def load_session_streams(
    session: str | os.PathLike, params: SyncParams | None = None
) -> tuple[CameraStream, GloveStream, object]:
    """(camera, glove, reader) of a session, camera openness computed within the search windows."""
    from capture.session import SessionReader

    params = params or SyncParams()
    reader = SessionReader(session)
    info = reader.frame_times()
    if not info:
        raise DataError(f"{reader.path}: no camera frames in the session")
    t = np.array([int(d["host_ns"]) for d in info], np.int64)
    seq = np.array([int(d["seq"]) for d in info], np.int64)
    order = np.argsort(t, kind="stable")
    t, seq = t[order], seq[order]
    keep = np.r_[True, np.diff(t) > 0]
    t, seq = t[keep], seq[keep]
    t0, t1 = t[0], t[-1]
    mo = (params.max_offset_s + 1.0) * 1e9
    if params.whole_session:
        spans = [(t0 - mo, t1 + mo)]  # every transition of the session is a timing event
    else:
        spans = [(t0 + params.window_s[0] * 1e9 - mo, t0 + params.window_s[1] * 1e9 + mo)]
        if params.end_window_s > 0:
            spans.append((t1 - params.end_window_s * 1e9 - mo, t1 + mo))
    pos = {int(ts): i for i, ts in enumerate(t)}
    raw = np.full(len(t), np.nan)
    hull = np.full(len(t), np.nan)
    for fr in reader.frames(color=False, depth=True):
        i = pos.get(int(fr.host_ns))
        if i is None or fr.seq != seq[i] or fr.depth is None:  # (not a frame kept above)
            continue
        if not any(a <= fr.host_ns <= b for a, b in spans):
            continue
        raw[i], hull[i] = camera_channels(fr.depth)
    labels = _prompt_labels(reader.events(), t)
    cam = CameraStream(t, seq, openness=raw, labels=labels, hull_area=hull)
    return cam, _glove(reader), reader


def write_outputs(
    folder: str | os.PathLike,
    cam: CameraStream,
    glove: GloveStream,
    result: SyncResult,
    params: SyncParams,
    extra: dict | None = None,
    reader=None,
) -> dict:
    """aligned.parquet, sync.json, sync.png and sync.mcap (``capture.sync_mcap``) into
    ``folder``; returns the sync.json content.

    With the session's ``reader`` and a simulated session, also ``sync_truth_error.json`` (the
    aligned glove data against the ground truth), returned under ``truth_error``.
    """
    folder = Path(folder)
    table = aligned_table(cam, glove, result)
    tmp = folder / ".aligned.parquet.tmp"
    table.to_parquet(tmp, index=False)
    os.replace(tmp, folder / "aligned.parquet")
    summary = sync_summary(result, params, table, extra)
    plot_sync(folder / "sync.png", result, cam.t_ns, glove.t_ns)
    write_sync_json(folder / "sync.json", summary)
    # both openness signals as topics (sync.mcap), the glove's on the camera clock
    write_sync_mcap(
        folder / SYNC_MCAP,
        cam.t_ns,
        result.camera_open,
        result.clock.camera_time(glove.t_ns),
        result.glove_open,
        summary,
    )
    if reader is not None:
        # simulated sessions only; computed after the fit, never fed back into it
        truth = write_truth_report(folder, table, reader)
        if truth is not None:
            summary = {**summary, "truth_error": truth}
    return summary


def sync_session(
    session: str | os.PathLike, params: SyncParams | None = None, offset_ms: float | None = None
) -> dict:
    """Sync a session folder in place (see the module docs); returns the sync.json content."""
    params = params or SyncParams()
    cam, glove, reader = load_session_streams(session, params)
    result = sync_streams(cam, glove, params, offset_ms=offset_ms)
    extra = {"session": str(Path(session).resolve()), "glove_samples": int(len(glove.t_ns))}
    return write_outputs(reader.path, cam, glove, result, params, extra, reader=reader)


def params_with(
    window: tuple[float, float] | None = None,
    end_window_s: float | None = None,
    base: SyncParams | None = None,
) -> SyncParams:
    p = base or SyncParams()
    if window is not None:
        p = replace(p, window_s=window)
    if end_window_s is not None:
        p = replace(p, end_window_s=end_window_s)
    return p

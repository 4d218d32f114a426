"""The camera capture daemon: one process, one source, one MCAP file.

Run as ``python -m capture.camera_daemon SPEC.json`` by the supervisor.  SIGTERM or
SIGINT finishes the file and exits 0.  It writes a small status JSON (atomically,
twice a second) that the supervisor shows in its status line.  Exit codes: 0 ok,
4 device absent or lost, 5 disk full, 1 anything else.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from capture import messages as M
from capture.camera import CameraSource, EndOfStream, RenderedCamera, RenderedCameraConfig
from capture.diskio import is_disk_full, write_atomic
from capture.mcap_writer import McapDeviceWriter
from dbtools.errors import DeviceError, UserError


def make_source(spec: dict) -> CameraSource:
    """The camera source named by ``spec["source"]``: ``sim``, ``oak`` or ``replay:PATH``."""
    src = spec["source"]
    if src == "sim":
        from capture.protocol import build_motion

        motion = build_motion(spec["motion"])
        cfg = RenderedCameraConfig(**spec.get("sim", {}))
        return RenderedCamera(motion, spec.get("t0_ns") or 0, cfg, end_ns=spec.get("end_ns"))
    if src == "oak":
        from capture.oak import OakCamera, OakConfig

        return OakCamera(OakConfig(**spec.get("oak", {})))
    if src.startswith("replay:"):
        from capture.replay import ReplayCamera

        return ReplayCamera(
            src[len("replay:") :],
            realtime=bool(spec.get("replay_realtime", True)),
            t0_ns=spec.get("t0_ns"),
            end_ns=spec.get("end_ns"),
        )
    raise UserError(f"unknown camera source {src!r} (use oak, sim or replay:PATH)")


def _write_status(path: Path | None, status: dict) -> OSError | None:
    """Replace the status file atomically; returns the error instead of raising (it is advisory)."""
    if path is None:
        return None
    try:
        write_atomic(path, json.dumps(status))
    except OSError as e:
        return e
    return None


def _say(text: str) -> None:
    """One line to the log (stderr), which may itself be on the full disk: never raises."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def wait_for_go(spec: dict, stopped) -> dict | None:
    """Block until the supervisor's go file (``{"t0_ns", "end_ns"}``) exists; None if stopped first.

    Daemons open their device first and report ``ready``; the supervisor picks the session
    start ``t0_ns`` once every daemon is ready, so slow start-up never eats into the recording.
    """
    go = spec.get("go_file")
    if not go:
        return {"t0_ns": spec.get("t0_ns"), "end_ns": spec.get("end_ns")}
    path = Path(go)
    while not stopped():
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.01)
    return None


def run(spec: dict) -> int:
    """Record until the source ends, ``end_ns`` passes, or a stop signal arrives."""
    stop = {"flag": False}

    def _on_signal(signum, _frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    out = Path(spec["session"]) / spec["file"]
    status_path = Path(spec["status_file"]) if spec.get("status_file") else None
    fmt = spec.get("color_format", "jpeg")
    quality = int(spec.get("jpeg_quality", 90))
    source = make_source(spec)
    try:
        source.open()
    except DeviceError as e:
        _say(f"camera daemon: {e}")
        _write_status(status_path, {"device": "camera", "state": "failed", "error": str(e)})
        return 4
    meta = {
        "rig": {"config_json": json.dumps(spec.get("config", {}))},
        "camera": {k: str(v) for k, v in source.info().items()},
        "session": {"source": spec["source"]},
    }
    status = {
        "device": "camera",
        "frames": 0,
        "drops": 0,
        "fps": 0.0,
        "bytes": 0,
        "queue": 0,
        "state": "ready",
        "pid": os.getpid(),
        "file": spec["file"],
    }
    err = _write_status(status_path, status)
    if err is not None:
        _say(f"camera daemon: cannot write {status_path}: {err.strerror or err}")
        source.close()
        return 5 if is_disk_full(err) else 1
    go = wait_for_go(spec, lambda: stop["flag"])
    if go is None:
        source.close()
        return 0
    t0_ns, end_ns = go["t0_ns"], go.get("end_ns")
    source.set_window(t0_ns, end_ns)
    status["state"] = "recording"
    code = 0
    writer = McapDeviceWriter(out, "camera", meta)
    try:
        now = time.monotonic_ns()
        writer.write_json(
            M.TOPIC_EVENTS,
            M.event("start", f"camera {spec['source']} recording", source=spec["source"]),
            now,
            now,
        )
        intr = source.intrinsics
        if intr is not None:
            writer.attach(
                "intrinsics.json", json.dumps(intr.to_dict()).encode(), "application/json"
            )
        last_status, win_start, win_frames = 0.0, time.monotonic(), 0
        while not stop["flag"]:
            try:
                fr = source.read(timeout_s=1.0)
            except EndOfStream:
                fr = None
            except DeviceError as e:
                t = time.monotonic_ns()
                _say(f"camera daemon: {e}")
                status["error"] = str(e)
                writer.write_json(M.TOPIC_EVENTS, M.event("fault", str(e)), t, t)
                code = 4
                break
            for seq, reason in source.pop_drops():
                t = time.monotonic_ns()
                writer.write_json(M.TOPIC_EVENTS, M.event("drop", reason, seq=seq), t, t)
            if fr is None:
                if source.exhausted:
                    break
                continue  # no frame yet
            if end_ns is not None and fr.host_ns >= end_ns:
                break
            if fr.host_ns < t0_ns:  # a live camera's frames from before the session start
                continue
            _write_frame(writer, fr, fmt, quality)
            status["frames"] += 1
            win_frames += 1
            mono = time.monotonic()
            if mono - last_status >= 0.5:
                status.update(
                    fps=win_frames / max(mono - win_start, 1e-9),
                    drops=source.dropped,
                    bytes=writer.bytes_written,
                    queue=source.queue_depth,
                    lag_s=(time.monotonic_ns() - fr.host_ns) / 1e9,
                )
                err = _write_status(status_path, status)
                if err is not None and is_disk_full(err):
                    raise err
                last_status, win_start, win_frames = mono, mono, 0
        t = time.monotonic_ns()
        writer.write_json(
            M.TOPIC_EVENTS,
            M.event("stop", "camera stopped", frames=status["frames"], drops=source.dropped),
            t,
            t,
        )
    except OSError as e:
        code = 5 if is_disk_full(e) else 1
        status["error"] = f"write failed: {e.strerror or e}" + (" (disk full)" if code == 5 else "")
        _say(f"camera daemon: {status['error']}")
    finally:
        source.close()
        try:
            writer.close()
        except OSError as e:
            _say(f"camera daemon: could not finish {out}: {e.strerror or e}")
            code = code or (5 if is_disk_full(e) else 1)
        status.update(
            state="finished" if code == 0 else "failed",
            drops=source.dropped,
            bytes=out.stat().st_size if out.exists() else 0,
            exit_code=code,
        )
        _write_status(status_path, status)
    return code


def _write_frame(writer: McapDeviceWriter, fr, fmt: str, quality: int) -> None:
    """One frame's messages.  The encoded colour and the depth rows go to the writer as
    payloads, without a copy: the writer holds them until their chunk is compressed, which
    is safe because a CameraFrame's arrays are its own (no source reuses them)."""
    seq = fr.seq + 1  # MCAP sequence 0 means "none"
    recv, cap = fr.recv_ns, fr.host_ns
    if fr.color is not None:
        msg, buf = M.compressed_image_parts(fr.color, cap, fmt=fmt, quality=quality)
        writer.write_proto(M.TOPIC_COLOR, msg, recv, cap, seq, payload=buf)
    msg, rows = M.depth_image_parts(fr.depth, cap)
    writer.write_proto(M.TOPIC_DEPTH, msg, recv, cap, seq, payload=rows)
    writer.write_proto(
        M.TOPIC_CALIBRATION, M.camera_calibration(fr.intrinsics, cap), recv, cap, seq
    )
    if fr.truth is not None:
        writer.write_json(
            M.TOPIC_GROUND_TRUTH,
            {
                "seq": fr.seq,
                "pose": fr.truth["pose"].tolist(),
                "label": fr.truth["label"],
                "forearm_dir": list(map(float, fr.truth["forearm_dir"])),
            },
            recv,
            cap,
            seq,
        )
    writer.write_json(
        M.TOPIC_FRAME_INFO,
        {
            "seq": fr.seq,
            "host_ns": cap,
            "device_ns": fr.device_ns,
            "exposure_us": fr.exposure_us,
            "width": fr.depth.shape[1],
            "height": fr.depth.shape[0],
        },
        recv,
        cap,
        seq,
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m capture.camera_daemon SPEC.json", file=sys.stderr)
        return 2
    try:
        spec = json.loads(Path(argv[0]).read_text())
        return run(spec)
    except UserError as e:
        _say(f"camera daemon: {e}")
        return e.exit_code


def _ignore_stop_signals() -> None:
    """The file is finished: a stop signal that arrives while the interpreter shuts down (when
    Python has put the default handlers back) must not turn a clean exit into a kill."""
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, signal.SIG_IGN)


if __name__ == "__main__":
    code = main()
    _ignore_stop_signals()
    sys.exit(code)

"""Sessions end to end: simulated recordings, reader, info/doctor/recover, kill -9, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _sim_session import record_sim

from capture.session import SessionReader
from capture.session_info import doctor, recover_session, session_info
from dbtools.errors import DataError
from handdb.cli import main

PY = sys.executable


@pytest.fixture(scope="module")
def fast_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "s"
    assert (
        record_sim(
            out,
            "--fast",
            "--drop-prob",
            "0.1",
            "--jitter-ns",
            "2000000",
            "--seed",
            "3",
            duration=2.0,
        )
        == 0
    )
    return out


def test_fast_recording_frames_truth_and_manifest(fast_session):
    r = SessionReader(fast_session)
    frames = list(r.frames())
    drops = [e for e in r.events() if e["kind"] == "drop"]
    # every nominal frame is either recorded or explained by a drop event
    assert len(frames) + len(drops) == 60
    seqs = sorted([f.seq for f in frames] + [e["seq"] for e in drops])
    assert seqs == list(range(60))
    host = np.array([f.host_ns for f in frames])
    assert np.all(np.diff(host) > 0)
    # jitter is present (timestamps not exactly on the 30 Hz grid) but bounded by a quarter period
    t0 = r.manifest["t0_ns"]
    resid = host - (t0 + np.round(np.array([f.seq for f in frames]) * 1e9 / 30))
    assert 0 < np.abs(resid).max() <= 1e9 / 30 / 4
    f0 = frames[0]
    assert (
        f0.depth.dtype == np.uint16
        and f0.depth.shape == (480, 640)
        and f0.color.shape == (480, 640, 3)
    )
    assert f0.intrinsics.width == 640 and f0.intrinsics.fx != f0.intrinsics.fy
    gt = r.ground_truth()
    assert gt.poses.shape == (len(frames), 27)
    np.testing.assert_allclose(gt.poses[5], frames[5].truth["pose"])
    # the truth matches the shared motion timeline: re-build it from the stored spec
    from capture.protocol import build_motion

    motion = build_motion(gt.motion)
    pose, _, _ = motion.at(int(frames[7].seq * 1e9 / 30))
    np.testing.assert_allclose(frames[7].truth["pose"], pose, atol=1e-9)
    man = r.manifest
    assert man["state"] == "finished"
    fi = man["devices"]["camera"]["file_info"]["camera.mcap"]
    assert fi["finished"] and fi["per_topic"]["/camera/depth"] == len(frames)
    assert fi["bytes"] == (fast_session / "camera.mcap").stat().st_size
    kinds = {e["kind"] for e in r.events()}
    assert {"start", "stop", "prompt", "drop", "daemon_start"} <= kinds
    # however fast the simulated camera ran, every scripted prompt inside the session is logged
    scripted = [p["label"] for p in man["prompts"] if p["t_s"] < 2.0]
    assert [e["label"] for e in r.events() if e["kind"] == "prompt"] == scripted
    assert doctor(fast_session) == []


def test_info_reports_counts_and_drops(fast_session, capsys):
    info = session_info(fast_session)
    cam = [f for f in info["files"] if f["file"] == "camera.mcap"][0]
    assert cam["calibration"] and cam["topics"]["/camera/depth"]["seq_gaps"] == cam["events"].get(
        "drop", 0
    )
    assert main(["info", str(fast_session)]) == 0
    out = capsys.readouterr().out
    assert "/camera/depth" in out and "calibration=yes" in out


def test_replay_source_reproduces_frames(fast_session, tmp_path):
    out = tmp_path / "replayed"
    assert (
        main(
            [
                "record",
                str(out),
                "--camera",
                f"replay:{fast_session}",
                "--glove",
                "none",
                "--duration",
                "3",
            ]
        )
        == 0
    )
    a = list(SessionReader(fast_session).frames())
    b = list(SessionReader(out).frames())
    assert [f.seq for f in b] == [f.seq for f in a]
    np.testing.assert_array_equal(b[3].depth, a[3].depth)
    # replayed host times keep the recorded spacing
    np.testing.assert_array_equal(np.diff([f.host_ns for f in b]), np.diff([f.host_ns for f in a]))


def _fails(capsys, argv, code, text):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1, err


def test_bad_input_is_answered_clearly(tmp_path, fast_session, capsys):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("1")
    rec = ["record", "--camera", "sim", "--glove", "none", "--duration", "1"]
    _fails(capsys, rec + [str(busy)], 2, "not empty")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):  # root ignores permissions
            _fails(capsys, rec + [str(ro / "s")], 2, "not writable")
    finally:
        ro.chmod(0o700)
    _fails(
        capsys, ["record", str(tmp_path / "a"), "--camera", "kinect"], 2, "unknown camera source"
    )
    _fails(
        capsys,
        ["record", str(tmp_path / "b"), "--camera", "sim", "--glove", "dataglove"],
        2,
        "unknown glove",
    )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # corrupt / truncated MCAP to info and replay
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(5000))
    with pytest.raises(DataError, match="not an MCAP"):
        session_info(garbage)
    _fails(capsys, ["info", str(garbage)], 3, "not an MCAP")
    cut = tmp_path / "cut"
    cut.mkdir()
    for f in ("manifest.json", "supervisor.mcap"):
        (cut / f).write_bytes((fast_session / f).read_bytes())
    data = (fast_session / "camera.mcap").read_bytes()
    (cut / "camera.mcap").write_bytes(data[: len(data) // 2])
    assert main(["info", str(cut)]) == 1
    assert "DAMAGED" in capsys.readouterr().out
    _fails(
        capsys,
        ["record", str(tmp_path / "c"), "--camera", f"replay:{cut}", "--glove", "none"],
        3,
        "handdb recover",
    )
    with pytest.raises(DataError, match="not a session"):
        SessionReader(tmp_path)
    assert "recover" in " ".join(doctor(cut))


def _start_recording(out: Path, duration: float) -> subprocess.Popen:
    return subprocess.Popen(
        [
            PY,
            "-m",
            "handdb",
            "record",
            str(out),
            "--camera",
            "sim",
            "--glove",
            "none",
            "--duration",
            str(duration),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def _wait_frames(out: Path, n: int, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            if json.loads((out / ".status" / "camera.json").read_text())["frames"] >= n:
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    raise AssertionError("the camera daemon did not start recording")


@pytest.mark.parametrize("whole_group", [True, False])
def test_kill9_then_recover(tmp_path, whole_group):
    out = tmp_path / "crash"
    proc = _start_recording(out, 30)
    _wait_frames(out, 20)
    time.sleep(float(np.random.default_rng().uniform(0.2, 1.2)))
    t_kill = time.monotonic_ns()
    if whole_group:  # every process dies at once: all files are torn
        pids = [json.loads(f.read_text())["pid"] for f in (out / ".status").glob("camera.json")]
        os.killpg(proc.pid, signal.SIGKILL)
        for pid in pids:  # the daemons run in their own sessions
            os.kill(pid, signal.SIGKILL)
    else:  # only the supervisor: daemons get SIGTERM (PDEATHSIG) and finish their files
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(1.5 if not whole_group else 0.2)
    assert SessionReader(out).manifest["state"] == "recording"
    assert doctor(out)
    results = {r["file"]: r for r in recover_session(out)}
    assert results["supervisor.mcap"]["action"] == "rewritten"
    if whole_group:
        assert results["camera.mcap"]["action"] == "rewritten"
    r = SessionReader(out)
    frames = r.frame_times()
    seqs = [f["seq"] for f in frames]
    dropped = [e["seq"] for e in r.events() if e["kind"] == "drop"]  # a loaded machine drops
    assert sorted(seqs + dropped) == list(range(len(seqs) + len(dropped))) and len(seqs) >= 20
    newest_age_s = (t_kill - max(f["log_ns"] for f in frames)) / 1e9
    # frames are written in order and none is missing, so everything older than the newest kept
    # frame is there; the newest kept frame is younger than 0.5 s at the kill
    assert newest_age_s < 0.5, newest_age_s
    assert r.manifest["state"] == "recovered"
    assert not [p for p in doctor(out) if "recover" in p]


def test_sim_glove_and_camera_share_one_timeline(tmp_path):
    pytest.importorskip("glove.emulator")
    out = tmp_path / "both"
    assert (
        main(["record", str(out), "--camera", "sim", "--glove", "sim", "--duration", "3", "--fast"])
        == 0
    )
    r = SessionReader(out)
    gl = list(r.glove_samples())
    frames = r.frame_times()
    assert len(frames) == 90 and abs(len(gl) - 300) <= 3
    t0, end = r.manifest["t0_ns"], r.manifest["end_ns"]
    host = np.array([s.host_ns for s in gl])
    assert np.all(np.diff(host) > 0) and host[0] >= t0 and host[-1] < end
    from capture.protocol import build_motion

    gt = r.ground_truth()
    motion = build_motion(gt.motion)
    # the glove angles follow the same motion as the camera's truth (8-bit quantisation + latency)
    err = [np.abs(s.angles[:21] - motion.at(s.host_ns - t0)[0][6:]).max() for s in gl[::25]]
    assert np.median(err) < 0.08, err
    far = [
        np.abs(s.angles[:21] - motion.at(s.host_ns - t0 + 1_500_000_000)[0][6:]).max()
        for s in gl[::25]
    ]
    assert np.median(far) > np.median(err)
    # the emulator's injected clock is the ground truth: device time maps back to host time
    c = gt.glove_clock
    off, boot, drift = (
        int(c["emulator_offset_ns"]),
        int(c["emulator_boot_ns"]),
        float(c["emulator_drift_ppm"]),
    )
    dev = np.array([s.device_ns for s in gl], float)
    pred = off + (host - boot) * (1 + drift * 1e-6)
    assert np.abs(dev - pred).max() < 30e6  # within the link's transport delay + tick resolution
    assert doctor(out) == []


def test_one_daemon_dying_is_reported_and_the_other_keeps_recording(tmp_path):
    pytest.importorskip("glove.emulator")
    out = tmp_path / "die"
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "handdb",
            "record",
            str(out),
            "--camera",
            "sim",
            "--glove",
            "sim",
            "--duration",
            "4",
            "--fast",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    t_end = time.monotonic() + 60
    pid = None
    while time.monotonic() < t_end and pid is None:
        try:
            st = json.loads((out / ".status" / "glove.json").read_text())
            if st.get("state") == "recording" and st.get("samples", 0) > 20:
                pid = st["pid"]
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "glove daemon died" in err.decode()
    r = SessionReader(out)
    assert len(r.frame_times()) == 120  # the camera finished its recording
    died = [e for e in r.events() if e["kind"] == "daemon_died"]
    assert died and died[0]["device"] == "glove"
    assert r.manifest["devices"]["glove"]["state"] == "failed"
    assert any("glove" in p for p in doctor(out))


def test_disk_full_stops_cleanly(tmp_path):
    from capture.recording import load_config, plan
    from capture.supervisor import Supervisor

    cfg = load_config(None)
    cfg["session"]["duration_s"] = 30.0
    cfg["sim"]["realtime"] = False
    out = tmp_path / "full"
    out.mkdir()
    daemons, duration, prompts, truth = plan(cfg, out)
    import io

    log = io.StringIO()
    sup = Supervisor(
        out,
        cfg,
        daemons,
        duration,
        prompts,
        truth,
        out=log,
        disk_warn_bytes=10**18,
        disk_stop_bytes=10**18,
    )
    assert sup.run() == 5 and sup.failure.startswith("disk full: recording stopped")
    r = SessionReader(out)
    assert r.manifest["stop_reason"] == "disk full" and "disk almost full" in log.getvalue()
    assert {"disk_warning", "disk_full"} & {e["kind"] for e in r.events()}
    assert all(fi["finished"] for fi in r.manifest["devices"]["camera"]["file_info"].values())
    assert len(r.frame_times()) < 900

"""A real-time simulated recording, verified message by message.

    .venv/bin/python bench/bench_capture_session.py [--quick] [--duration S] [--glove sim|none]
        [--rig default|demo] [--busy N]

Records ``handdb record OUT --camera sim --glove G --duration S`` (60 s; 10 s with --quick)
through the real supervisor and daemons (``--rig demo``: at 640x480 with the demo's simulated
subject hand and stereo depth errors; ``--busy N``: N busy processes compete for the CPU
meanwhile), then checks: frame count (S*30 +- 1), glove count
(S*100 +- 10, when a glove is recorded), every drop explained by a drop event, every message
decodes, timestamps monotonic per channel, manifest counts == file counts; and samples each
daemon's resident memory and CPU time during the run (camera CPU per frame).  Writes
bench/results/capture_session.json.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: ``--rig demo``: the camera of the demo's rig (handdb/demo.py) at full size, in real time
DEMO_RIG = """[camera]
source = "sim"
width = 640
height = 480
[sim]
realtime = true
hand = "random"
depth_noise = "stereo"
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--duration", type=float)
    ap.add_argument("--glove", default="sim", help="sim or none (sim needs glove/daemon.py)")
    ap.add_argument(
        "--fast",
        action="store_true",
        help="render the simulated camera as fast as possible (nominal timestamps on the "
        "same host timeline) instead of in real time",
    )
    ap.add_argument("--rig", choices=("default", "demo"), default="default")
    ap.add_argument("--busy", type=int, default=0, help="busy processes competing meanwhile")
    args = ap.parse_args()
    duration = args.duration or (10.0 if args.quick else 60.0)
    import importlib.util

    glove = args.glove
    if glove == "sim" and importlib.util.find_spec("glove.daemon") is None:
        print("glove daemon (glove/daemon.py) not available: recording the camera only")
        glove = "none"
    from capture.session import SessionReader
    from capture.session_info import doctor, session_info

    res: dict = {"duration_s": duration, "glove": glove, "fast": args.fast, "rig": args.rig}
    res["busy_processes"] = args.busy
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "session"
        rig = []
        if args.rig == "demo":
            (Path(td) / "rig.toml").write_text(DEMO_RIG)
            rig = ["--config", str(Path(td) / "rig.toml")]
        hogs = [
            subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)
        ]
        res["load_average_before"] = os.getloadavg()
        t_start = time.monotonic()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "handdb",
                "record",
                str(out),
                "--camera",
                "sim",
                "--glove",
                glove,
                "--duration",
                str(duration),
            ]
            + rig
            + (["--fast"] if args.fast else []),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        rss: dict[str, list[float]] = {}
        cpu: dict[str, float] = {}
        try:
            while proc.poll() is None:
                time.sleep(1.0)
                for name in ("camera", "glove"):
                    try:
                        pid = json.loads((out / ".status" / f"{name}.json").read_text())["pid"]
                    except (OSError, ValueError, KeyError):
                        continue
                    v = _rss_mb(pid)
                    if v is not None:
                        rss.setdefault(name, []).append(v)
                    c = _cpu_s(pid)
                    if c is not None:
                        cpu[name] = c
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        err = proc.stderr.read().decode(errors="replace")
        res["record_exit_code"] = proc.returncode
        res["record_wall_s"] = time.monotonic() - t_start
        res["load_average_after"] = os.getloadavg()
        r = SessionReader(out)
        t0 = time.monotonic()
        frames = 0
        for f in r.frames():
            frames += 1
            assert f.depth is not None and f.color is not None
        res["decode_all_frames_s"] = time.monotonic() - t0
        drops = [e for e in r.events() if e["kind"] == "drop"]
        gl = list(r.glove_samples()) if glove != "none" else []
        info = session_info(out)
        problems = doctor(out)
        nonmono = {
            f"{f['file']}{t}": s["non_monotonic"]
            for f in info["files"]
            for t, s in f["topics"].items()
            if s["non_monotonic"]
        }
        cam = next(f for f in info["files"] if f["file"] == "camera.mcap")
        expected = round(duration * 30)
        res.update(
            frames=frames,
            expected_frames=expected,
            drop_events=len(drops),
            # which frames were dropped (first, last) and why (distinct reasons)
            dropped_seq_range=[min(e["seq"] for e in drops), max(e["seq"] for e in drops)]
            if drops
            else None,
            drop_reasons=sorted(
                {re.sub(r"[0-9.]+", "N", str(e.get("message", ""))) for e in drops}
            ),
            frame_seq_gaps=cam["topics"]["/camera/frame_info"]["seq_gaps"],
            unexplained_drops=expected - frames - len(drops),
            glove_samples=len(gl),
            expected_glove=round(duration * 100) if glove != "none" else 0,
            non_monotonic=nonmono,
            doctor=problems,
            max_frame_dt_ms=cam["topics"]["/camera/frame_info"]["max_dt_ms"],
            rss_mb={
                k: {"start": v[0], "max": max(v), "growth": max(v) - v[min(2, len(v) - 1)]}
                for k, v in rss.items()
                if v
            },
            camera_mb=cam["bytes"] / 1e6,
            # the camera daemon's CPU time at its last sample (<= 1 s before its end), start-up
            # included, over the frames of the session
            camera_cpu_s=cpu.get("camera"),
            camera_cpu_ms_per_frame=(1e3 * cpu["camera"] / max(frames, 1))
            if "camera" in cpu
            else None,
            stderr_tail=err[-500:],
        )
        res["pass"] = (
            abs(frames - expected) <= 1
            and res["unexplained_drops"] == 0
            and not nonmono
            and not problems
            and (glove == "none" or abs(len(gl) - res["expected_glove"]) <= 10)
        )
    print(json.dumps({k: v for k, v in res.items() if k != "stderr_tail"}, indent=1))
    outp = Path(__file__).resolve().parent / "results" / "capture_session.json"
    outp.parent.mkdir(exist_ok=True)
    outp.write_text(json.dumps(res, indent=1))
    print(f"{'PASS' if res['pass'] else 'FAIL'}; wrote {outp}")
    return 0 if res["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

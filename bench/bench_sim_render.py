"""The simulated camera's cost per frame: z-buffer rasteriser against open3d ray casting.

    .venv/bin/python bench/bench_sim_render.py [--quick] [--width 640 --height 480]

Scene: the demo rig's camera (a drawn subject hand with the smooth surface, OAK-like stereo
depth errors) and the plain one (the model's hand, gaussian noise), rendering the poses of a
20 s session motion.  For each caster (``raster``, the default, and ``raycast``, the open3d
reference measured in the same run) it prints CPU time per frame (``time.thread_time`` of the
rendering thread, the primary figure on a shared machine, and ``time.process_time``: all
threads) and wall time.  Then, pinned to one core: frames/s alone, with a busy process
competing for that core, and alone again; and a per-stage CPU profile of the raster path.
Goal: 60 frames/s on one core with another process competing, i.e. <= 8.3 ms CPU per frame.
Writes bench/results/sim_render.json.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from _common import write_result  # noqa: E402

GOAL_FPS = 60.0


def _run(renderer, samples) -> dict:
    """CPU (thread, process) and wall ms per frame over ``samples``."""
    t, c, p = time.perf_counter(), time.thread_time(), time.process_time()
    for pose, _, fd in samples:
        renderer.render(pose, fd)
    n = len(samples)
    return {
        "cpu_ms": 1e3 * (time.thread_time() - c) / n,
        "process_cpu_ms": 1e3 * (time.process_time() - p) / n,
        "wall_ms": 1e3 * (time.perf_counter() - t) / n,
    }


@contextlib.contextmanager
def _stage_clock(renderer):
    """Accumulate thread CPU time per stage of ``renderer.render`` (wrapping what it calls)."""
    import capture.sim_hand as sim_hand
    import capture.sim_mesh as sim_mesh
    import capture.sim_render as sim_render

    acc: dict[str, float] = {}
    patched = []

    def wrap(obj, name, label):
        f = getattr(obj, name)

        def timed(*a, **k):
            t = time.thread_time()
            try:
                return f(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.thread_time() - t

        setattr(obj, name, timed)
        patched.append((obj, name, f))

    wrap(sim_hand, "_smooth_meshes", "meshes (FK + capsules)")
    wrap(sim_render, "hand_meshes", "meshes (FK + capsules)")
    wrap(sim_mesh, "forward_kinematics", "  of which FK")
    wrap(sim_hand, "forward_kinematics", "  of which FK")
    wrap(sim_render, "_one_mesh", "one mesh")
    wrap(sim_render, "hand_roi", "region")
    wrap(sim_render, "raster_depth", "z-buffer")
    wrap(sim_render, "shade_raster", "shading")
    if renderer._stereo is not None:
        wrap(renderer._stereo, "apply", "stereo depth (capture.sim_stereo)")
    else:
        wrap(renderer, "_apply_noise", "sensor noise")
    try:
        yield acc
    finally:
        for obj, name, f in reversed(patched):
            if obj is renderer or obj is renderer._stereo:
                delattr(obj, name)
            else:
                setattr(obj, name, f)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="150 frames instead of 600")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from capture.sim_hand import SubjectHand
    from capture.sim_motion import session_motion
    from capture.sim_render import SensorNoise, SimRenderer
    from capture.sim_stereo import StereoNoise
    from dbtools.camera import Intrinsics

    intr = Intrinsics.default(args.width, args.height)
    motion = session_motion(20.0, seed=3)
    n = 150 if args.quick else 600
    samples = [motion.at(int(t)) for t in np.linspace(0, motion.duration_ns, n)]
    scenes = {
        "demo rig (subject hand, stereo)": dict(
            hand=SubjectHand.random(1010), stereo=StereoNoise()
        ),
        "model hand, gaussian noise": dict(noise=SensorNoise()),
    }
    res: dict = {"size": f"{args.width}x{args.height}", "frames": n, "goal_fps": GOAL_FPS}
    # a core shared with one busy process gives the renderer half of its time
    res["goal_cpu_ms"] = 1e3 / GOAL_FPS / 2
    print(f"{args.width}x{args.height}, {n} frames of a 20 s session motion; CPU = thread time")
    print(f"{'scene':34s} {'caster':8s} {'CPU ms':>7s} {'proc ms':>7s} {'wall ms':>8s}")
    for scene, kw in scenes.items():
        row = {}
        for caster in ("raster", "raycast"):
            r = SimRenderer(intr, seed=1, nthreads=1, caster=caster, **kw)
            for pose, _, fd in samples[:3]:  # compile, fill the background banks
                r.render(pose, fd)
            row[caster] = _run(r, samples)
            m = row[caster]
            print(
                f"{scene:34s} {caster:8s} {m['cpu_ms']:7.2f} {m['process_cpu_ms']:7.2f}"
                f" {m['wall_ms']:8.2f}"
            )
        row["raster_over_raycast_cpu"] = row["raster"]["cpu_ms"] / row["raycast"]["cpu_ms"]
        print(f"  ratio raster / raycast (CPU): {row['raster_over_raycast_cpu']:.3f}")
        res[scene] = row

    # one core, alone and with a busy process on it (the sim camera of a session on a shared
    # 2-core machine); the demo rig's scene
    demo = scenes["demo rig (subject hand, stereo)"]
    r = SimRenderer(intr, seed=1, nthreads=1, **demo)
    r.render(*samples[0][::2])
    allowed = os.sched_getaffinity(0)
    core = sorted(allowed)[0]
    os.sched_setaffinity(0, {core})
    loaded = {}
    try:
        for load in ("alone", "with a busy process", "alone again"):
            hog = None
            if load == "with a busy process":
                hog = subprocess.Popen(
                    [sys.executable, "-c", f"import os\nos.sched_setaffinity(0, {{{core}}})\n"
                     "while True: pass"]
                )  # fmt: skip
                time.sleep(0.3)
            try:
                m = _run(r, samples)
            finally:
                if hog is not None:
                    hog.kill()
                    hog.wait()
            m["fps"] = 1e3 / m["wall_ms"]
            m["fps_per_cpu_second"] = 1e3 / m["cpu_ms"]
            loaded[load] = m
    finally:
        os.sched_setaffinity(0, allowed)
    print(f"one core (cpu {core}), demo rig scene, raster:")
    for load, m in loaded.items():
        print(
            f"  {load:22s} {m['fps']:7.1f} fps wall  {m['cpu_ms']:6.2f} ms CPU/frame"
            f"  ({m['fps_per_cpu_second']:.0f} frames per CPU second)"
        )
    res["one_core"] = loaded
    res["loaded_fps"] = loaded["with a busy process"]["fps"]
    res["loaded_cpu_ms"] = loaded["with a busy process"]["cpu_ms"]
    res["goal_met_cpu"] = res["loaded_cpu_ms"] <= res["goal_cpu_ms"]

    # where the raster path's time goes
    r = SimRenderer(intr, seed=1, nthreads=1, **demo)
    r.render(*samples[0][::2])
    with _stage_clock(r) as acc:
        total = _run(r, samples)["cpu_ms"]
    prof = {k: 1e3 * v / n for k, v in acc.items()}
    counted = sum(v for k, v in prof.items() if not k.startswith(" "))
    prof["rest (copies, buffers, Python)"] = total - counted
    print(f"profile of the raster path (demo rig), CPU ms/frame, total {total:.2f}:")
    for k, v in prof.items():
        print(f"  {k:40s} {v:6.3f}")
    res["profile_cpu_ms"] = prof
    print(
        f"goal {GOAL_FPS:.0f} fps on one core with a busy process = {res['goal_cpu_ms']:.1f} ms CPU:"
        f" {res['loaded_cpu_ms']:.2f} ms ({'met' if res['goal_met_cpu'] else 'missed'})"
    )
    print("wrote", write_result("sim_render", res))
    return 0


if __name__ == "__main__":
    sys.exit(main())

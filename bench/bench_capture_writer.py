"""Benchmark the session writer: throughput for 640x480 color + depth against the encode floor,
CPU per recorded second, data at risk, and memory over a long (10-minute) recording.

    .venv/bin/python bench/bench_capture_writer.py [--quick] [--reps N]

Frames are rendered once by the simulator (30 distinct poses) and cycled, so the numbers are
the writer path of the camera daemon (JPEG encode + RawImage depth + calibration + frame info +
ground truth, MCAP chunking, ZSTD/LZ4 compression, flushes, the fsyncs and closing the file),
not the renderer.

The reference, measured in the same run on the same frames: the *encode floor*, i.e. only the
two encoders a recording cannot avoid (OpenCV JPEG q90 of the colour and ZSTD level 1 of the
raw depth), one after the other on one core.  The writer is measured pinned to one core and
on two cores (the caller encodes JPEG while two threads compress successive chunks).  Each
configuration runs as ``--reps`` (floor, writer) pairs (3 with ``--quick``, else 5), the order
inside a pair alternating, and the verdict is the median over the pairs of the writer's speed
and of each pair's writer / floor: a load change between pairs moves both halves of a pair
alike, so a noisy machine does not flip the verdict.  The writer's wall time runs until the
file is closed (summary written and fsynced); the time to the OS (every frame handed to the
kernel, what a crash keeps) and the close are printed beside it.  On two cores the floor is
also measured with its two encoders in two threads (frame k's JPEG beside frame k's ZSTD).
Each pair carries the 1-minute load average it ran under, and beside the wall figures the
writer's CPU per frame against the floor's (process CPU time), its threads' CPU per frame
(main thread: JPEG and messages; compressing threads; writing thread; fsync thread), and the
run's speed had each thread a free core (the busiest thread or the total CPU over the cores
allowed, whichever is longer).  On a shared machine the wall figures follow the load; the CPU
figures much less.  Writes JSON to bench/results/capture_writer.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from capture.camera import CameraFrame  # noqa: E402
from capture.camera_daemon import _write_frame  # noqa: E402
from capture.mcap_writer import McapDeviceWriter  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def make_frames(n: int = 30) -> list[CameraFrame]:
    from capture.sim_motion import session_motion
    from capture.sim_render import SimRenderer

    motion = session_motion(20.0, seed=1)
    r = SimRenderer(seed=1)
    out = []
    for k in range(n):
        t = int(k * motion.duration_ns / n)
        pose, label, fd = motion.at(t)
        f = r.render(pose, fd)
        out.append(
            CameraFrame(
                seq=k,
                host_ns=0,
                recv_ns=0,
                depth=f.depth,
                color=f.color,
                intrinsics=r.intrinsics,
                device_ns=0,
                exposure_us=8000.0,
                truth={"pose": pose, "label": label, "forearm_dir": fd},
            )
        )
    return out


def _thread_cpu() -> dict[int, float]:
    """CPU seconds of every live thread of this process (by native id)."""
    import psutil

    return {t.id: t.user_time + t.system_time for t in psutil.Process().threads()}


def run_writer(
    frames, n_frames: int, path: Path, compression: str, fmt: str, sample_every: int = 0
):
    fps = 30.0
    rss = []
    th0 = _thread_cpu()
    c0, w0 = time.process_time(), time.perf_counter()
    with McapDeviceWriter(
        path, "camera", {"bench": {"n": str(n_frames)}}, compression=compression
    ) as w:
        for k in range(n_frames):
            src = frames[k % len(frames)]
            t = 10**12 + int(round(k * 1e9 / fps))
            fr = CameraFrame(
                seq=k,
                host_ns=t,
                recv_ns=t + 3_000_000,
                depth=src.depth,
                color=src.color,
                intrinsics=src.intrinsics,
                device_ns=t,
                exposure_us=8000.0,
                truth=src.truth,
            )
            _write_frame(w, fr, fmt, 90)
            if sample_every and k % sample_every == 0:
                rss.append((k, rss_mb()))
        w.flush()
        to_os = time.perf_counter() - w0  # every frame handed to the OS
        th1 = _thread_cpu()  # before close ends the compressing threads
        stats = dict(w.stats)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    rec_s = n_frames / fps
    per_thread = sorted((v - th0.get(k, 0.0) for k, v in th1.items()), reverse=True)
    cores = len(os.sched_getaffinity(0))
    # with a free core per thread (up to the cores allowed): the busiest thread or the total
    # CPU spread over the cores, whichever is longer
    free = max(per_thread[0] if per_thread else cpu, cpu / cores)
    return {
        "busiest_thread_cpu_s": per_thread[0] if per_thread else cpu,
        "thread_cpu_s": [t for t in per_thread if t > 0.005],
        "x_realtime_cpu_bound": rec_s / free,
        "frames": n_frames,
        "recorded_s": rec_s,
        "wall_s": wall,
        "cpu_s": cpu,
        "x_realtime": rec_s / wall,
        "to_os_s": to_os,
        "close_s": wall - to_os,
        "x_realtime_to_os": rec_s / to_os,
        "cpu_s_per_recorded_s": cpu / rec_s,
        "file_mb": path.stat().st_size / 1e6,
        "mb_per_recorded_s": path.stat().st_size / 1e6 / rec_s,
        "max_at_risk_s": stats["max_at_risk_s"],
        "flushes": stats["flushes"],
        "rss_samples": rss,
    }


def _floor_rates(n_frames: int, wall: float, cpu: float, n_bytes: int) -> dict:
    """A floor run's figures: n_frames at 30 fps encoded in ``wall``/``cpu`` s into n_bytes."""
    rec_s = n_frames / 30.0
    return {
        "frames": n_frames,
        "wall_s": wall,
        "cpu_s": cpu,
        "x_realtime": rec_s / wall,
        "cpu_s_per_recorded_s": cpu / rec_s,
        "mb_per_recorded_s": n_bytes / 1e6 / rec_s,
    }


def encode_floor(frames, n_frames: int, zstd_level: int = 1) -> dict:
    """The unavoidable work: JPEG q90 of every colour frame + ZSTD of its raw depth, one thread."""
    import cv2
    import zstandard

    z = zstandard.ZstdCompressor(level=zstd_level)
    c0, w0 = time.process_time(), time.perf_counter()
    out_bytes = 0
    for k in range(n_frames):
        src = frames[k % len(frames)]
        ok, jpg = cv2.imencode(".jpg", src.color, [cv2.IMWRITE_JPEG_QUALITY, 90])
        out_bytes += len(jpg) + len(z.compress(src.depth.tobytes()))
    return _floor_rates(n_frames, time.perf_counter() - w0, time.process_time() - c0, out_bytes)


def encode_floor_2threads(frames, n_frames: int, zstd_level: int = 1) -> dict:
    """The floor's two encoders in two threads: JPEG of frame k beside ZSTD of its depth."""
    import threading

    import cv2
    import zstandard

    z = zstandard.ZstdCompressor(level=zstd_level)
    sizes = [0, 0]

    def depth_part() -> None:
        for k in range(n_frames):
            sizes[1] += len(z.compress(frames[k % len(frames)].depth.tobytes()))

    c0, w0 = time.process_time(), time.perf_counter()
    th = threading.Thread(target=depth_part)
    th.start()
    for k in range(n_frames):
        ok, jpg = cv2.imencode(
            ".jpg", frames[k % len(frames)].color, [cv2.IMWRITE_JPEG_QUALITY, 90]
        )
        sizes[0] += len(jpg)
    th.join()
    return _floor_rates(n_frames, time.perf_counter() - w0, time.process_time() - c0, sum(sizes))


#: the cores this process may use at start (``_pin`` narrows the affinity, so it cannot be
#: read again later: a second ``_pin`` would only see the narrowed set)
_ALL_CORES = sorted(os.sched_getaffinity(0))


def _pin(cores: int) -> set[int]:
    use = set(_ALL_CORES[:cores])
    os.sched_setaffinity(0, use)
    return use


def _median(xs) -> float:
    return float(np.median(np.asarray(xs, float)))


def _pairs(frames, n_tp: int, reps: int, cores: int, td: Path) -> dict:
    """``reps`` (floor, writer) pairs on ``cores`` cores, their order alternating, and the
    writer / floor ratio of each pair: a load change between pairs moves both of a pair alike."""
    _pin(cores)
    key = f"zstd+jpeg {cores} core{'s' if cores > 1 else ''}"
    pairs = []
    for rep in range(reps):
        pair = {}
        for what in ("floor", "writer") if rep % 2 == 0 else ("writer", "floor"):
            if what == "floor":
                pair["floor"] = encode_floor(frames, n_tp)
                pair["floor"]["load_1min"] = os.getloadavg()[0]
                if cores > 1:
                    pair["floor_2threads"] = encode_floor_2threads(frames, n_tp)
            else:
                path = td / f"tp{cores}_{rep}.mcap"
                pair["writer"] = run_writer(frames, n_tp, path, "zstd", "jpeg")
                pair["writer"]["load_1min"] = os.getloadavg()[0]
                path.unlink()
        w, fl = pair["writer"], pair["floor"]
        pair["ratio"] = w["x_realtime"] / fl["x_realtime"]
        # the same by CPU time: the floor's CPU per frame over the writer's, and the writer's
        # speed had each of its threads a free core against the floor's on one core
        pair["ratio_cpu_work"] = fl["cpu_s"] / w["cpu_s"]
        pair["ratio_cpu_bound"] = w["x_realtime_cpu_bound"] / (fl["frames"] / 30.0 / fl["cpu_s"])
        pairs.append(pair)
        print(
            f"  {key} pair {rep + 1}/{reps}: writer {w['x_realtime']:5.1f}x (to the OS "
            f"{w['x_realtime_to_os']:5.1f}x, close {w['close_s'] * 1e3:.0f} ms), floor "
            f"{fl['x_realtime']:5.1f}x -> {pair['ratio']:.2f}; CPU per frame writer "
            f"{1e3 * w['cpu_s'] / w['frames']:.2f} ms, floor {1e3 * fl['cpu_s'] / fl['frames']:.2f} "
            f"ms; cores used (CPU / wall) writer {w['cpu_s'] / w['wall_s']:.2f}, floor "
            f"{fl['cpu_s'] / fl['wall_s']:.2f}; load {w['load_1min']:.1f}",
            flush=True,
        )
    ws = [p["writer"] for p in pairs]
    out = {
        "key": key,
        "cores": cores,
        "reps": reps,
        "pairs": pairs,
        "writer_x_realtime_median": _median([w["x_realtime"] for w in ws]),
        "writer_x_realtime_to_os_median": _median([w["x_realtime_to_os"] for w in ws]),
        "floor_x_realtime_median": _median([p["floor"]["x_realtime"] for p in pairs]),
        "ratio_median": _median([p["ratio"] for p in pairs]),
        "ratio_min": min(p["ratio"] for p in pairs),
        "ratio_max": max(p["ratio"] for p in pairs),
        "ratio_cpu_work_median": _median([p["ratio_cpu_work"] for p in pairs]),
        "ratio_cpu_bound_median": _median([p["ratio_cpu_bound"] for p in pairs]),
        "writer_cpu_ms_per_frame_median": _median([1e3 * w["cpu_s"] / w["frames"] for w in ws]),
        "floor_cpu_ms_per_frame_median": _median(
            [1e3 * p["floor"]["cpu_s"] / p["floor"]["frames"] for p in pairs]
        ),
        "writer_x_realtime_cpu_bound_median": _median([w["x_realtime_cpu_bound"] for w in ws]),
        "close_ms_median": _median([1e3 * w["close_s"] for w in ws]),
        "writer_cores_used_median": _median([w["cpu_s"] / w["wall_s"] for w in ws]),
        "floor_cores_used_median": _median(
            [p["floor"]["cpu_s"] / p["floor"]["wall_s"] for p in pairs]
        ),
        "max_at_risk_s": max(w["max_at_risk_s"] for w in ws),
        "mb_per_recorded_s": _median([w["mb_per_recorded_s"] for w in ws]),
        "load_1min": [w["load_1min"] for w in ws],
    }
    if cores > 1:
        out["floor_2threads_x_realtime_median"] = _median(
            [p["floor_2threads"]["x_realtime"] for p in pairs]
        )
        out["ratio_to_floor_2threads_median"] = _median(
            [p["writer"]["x_realtime"] / p["floor_2threads"]["x_realtime"] for p in pairs]
        )
    # the busiest threads of the median pair (by wall ratio), for the profile line
    mid = sorted(pairs, key=lambda p: p["ratio"])[len(pairs) // 2]["writer"]
    out["median_pair_thread_cpu_ms"] = [1e3 * t / mid["frames"] for t in mid["thread_cpu_s"]]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (CI)")
    ap.add_argument(
        "--reps", type=int, default=None, help="floor/writer pairs per configuration (3 / 5)"
    )
    args = ap.parse_args()
    if args.reps is not None and args.reps < 1:
        print(f"bench_capture_writer: --reps must be >= 1, got {args.reps}", file=sys.stderr)
        return 2
    all_cores = sorted(os.sched_getaffinity(0))
    frames = make_frames(30)
    n_tp = 300 if args.quick else 900
    n_mem = 1800 if args.quick else 18000  # 1 min / 10 min at 30 fps
    reps = args.reps or (3 if args.quick else 5)
    res = {"quick": args.quick, "size": "640x480", "fps": 30, "throughput": {}, "pairs": {}}
    with tempfile.TemporaryDirectory() as td:
        run_writer(frames, 30, Path(td) / "warmup.mcap", "zstd", "jpeg")  # imports, first chunk
        for cores in (1, min(2, len(all_cores))):
            print(f"zstd color=jpeg, {cores} core(s): {reps} floor/writer pairs", flush=True)
            s = _pairs(frames, n_tp, reps, cores, Path(td))
            res["pairs"][s["key"]] = s
            print(
                f"zstd color=jpeg, {cores} core(s), median of {reps}: writer "
                f"{s['writer_x_realtime_median']:5.1f}x real time (to the OS "
                f"{s['writer_x_realtime_to_os_median']:5.1f}x; close {s['close_ms_median']:.0f} "
                f"ms), floor (JPEG + zstd-1, one thread) {s['floor_x_realtime_median']:5.1f}x -> "
                f"writer/floor per pair: median {s['ratio_median']:.2f} (min "
                f"{s['ratio_min']:.2f}, max {s['ratio_max']:.2f}); {s['mb_per_recorded_s']:.1f} "
                f"MB/s on disk, max data at risk {s['max_at_risk_s'] * 1e3:.0f} ms; loads "
                + "/".join(f"{x:.1f}" for x in s["load_1min"])
            )
            print(
                f"  by CPU time: writer {s['writer_cpu_ms_per_frame_median']:.2f} ms per frame, "
                f"floor {s['floor_cpu_ms_per_frame_median']:.2f} -> floor/writer CPU "
                f"{s['ratio_cpu_work_median']:.2f}; cores used writer "
                f"{s['writer_cores_used_median']:.2f}, floor {s['floor_cores_used_median']:.2f};"
                f" each thread on a free core: writer "
                f"{s['writer_x_realtime_cpu_bound_median']:5.1f}x real time -> "
                f"{s['ratio_cpu_bound_median']:.2f} of the floor; threads (median pair) "
                + ", ".join(f"{t:.2f}" for t in s["median_pair_thread_cpu_ms"])
                + " ms per frame"
            )
            if cores > 1:
                verdict = (
                    "meets"
                    if s["writer_x_realtime_median"] >= 10 and s["ratio_median"] >= 0.9
                    else "misses"
                )
                print(
                    f"  2-thread floor (JPEG beside zstd-1) {s['floor_2threads_x_realtime_median']:5.1f}x"
                    f" real time -> writer/2-thread floor {s['ratio_to_floor_2threads_median']:.2f};"
                    f" writer on 2 cores {verdict} the goal (median >= 10x real time and median"
                    " writer/floor >= 0.9)"
                )
        _pin(1)
        for comp, fmt in (("lz4", "jpeg"), ("zstd", "png")):
            n = n_tp if fmt == "jpeg" else n_tp // 3
            r = run_writer(frames, n, Path(td) / f"tp_{comp}_{fmt}.mcap", comp, fmt)
            res["throughput"][f"{comp}+{fmt} 1 core"] = r
            print(
                f"{comp:4s} color={fmt:4s}, 1 core: {r['x_realtime']:6.1f}x real time, "
                f"{r['cpu_s_per_recorded_s']:.3f} CPU s per recorded s, {r['mb_per_recorded_s']:.1f} MB/s "
                f"on disk, max data at risk {r['max_at_risk_s'] * 1e3:.0f} ms"
            )
        os.sched_setaffinity(0, set(all_cores))
        rss0 = rss_mb()
        r = run_writer(
            frames, n_mem, Path(td) / "long.mcap", "zstd", "jpeg", sample_every=max(n_mem // 40, 1)
        )
        rs = np.array([v for _, v in r["rss_samples"]])
        warm = rs[len(rs) // 10 :] if len(rs) > 10 else rs
        r.update(
            rss_start_mb=rss0,
            rss_after_warmup_mb=float(warm[0]),
            rss_end_mb=float(rs[-1]),
            rss_max_mb=float(rs.max()),
            rss_growth_mb=float(rs.max() - warm[0]),
        )
        res["long_recording"] = r
        print(
            f"long recording: {r['recorded_s'] / 60:.1f} min recorded in {r['wall_s']:.0f} s, RSS "
            f"{r['rss_after_warmup_mb']:.0f} -> max {r['rss_max_mb']:.0f} MB "
            f"(growth {r['rss_growth_mb']:.1f} MB), max data at risk {r['max_at_risk_s'] * 1e3:.0f} ms"
        )
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res["load_average"] = os.getloadavg()
    out = Path(__file__).resolve().parent / "results" / "capture_writer.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Whole Xu et al. pipeline per depth+color frame pair, one core, with each stage's share.

Stages: preprocessing (depth conversion; the 4x4 median over the valid readings is
computed lazily where it is read, so its cost falls in the stage that reads it; on
detection frames chamfer matching filters the whole image, counted here), detection/
tracking (handloc / chamfer on detection frames, Kalman prediction and seed search
otherwise), segmentation (region growing, wrist cut, mask to full resolution and color),
features (contour Fourier; dense SIFT; BoF histogram + joint vector), SRC (l1
code + class residuals).  Times are the thread's CPU time (one thread: OpenCV,
BLAS and numba pinned), so a loaded machine does not inflate them; the wall
median and a fixed reference workload measured in the same run are printed too.
Frames: a simulated session (SimRenderer, registered 640x480 depth+color,
Xu postures); the recognizer is trained on simulated frames of the same
postures from another seed.

    .venv/bin/python bench/bench_src_pipeline.py [--quick] [--method src:KEY=VALUE...]

Writes bench/results/src_pipeline.json.  Goal: < 10 ms per frame pair.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: BLAS on one thread
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

RES = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    from capture.sim_motion import session_motion
    from capture.sim_render import SimRenderer
    from dbtools.handseg import HandExtractor, HandSegError
    from dbtools.refposes import XU_POSTURES
    from recognizers.base import FrameError
    from recognizers.src.bof import sift_descriptors
    from recognizers.src.features import RawFeatures
    from recognizers.src.fourier import mask_fourier_descriptor
    from recognizers.src.methods import XuRecognizer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--method",
        default="src",
        help="method spec with options, e.g. src:sift_size=64:sift_step=3:sift_scale=8",
    )
    a = ap.parse_args(argv)
    n_train, n_test = (120, 60) if a.quick else (320, 200)
    r = SimRenderer(seed=0)
    # training set: posture-labelled frames from one session
    mo = session_motion(60.0, seed=2, poses=XU_POSTURES)
    keep = np.nonzero(np.isin(mo.labels, XU_POSTURES))[0]
    sel = keep[np.linspace(0, len(keep) - 1, n_train).round().astype(int)]
    from recognizers.base import parse_method_spec

    base, opts = parse_method_spec(a.method)
    if base != "src":
        raise SystemExit(f"--method {a.method}: this bench times the src pipeline")
    rec = XuRecognizer("src", classifier="src", **{"segment": "whole-frame", **opts})
    ex_train = HandExtractor(r.intrinsics, track=False)
    raws, labels = [], []
    for i in sel:
        f = r.render(mo.poses[i], mo.forearm_dir[i])
        try:
            hm = ex_train.extract(f.depth, f.color)
            raws.append(_raw(rec, f.depth, f.color, hm.mask, hm.color_mask))
            labels.append(str(mo.labels[i]))
        except (HandSegError, FrameError):
            pass
    rec.fit_raw(raws, labels)
    # test: a continuous stretch of another session, tracked frame to frame
    mt = session_motion(30.0, seed=7, poses=XU_POSTURES)
    start = int(np.nonzero(np.isin(mt.labels, XU_POSTURES))[0][0])
    frames = [
        (mt.t_ns[i], mt.labels[i], r.render(mt.poses[i], mt.forearm_dir[i]))
        for i in range(start, min(len(mt.t_ns), start + 2 * n_test), 2)
    ]
    clock = time.thread_time  # CPU time of this thread: one core, fair on a shared machine
    ex = HandExtractor(r.intrinsics, clock=clock)
    stages = ("preprocess", "detect_track", "segment", "fourier", "sift", "bof", "src", "total")
    st = {k: [] for k in stages}
    wall = []
    n_det, n_err, correct, n_lab = 0, 0, 0, 0
    ref_ms = _reference_ms(clock)
    for t_ns, lab, f in frames:
        w0 = time.perf_counter()
        t0 = clock()
        try:
            hm = ex.extract(f.depth, f.color, t_s=t_ns / 1e9)
            t1 = clock()
            fd = mask_fourier_descriptor(hm.mask, rec.fx.p_max, rec.fx.n_samples)
            t2 = clock()
            sift = sift_descriptors(f.color, hm.color_mask, rec.fx.sift)
            t3 = clock()
            if len(sift) < rec.fx.min_keypoints:
                raise FrameError("too few SIFT descriptors")
            v = rec.vector(RawFeatures(fd, sift))
            t4 = clock()
            k, _ = rec.model.predict_one(v)
            t5 = clock()
        except (HandSegError, FrameError, ValueError):
            n_err += 1
            continue
        wall.append(time.perf_counter() - w0)
        tm = hm.timings_s
        seg = tm.get("segment", 0) + tm.get("map", 0)
        pre = tm.get("preprocess", 0) + tm.get("median", 0)
        st["preprocess"].append(pre)
        st["detect_track"].append((t1 - t0) - pre - seg)  # detection or Kalman + seed search
        st["segment"].append(seg)
        st["fourier"].append(t2 - t1)
        st["sift"].append(t3 - t2)
        st["bof"].append(t4 - t3)
        st["src"].append(t5 - t4)
        st["total"].append(t5 - t0)
        n_det += hm.detected
        if lab in XU_POSTURES:
            n_lab += 1
            correct += rec.classes[k] == lab
    mean = {k: 1e3 * float(np.mean(v)) for k, v in st.items()}
    med = {k: 1e3 * float(np.median(v)) for k, v in st.items()}
    share = {k: mean[k] / mean["total"] for k in mean if k != "total"}
    out = {
        "frames": len(frames),
        "frame_errors": n_err,
        "detection_frames": int(n_det),
        "clock": "thread CPU time (time.thread_time), one thread",
        "mean_ms": mean,
        "median_ms": med,
        "share_of_mean": share,
        "wall_median_ms": 1e3 * float(np.median(wall)),
        "reference_ms": ref_ms,
        "median_total_ratio_to_reference": med["total"] / ref_ms,
        "sim_accuracy_on_posture_frames": correct / max(1, n_lab),
        "n_train": len(raws),
        "goal_ms": 10.0,
        "threads": 1,
        "method": a.method,
        "params": rec.params(),
    }
    RES.mkdir(exist_ok=True)
    (RES / "src_pipeline.json").write_text(json.dumps(out, indent=1, default=str))
    print(f"{len(frames)} frame pairs (640x480), {n_det} detection frames, {n_err} frame errors")
    for k in st:
        print(
            f"  {k:13s} mean {mean[k]:7.2f} ms  median {med[k]:7.2f} ms"
            + (f"  share {share[k]:5.1%}" if k in share else "")
        )
    print(
        f"  median total {med['total']:.2f} ms CPU = {out['median_total_ratio_to_reference']:.1f} x "
        f"the reference ({ref_ms:.2f} ms: 640x480 blur + Sobel); wall median "
        f"{out['wall_median_ms']:.2f} ms (goal 10 ms)"
    )
    print(
        f"  simulated posture accuracy {out['sim_accuracy_on_posture_frames']:.1%} on {n_lab} frames"
    )
    print(f"wrote {RES / 'src_pipeline.json'}")
    return 0


def _reference_ms(clock) -> float:
    """CPU time of a fixed one-thread workload, median of 25, ms: a 5 x 5 Gaussian blur and a
    Sobel pass of a 640 x 480 float32 image (OpenCV pinned to one thread)."""
    import cv2

    img = np.random.default_rng(0).random((480, 640), dtype=np.float32)
    ts = []
    for _ in range(25):
        t0 = clock()
        cv2.Sobel(cv2.GaussianBlur(img, (5, 5), 1.2), cv2.CV_32F, 1, 0)
        ts.append(clock() - t0)
    return 1e3 * float(np.median(ts))


def _raw(rec, depth, color, mask, cmask):
    from recognizers.base import FrameError
    from recognizers.src.bof import sift_descriptors
    from recognizers.src.features import RawFeatures
    from recognizers.src.fourier import mask_fourier_descriptor

    try:
        fd = mask_fourier_descriptor(mask, rec.fx.p_max, rec.fx.n_samples)
        sift = sift_descriptors(color, cmask, rec.fx.sift) if rec.q else None
    except ValueError as e:
        raise FrameError(str(e)) from None
    if sift is not None and len(sift) < rec.fx.min_keypoints:
        raise FrameError("too few SIFT keypoints")
    return RawFeatures(fd, sift)


if __name__ == "__main__":
    raise SystemExit(main())

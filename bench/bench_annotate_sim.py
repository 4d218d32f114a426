"""Annotation accuracy and speed on simulated frames with known poses.

Simulated session motion (init gesture, held postures, wrist sweep, random
motion), rendered at 30 fps by ``SimRenderer`` with its realistic depth noise
and the forearm in view; the fitter gets the true joint angles ("exact glove")
or the true angles plus Gaussian noise ("noisy glove", sigma ``--glove-noise-deg``).
Reports the mean / 95th-percentile joint position error (20 points, mm, camera
frame) over all frames (a failed fit counts with its error when it has a pose),
the same over the unflagged frames only, and the time per frame on one core
(OMP and numba limited to one thread): the process CPU time per frame (what
one core spends; robust to other jobs on a shared machine) and the wall time.

Model mismatch: the same motion rendered with a simulated subject whose hand
differs from the fitter's model (``capture.sim_hand.SubjectHand.random``: every
bone length +-10 %, finger radii +-20 %, palm width +-8 %, a smooth surface
with waisted phalanges and elliptic cross-sections) and OAK-like stereo depth
(``capture.sim_stereo``), with the noisy glove: fitted with the default model
(uncalibrated) and with the hand calibrated from the open-hand frames
(``dbtools.annotate.calibrate``).  Fingertip error pools the five tips of every
frame; the ratio line divides the mismatched calibrated figures by the
same-shape ones of this run.

    .venv/bin/python bench/bench_annotate_sim.py [--quick] [--mismatch-only]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
import cv2  # noqa: E402

cv2.setNumThreads(1)  # one core: OpenCV has its own thread pool

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from capture.sim_hand import SubjectHand  # noqa: E402
from capture.sim_motion import session_motion  # noqa: E402
from capture.sim_render import SensorNoise, SimRenderer  # noqa: E402
from capture.sim_stereo import StereoNoise  # noqa: E402
from dbtools.annotate.calibrate import (  # noqa: E402
    calibrate_from_depth,
    factors_vs,
    open_hand_frames,
)
from dbtools.annotate.fit import FitParams  # noqa: E402
from dbtools.annotate.outliers import outlier_frames  # noqa: E402
from dbtools.annotate.refine import ALL_ANGLES, DEFAULT_REFINE  # noqa: E402
from dbtools.annotate.runner import Annotator  # noqa: E402
from dbtools.fk import forward_kinematics  # noqa: E402
from dbtools.handmodel import TIP_POINTS, HandModel, clip_to_limits  # noqa: E402

#: a frame whose joint error exceeds this is a wrong fit (the report counts the unflagged ones)
WRONG_FIT_MM = 20.0


def run_config(
    name, frames, truth, angles, params, segmenter, model=None, true_model=None, times_s=None
):
    ann = Annotator(frames[0][1], model=model or HandModel(), params=params, segmenter=segmenter)
    tm = true_model or HandModel()
    errs, ok, times, cpu, failed, tips = [], [], [], [], 0, []
    fits = []
    for (depth, _intr), ang in zip(frames, angles, strict=False):
        t0, c0 = time.perf_counter(), time.process_time()
        res = ann.annotate(depth, ang)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        fits.append(res)
    # the session pass of annotate (``outliers``): wrong fits by the session's own standard
    pts = np.array([np.vstack([r.pose[3:6], r.joints[list(TIP_POINTS)]]) for r in fits])
    out, _why = outlier_frames(
        np.array([r.residual_mm for r in fits]),
        np.array([r.coverage for r in fits]),
        np.array([r.ok for r in fits]),
        None if times_s is None else np.asarray(times_s, float),
        pts if times_s is not None else None,
    )
    n_outlier = int(out.sum())
    flagged = sum((not r.ok) or bool(o) for r, o in zip(fits, out, strict=True))
    tips_ok, wrong_unflagged = [], 0
    for res, pose, o in zip(fits, truth, out, strict=True):
        if np.all(np.isfinite(res.joints)):
            e = np.linalg.norm(res.joints - forward_kinematics(pose, tm), axis=1)
            errs.append(e.mean())
            tips.extend(e[list(TIP_POINTS)])
            good = res.ok and not o
            ok.append(good)
            if good:
                tips_ok.extend(e[list(TIP_POINTS)])
                wrong_unflagged += bool(e.mean() > WRONG_FIT_MM)
        else:
            failed += 1
    e, ok = np.array(errs), np.array(ok, bool)
    tips_ok = np.array(tips_ok) if tips_ok else np.array([np.nan])
    t = np.array(times[1:]) * 1e3  # the first frame pays the initial search and JIT compilation
    c = np.array(cpu[1:]) * 1e3
    eo = e[ok] if ok.any() else np.array([np.nan])
    out = {
        "segmenter": segmenter,
        "refine": list(params.refine),
        "frames": len(frames),
        "flagged": flagged,
        "no_pose": failed,
        "joint_err_mean_mm": float(e.mean()),
        "joint_err_p95_mm": float(np.percentile(e, 95)),
        "joint_err_max_mm": float(e.max()),
        "fingertip_err_median_mm": float(np.median(tips)),
        "fingertip_err_p95_mm": float(np.percentile(tips, 95)),
        "fingertip_err_max_mm": float(np.max(tips)),
        "unflagged_err_mean_mm": float(eo.mean()),
        "unflagged_err_p95_mm": float(np.percentile(eo, 95)),
        "unflagged_fingertip_err_p95_mm": float(np.percentile(tips_ok, 95)),
        "unflagged_fingertip_err_max_mm": float(np.max(tips_ok)),
        "outlier_flagged": n_outlier,
        "wrong_unflagged": wrong_unflagged,
        "cpu_ms_per_frame_mean": float(c.mean()),
        "cpu_ms_per_frame_p95": float(np.percentile(c, 95)),
        "ms_per_frame_mean": float(t.mean()),
        "ms_per_frame_median": float(np.median(t)),
        "ms_per_frame_p95": float(np.percentile(t, 95)),
    }
    print(
        f"{name:34s} err mean {out['joint_err_mean_mm']:6.2f} p95 {out['joint_err_p95_mm']:6.2f} "
        f"max {out['joint_err_max_mm']:6.1f} mm, tips p95 {out['fingertip_err_p95_mm']:6.2f} (unflagged: {out['unflagged_err_mean_mm']:5.2f} / "
        f"{out['unflagged_err_p95_mm']:5.2f}, tips p95 {out['unflagged_fingertip_err_p95_mm']:5.2f} max "
        f"{out['unflagged_fingertip_err_max_mm']:5.1f}) | flagged {flagged}/{len(frames)} "
        f"({n_outlier} outliers), unflagged > {WRONG_FIT_MM:g} mm: {wrong_unflagged} | CPU "
        f"{out['cpu_ms_per_frame_mean']:5.1f} ms/frame mean, {out['cpu_ms_per_frame_p95']:5.1f} p95 | wall "
        f"{out['ms_per_frame_mean']:5.1f} mean"
    )
    return out


def run_subject(key, subject, motion, t_ns, truth, noisy, params, res, g, args, rng):
    """Render the motion with ``subject``'s hand and stereo depth; fit with the default model
    and with the hand calibrated from the open-hand frames.  Adds two entries to ``res``."""
    srend = SimRenderer(seed=args.seed, hand=subject, stereo=StereoNoise())
    sframes = []
    for t in t_ns:
        pose, _lab, fdir = motion.at(int(t))
        sframes.append((srend.render(pose, fdir).depth, srend.intrinsics))
    tag = f"scale {subject.model.scale:g}"
    res[f"{key}_uncalibrated"] = run_config(
        f"{g}, MISMATCHED {tag} + stereo, model",
        sframes,
        truth,
        noisy,
        params,
        "auto",
        true_model=subject.model,
        times_s=t_ns * 1e-9,
    )
    # calibration from the session's open-hand frames (glove angles with the same noise)
    t_all = np.arange(0, motion.duration_ns, int(1e9 / 30))
    a_all = np.array([motion.at(int(t))[0][6:] for t in t_all])
    a_all = clip_to_limits(
        a_all + np.deg2rad(args.glove_noise_deg) * rng.standard_normal(a_all.shape)
    )
    samples = []
    for i in open_hand_frames(a_all):
        pose, _lab, fdir = motion.at(int(t_all[i]))
        samples.append((int(i), srend.render(pose, fdir).depth, a_all[i]))
    c0 = time.process_time()
    cal = calibrate_from_depth(
        srend.intrinsics,
        samples,
        HandModel(),
        glove_sigma_deg=args.glove_sigma_deg if args.calibrate_angles else 0.0,
    )
    cal_s = time.process_time() - c0
    true_f = factors_vs(subject.model, HandModel())
    print(
        f"calibration from {len(cal.frames)} open-hand frames in {cal_s:.1f} s CPU: scale "
        f"{cal.factors['scale']:.3f} (true {true_f['scale']:.3f}), digit lengths "
        + " ".join(f"{v:.3f}" for v in cal.factors["digit_length"].values())
        + " (true "
        + " ".join(f"{v:.3f}" for v in true_f["digit_length"].values())
        + ")"
    )
    res[f"{key}_calibrated"] = run_config(
        f"{g}, MISMATCHED {tag} + stereo, calibrated",
        sframes,
        truth,
        noisy,
        params,
        "auto",
        model=cal.model,
        true_model=subject.model,
        times_s=t_ns * 1e-9,
    )
    return cal, cal_s, true_f


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="60 frames instead of 300")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--glove-noise-deg", type=float, default=4.0)
    ap.add_argument(
        "--glove-sigma-deg",
        type=float,
        default=None,
        help="the glove's stated angle error given to the fit (default: the simulated glove's "
        "noise, --glove-noise-deg)",
    )
    ap.add_argument(
        "--calibrate-angles",
        action="store_true",
        help="the hand calibration refines each open-hand frame's angles too (prior: "
        "--glove-sigma-deg)",
    )
    ap.add_argument(
        "--refine-set",
        choices=("all", "default"),
        default="all",
        help="refined configuration: MAP over all angles (all) or the bounded MCP/TM set (default)",
    )
    ap.add_argument(
        "--no-refine", action="store_true", help="skip the (slow) refined configuration"
    )
    ap.add_argument(
        "--mismatch-only",
        action="store_true",
        help="only the same-shape refined reference and the mismatched-hand configurations",
    )
    ap.add_argument("--subject-seed", type=int, default=4, help="seed of the simulated subject")
    args = ap.parse_args()
    if args.glove_sigma_deg is None:
        args.glove_sigma_deg = args.glove_noise_deg
    n = 60 if args.quick else 300
    motion = session_motion(30.0, seed=args.seed)
    t_ns = (
        np.linspace(0, motion.duration_ns, n).astype(np.int64)
        if args.quick
        else np.arange(n) * int(1e9 / 30) + int(2e9)
    )
    rend = SimRenderer(seed=args.seed, noise=SensorNoise())
    frames, truth = [], []
    for t in t_ns:
        pose, _label, fdir = motion.at(int(t))
        frames.append((rend.render(pose, fdir).depth, rend.intrinsics))
        truth.append(pose)
    truth = np.array(truth)
    rng = np.random.default_rng(args.seed)
    exact = truth[:, 6:]
    noisy = clip_to_limits(
        exact + np.deg2rad(args.glove_noise_deg) * rng.standard_normal(exact.shape)
    )
    oracle = truth.copy()
    oracle[:, 6:] = noisy
    e_or = np.linalg.norm(forward_kinematics(oracle) - forward_kinematics(truth), axis=2).mean(1)
    print(
        f"noisy glove with the TRUE wrist pose (floor of any rigid fit): mean {e_or.mean():.2f} mm, "
        f"p95 {np.percentile(e_or, 95):.2f} mm"
    )
    print(
        f"{n} simulated frames (640x480, noise sigma 1.5 mm at 1 m, edge dropout 0.3, forearm in view); "
        f"{'spread over the session' if args.quick else '30 fps from t=2 s'}"
    )
    res = {}
    g = f"glove +{args.glove_noise_deg:g} deg"
    if not args.mismatch_only:
        res["exact_auto"] = run_config(
            "exact glove, auto (default)",
            frames,
            truth,
            exact,
            FitParams(),
            "auto",
            times_s=t_ns * 1e-9,
        )
        res["exact_nearest"] = run_config(
            "exact glove, nearest silhouette",
            frames,
            truth,
            exact,
            FitParams(),
            "nearest",
            times_s=t_ns * 1e-9,
        )
        res["exact_handseg"] = run_config(
            "exact glove, handseg",
            frames,
            truth,
            exact,
            FitParams(),
            "handseg",
            times_s=t_ns * 1e-9,
        )
        res["noisy_auto"] = run_config(
            f"{g} noise, auto (default)",
            frames,
            truth,
            noisy,
            FitParams(),
            "auto",
            times_s=t_ns * 1e-9,
        )
    if args.refine_set == "all":
        # MAP: every angle, the glove reading as a Gaussian prior at the glove's stated error,
        # bounded at 3 sigma; self-occluded parts carry no depth evidence
        refined = FitParams(
            refine=ALL_ANGLES,
            refine_common_abd_deg=10.0,
            refine_surface_weight=0.5,
            refine_prior_deg=args.glove_sigma_deg,
            refine_bound_deg=3.0 * args.glove_sigma_deg,
            refine_self_occlusion=True,
        )
    else:  # the previous session's configuration
        refined = FitParams(
            refine=DEFAULT_REFINE, refine_common_abd_deg=10.0, refine_surface_weight=0.5
        )
    if not args.no_refine or args.mismatch_only:
        res["noisy_refined"] = run_config(
            f"{g}, auto, refined (same shape)",
            frames,
            truth,
            noisy,
            refined,
            "auto",
            times_s=t_ns * 1e-9,
        )
    # mismatched subjects, stereo depth: the default hand size and an 8 % larger hand
    calibrations = {}
    for key, scale in (("mismatch", 1.0), ("mismatch_larger", 1.08)):
        subject = SubjectHand.random(args.subject_seed, scale=scale)
        cal, cal_s, true_f = run_subject(
            key, subject, motion, t_ns, truth, noisy, refined, res, g, args, rng
        )
        calibrations[key] = {
            "subject_hand": subject.to_dict(),
            "calibration": cal.to_dict(),
            "true_factors": true_f,
            "cpu_s": cal_s,
        }
    ref, mis = res["noisy_refined"], res["mismatch_calibrated"]
    ratio = {
        "fingertip_p95": mis["fingertip_err_p95_mm"] / ref["fingertip_err_p95_mm"],
        "joint_mean": mis["joint_err_mean_mm"] / ref["joint_err_mean_mm"],
    }
    print(
        f"mismatched calibrated / same shape (this run): fingertip p95 {ratio['fingertip_p95']:.2f}x, "
        f"joint mean {ratio['joint_mean']:.2f}x; goal fingertip p95 <= 5 mm: "
        f"{mis['fingertip_err_p95_mm']:.2f}, joint mean <= 5 mm: {mis['joint_err_mean_mm']:.2f}"
    )
    path = write_result(
        "annotate_sim",
        {
            "n_frames": n,
            "quick": args.quick,
            "seed": args.seed,
            "glove_noise_deg": args.glove_noise_deg,
            "glove_sigma_deg": args.glove_sigma_deg,
            "refine_set": args.refine_set,
            "calibrate_angles": args.calibrate_angles,
            "noisy_glove_true_wrist_err_mean_mm": float(e_or.mean()),
            "results": res,
            "calibrations": calibrations,
            "ratio_mismatch_calibrated_to_same_shape": ratio,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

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
(uncalibrated) and with the hand calibrated (``dbtools.annotate.calibrate``; ``--calibration
bones``: every bone's length from open and flexed frames, ``digits``: one length per digit from
the open-hand frames).  As annotate does, the calibration frames are chosen where the hand holds
a posture and take the glove reading averaged over it, and the fits take that average too
(``dbtools.annotate.calib_frames``; ``--calibration-glove single --glove-average off``: each
frame's own reading, the earlier method); ``--oracle`` adds a fit with the subject's TRUE hand
model (what a perfect calibration would give).  The bound line gives the calibrated model's error with the TRUE angles,
on the true wrist and after the best rigid motion per frame.  Fingertip error pools the five tips of every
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
import dataclasses  # noqa: E402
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
from dbtools.annotate.calib_frames import held_glove  # noqa: E402
from dbtools.annotate.calibrate import (  # noqa: E402
    calibrate_from_depth,
    calibration_frames,
    factors_vs,
    held_calibration_frames,
    open_hand_frames,
)
from dbtools.annotate.fit import FitParams  # noqa: E402
from dbtools.annotate.outliers import outlier_frames  # noqa: E402
from dbtools.annotate.refine import ALL_ANGLES, DEFAULT_REFINE  # noqa: E402
from dbtools.annotate.runner import Annotator  # noqa: E402
from dbtools.annotate.sensor import edge_fatten_px  # noqa: E402
from dbtools.annotate.temporal import smooth_poses  # noqa: E402
from dbtools.fk import forward_kinematics  # noqa: E402
from dbtools.handmodel import TIP_POINTS, HandModel, clip_to_limits  # noqa: E402

#: a frame whose joint error exceeds this is a wrong fit (the report counts the unflagged ones)
WRONG_FIT_MM = 20.0


def run_config(
    name,
    frames,
    truth,
    angles,
    params,
    segmenter,
    model=None,
    true_model=None,
    times_s=None,
    evaluate=None,
    smooth=False,
):
    """Fit every frame; the error over the frames ``evaluate`` (bool, default all).  With
    ``smooth`` the figures are also given after the temporal pass (``dbtools.annotate.temporal``)
    under ``"smoothed"``."""
    ann = Annotator(frames[0][1], model=model or HandModel(), params=params, segmenter=segmenter)
    times, cpu = [], []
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
    ev = np.ones(len(fits), bool) if evaluate is None else np.asarray(evaluate, bool)
    joints = [r.joints for r in fits]
    out_d = _error_stats(
        name, fits, joints, truth, out, ev, times, cpu, segmenter, params, true_model
    )
    if smooth and times_s is not None:
        poses = np.array([r.pose for r in fits])
        valid = np.array([r.ok for r in fits]) & ~out
        c0 = time.process_time()
        sm = smooth_poses(np.asarray(times_s, float), poses, valid)
        cpu_s = time.process_time() - c0
        fm = ann.fitter.model
        js = [
            forward_kinematics(sm.poses[i], fm) if valid[i] and sm.smoothed[i] else joints[i]
            for i in range(len(fits))
        ]
        out_d["smoothed"] = _error_stats(
            name + " SMOOTHED", fits, js, truth, out, ev, times, cpu, segmenter, params, true_model
        )
        out_d["smoothed"]["smooth_cpu_ms_per_frame"] = 1e3 * cpu_s / len(fits)
    return out_d


def _error_stats(name, fits, joints, truth, out, ev, times, cpu, segmenter, params, true_model):
    tm = true_model or HandModel()
    errs, ok, failed, tips = [], [], 0, []
    n_outlier = int(out[ev].sum())
    flagged = sum((not r.ok) or bool(o) for r, o, e in zip(fits, out, ev, strict=True) if e)
    tips_ok, wrong_unflagged = [], 0
    for res, jt, pose, o, use in zip(fits, joints, truth, out, ev, strict=True):
        if not use:
            continue
        if np.all(np.isfinite(jt)):
            e = np.linalg.norm(jt - forward_kinematics(pose, tm), axis=1)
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
        "frames": int(ev.sum()),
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
        f"{out['unflagged_fingertip_err_max_mm']:5.1f}) | flagged {flagged}/{int(ev.sum())} "
        f"({n_outlier} outliers), unflagged > {WRONG_FIT_MM:g} mm: {wrong_unflagged} | CPU "
        f"{out['cpu_ms_per_frame_mean']:5.1f} ms/frame mean, {out['cpu_ms_per_frame_p95']:5.1f} p95 | wall "
        f"{out['ms_per_frame_mean']:5.1f} mean"
    )
    return out


def calibration_bound(model, true_model, truth):
    """What the calibrated ``model`` can reach at best: its joints with the TRUE angles against
    the subject's (``true_model``) truth, on the true wrist and after the best rigid motion per
    frame (Kabsch: the per-frame wrist absorbs what no depth shows, e.g. the palm's length)."""
    a = forward_kinematics(truth, model)
    b = forward_kinematics(truth, true_model)
    e = np.linalg.norm(a - b, axis=2)
    er = []
    for p, q in zip(a, b, strict=True):
        pc, qc = p.mean(0), q.mean(0)
        u, _s, vt = np.linalg.svd((p - pc).T @ (q - qc))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        er.append(np.linalg.norm((p - pc) @ r.T + qc - q, axis=1))
    er = np.array(er)
    tips = list(TIP_POINTS)
    return {
        "true_wrist_fingertip_p95_mm": float(np.percentile(e[:, tips], 95)),
        "true_wrist_joint_mean_mm": float(e.mean()),
        "rigid_fingertip_p95_mm": float(np.percentile(er[:, tips], 95)),
        "rigid_joint_mean_mm": float(er.mean()),
    }


def run_subject(key, subject, motion, t_ns, truth, noisy, params, res, g, args, rng):
    """Render the motion with ``subject``'s hand and stereo depth; fit with the default model
    and with the hand calibrated from the open-hand frames.  Adds two entries to ``res``."""
    stereo = StereoNoise()
    srend = SimRenderer(seed=args.seed, hand=subject, stereo=stereo)
    if args.edge_fatten == "sensor":  # what annotate reads from the recording's camera info
        fat = edge_fatten_px(stereo.fatten_px, stereo.stereo_width, srend.intrinsics.width)
        params = dataclasses.replace(params, edge_fatten_px=fat)
    sframes = []
    for t in t_ns:
        pose, _lab, fdir = motion.at(int(t))
        sframes.append((srend.render(pose, fdir).depth, srend.intrinsics))
    tag = f"scale {subject.model.scale:g}"
    if not args.goal_only:
        res[f"{key}_uncalibrated"] = run_config(
            f"{g}, MISMATCHED {tag} + stereo, model",
            sframes,
            truth,
            noisy,
            params,
            "auto",
            true_model=subject.model,
            times_s=t_ns * 1e-9,
            evaluate=args.evaluate,
            smooth=args.smooth,
        )
    # calibration from the session's open-hand frames (glove angles with the same noise)
    t_all = np.arange(0, motion.duration_ns, int(1e9 / 30))
    a_all = np.array([motion.at(int(t))[0][6:] for t in t_all])
    a_all = clip_to_limits(
        a_all + np.deg2rad(args.glove_noise_deg) * rng.standard_normal(a_all.shape)
    )
    samples = []
    bones = args.calibration == "bones"
    if args.calibration_glove == "held":
        pick, a_pick = held_calibration_frames(
            a_all, args.glove_sigma_deg, times_s=t_all * 1e-9, per_bone=bones
        )
    else:
        pick = calibration_frames(a_all) if bones else open_hand_frames(a_all)
        a_pick = a_all[pick]
    for i, a in zip(pick, a_pick, strict=True):
        pose, _lab, fdir = motion.at(int(t_all[i]))
        samples.append((int(i), srend.render(pose, fdir).depth, a))
    c0 = time.process_time()
    cal = calibrate_from_depth(
        srend.intrinsics,
        samples,
        HandModel(),
        params=FitParams(edge_fatten_px=params.edge_fatten_px),
        glove_sigma_deg=args.glove_sigma_deg if (args.calibrate_angles or bones) else 0.0,
        per_bone=bones,
    )
    cal_s = time.process_time() - c0
    true_f = factors_vs(subject.model, HandModel())
    cal.factors["bound"] = calibration_bound(cal.model, subject.model, truth)
    print(
        f"calibration ({args.calibration}) from {len(cal.frames)} frames in {cal_s:.1f} s CPU: "
        "bound (calibrated model, TRUE angles): on the TRUE wrist fingertip p95 "
        f"{cal.factors['bound']['true_wrist_fingertip_p95_mm']:.2f} mm, joint mean "
        f"{cal.factors['bound']['true_wrist_joint_mean_mm']:.2f}; best rigid fit fingertip p95 "
        f"{cal.factors['bound']['rigid_fingertip_p95_mm']:.2f} mm, joint mean "
        f"{cal.factors['bound']['rigid_joint_mean_mm']:.2f}"
    )
    print(
        f"calibration from {len(cal.frames)} frames in {cal_s:.1f} s CPU: scale "
        f"{cal.factors['scale']:.3f} (true {true_f['scale']:.3f}), digit lengths "
        + " ".join(f"{v:.3f}" for v in cal.factors["digit_length"].values())
        + " (true "
        + " ".join(f"{v:.3f}" for v in true_f["digit_length"].values())
        + ")"
    )
    fitted = [("calibrated", "calibrated", cal.model)]
    if args.oracle:
        fitted.insert(0, ("true_model", "TRUE model", subject.model))
    for name, label, model in fitted:
        res[f"{key}_{name}"] = run_config(
            f"{g}, MISMATCHED {tag} + stereo, {label}",
            sframes,
            truth,
            noisy,
            params,
            "auto",
            model=model,
            true_model=subject.model,
            times_s=t_ns * 1e-9,
            evaluate=args.evaluate,
            smooth=args.smooth,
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
    ap.add_argument(
        "--calibration",
        choices=("bones", "digits"),
        default="bones",
        help="hand calibration: every bone's length from open and flexed frames, the angles "
        "refined at --glove-sigma-deg (bones), or one length per digit from open-hand frames "
        "(digits, the earlier method)",
    )
    ap.add_argument(
        "--window",
        type=int,
        default=0,
        metavar="K",
        help="fit also the K frames before and after each evaluated instant at 30 fps (a short "
        "stretch of a real session around it, for --smooth); the errors stay those of the "
        "evaluated instants",
    )
    ap.add_argument(
        "--smooth",
        action="store_true",
        help="report every configuration also after the temporal pass "
        "(dbtools.annotate.temporal) over the fitted frames",
    )
    ap.add_argument(
        "--goal-only",
        action="store_true",
        help="only the goal's configuration: the default-size mismatched subject, calibrated "
        "(with --mismatch-only's same-shape reference skipped too)",
    )
    ap.add_argument(
        "--calibration-glove",
        choices=("held", "single"),
        default="held",
        help="the calibration frames' glove angles: averaged where the hand holds a posture, "
        "frames chosen among those (held, as annotate does), or each frame's own reading "
        "(single, the earlier method)",
    )
    ap.add_argument(
        "--glove-average",
        choices=("held", "off"),
        default="held",
        help="the mismatched subjects' fits take the glove reading averaged over the frame and "
        "its neighbours where the hand holds a posture (held, as annotate does) or each frame's "
        "own reading (off)",
    )
    ap.add_argument(
        "--edge-fatten",
        choices=("sensor", "off"),
        default="off",
        help="the stereo depth's edge fattening, known from the sensor (what annotate "
        "--edge-fatten-px auto reads from the camera info), is undone in the calibration and "
        "the fits (sensor: the band gets the farther side's reading), or not (off, annotate's "
        "default)",
    )
    ap.add_argument(
        "--oracle",
        action="store_true",
        help="fit the mismatched subject also with its TRUE hand model (a perfect calibration: "
        "what the per-frame fit reaches when the calibration is not the limit)",
    )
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
    args.evaluate = None
    if args.window > 0:
        step = int(1e9 / 30)
        win = (t_ns[:, None] + step * np.arange(-args.window, args.window + 1)[None, :]).ravel()
        win = np.unique(np.clip(win, 0, motion.duration_ns))
        args.evaluate = np.isin(win, t_ns)
        t_ns = win
    rend = SimRenderer(seed=args.seed, noise=SensorNoise())
    frames, truth = [], []
    for t in t_ns:
        pose, _label, fdir = motion.at(int(t))
        if not args.goal_only:  # the same-shape frames are not needed then
            frames.append((rend.render(pose, fdir).depth, rend.intrinsics))
        truth.append(pose)
    truth = np.array(truth)
    rng = np.random.default_rng(args.seed)
    exact = truth[:, 6:]
    noisy = clip_to_limits(
        exact + np.deg2rad(args.glove_noise_deg) * rng.standard_normal(exact.shape)
    )
    # the glove angles the mismatched subjects are fitted with: where the hand holds a posture,
    # the mean of the frame's and its neighbours' readings (as annotate does, --glove-average)
    fit_angles = noisy
    if args.glove_average == "held":
        fit_angles, held = held_glove(noisy, args.glove_sigma_deg, t_ns * 1e-9)
        print(
            f"glove averaged over held postures for the fit: {int(held.sum())}/{len(held)} frames"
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
        + (
            f"; each with its {args.window} frames before and after at 30 fps ({len(t_ns)} fitted)"
            if args.window > 0
            else ""
        )
    )
    res = {}
    g = f"glove +{args.glove_noise_deg:g} deg"
    if not (args.mismatch_only or args.goal_only):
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
    if (not args.no_refine or args.mismatch_only) and not args.goal_only:
        res["noisy_refined"] = run_config(
            f"{g}, auto, refined (same shape)",
            frames,
            truth,
            noisy,
            refined,
            "auto",
            times_s=t_ns * 1e-9,
            evaluate=args.evaluate,
            smooth=args.smooth,
        )
    # mismatched subjects, stereo depth: the default hand size and an 8 % larger hand
    calibrations = {}
    subjects = (
        (("mismatch", 1.0),) if args.goal_only else (("mismatch", 1.0), ("mismatch_larger", 1.08))
    )
    for key, scale in subjects:
        subject = SubjectHand.random(args.subject_seed, scale=scale)
        cal, cal_s, true_f = run_subject(
            key, subject, motion, t_ns, truth, fit_angles, refined, res, g, args, rng
        )
        calibrations[key] = {
            "subject_hand": subject.to_dict(),
            "calibration": cal.to_dict(),
            "true_factors": true_f,
            "cpu_s": cal_s,
        }
    mis = res["mismatch_calibrated"]
    ref = res.get("noisy_refined")
    ratio = {}
    if ref is not None:
        ratio = {
            "fingertip_p95": mis["fingertip_err_p95_mm"] / ref["fingertip_err_p95_mm"],
            "joint_mean": mis["joint_err_mean_mm"] / ref["joint_err_mean_mm"],
        }
        print(
            f"mismatched calibrated / same shape (this run): fingertip p95 "
            f"{ratio['fingertip_p95']:.2f}x, joint mean {ratio['joint_mean']:.2f}x"
        )
    for tag, m in (("per frame", mis), ("smoothed", mis.get("smoothed"))):
        if m is not None:
            print(
                f"goal ({tag}): fingertip p95 <= 5 mm: {m['fingertip_err_p95_mm']:.2f}, "
                f"joint mean <= 5 mm: {m['joint_err_mean_mm']:.2f}"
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
            "calibration": args.calibration,
            "calibration_glove": args.calibration_glove,
            "glove_average": args.glove_average,
            "edge_fatten": args.edge_fatten,
            "window": args.window,
            "smooth": args.smooth,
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

"""Sync accuracy on simulated sessions with injected glove clock offsets and drifts.

Each session: ``session_motion`` (init gesture, poses, wrist sweep, random motion, closing gesture;
every fifth one without the closing gesture, so its drift comes from the clock mapping), a
simulated camera (30 fps, 320x240 renders, stamp jitter, 3 dropped frames) and a simulated glove
(90 Hz, offset in -250..+250 ms, drift in -200..+200 ppm, stamp jitter, 1 % dropped samples, one
0.2-0.5 s outage, angle noise).  Scored over the whole session: the worst per-frame mapping
error (fitted vs true glove time of every frame), against the goal of <= 1 ms in 95 % of the
sessions and <= 2 ms in all; also the fitted-offset error at the reference instant, whether the
reported per-frame uncertainty covers the error, and the fingertip error caused by sync alone
(the hand model at the true instant vs at the instant the fitted clock maps each frame to; glove
noise and resampling excluded), plus the total error of the aligned glove angles.  Reference
measured in the same run on the same frames: the gestures-only clock (``whole_session=False``,
offset and drift from the two gestures as before the whole-session refinement); the ratio
whole-session / gestures-only worst error is printed per session and overall.  The stated
uncertainty is scored across sessions: the fraction whose offset error at the reference is
within 1, 2 and 3 of the reported sigmas (about 68 / 95 / 99.7 % when it is honest).
``--seed S`` draws other sessions (motions, renders, clocks) than the standard set;
``--no-hull-twin`` times both channels as before the glove hull twin: against the raw
fingertip extension (``SyncParams(hull_twin=False, glove_lowpass=False)``), for a before/after
on the same sessions; ``--v3`` runs SYNC_VERSION 3's drift prior (the clock mapping's lower
envelope alone: ``prior_bins=20, prior_quantiles=(0.0,)``) and its uncertainty (one unit scatter
for all units and a shared floor of 1/80 frame: ``RefineParams(signal_se=False,
shared_floor_frames=1/80)``) on the same sessions.

    .venv/bin/python bench/bench_sync_offsets.py [--quick] [--sessions N] [--seed S] [--no-hull-twin]
        [--v3]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from capture.sim_motion import session_motion  # noqa: E402
from dbtools.aligned import EXCLUDE_FLAGS, angles_of  # noqa: E402
from dbtools.fk import forward_kinematics  # noqa: E402
from dbtools.handmodel import N_POSE, N_WRIST, TIP_POINTS  # noqa: E402
from sync.align import aligned_table  # noqa: E402
from sync.pipeline import sync_streams  # noqa: E402
from sync.refine import RefineParams  # noqa: E402
from sync.simulate import SimCamera, SimGlove, motion_angles, simulate_streams  # noqa: E402
from sync.streams import CameraStream, SyncParams  # noqa: E402


def _tips(angles: np.ndarray) -> np.ndarray:
    p = np.zeros((len(angles), N_POSE))
    p[:, N_WRIST:] = angles
    return forward_kinematics(p)[:, list(TIP_POINTS)]


def run_one(
    i: int,
    rng: np.random.Generator,
    cam_cfg: SimCamera,
    duration: float,
    base: int = 0,
    params: SyncParams | None = None,
) -> dict:
    closing = i % 5 != 4
    motion = session_motion(duration, seed=base + 100 + i, closing_init=closing)
    g = SimGlove(
        offset_ms=float(rng.uniform(-250, 250)),
        drift_ppm=float(rng.uniform(-200, 200)),
        stamp_jitter_ms=float(rng.uniform(0.2, 1.0)),
        drop_prob=0.01,
        gaps=((float(rng.uniform(6, duration - 6)), float(rng.uniform(0.2, 0.5))),),
    )
    cam, glove, truth = simulate_streams(motion, g, cam_cfg, seed=base + 1000 + i)
    t0 = time.perf_counter()
    p = params or SyncParams()
    r = sync_streams(cam, glove, p)
    el = time.perf_counter() - t0
    table = aligned_table(cam, glove, r)
    ft = cam.t_ns.astype(np.float64)
    err_ref = (r.clock.offset_at(r.clock.ref_ns) - truth.clock.offset_at(r.clock.ref_ns)) / 1e6
    map_err = (r.clock.glove_time(ft) - truth.clock.glove_time(ft)) / 1e6  # ms, per frame
    sigma = r.uncertainty_ns(ft) / 1e6
    # reference: the gestures-only clock on the same frames (openness reused, nothing re-rendered)
    cam_pre = CameraStream(cam.t_ns, cam.seq, openness=r.camera_raw, labels=cam.labels)
    r0 = sync_streams(cam_pre, glove, dataclasses.replace(p, whole_session=False))
    ref_err = (r0.clock.glove_time(ft) - truth.clock.glove_time(ft)) / 1e6
    fit = r.session_fit
    # sync alone: the motion at the true instant vs at the instant the fitted clock points to
    true_rel = truth.frame_true_ns - truth.t0_ns
    a_true, _ = motion_angles(motion, true_rel)
    a_fit, _ = motion_angles(motion, true_rel + map_err * 1e6)
    good = (table["flags"].to_numpy() & EXCLUDE_FLAGS) == 0
    tips_true = _tips(a_true)
    sync_tip = np.linalg.norm(_tips(a_fit) - tips_true, axis=-1).mean(axis=1)
    total_tip = np.linalg.norm(_tips(angles_of(table)) - tips_true, axis=-1).mean(axis=1)
    return {
        "session": i,
        "closing": closing,
        "offset_ms": g.offset_ms,
        "drift_ppm": g.drift_ppm,
        "fit_offset_ms": r.clock.offset_ns / 1e6,
        "fit_drift_ppm": r.clock.drift_ppm,
        "drift_source": r.drift_source,
        "prior_drift_ppm": r.mapping_drift,
        "prior_z": (r.mapping_drift - g.drift_ppm) / r.mapping_drift_se,
        "offset_error_ms": err_ref,
        "max_mapping_error_ms": float(np.max(np.abs(map_err))),
        "gestures_only_max_mapping_error_ms": float(np.max(np.abs(ref_err))),
        "gestures_only_drift_ppm": r0.clock.drift_ppm,
        "mapping_sigma_max_ms": float(sigma.max()),
        "offset_sigma_ms": float(r.uncertainty_ns(r.clock.ref_ns)) / 1e6,
        "error_within_3_sigma": float(np.mean(np.abs(map_err) <= 3 * sigma)),
        "timing_events": 0 if fit is None else len(fit.events),
        "timing_inliers": 0 if fit is None else fit.n_inliers,
        "confidence": r.confidence,
        "low_confidence": r.low_confidence,
        "residual_ms": r.residual_ms,
        "sync_tip_error_mm": float(sync_tip[good].mean()),
        "sync_tip_error_p95_mm": float(np.percentile(sync_tip[good], 95)),
        "total_tip_error_mm": float(total_tip[good].mean()),
        "frame_period_ms": r.frame_period_ns / 1e6,
        "renders": truth.render_count[0],
        "frames": int(len(cam.t_ns)),
        "sync_seconds": el,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 short sessions at 160x120")
    ap.add_argument("--sessions", type=int, default=None)
    ap.add_argument(
        "--seed", type=int, default=None, help="draw other sessions than the standard set"
    )
    ap.add_argument(
        "--no-hull-twin",
        action="store_true",
        help="time both channels against the raw fingertip extension (the old rule)",
    )
    ap.add_argument(
        "--v3",
        action="store_true",
        help="SYNC_VERSION 3's drift prior (lower envelope) and uncertainty (unit scatter, floor)",
    )
    args = ap.parse_args()
    params = SyncParams(hull_twin=not args.no_hull_twin, glove_lowpass=not args.no_hull_twin)
    if args.v3:
        params = dataclasses.replace(
            params,
            prior_bins=20,
            prior_quantiles=(0.0,),
            refine=RefineParams(signal_se=False, shared_floor_frames=1 / 80),
        )
    n = args.sessions or (4 if args.quick else 20)
    cam_cfg = SimCamera(width=160, height=120) if args.quick else SimCamera(width=320, height=240)
    duration = 16.0 if args.quick else 22.0
    rng = np.random.default_rng(2024 if args.seed is None else args.seed)
    base = 0 if args.seed is None else 10_000 * (args.seed + 1)
    rows = []
    t0 = time.perf_counter()
    for i in range(n):
        row = run_one(i, rng, cam_cfg, duration, base, params)
        rows.append(row)
        print(
            f"session {i:2d}: offset {row['offset_ms']:+8.2f} ms drift {row['drift_ppm']:+7.1f} ppm -> "
            f"error {row['offset_error_ms']:+6.2f} ms (max over session {row['max_mapping_error_ms']:.2f} ms), "
            f"drift {row['fit_drift_ppm']:+7.1f} ({row['timing_inliers']}/{row['timing_events']} events), "
            f"gestures-only {row['gestures_only_max_mapping_error_ms']:.2f} ms "
            f"(ratio {row['max_mapping_error_ms'] / row['gestures_only_max_mapping_error_ms']:.2f}), "
            f"sigma max {row['mapping_sigma_max_ms']:.2f} ms, conf {row['confidence']:.2f}, "
            f"sync tip err {row['sync_tip_error_mm']:.2f} mm",
            flush=True,
        )
    err = np.abs([r["offset_error_ms"] for r in rows])
    mx = np.array([r["max_mapping_error_ms"] for r in rows])
    mx0 = np.array([r["gestures_only_max_mapping_error_ms"] for r in rows])
    period = float(np.median([r["frame_period_ms"] for r in rows]))
    z = np.abs([r["offset_error_ms"] / r["offset_sigma_ms"] for r in rows])
    perr = np.abs([r["prior_drift_ppm"] - r["drift_ppm"] for r in rows])
    summary = {
        "sessions": n,
        "camera": f"{cam_cfg.width}x{cam_cfg.height} @ {cam_cfg.fps:g} fps",
        "duration_s": duration,
        "offset_abs_error_ms": {
            "median": float(np.median(err)),
            "p95": float(np.percentile(err, 95)),
            "max": float(err.max()),
        },
        "fraction_within_2ms": float(np.mean(err <= 2.0)),
        "any_over_one_frame": bool(np.any(err > period)),
        "max_mapping_error_ms": {
            "median": float(np.median(mx)),
            "p95": float(np.percentile(mx, 95)),
            "max": float(mx.max()),
        },
        "fraction_mapping_within_1ms": float(np.mean(mx <= 1.0)),
        "fraction_mapping_within_2ms": float(np.mean(mx <= 2.0)),
        "reference_gestures_only_max_mapping_error_ms": {
            "median": float(np.median(mx0)),
            "p95": float(np.percentile(mx0, 95)),
            "max": float(mx0.max()),
            "fraction_within_1ms": float(np.mean(mx0 <= 1.0)),
        },
        "ratio_worst_error_to_gestures_only": {
            "median": float(np.median(mx / mx0)),
            "of_maxima": float(mx.max() / mx0.max()),
        },
        "error_within_3_sigma_mean": float(np.mean([r["error_within_3_sigma"] for r in rows])),
        "offset_error_coverage": {
            "within_1_sigma": float(np.mean(z <= 1)),
            "within_2_sigma": float(np.mean(z <= 2)),
            "within_3_sigma": float(np.mean(z <= 3)),
            "median_abs_z": float(np.median(z)),
            "expected": "0.68 / 0.95 / 0.997, median |z| 0.67",
        },
        "seed": args.seed,
        "hull_twin": params.hull_twin,
        "glove_lowpass": params.glove_lowpass,
        "prior_bins": params.prior_bins,
        "prior_quantiles": list(params.prior_quantiles),
        "drift_prior_abs_error_ppm": {
            "median": float(np.median(perr)),
            "p95": float(np.percentile(perr, 95)),
            "max": float(perr.max()),
            "median_abs_z": float(np.median(np.abs([r["prior_z"] for r in rows]))),
        },
        "sync_tip_error_mm_mean": float(np.mean([r["sync_tip_error_mm"] for r in rows])),
        "total_tip_error_mm_mean": float(np.mean([r["total_tip_error_mm"] for r in rows])),
        "low_confidence_sessions": int(sum(r["low_confidence"] for r in rows)),
        "wall_seconds": time.perf_counter() - t0,
        "goal": "worst per-frame mapping error <= 1 ms in >= 95 % of sessions, <= 2 ms in all",
        "goal_met": bool(np.mean(mx <= 1.0) >= 0.95 and np.all(mx <= 2.0)),
        "rows": rows,
    }
    print(
        f"\n{n} sessions ({summary['camera']}): |offset error| median {summary['offset_abs_error_ms']['median']:.2f} ms, "
        f"p95 {summary['offset_abs_error_ms']['p95']:.2f} ms, max {summary['offset_abs_error_ms']['max']:.2f} ms; "
        f"{summary['fraction_within_2ms']:.0%} within 2 ms; any over one frame ({period:.1f} ms): "
        f"{summary['any_over_one_frame']}"
    )
    ref = summary["reference_gestures_only_max_mapping_error_ms"]
    print(
        f"worst mapping error over each session: median {summary['max_mapping_error_ms']['median']:.2f} ms, "
        f"max {summary['max_mapping_error_ms']['max']:.2f} ms ({summary['fraction_mapping_within_1ms']:.0%} "
        f"within 1 ms, {summary['fraction_mapping_within_2ms']:.0%} within 2 ms); reference gestures-only: "
        f"median {ref['median']:.2f} ms, max {ref['max']:.2f} ms ({ref['fraction_within_1ms']:.0%} within 1 ms); "
        f"ratio median {summary['ratio_worst_error_to_gestures_only']['median']:.2f}, of maxima "
        f"{summary['ratio_worst_error_to_gestures_only']['of_maxima']:.2f}; frames within 3 sigma "
        f"{summary['error_within_3_sigma_mean']:.1%}"
    )
    cov = summary["offset_error_coverage"]
    print(
        f"offset error at the reference within 1 / 2 / 3 stated sigmas: {cov['within_1_sigma']:.0%} / "
        f"{cov['within_2_sigma']:.0%} / {cov['within_3_sigma']:.0%} of sessions (honest: 68 / 95 / 99.7 %), "
        f"median |error / sigma| {cov['median_abs_z']:.2f} (honest: 0.67)"
    )
    print(
        f"fingertip error from sync alone: {summary['sync_tip_error_mm_mean']:.3f} mm mean; aligned glove vs truth "
        f"(incl. glove noise, resampling): {summary['total_tip_error_mm_mean']:.2f} mm; low-confidence: "
        f"{summary['low_confidence_sessions']}; goal met: {summary['goal_met']}"
    )
    pr = summary["drift_prior_abs_error_ppm"]
    print(
        f"drift prior |error|: median {pr['median']:.1f} ppm, p95 {pr['p95']:.1f}, max {pr['max']:.1f}, "
        f"median |z| {pr['median_abs_z']:.2f}"
    )
    name = (
        "sync_offsets"
        + ("_quick" if args.quick else "")
        + ("_nohulltwin" if args.no_hull_twin else "")
        + ("_v3" if args.v3 else "")
    )
    path = write_result(name + ("" if args.seed is None else f"_seed{args.seed}"), summary)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

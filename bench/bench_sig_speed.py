"""SIG speed: signature extraction per frame, per-query matching time against ~6,000 entries
(with and without the section-6 speed-ups), and the memory of a loaded signature entry.

    .venv/bin/python bench/bench_sig_speed.py [--quick]

Frames: real ASL Kinect crops (../shared/data/asl-fingerspelling-a, native ~100x120 px) and
simulated 320x240 frames (capture.sim_render, reference poses). The database for the query
timings is the signatures of the ASL frames of the first 2/3 of every letter (about 6,270, also
with --quick, which takes fewer queries and extraction frames), the queries the last 1/3.

Query variants: with the speed-ups (clustering + centroid threshold) and exhaustive, each with
the exact lower-bound pruning (``IndexParams.prune``, the default) and with every candidate
solved; the pruned answers are checked against the unpruned ones in the same run.

Times: wall clock and CPU of this thread (``time.thread_time``); the machine is shared, so the
CPU time is the figure to compare with the goals, and each is also given as a ratio to
in-run references: the EMD of the same (query, entry) pairs solved by a general exact
transport solver, OpenCV's ``cv2.EMD`` with the same (m+1) x (n+1) cost matrix (extras at
index 0, cost Δ), printed as general / ours per pair with the largest difference in work, and
per query against cv2.EMD on the query's candidates; for extraction, one OpenCV distance
transform (L2, 5x5 mask) of the same frame's valid-depth mask. OpenCV runs on one thread
(``cv2.setNumThreads(1)``), so the thread's CPU time holds all of its work.
Writes bench/results/sig_speed.json.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dbtools.datapaths import shared_data_dir  # noqa: E402
from recognizers.base import FrameError  # noqa: E402
from recognizers.sig.emd import EmdParams, batch_distances  # noqa: E402
from recognizers.sig.index import IndexParams, SignatureIndex  # noqa: E402
from recognizers.sig.signature import SigParams, W, extract_signature  # noqa: E402


def _time_extract(frames, params=None, repeat=1):
    params = params or SigParams()
    extract_signature(frames[0], params)  # compile
    ts, cs = [], []
    for d in frames:
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                extract_signature(d, params)
            except FrameError:
                pass
            cs.append(time.thread_time() - c0)
            ts.append(time.perf_counter() - t0)
    a = np.array(ts) * 1e3
    c = np.array(cs) * 1e3
    ref = []
    for d in frames:  # the in-run reference: one distance transform of the frame
        m = (np.asarray(d) > 0).astype(np.uint8)
        c0 = time.thread_time()
        cv2.distanceTransform(m, cv2.DIST_L2, 5)
        ref.append(time.thread_time() - c0)
    r = float(np.median(ref)) * 1e3
    return {
        "frames": len(frames),
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "cpu_median_ms": float(np.median(c)),
        "cpu_p95_ms": float(np.percentile(c, 95)),
        "distance_transform_cpu_ms": r,
        "ratio_to_distance_transform": float(np.median(c)) / r,
    }


def _sim_frames(n):
    from capture.sim_render import SimRenderer
    from dbtools.camera import Intrinsics
    from dbtools.refposes import XU_POSTURES, reference_pose

    r = SimRenderer(Intrinsics.default(320, 240), seed=3)
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        wrist = np.r_[
            np.pi + rng.normal(0, 0.15),
            rng.normal(0, 0.15, 2),
            rng.normal(0, 20, 2),
            450 + rng.normal(0, 40),
        ]
        pose = reference_pose(XU_POSTURES[k % len(XU_POSTURES)], wrist=wrist)
        out.append(r.render(pose).depth)
    return out


def _general_solver(queries, sigs, emd: EmdParams, n_pairs: int) -> dict:
    """The same (query, entry) pairs solved by cv2.EMD (full (m+1) x (n+1) problem, one call
    per pair) and by our kernel (one call per query over its entries, as a query does)."""
    from recognizers.sig.emd import angular_distance, sig_terms

    rng = np.random.default_rng(0)
    per_q = 100
    qs = [queries[i] for i in rng.integers(len(queries), size=max(1, n_pairs // per_q))]
    cand = [rng.integers(len(sigs), size=per_q).astype(np.int64) for _ in qs]
    problems = []
    for S, cc in zip(qs, cand, strict=True):
        for e in cc:
            T = sigs[e]
            cost = np.full((len(S) + 1, len(T) + 1), emd.delta, np.float32)
            cost[1:, 1:] = angular_distance(S, T)
            a = np.r_[T[:, W].sum(), S[:, W]].astype(np.float32)[:, None]
            b = np.r_[S[:, W].sum(), T[:, W]].astype(np.float32)[:, None]
            problems.append((a, b, cost))
    t0 = time.thread_time()
    works_cv = []
    for a, b, cost in problems:
        e, _, _ = cv2.EMD(a, b, cv2.DIST_USER, cost=cost)
        works_cv.append(e * float(a.sum()))  # cv2 returns work / total flow
    cv_s = time.thread_time() - t0
    idx = SignatureIndex(sigs, IndexParams(speedups=False))
    batch_distances(qs[0], idx.data, idx.offsets, cand[0], emd)  # compile
    t0 = time.thread_time()
    for S, cc in zip(qs, cand, strict=True):
        batch_distances(S, idx.data, idx.offsets, cc, emd)
    ours_s = time.thread_time() - t0
    works = [sig_terms(S, sigs[e], emd)["work"] for S, cc in zip(qs, cand, strict=True) for e in cc]
    n = len(problems)
    return {
        "pairs": n,
        "ours_us_per_pair": ours_s / n * 1e6,
        "cv2_us_per_pair": cv_s / n * 1e6,
        "ratio": cv_s / ours_s,
        "max_abs_work_diff": float(np.max(np.abs(np.array(works) - np.array(works_cv)))),
        "note": f"CPU time; ours: one call per query over {per_q} entries; cv2.EMD: one call per pair",
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and queries")
    args = ap.parse_args()
    asl = shared_data_dir() / "asl-fingerspelling-a"
    if not asl.is_dir():
        print(f"real data not found at {asl}; set HANDDB_DATA", file=sys.stderr)
        return 2
    train, test = [], []
    for letter in sorted(os.listdir(asl)):
        fs = sorted(glob.glob(str(asl / letter / "depth_*.png")))
        if not fs:
            continue
        cut = int(round(len(fs) * 2 / 3))
        train += fs[:cut]
        test += fs[cut :: 32 if args.quick else 4]
    cv2.setNumThreads(1)
    res: dict = {"quick": args.quick, "load_average_start": os.getloadavg()}

    # 1. extraction per frame
    crops = [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in test[: 100 if args.quick else 300]]
    res["extract_asl_crop"] = _time_extract(crops)
    res["extract_asl_crop"]["size_px"] = [
        int(np.median([c.shape[1] for c in crops])),
        int(np.median([c.shape[0] for c in crops])),
    ]
    try:
        sims = _sim_frames(40 if args.quick else 120)
        res["extract_sim_320x240"] = _time_extract(sims)
        res["extract_sim_320x240_depth_variant"] = _time_extract(
            sims, SigParams(depth_features=True)
        )
    except ImportError as e:  # the simulator needs open3d
        res["extract_sim_320x240"] = {"skipped": str(e)}

    # 2. database of signatures
    t0 = time.perf_counter()
    sigs, bad = [], 0
    for f in train:
        try:
            sigs.append(extract_signature(cv2.imread(f, cv2.IMREAD_UNCHANGED)).signature)
        except FrameError:
            bad += 1
    build_s = time.perf_counter() - t0
    queries = []
    for f in test:
        try:
            queries.append(extract_signature(cv2.imread(f, cv2.IMREAD_UNCHANGED)).signature)
        except FrameError:
            pass
    emd = EmdParams(alpha_abd=1.0)
    res["database"] = {
        "entries": len(sigs),
        "failed": bad,
        "queries": len(queries),
        "signatures_s": build_s,
    }
    variants = (
        ("speedups", IndexParams()),
        ("speedups_solve_all", IndexParams(prune=False)),
        ("exhaustive", IndexParams(speedups=False)),
        ("exhaustive_solve_all", IndexParams(speedups=False, prune=False)),
    )
    answers = {}
    for name, ip in variants:
        idx = SignatureIndex(sigs, ip)
        idx.query(queries[0], 5, emd)
        ts, cs, ns, nc, ans = [], [], [], [], []
        for q in queries:
            t0, c0 = time.perf_counter(), time.thread_time()
            e, d, n = idx.query(q, 5, emd)
            cs.append(time.thread_time() - c0)
            ts.append(time.perf_counter() - t0)
            ns.append(n)
            nc.append(len(idx.candidates(q, 5)))
            ans.append((e, d))
        answers[name] = ans
        a = np.array(ts) * 1e3
        c = np.array(cs) * 1e3
        res[f"query_{name}"] = {
            "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)),
            "mean_ms": float(a.mean()),
            "cpu_median_ms": float(np.median(c)),
            "cpu_p95_ms": float(np.percentile(c, 95)),
            "cpu_mean_ms": float(c.mean()),
            "mean_candidates": float(np.mean(nc)),
            "mean_emds": float(np.mean(ns)),
            "cpu_us_per_emd": float(c.sum() * 1e3 / max(np.sum(ns), 1)),
        }
        if name.endswith("_solve_all"):
            pruned = answers[name.removesuffix("_solve_all")]
            res[f"query_{name.removesuffix('_solve_all')}"]["answers_differ_from_solve_all"] = int(
                sum(
                    not (np.array_equal(e0, e1) and np.array_equal(d0, d1))
                    for (e0, d0), (e1, d1) in zip(ans, pruned, strict=True)
                )
            )
        if name == "exhaustive_solve_all":
            res["memory"] = {
                "index_bytes": idx.nbytes(),
                "bytes_per_entry": idx.nbytes() / len(idx),
                "mean_segments_per_entry": float(idx.data.shape[0] / len(idx)),
                "with_pose_and_id_bytes_per_entry": idx.nbytes() / len(idx) + 27 * 8 + 8 + 8,
            }
    # raw kernel, all entries, one query (no Python around it)
    allc = np.arange(len(sigs), dtype=np.int64)
    c0 = time.thread_time()
    for q in queries[:50]:
        batch_distances(q, idx.data, idx.offsets, allc, emd)
    res["kernel_cpu_us_per_pair"] = (
        (time.thread_time() - c0) / (min(50, len(queries)) * len(sigs)) * 1e6
    )
    res["general_solver"] = _general_solver(queries, sigs, emd, n_pairs=300 if args.quick else 2000)
    res["load_average_end"] = os.getloadavg()
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "sig_speed.json").write_text(json.dumps(res, indent=2))
    e, s = res["extract_asl_crop"], res.get("extract_sim_320x240", {})
    nan = float("nan")
    print(
        f"load average {res['load_average_start'][0]:.1f} -> {res['load_average_end'][0]:.1f} "
        f"on {os.cpu_count()} cores; times are CPU of this thread unless marked wall"
    )
    print(
        f"signature extraction: ASL crop {e['size_px'][0]}x{e['size_px'][1]} CPU median "
        f"{e['cpu_median_ms']:.2f} ms (wall {e['median_ms']:.2f}); sim 320x240 CPU median "
        f"{s.get('cpu_median_ms', nan):.2f} ms (p95 {s.get('cpu_p95_ms', nan):.2f}; wall median "
        f"{s.get('median_ms', nan):.2f}) = {s.get('ratio_to_distance_transform', nan):.1f} x one "
        f"distance transform of the frame ({s.get('distance_transform_cpu_ms', nan):.3f} ms)"
        f"   [goal < 2 ms at 320x240]"
    )
    g = res["general_solver"]
    for name, goal in (
        ("speedups", "< 1 ms"),
        ("speedups_solve_all", "(before pruning)"),
        ("exhaustive", "< 30 ms"),
        ("exhaustive_solve_all", "< 30 ms"),
    ):
        q = res[f"query_{name}"]
        general_ms = q["mean_candidates"] * g["cv2_us_per_pair"] / 1e3
        same = q.get("answers_differ_from_solve_all")
        print(
            f"query vs {len(sigs)} entries, {name}: CPU median {q['cpu_median_ms']:.3f} ms "
            f"(p95 {q['cpu_p95_ms']:.3f}; wall median {q['median_ms']:.3f}); mean "
            f"{q['cpu_mean_ms']:.3f} ms = {q['cpu_mean_ms'] / general_ms:.4f} x cv2.EMD on its "
            f"candidates; "
            f"{q['mean_candidates']:.0f} candidates, {q['mean_emds']:.0f} solved/query"
            + (f", answers differing from solving all: {same}" if same is not None else "")
            + f"   [goal {goal}]"
        )
    m = res["memory"]
    print(
        f"memory: {m['bytes_per_entry']:.0f} B per signature entry ({m['mean_segments_per_entry']:.1f} segments), "
        f"{m['with_pose_and_id_bytes_per_entry']:.0f} B with its pose"
    )
    print(
        f"EMD per pair (CPU), {g['pairs']} pairs: ours {g['ours_us_per_pair']:.2f} us, cv2.EMD (general "
        f"exact solver, same costs) {g['cv2_us_per_pair']:.1f} us -> cv2/ours x{g['ratio']:.0f}; "
        f"largest |work difference| {g['max_abs_work_diff']:.2e} (cv2 works in float32)"
    )
    print(f"wrote {out / 'sig_speed.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

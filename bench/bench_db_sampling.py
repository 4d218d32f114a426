"""Benchmark of the low-dispersion sampler (SIG paper section 4) on this machine.

Cases (times are wall clock on a shared 2-core machine; numba kernels warmed up first):

1. "paper Omega": 14,230 poses of a simulated recording (``capture.sim_motion.session_motion``
   at 30 fps: ASL letters + Xu postures held with transitions, wrist sweeps, random motion),
   sampled at several epsilon, including epsilon = 0 (every pose ordered).
2. 300,000 poses of 21 angles (the same kind of recording at 200 Hz) -> 10,000 samples.
3. The real LIBRAS CyberGlove poses (3,100, ``dbtools.importers.libras``): |Lambda| at
   epsilon = 5, 10, 20 degrees.
4. (only with --worst-case) 300,000 poses drawn uniformly inside the joint limits: no
   structure, so no pruning helps and about N x k distances are measured -> 10,000 samples.

Reference in the same run (cases 2 and 4): a plain numba farthest-point sampler of the same
data (every row's distance to each new sample, parallel over rows, no pruning), started from
the same pair; printed as ours / plain, with a check that both chose the same samples. At the
full size of case 4 the plain sampler would take many minutes, so it runs the first
``--plain-samples`` samples only, against ours timed to the same number in the same run.

Times are wall clock and CPU (``time.process_time``: all threads of this process); on a loaded
machine the CPU time is the figure that does not depend on what else runs. Case 4 also times
our first ``--plain-samples`` samples on one thread: CPU(1 thread) / CPU(2 threads) is the
parallel efficiency of the work (1.0 = no overhead from the second thread).

Usage: ``.venv/bin/python bench/bench_db_sampling.py [--quick] [--worst-case]``; writes
``bench/results/db_sampling.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

# numba's OpenMP threads spin while they wait for the next iteration's work; on a shared machine
# a spinning thread takes the core from the thread it waits for (measured: 300k uniform poses ->
# 500 samples, 2 threads, load 19: 18.0 s wall / 5.8 s CPU spinning, 9.4 s / 2.8 s passive).
# Set before numba starts its threads; an explicit setting in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numba as nb  # noqa: E402
from _common import write_result  # noqa: E402

from dbtools.datapaths import shared_data_dir  # noqa: E402
from dbtools.handmodel import ANGLE_LOWER, ANGLE_UPPER  # noqa: E402
from dbtools.sampling import low_dispersion_sample, pose_features  # noqa: E402


def recording_poses(n: int, rate_hz: float, seed: int) -> np.ndarray:
    """n poses (n, 27) of a simulated recording sampled at ``rate_hz``."""
    from capture.sim_motion import RATE_HZ, session_motion
    from dbtools.refposes import ASL_LETTERS, XU_POSTURES

    step = max(1, int(round(RATE_HZ / rate_hz)))
    duration = n * step / RATE_HZ * 1.05 + 30.0
    m = session_motion(
        duration_s=duration,
        seed=seed,
        poses=tuple(ASL_LETTERS) + tuple(XU_POSTURES),
        random_s=duration / 4,
    )
    poses = m.poses[::step]
    if len(poses) < n:
        raise RuntimeError(f"motion too short: {len(poses)} < {n}")
    return poses[:n]


@nb.njit(cache=True, parallel=True, fastmath=True)
def plain_fps(X, first, second, k):
    """Textbook farthest-point sampling (eq. (1) with groups of 1): after each new sample, the
    distance of every row to it, parallel over rows; the next sample is the farthest row."""
    n, dim = X.shape
    nearest = np.full(n, np.inf)
    order = np.empty(k, np.int64)
    n_chunks = 64
    chunk_dist = np.empty(n_chunks)
    chunk_row = np.empty(n_chunks, np.int64)
    s = first
    for it in range(k):
        order[it] = s
        for c in nb.prange(n_chunks):
            best, best_row = -1.0, -1
            for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
                d = 0.0
                for q in range(dim):
                    d += abs(X[i, q] - X[s, q])
                nearest[i] = min(nearest[i], d / dim)
                if nearest[i] > best:
                    best, best_row = nearest[i], i
            chunk_dist[c] = best
            chunk_row[c] = best_row
        b = 0
        for c in range(1, n_chunks):
            if chunk_dist[c] > chunk_dist[b]:
                b = c
        s = second if it == 0 else chunk_row[b]
    return order


def run_plain(X: np.ndarray, ours: dict, order: np.ndarray, k_plain: int | None = None) -> None:
    """Time plain_fps on X from ours' first pair (its first ``k_plain`` samples, default all);
    add the ratio to ``ours`` (ours timed to the same number of samples in this run)."""
    k = len(order) if k_plain is None else min(k_plain, len(order))
    if k < len(order):  # ours to the same number of samples, for the ratio
        prefix = run_case(f"  ours, first {k:,} samples", X, 1, eps=0.0, k=k, quiet=True)
        it_s, it_cpu, tot_s = prefix["iterations_s"], prefix["iterations_cpu_s"], prefix["wall_s"]
    else:
        it_s, it_cpu, tot_s = ours["iterations_s"], ours["iterations_cpu_s"], ours["wall_s"]
    t, c = time.perf_counter(), time.process_time()
    o = plain_fps(X, int(order[0]), int(order[1]), k)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    ours.update(
        plain_samples=k,
        plain_fps_s=wall,
        plain_fps_cpu_s=cpu,
        ours_same_samples_iterations_s=it_s,
        ours_same_samples_iterations_cpu_s=it_cpu,
        ratio_iterations_to_plain=it_s / wall,
        ratio_iterations_to_plain_cpu=it_cpu / cpu,
        ratio_total_to_plain=tot_s / wall,
        plain_same_samples=bool(np.array_equal(o, order[:k])),
    )
    print(
        f"  {'plain numba farthest-point':<34} same data, same start, {k:,} samples: {wall:7.3f} s "
        f"(CPU {cpu:.2f} s) -> ours/plain {ours['ratio_iterations_to_plain']:.2f} wall, "
        f"{ours['ratio_iterations_to_plain_cpu']:.2f} CPU (iterations), "
        f"{ours['ratio_total_to_plain']:.2f} (with the exact farthest pair); same samples: "
        f"{ours['plain_same_samples']}"
    )


def run_case(
    name: str,
    X: np.ndarray,
    g: int,
    *,
    eps: float,
    k: int | None,
    unit: str = "deg",
    quiet: bool = False,
) -> dict:
    load = os.getloadavg()[0]
    t, c = time.perf_counter(), time.process_time()
    r = low_dispersion_sample(X, group=g, epsilon=eps, max_samples=k)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    out = {
        "order": r.order,
        "case": name,
        "n_omega": len(X),
        "dim": X.shape[1],
        "epsilon": eps,
        "max_samples": k,
        "n_lambda": int(len(r.order)),
        "dispersion": r.dispersion,
        "unit": unit,
        "stop_reason": r.stop_reason,
        "wall_s": wall,
        "cpu_s": cpu,
        "load_average_1min": load,
        "farthest_pair_s": r.timings_s["farthest_pair"],
        "iterations_s": r.timings_s["iterations"],
        "iterations_cpu_s": r.cpu_s["iterations"],
        "pair_candidates": r.pair_stats.get("candidate_pairs"),
        "distances_measured": r.distances_measured,
        "farthest_pair_distance": float(r.insert_distance[1]) if len(r.order) > 1 else None,
    }
    if not quiet:
        print(
            f"  {name:<34} |Omega| {len(X):>7} -> |Lambda| {len(r.order):>6}  eps {eps:>5} max {str(k):>6}  "
            f"{wall:7.3f} s, CPU {cpu:.2f} s (pair {r.timings_s['farthest_pair']:.3f} s)  "
            f"dispersion {r.dispersion:7.3f} {unit}  [{r.stop_reason}]  load {load:.1f}"
        )
    return out


def libras_poses() -> np.ndarray | None:
    from dbtools.importers.libras import libras_to_model, read_libras_csv
    from dbtools.importers.report import ImportReport

    src = shared_data_dir() / "libras-cyberglove"
    if not src.is_dir():
        return None
    rep = ImportReport("libras", src, src)
    raws = [read_libras_csv(p, rep, False)[0] for p in sorted(src.glob("*.csv"))]
    angles, _ = libras_to_model(np.concatenate(raws))
    return angles


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (CI smoke run)")
    ap.add_argument(
        "--worst-case", action="store_true", help="also sample uniform random poses (minutes)"
    )
    ap.add_argument(
        "--plain-samples",
        type=int,
        default=None,
        help="samples the plain reference draws in case 4 (default: all with --quick, else 500)",
    )
    args = ap.parse_args()
    import numba

    print(
        f"low-dispersion sampling benchmark ({numba.config.NUMBA_NUM_THREADS} numba threads, "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')})"
    )
    warm = np.random.default_rng(0).normal(size=(30000, 21))
    low_dispersion_sample(warm, max_samples=50)  # parallel kernel
    low_dispersion_sample(warm[:100], max_samples=50)  # serial kernel
    plain_fps(warm, 0, 1, 5)
    load_before = os.getloadavg()
    results = []

    print("1. paper-sized Omega: 14,230 poses of a simulated recording at 30 fps")
    poses = recording_poses(14230, 30.0, seed=1)
    X, g = pose_features(poses, "angles")
    for eps in (0.0, 2.0, 5.0, 10.0):
        results.append(run_case(f"omega14230 eps={eps}", X, g, eps=eps, k=None))
    Xp, gp = pose_features(poses, "positions")
    results.append(run_case("omega14230 positions eps=5mm", Xp, gp, eps=5.0, k=None, unit="mm"))

    n_big, k_big = (50_000, 2_000) if args.quick else (300_000, 10_000)
    print(f"2. {n_big:,} poses of 21 angles (simulated recording at 200 Hz) -> {k_big:,} samples")
    big = recording_poses(n_big, 200.0, seed=2)
    Xb, gb = pose_features(big, "angles")
    results.append(run_case(f"recording{n_big} max={k_big}", Xb, gb, eps=0.0, k=k_big))
    run_plain(
        Xb, results[-1], results[-1]["order"], None if args.quick else args.plain_samples or 500
    )

    print("3. LIBRAS CyberGlove, 3,100 real poses")
    lib = libras_poses()
    libras = {}
    if lib is None:
        print("  skipped: libras-cyberglove not found under", shared_data_dir())
    else:
        Xl, gl = pose_features(lib, "angles")
        for eps in (5.0, 10.0, 20.0):
            r = run_case(f"libras eps={eps}", Xl, gl, eps=eps, k=None)
            results.append(r)
            libras[str(eps)] = r["n_lambda"]

    if args.worst_case:
        print(
            f"4. worst case: {n_big:,} poses uniform inside the joint limits -> {k_big:,} samples"
        )
        U = np.rad2deg(np.random.default_rng(3).uniform(ANGLE_LOWER, ANGLE_UPPER, size=(n_big, 21)))
        results.append(run_case(f"uniform{n_big} max={k_big}", U, 1, eps=0.0, k=k_big))
        k_plain = args.plain_samples or (k_big if args.quick else 500)
        run_plain(U, results[-1], results[-1]["order"], k_plain)
        # parallel efficiency: the same first samples on one thread, CPU against CPU
        k_eff = min(k_plain, k_big)
        two = run_case("", U, 1, eps=0.0, k=k_eff, quiet=True)
        numba.set_num_threads(1)
        one = run_case("", U, 1, eps=0.0, k=k_eff, quiet=True)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        eff = one["iterations_cpu_s"] / two["iterations_cpu_s"]
        results[-1].update(
            efficiency_samples=k_eff,
            iterations_cpu_1_thread_s=one["iterations_cpu_s"],
            iterations_cpu_2_threads_s=two["iterations_cpu_s"],
            parallel_efficiency_cpu=eff,
        )
        print(
            f"  parallel efficiency, first {k_eff:,} samples: CPU 1 thread "
            f"{one['iterations_cpu_s']:.2f} s / CPU {numba.config.NUMBA_NUM_THREADS} threads "
            f"{two['iterations_cpu_s']:.2f} s = {eff:.2f}"
        )

    load_after = os.getloadavg()
    print(
        f"load average (1, 5, 15 min) before {load_before}, after {load_after} on {os.cpu_count()} cores"
    )
    path = write_result(
        "db_sampling",
        {
            "quick": args.quick,
            "cases": [{k: v for k, v in r.items() if k != "order"} for r in results],
            "libras_lambda_sizes": libras,
            "threads": numba.config.NUMBA_NUM_THREADS,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
            "load_average_before": load_before,
            "load_average_after": load_after,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

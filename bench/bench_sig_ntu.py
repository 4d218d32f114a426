"""SIG on whole 640x480 Kinect frames (NTU hand digits): per-query time, extraction + match,
against a 500-entry database.

    .venv/bin/python bench/bench_sig_ntu.py [--quick]

Database: the signatures of the 500 frames of subjects P1-P5 (``../shared/data/ntu-hand-digits``,
read in place). Queries: the same frames mirrored left-right (a different silhouette for the
matcher, the same work as a new subject's frame), every frame with --quick 100 of them. A
query is one call of extraction (localisation, boundary, persistence, signature) plus the
index search (k = 5, speed-ups on with the thresholds of ``sig``, ``methods.SIG_INDEX``), timed on one core: thread CPU time (what
the method costs; the machine may be shared) and wall time. Reference in the same run: the
thread CPU time of sorting 200,000 float64 (numpy), printed as the ratio query / reference.
Writes bench/results/sig_ntu.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import write_result  # noqa: E402
from dbtools.datapaths import shared_data_dir  # noqa: E402
from dbtools.importers.ntu import KINECT_V1_NOMINAL  # noqa: E402
from recognizers.base import FrameError  # noqa: E402
from recognizers.sig.emd import EmdParams  # noqa: E402
from recognizers.sig.index import SignatureIndex  # noqa: E402
from recognizers.sig.methods import SIG_INDEX  # noqa: E402
from recognizers.sig.signature import SigParams, extract_signature  # noqa: E402

F = KINECT_V1_NOMINAL.fx


def _reference_ms(n: int = 30) -> float:
    x = np.random.default_rng(1).random(200_000)
    ts = []
    for _ in range(n):
        t = time.thread_time()
        np.sort(x)
        ts.append(time.thread_time() - t)
    return float(np.median(ts) * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 queries")
    a = ap.parse_args()
    root = shared_data_dir() / "ntu-hand-digits" / "Depth"
    paths = sorted(root.glob("P*/G*/*.png"))
    if not paths:
        print(f"skipped: no frames under {root} (set HANDDB_DATA)")
        return 0
    frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths]
    sp, emd = SigParams(), EmdParams()
    sigs = []
    for d in frames:
        try:
            sigs.append(extract_signature(d, sp, F).signature)
        except FrameError:
            pass
    index = SignatureIndex(sigs, SIG_INDEX)
    queries = [np.ascontiguousarray(d[:, ::-1]) for d in frames]
    if a.quick:
        queries = queries[:: max(len(queries) // 100, 1)][:100]
    ref0 = _reference_ms()
    cpu, wall, ext_cpu, errors = [], [], [], 0
    for q in queries:
        w0, c0 = time.perf_counter(), time.thread_time()
        try:
            s = extract_signature(q, sp, F).signature
        except FrameError:
            errors += 1
            continue
        c1 = time.thread_time()
        index.query(s, 5, emd)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        ext_cpu.append(c1 - c0)
    ref = (ref0 + _reference_ms()) / 2
    med = float(np.median(cpu) * 1e3)
    res = {
        "database_entries": len(index),
        "queries": len(queries),
        "frame_errors": errors,
        "query_cpu_ms_median": med,
        "query_cpu_ms_p95": float(np.percentile(cpu, 95) * 1e3),
        "extract_cpu_ms_median": float(np.median(ext_cpu) * 1e3),
        "query_wall_ms_median": float(np.median(wall) * 1e3),
        "reference_sort200k_cpu_ms": ref,
        "ratio_query_to_reference": med / ref,
        "target_ms": 5.0,
        "frame": "640x480",
    }
    print(
        f"SIG whole 640x480 frames vs {len(index)} entries: median query {med:.2f} ms CPU "
        f"(extraction {res['extract_cpu_ms_median']:.2f} ms, p95 {res['query_cpu_ms_p95']:.2f}, "
        f"wall {res['query_wall_ms_median']:.2f} ms) over {len(cpu)} queries; reference "
        f"(sort 200k) {ref:.2f} ms, ratio {med / ref:.2f}; target 5 ms"
    )
    print(f"wrote {write_result('sig_ntu', res)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

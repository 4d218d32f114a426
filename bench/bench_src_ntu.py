"""Xu et al. on the NTU hand digits, leave one subject out (P1-P5), depth only.

NTU has depth for every frame but colour (of P1 only) is not registered to it, so
the Xu method that applies is ``src-fourier`` (SRC on the contour Fourier
descriptor) with the whole pipeline on the 640 x 480 frames (detection, region
growing, wrist cut; the default detector is ``dbtools.handloc``'s palm centre with
the paper's chamfer matching behind it).  Run next to it:
``src-fourier:detector=chamfer`` (the paper's detector alone) and
``src-fourier:segment=nearest`` (the nearest silhouette, no detection).  The database is imported into a temporary folder with
``dbtools.importers.ntu`` unless ``--db`` names one (``handdb import ntu``).

    .venv/bin/python bench/bench_src_ntu.py [--quick] [--db DB] [--methods SPEC,...]

``--quick`` keeps 4 of the 10 variations per gesture and subject.  Writes
bench/results/src_ntu.json (per fold, mean and std, segmentation counts, timings
with a ratio to a reference measured in the same run).  The same numbers come from
``handdb bench --train DB --cv group --method src-fourier --task classify --out R``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import matmul_reference_ms, write_result  # noqa: E402

METHODS = ("src-fourier", "src-fourier:detector=chamfer", "src-fourier:segment=nearest")


def main(argv=None) -> int:
    from dbtools.database import Database
    from dbtools.datapaths import shared_data_dir
    from recognizers.crossval import run_group_cv

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 variations per gesture and subject")
    ap.add_argument("--db", help="an NTU database folder (default: import into a temp folder)")
    ap.add_argument("--methods", default=",".join(METHODS))
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        db_path = a.db
        if not db_path:
            from dbtools.importers.ntu import import_ntu

            src = shared_data_dir() / "ntu-hand-digits"
            if not (src / "Depth").is_dir():
                print(f"NTU data not found at {src} (set HANDDB_DATA)")
                return 1
            db_path = str(Path(tmp) / "ntu")
            import_ntu(src, db_path, max_per_label=4 if a.quick else None, color=False)
        db = Database.open(db_path)
        ref = matmul_reference_ms()
        cv = Path(tmp) / "cv"
        res = run_group_cv(db, a.methods.split(","), "classify", cv, column="sequence")
        seg = {}  # segmentation counts of each method, summed over the folds' fits and queries
        for f in sorted(cv.glob("fold_*/results.json")):
            fr = json.loads(f.read_text())
            for m in a.methods.split(","):
                for k, v in fr.get(m, {}).get("info", {}).get("segmentation", {}).items():
                    seg.setdefault(m, {}).setdefault(k, 0)
                    seg[m][k] += v
    out = {"data": "ntu-hand-digits P1-P5, depth only, leave one subject out", "n": len(db)}
    out["reference_ms"] = ref
    for m in a.methods.split(","):
        r = res.get(m, {})
        out[m] = {k: r[k] for k in r if k not in ("confusion",)}
        out[m]["segmentation"] = seg.get(m, {})
        q = r.get("timings", {}).get("query", {})
        if q.get("median_ms"):
            out[m]["query_median_ratio_to_reference"] = q["median_ms"] / ref
    path = write_result("src_ntu", out)
    for m in a.methods.split(","):
        print(f"{m}: {_summary(res.get(m, {}))}")
    print(f"wrote {path}")
    return 0


def _summary(r: dict) -> str:
    if r.get("mean") is None:
        return "no result"
    folds = ", ".join(
        f"{g} {f['accuracy']:.1%}" for g, f in r["folds"].items() if f["accuracy"] is not None
    )
    return (
        f"mean {r['mean']:.1%} +- {r['std']:.1%} over subjects, pooled "
        f"{r.get('pooled_accuracy', float('nan')):.1%} ({folds})"
    )


if __name__ == "__main__":
    raise SystemExit(main())

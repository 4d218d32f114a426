"""SIG on the real ASL crops, contiguous split: the defaults beside the paper's weight and index.

Contiguous 2/3 | 1/3 split per letter (``bench/_asl.py``, the split of ``bench_src_asl.py``).
Methods: ``sig``, ``sig-exact``, ``sig-depth`` with their defaults, then ``sig`` and
``sig-exact`` with the paper's segment weight (``SigParams(weight="paper")``) and the index's
own thresholds (``IndexParams()``), which were the defaults before the NTU work. That way the
before and after figures come from one run. Accuracy is pooled (correct / queries). Times come
with a ratio to the in-run matmul reference.

    .venv/bin/python bench/bench_sig_asl.py [--quick]

Writes bench/results/sig_asl.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _asl import load_asl  # noqa: E402
from _common import matmul_reference_ms, write_result  # noqa: E402

from recognizers.base import make_method  # noqa: E402
from recognizers.sig.index import IndexParams  # noqa: E402
from recognizers.sig.methods import SigRecognizer  # noqa: E402
from recognizers.sig.signature import SigParams  # noqa: E402


def _methods():
    yield "sig", make_method("sig")
    yield "sig-exact", make_method("sig-exact")
    yield "sig-depth", make_method("sig-depth")
    paper = SigParams(weight="paper")
    yield "sig (paper weight, index defaults)", SigRecognizer("sig", sig=paper, index=IndexParams())
    yield (
        "sig-exact (paper weight)",
        SigRecognizer("sig-exact", speedups=False, sig=paper, index=IndexParams()),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="every 3rd frame only")
    a = ap.parse_args(argv)
    train, test = load_asl(None, every=3 if a.quick else 1)  # exits with a line if absent
    for smp in train:  # the crops carry no pose; SIG keeps one per entry (classification here)
        smp.pose = np.zeros(1)
    print(f"ASL crops: {len(train)} train / {len(test)} test frames")
    ref_ms = matmul_reference_ms()
    out = {"n_train": len(train), "n_test": len(test), "reference_ms": ref_ms, "methods": {}}
    for name, rec in _methods():
        rec.fit(train)
        t0 = time.perf_counter()
        preds = rec.predict(test)
        t_pred = (time.perf_counter() - t0) / max(1, len(test))
        acc = sum(p.label == s.label for p, s in zip(preds, test, strict=True)) / len(test)
        errors = sum(bool(p.error) for p in preds)
        out["methods"][name] = {
            "accuracy": acc,
            "frame_errors": errors,
            "predict_ms_per_frame": 1e3 * t_pred,
            "predict_ms_ratio_to_reference": 1e3 * t_pred / ref_ms,
            "params": rec.params(),
        }
        print(
            f"{name:36s} accuracy {acc:6.1%}  frame errors {errors}  predict "
            f"{1e3 * t_pred:5.2f} ms/frame ({1e3 * t_pred / ref_ms:.1f} x reference)"
        )
    print(f"wrote {write_result('sig_asl_quick' if a.quick else 'sig_asl', out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

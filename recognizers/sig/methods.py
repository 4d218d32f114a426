"""The SIG recognizers: ``sig`` (faithful, speed-ups on), ``sig-exact`` (speed-ups off) and
``sig-depth`` (adds a per-segment depth term relative to the palm to the extra cost C).

Classification answers the label of the nearest database entry; regression the
pose of the nearest entry (SIG1); the 5 nearest ids are returned best first so
the harness can score SIG5 (the best of the 5 where ground truth is known).
α_abd is 1 for classification and 0 for regression (set by ``set_task``).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import replace

import numpy as np

from recognizers.base import FrameError, Prediction, Recognizer, register_method, release_frames

from .emd import EmdParams
from .index import IndexParams, SignatureIndex
from .signature import SigParams, extract_signature

__all__ = ["SigRecognizer", "SIG_INDEX"]

#: the speed-ups as the SIG methods use them: "generous" thresholds, as the paper asks of them
#: (section 6: "as long as the thresholds are generous ... their values are not critical"):
#: entries whose count of persistent segments differs by one are compared too (a knuckle whose
#: persistence sits at ``cluster_pers`` flips the count between two frames of one pose), and
#: the centroid threshold is the matching tolerance Δ itself (two signatures whose mass centres
#: are more than Δ apart cannot match most of their mass within Δ)
SIG_INDEX = IndexParams(cluster_tol=1, centroid_max=EmdParams().delta)


def _depth_of(sample) -> np.ndarray:
    d = sample.depth_m
    if d is None:
        raise FrameError(f"sample {sample.id} has no depth frame")
    return d


def _focal_of(sample) -> float | None:
    intr = getattr(sample, "intrinsics", None)
    return float(intr.fx) if intr is not None else None


class SigRecognizer(Recognizer):
    """Nearest database entries by the SIG signature dissimilarity."""

    tasks = ("classify", "regress")

    def __init__(
        self,
        name: str = "sig",
        *,
        speedups: bool = True,
        depth: bool = False,
        k: int = 5,
        sig: SigParams | None = None,
        emd: EmdParams | None = None,
        index: IndexParams | None = None,
    ) -> None:
        self.name = name
        self.k = int(k)
        self.sig_params = sig or SigParams(depth_features=depth)
        # the depth term in palm radii (SigParams.z_units) is in the units of the abduction
        # term |π_i - π_j|, so it takes the same weight and no further scale
        radii = self.sig_params.z_units == "radii"
        self.emd = emd or EmdParams(
            alpha_z=1.0 if depth else 0.0, z_scale=1.0 if radii else EmdParams().z_scale
        )
        self.index_params = replace(index or SIG_INDEX, speedups=speedups)
        self.task = "classify"
        self.index: SignatureIndex | None = None
        self._fit_errors: Counter = Counter()
        self._emds: list[int] = []
        self._extract_s: list[float] = []

    def set_task(self, task: str) -> None:
        super().set_task(task)
        self.emd = replace(self.emd, alpha_abd=1.0 if task == "classify" else 0.0)

    def signature(self, sample) -> np.ndarray:
        t0 = time.perf_counter()
        sig = extract_signature(_depth_of(sample), self.sig_params, _focal_of(sample)).signature
        self._extract_s.append(time.perf_counter() - t0)
        return sig

    def fit(self, db) -> "SigRecognizer":
        sigs, ids, labels, poses = [], [], [], []
        self._fit_errors = Counter()
        samples = list(db)
        for s, (sig, err) in zip(
            samples, self.map_frames(_signature_or_error, samples), strict=True
        ):
            if err is not None:
                self._fit_errors[err.split(":")[0]] += 1
                continue
            sigs.append(sig)
            ids.append(s.id)
            labels.append(s.label)
            poses.append(s.pose)
        if not sigs:
            raise FrameError(f"no database entry gave a signature ({dict(self._fit_errors)})")
        self.index = SignatureIndex(sigs, self.index_params)
        self.ids = np.array(ids, dtype=object)
        self.labels = np.array(labels, dtype=object)
        self.poses = np.array(poses, np.float64)
        self._extract_s = []
        return self

    def predict_one(self, sample) -> Prediction:
        if self.index is None:
            raise RuntimeError(f"{self.name}: fit() before predict")
        q = self.signature(sample)
        idx, dist, n_emd = self.index.query(q, self.k, self.emd)
        self._emds.append(n_emd)
        b = int(idx[0])
        return Prediction(
            label=self.labels[b],
            pose=self.poses[b].copy(),
            neighbours=[str(self.ids[i]) for i in idx],
            distances=[float(x) for x in dist],
        )

    def params(self) -> dict:
        return {
            "k": self.k,
            "task": self.task,
            "signature": self.sig_params.to_dict(),
            "emd": self.emd.to_dict(),
            "index": self.index_params.to_dict(),
        }

    def info(self) -> dict:
        out: dict = {"fit_errors": dict(self._fit_errors)}
        if self.index is not None:
            n = len(self.index)
            out.update(
                entries=n,
                index_bytes=self.index.nbytes(),
                bytes_per_entry=self.index.nbytes() / max(n, 1),
                mean_segments=float(self.index.data.shape[0] / max(n, 1)),
            )
        if self._emds:
            out["mean_emds_per_query"] = float(np.mean(self._emds))
        if self._extract_s:
            out["extract_ms_median"] = float(np.median(self._extract_s) * 1e3)
        return out


def _signature_or_error(rec: SigRecognizer, sample) -> tuple[np.ndarray | None, str | None]:
    """(signature, None) or (None, reason) for one database sample; runs in executor workers."""
    try:
        sig = extract_signature(_depth_of(sample), rec.sig_params, _focal_of(sample)).signature
    except FrameError as e:
        return None, str(e)
    finally:
        release_frames(sample)
    return sig, None


register_method("sig", lambda **kw: SigRecognizer("sig", speedups=True, **kw))
register_method("sig-exact", lambda **kw: SigRecognizer("sig-exact", speedups=False, **kw))
register_method(
    "sig-depth", lambda **kw: SigRecognizer("sig-depth", speedups=True, depth=True, **kw)
)

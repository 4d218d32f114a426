"""Baseline recognizers. ``nn-pose``: the nearest database pose found with the query's ground
truth (mean absolute joint-angle difference, SIG eq. 1) — the paper's NN bound on how well any
nearest-neighbour method could do with this database."""

from __future__ import annotations

import numpy as np

from dbtools.handmodel import N_WRIST
from recognizers.base import FrameError, Prediction, Recognizer, register_method

__all__ = ["NearestPoseOracle"]


class NearestPoseOracle(Recognizer):
    """Uses the query's true pose: not a recognizer, a bound."""

    name = "nn-pose"
    tasks = ("classify", "regress")

    def __init__(self, k: int = 5) -> None:
        self.k = int(k)
        self.task = "regress"

    def fit(self, db) -> "NearestPoseOracle":
        poses = np.asarray(db.poses, np.float64)
        ok = np.all(np.isfinite(poses[:, N_WRIST:]), 1)
        if not ok.any():
            raise FrameError("nn-pose needs database poses; this database has none")
        self.poses = poses[ok]
        self.ids = np.asarray(db.ids, dtype=object)[ok]
        labels = db.labels
        self.labels = (np.asarray(labels, dtype=object)[ok] if labels is not None
                       else np.full(ok.sum(), None, dtype=object))
        self._angles = self.poses[:, N_WRIST:]
        return self

    def predict_one(self, sample) -> Prediction:
        q = np.asarray(sample.pose, np.float64)
        if q.shape != (27,) or not np.all(np.isfinite(q[N_WRIST:])):
            raise FrameError(f"sample {sample.id} has no ground-truth pose")
        d = np.abs(self._angles - q[N_WRIST:]).mean(1)
        kk = min(self.k, d.size)
        idx = np.argpartition(d, kk - 1)[:kk]
        idx = idx[np.argsort(d[idx], kind="stable")]
        b = int(idx[0])
        return Prediction(label=self.labels[b], pose=self.poses[b].copy(),
                          neighbours=[str(self.ids[i]) for i in idx],
                          distances=[float(np.degrees(d[i])) for i in idx])

    def params(self) -> dict:
        return {"k": self.k, "distance": "mean |joint angle difference| over the 21 angles (deg)"}


register_method("nn-pose", lambda **kw: NearestPoseOracle(**kw))

"""``thumb-nn``: the plain baseline with no built-in invariance.

Nearest neighbour (Euclidean) on a downsampled depth thumbnail: the depth
relative to the nearest valid pixel, clipped to 0..``depth_range_m``, missing
depth set to the far end, resized to ``size`` x ``size``.  Small frames (crops)
are used whole; large frames (full camera images) are cut to a fixed window of
``window`` pixels around the nearest silhouette, which gives translation
invariance and nothing else: no rotation or scale normalisation.  It answers
classification (label of the nearest entry) and regression (its pose).
"""

from __future__ import annotations

import cv2
import numpy as np

from dbtools.silhouette import SegmentationError, inscribed_circle, nearest_silhouette
from recognizers.base import FrameError, Prediction, Recognizer, register_method, release_frames


def thumbnail(
    depth_m: np.ndarray, size: int = 16, depth_range_m: float = 0.3, window: int = 192
) -> np.ndarray:
    """The (size*size,) float32 feature of one depth frame (metres, 0 = missing)."""
    d = np.asarray(depth_m, np.float32)
    valid = d > 0
    if not valid.any():
        raise FrameError("no valid depth in the frame")
    if max(d.shape) > 1.5 * window:
        try:
            cx, cy, _ = inscribed_circle(nearest_silhouette(d))
        except SegmentationError as e:
            raise FrameError(f"no silhouette to centre the window on: {e}") from None
        half = window // 2
        pad = cv2.copyMakeBorder(d, half, half, half, half, cv2.BORDER_CONSTANT, value=0)
        x0, y0 = int(round(cx)), int(round(cy))
        d = pad[y0 : y0 + window, x0 : x0 + window]
        valid = d > 0
        if not valid.any():
            raise FrameError("no valid depth around the hand")
    rel = (
        np.where(valid, np.clip(d - d[valid].min(), 0, depth_range_m), depth_range_m)
        / depth_range_m
    )
    return cv2.resize(rel, (size, size), interpolation=cv2.INTER_AREA).ravel()


class ThumbnailNN(Recognizer):
    name = "thumb-nn"
    tasks = ("classify", "regress")

    def __init__(self, size: int = 16, depth_range_m: float = 0.3, window: int = 192) -> None:
        self.size, self.depth_range_m, self.window = size, depth_range_m, window

    def _feature(self, sample) -> np.ndarray:
        if sample.depth_m is None:
            raise FrameError(f"sample {sample.id} has no depth")
        return thumbnail(sample.depth_m, self.size, self.depth_range_m, self.window)

    def fit(self, db) -> "ThumbnailNN":
        feats, keep = [], []
        # one thumbnail per frame, on the executor's workers when there are some
        for i, f in enumerate(self.map_frames(_feature_or_none, list(db))):
            if f is not None:
                feats.append(f)
                keep.append(i)
        if not feats:
            raise ValueError("thumb-nn: no usable training frame in the database")
        self._x = np.stack(feats)
        self._sq = (self._x**2).sum(1)
        self._ids = [db.ids[i] for i in keep]
        labels = db.labels
        self._labels = None if labels is None else [labels[i] for i in keep]
        poses = db.poses
        self._poses = None if poses is None else poses[keep]
        return self

    def predict_one(self, sample) -> Prediction:
        f = self._feature(sample)
        d2 = self._sq - 2 * self._x @ f + f @ f
        order = np.argsort(d2)[:5]
        best = int(order[0])
        return Prediction(
            label=None if self._labels is None else self._labels[best],
            pose=None if self._poses is None else self._poses[best],
            neighbours=[self._ids[i] for i in order],
            distances=[float(np.sqrt(max(d2[i], 0))) for i in order],
        )

    def params(self) -> dict:
        return {"size": self.size, "depth_range_m": self.depth_range_m, "window": self.window}


def _feature_or_none(rec: ThumbnailNN, sample) -> np.ndarray | None:
    """The thumbnail of one training frame, or None for a frame without one (runs in workers)."""
    try:
        return rec._feature(sample)
    except FrameError:
        return None
    finally:
        release_frames(sample)


register_method("thumb-nn", ThumbnailNN)

"""Annotate a sequence of frames and write previews; the session layer is a thin caller of this.

``Annotator`` keeps the per-sequence state (the previous fit, the hand tracker)
and chooses the segmentation:

- ``"nearest"``: the shared nearest silhouette (``dbtools.silhouette``), fast;
  the forearm is in it and the fit cuts it in the hand frame;
- ``"handseg"``: ``dbtools.handseg.HandExtractor`` (chamfer detection, Kalman
  tracking, region growing, wrist cut): whole frames with the body in view;
- ``"auto"`` (default): the nearest silhouette; when the fit on it is
  flagged, handseg is tried too and the better fit is kept (so the cost of
  handseg is paid only on frames where the nearest object is not just the
  hand and forearm).

``annotate_frames`` runs it over frames (objects with ``depth``, and
optionally ``color``, ``seq``, ``host_ns``) with per-frame joint angles and
returns the rows of ``annotations.parquet``; ``write_previews`` draws the
overlays for evenly spread frames and a strip of the worst fits.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np

from dbtools.annotate.fit import (
    FLAG_ALIGNED_EXCLUDED,
    FLAG_FEW_POINTS,
    FLAG_IMPLAUSIBLE,
    FLAG_NO_ANGLES,
    FitParams,
    FitResult,
    HandFitter,
)
from dbtools.annotate.outliers import flag_outlier_rows
from dbtools.annotate.overlay import contact_strip, crop_box, depth_to_bgr, overlay
from dbtools.annotate.render import render_mask
from dbtools.annotate.table import COLOR_UV_COLUMNS, DEPTH_UV_COLUMNS, decode_mask, result_row
from dbtools.annotate.temporal import smooth_rows
from dbtools.camera import Intrinsics
from dbtools.handmodel import DEFAULT_MODEL, N_ANGLES, HandModel
from dbtools.silhouette import SegmentationError

SEGMENTERS = ("auto", "nearest", "handseg")


class Annotator:
    """Fit every frame of one camera stream in order (the previous fit initialises the next).

    Parameters
    ----------
    intrinsics : depth camera.
    model, params, depth_scale_mm : see ``HandFitter``.
    segmenter : one of ``SEGMENTERS``.
    max_track_gap : frames the last plausible fit keeps initialising the next ones after
        frames without one (flagged implausible, no hand); then the track is dropped.
    recheck_every : every this many frames the initial search runs even on a good track and
        competes with it (0: never).
    max_fallback_jump_mm : in ``auto``, a handseg fit farther than this from the tracked
        wrist is not taken (handseg runs only on some frames there and may re-detect
        another object).
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        model: HandModel = DEFAULT_MODEL,
        params: FitParams | None = None,
        depth_scale_mm: float | None = None,
        segmenter: str = "auto",
        max_track_gap: int = 5,
        recheck_every: int = 30,
        max_fallback_jump_mm: float = 150.0,
    ) -> None:
        if segmenter not in SEGMENTERS:
            raise ValueError(f"segmenter must be one of {', '.join(SEGMENTERS)}, got {segmenter!r}")
        self.fitter = HandFitter(intrinsics, model, params or FitParams(), depth_scale_mm)
        self.segmenter = segmenter
        self.max_track_gap = int(max_track_gap)
        self.max_fallback_jump_mm = float(max_fallback_jump_mm)
        self.recheck_every = int(recheck_every)
        self._n = 0
        self._extractor = None
        self.prev: np.ndarray | None = None
        self._gap = 0

    @property
    def intrinsics(self) -> Intrinsics:
        return self.fitter.intrinsics

    def reset(self) -> None:
        """Forget the previous fit and the hand track."""
        self.prev = None
        self._gap = 0
        if self._extractor is not None:
            self._extractor.reset()

    def _handseg_mask(self, depth: np.ndarray, t_s: float | None) -> np.ndarray | None:
        if self._extractor is None:
            from dbtools.handseg import HandExtractor

            self._extractor = HandExtractor(
                self.intrinsics, depth_scale_mm=self.fitter.depth_scale_mm
            )
        try:
            return self._extractor.extract(depth, t_s=t_s).mask
        except SegmentationError:
            return None

    def annotate(
        self, depth: np.ndarray, angles: np.ndarray, t_s: float | None = None
    ) -> FitResult:
        """Fit one frame; updates the tracking state.

        ``auto`` fits on the nearest silhouette first (cheap; right whenever the
        hand and its forearm are the nearest object) and runs handseg only when
        that fit is flagged; the better fit is kept, unless handseg's is far
        from the track (``max_fallback_jump_mm``).
        """
        res = None
        self._n += 1
        recheck = self.recheck_every > 0 and self._n % self.recheck_every == 0
        if self.segmenter in ("auto", "nearest"):
            res = self.fitter.fit(depth, angles, self.prev, search=recheck)
            res.init = f"nearest:{res.init}"
        if self.segmenter == "handseg" or (self.segmenter == "auto" and not res.ok):
            m = self._handseg_mask(depth, t_s)
            if m is not None:
                alt = self.fitter.fit(depth, angles, self.prev, mask=m, search=recheck)
                alt.init = f"handseg:{alt.init}"
                if (
                    self.segmenter == "auto"
                    and self.prev is not None
                    and not np.linalg.norm(alt.pose[3:6] - self.prev[3:6])
                    <= self.max_fallback_jump_mm
                ):
                    pass  # handseg, called only now and then, latched onto another object than the track
                elif res is None or _better(alt, res):
                    res = alt
        if res is None:  # handseg only, and it found nothing
            res = self.fitter.fit(depth, angles, None, mask=np.zeros(np.shape(depth), np.uint8))
        self.track(res)
        return res

    def track(self, res: FitResult) -> None:
        """Update the track with a frame's fit: a plausible pose (not implausible, enough points)
        initialises the next frame; after
        more than ``max_track_gap`` frames without one, the next frame searches from scratch."""
        if np.all(np.isfinite(res.pose)) and not res.flags & (FLAG_IMPLAUSIBLE | FLAG_FEW_POINTS):
            self.prev, self._gap = res.pose, 0
            return
        self._gap += 1
        if self._gap > self.max_track_gap:
            self.prev = None


def _better(a: FitResult, b: FitResult) -> bool:
    """Whether fit ``a`` is better than ``b``: unflagged first, then plausible, then by score."""
    return (a.ok, not a.flags & FLAG_IMPLAUSIBLE, a.score) > (
        b.ok,
        not b.flags & FLAG_IMPLAUSIBLE,
        b.score,
    )


def annotate_frames(
    frames: Iterable,
    angles_for: Callable[[object, int], tuple[np.ndarray | None, int]],
    annotator: Annotator,
    color_intrinsics: Intrinsics | None = None,
    color_extrinsic: np.ndarray | None = None,
    progress: Callable[[int, FitResult], None] | None = None,
    flag_outliers: bool = True,
    smooth: bool = False,
) -> list[dict]:
    """Fit every frame; return the rows of ``annotations.parquet``.

    Parameters
    ----------
    frames : iterable of frame objects with ``depth`` (H, W) and optionally ``seq``, ``host_ns``.
    angles_for : ``(frame, frame_index) -> (angles (21,) or None, excluded)``: the frame's
        glove angles and whether its aligned row is unusable (glove gap, ...).
    annotator : the Annotator (its state carries over between frames).
    flag_outliers : after all frames, flag the wrong fits by the session's standard
        (``dbtools.annotate.outliers``).
    smooth : then smooth the usable fits over time (``dbtools.annotate.temporal``; only
        with capture times).
    """
    rows = []
    for i, fr in enumerate(frames):
        ang, excluded = angles_for(fr, i)
        t_ns = int(getattr(fr, "host_ns", i))
        if ang is None or np.shape(ang) != (N_ANGLES,) or not np.all(np.isfinite(ang)):
            res = FitResult.failed(FLAG_NO_ANGLES, "no joint angles for this frame")
            annotator.track(res)
        else:
            res = annotator.annotate(fr.depth, ang, t_s=t_ns * 1e-9)
        if excluded:
            res.flags |= FLAG_ALIGNED_EXCLUDED
        mm = render_mask(res.pose, annotator.intrinsics) if np.all(np.isfinite(res.pose)) else None
        rows.append(
            result_row(
                res,
                i,
                int(getattr(fr, "seq", i)),
                t_ns,
                annotator.intrinsics,
                color_intrinsics,
                color_extrinsic,
                mm,
            )
        )
        if progress is not None:
            progress(i, res)
    if flag_outliers:
        flag_outlier_rows(rows)
    if smooth:
        smooth_rows(
            rows, annotator.fitter.model, annotator.intrinsics, color_intrinsics, color_extrinsic
        )
    return rows


def preview_selection(table, n: int, n_worst: int = 8) -> tuple[list[int], list[int]]:
    """Row positions of ``n`` evenly spread frames and of the ``n_worst`` worst fits.

    Worst = failed fits first (by flags), then the highest residuals.
    """
    m = len(table)
    even = (
        sorted(set(np.linspace(0, m - 1, min(n, m)).round().astype(int).tolist()))
        if n > 0 and m
        else []
    )
    res = np.nan_to_num(table["residual_mm"].to_numpy(dtype=float), nan=1e9)
    badness = (~table["ok"].to_numpy()).astype(float) * 1e6 + res
    worst = [int(i) for i in np.argsort(-badness, kind="stable")[: min(n_worst, m)]]
    return even, worst


def _tiles(frame, row, intr: Intrinsics, depth_scale_mm: float | None) -> np.ndarray:
    d = np.asarray(frame.depth, dtype=np.float32) * (
        1.0 if depth_scale_mm is None else depth_scale_mm
    )
    mask = decode_mask(row["mask_png"])
    duv = np.array([row[c] for c in DEPTH_UV_COLUMNS], float).reshape(-1, 2)
    cuv = np.array([row[c] for c in COLOR_UV_COLUMNS], float).reshape(-1, 2)
    dimg = overlay(depth_to_bgr(d), duv, mask)
    box = crop_box(duv, mask, d.shape)
    parts = [dimg[box[1] : box[3], box[0] : box[2]]]
    color = getattr(frame, "color", None)
    if color is not None:
        cm = mask if mask is not None and mask.shape == color.shape[:2] else None
        cimg = overlay(color, cuv, cm)
        cb = crop_box(cuv, cm, color.shape[:2])
        ctile = cimg[cb[1] : cb[3], cb[0] : cb[2]]
        ctile = cv2.resize(
            ctile,
            (max(1, int(ctile.shape[1] * parts[0].shape[0] / ctile.shape[0])), parts[0].shape[0]),
        )
        parts.append(ctile)
    return np.hstack(parts)


def write_previews(
    frames: Iterable,
    table,
    out_dir: str | Path,
    n: int,
    intr: Intrinsics,
    depth_scale_mm: float | None = None,
    n_worst: int = 8,
) -> list[Path]:
    """Overlay PNGs (skeleton + model silhouette over depth and color) for ``n`` evenly spread frames,
    plus ``worst.png``: a strip of the worst fits.  Returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    even, worst = preview_selection(table, n, n_worst)
    want = set(even) | set(worst)
    tiles: dict[int, np.ndarray] = {}
    for i, fr in enumerate(frames):
        if i in want:
            tiles[i] = _tiles(fr, table.iloc[i], intr, depth_scale_mm)
        if len(tiles) == len(want):
            break
    written = []
    for i in even:
        if i in tiles:
            p = out / f"frame_{int(table.iloc[i]['frame_index']):06d}.png"
            cv2.imwrite(str(p), tiles[i])
            written.append(p)
    if worst:
        caps = [
            f"#{int(table.iloc[i]['frame_index'])} {table.iloc[i]['status'][:18]} "
            f"{table.iloc[i]['residual_mm']:.1f}mm"
            for i in worst
            if i in tiles
        ]
        strip = contact_strip([tiles[i] for i in worst if i in tiles], caps, 220)
        p = out / "worst.png"
        cv2.imwrite(str(p), strip)
        written.append(p)
    return written

"""Whole-frame hand extraction (Xu et al. section III): filter, detect, track, segment, map.

``HandExtractor.extract(depth, color=None)`` runs, per frame:

1. the 4 x 4 median filter of the depth (at the working resolution; the
   paper's Kinect depth is 320 x 240, so 640 x 480 input is sampled down by 2),
   over the valid readings of each window (``median_filter_valid``: a missing
   reading does not pull the median towards 0, which would make phantom near
   points at the rims of holes), computed only at the pixels that are read
   (``LazyMedian``);
2. while a track exists, the Kalman prediction of the 3-D hand centre (eq. 3)
   gives the seed; otherwise (first frame, or the track is lost) detection gives
   candidates, tried best first (``detector``: chamfer matching, eqs. 1-2, or the
   palm centre of ``dbtools.handloc.locate_hand``, or both);
3. region growing from the seed (eq. 4) and the wrist cut (edge and area priors);
4. the centroid of the hand corrects the tracker;
5. the mask is brought back to the input resolution and onto the color image.

A frame without a usable hand raises ``HandSegError`` (a ``SegmentationError``,
a ``ValueError``) with a one-line reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from dbtools.camera import Intrinsics
from dbtools.handseg.chamfer import Candidate, depth_edges, detect_candidates
from dbtools.handseg.colormap import ColorCalibration, map_mask_to_color
from dbtools.handseg.median import LazyMedian
from dbtools.handseg.regiongrow import region_grow, wrist_cut
from dbtools.handseg.templates import TemplateBank
from dbtools.handseg.tracking import KalmanTracker3D
from dbtools.silhouette import SegmentationError, border_contact

__all__ = ["HandExtractor", "HandMask", "HandSegError", "DETECTORS"]

#: detection when there is no track (class docstring)
DETECTORS = ("chamfer", "handloc", "handloc+chamfer")


class HandSegError(SegmentationError):
    """No usable hand in this frame (no hand, hand on the border, bad color/depth pair)."""


@dataclass
class HandMask:
    """The extracted hand of one frame.

    Attributes
    ----------
    mask : (H, W) uint8 0/1 on the depth image.
    color_mask : (Hc, Wc) uint8 0/1 on the color image, or None without color.
    centre_px : (x, y) centroid of the mask, depth-image pixels.
    centre_mm : (3,) the centroid back-projected with the mean hand depth (camera frame, mm).
    depth_mm : mean depth of the hand, mm.
    area_mm2 : the hand's area at its depth, mm^2.
    detected : True when chamfer detection ran in this frame (False: tracked).
    score : eq. (2) score of the chosen candidate (None when tracked).
    timings_s : seconds per stage (median, detect, track, segment, map).
    """

    mask: np.ndarray
    color_mask: np.ndarray | None
    centre_px: tuple[float, float]
    centre_mm: np.ndarray
    depth_mm: float
    area_mm2: float
    detected: bool
    score: float | None
    timings_s: dict = field(default_factory=dict)


def _to_mm(depth: np.ndarray, depth_scale_mm: float | None) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2 or d.size == 0:
        raise HandSegError(f"depth must be a non-empty 2-D image, got shape {d.shape}")
    if depth_scale_mm is not None:
        out = d.astype(np.float32) * np.float32(depth_scale_mm)
    elif np.issubdtype(d.dtype, np.integer):
        out = d.astype(np.float32)
    else:
        out = d.astype(np.float32) * np.float32(1000.0)
    out[~np.isfinite(out) | (out < 0)] = 0
    return out


class HandExtractor:
    """Detect, track and segment the hand in whole depth frames.

    Parameters
    ----------
    intrinsics : Intrinsics of the depth image (None: ``Intrinsics.default`` of the frame size).
    depth_scale_mm : multiply raw depth by this to get mm (None: integer = mm, float = metres).
    v_max_mm : the sensor's maximum depth (eq. 2).
    work_width : working width for detection and segmentation (input is sampled down by an integer).
    t_mean_mm, t_step_mm : region-growing thresholds (eq. 4 and the local step guard).
    hand_radius_mm : growth limit around the seed.
    area_range_mm2 : hand-area prior (min, max).
    border_max : largest fraction of the hand outline allowed on the image border.
    bank : TemplateBank for detection (default: open hand, 6 scales x 18 rotations).
    calibration : ColorCalibration when color and depth are not registered.
    track : use the Kalman tracker between frames (False: detect in every frame).
    n_candidates : chamfer minima kept before the eq.-2 ranking.
    track_gate_mm : a tracked seed must be this close in depth to the prediction.
    detector : how the hand is found without a track.  ``"chamfer"``: the paper's
        template matching (eqs. 1-2) over the median-filtered frame; ``"handloc"``: the
        palm centre ``dbtools.handloc.locate_hand`` finds in the nearest depth band
        (geodesic distance from the arm's root; needs the hand to be the nearest
        object, as on a subject at a desk); ``"handloc+chamfer"``: handloc's palm
        first, the chamfer candidates when region growing from it fails.  Either way
        the seed is then grown (eq. 4) and cut at the wrist.
    clock : the clock of ``HandMask.timings_s`` (e.g. ``time.thread_time`` for CPU time).
    """

    def __init__(
        self,
        intrinsics: Intrinsics | None = None,
        *,
        depth_scale_mm: float | None = None,
        v_max_mm: float = 4000.0,
        work_width: int = 320,
        t_mean_mm: float = 70.0,
        t_step_mm: float = 20.0,
        hand_radius_mm: float = 150.0,
        area_range_mm2: tuple[float, float] = (3000.0, 26000.0),
        border_max: float = 0.08,
        bank: TemplateBank | None = None,
        calibration: ColorCalibration | None = None,
        track: bool = True,
        n_candidates: int = 10,
        track_gate_mm: float = 90.0,
        detector: str = "chamfer",
        clock=time.perf_counter,
    ) -> None:
        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {', '.join(DETECTORS)}, got {detector!r}")
        self.detector = detector
        self.intrinsics = intrinsics
        self.depth_scale_mm = depth_scale_mm
        self.v_max_mm = float(v_max_mm)
        self.work_width = int(work_width)
        self.t_mean_mm = float(t_mean_mm)
        self.t_step_mm = float(t_step_mm)
        self.hand_radius_mm = float(hand_radius_mm)
        self.area_range_mm2 = (float(area_range_mm2[0]), float(area_range_mm2[1]))
        self.border_max = float(border_max)
        self._bank = bank
        self.calibration = calibration
        self.track = bool(track)
        self.n_candidates = int(n_candidates)
        self.track_gate_mm = float(track_gate_mm)
        self.clock = clock
        self.tracker = KalmanTracker3D()
        self._last_t: float | None = None

    @property
    def bank(self) -> TemplateBank:
        if self._bank is None:
            self._bank = TemplateBank(
                lengths_px=(32.0, 44.0, 60.0, 82.0, 112.0, 150.0),
                angles_deg=tuple(range(-180, 180, 20)),
            )
        return self._bank

    def reset(self) -> None:
        """Forget the track (the next frame runs detection)."""
        self.tracker.reset(None)
        self._last_t = None

    # -- per-frame ------------------------------------------------------------------------------
    def extract(
        self, depth: np.ndarray, color: np.ndarray | None = None, t_s: float | None = None
    ) -> HandMask:
        """Extract the hand of one frame.

        Parameters
        ----------
        depth : (H, W) depth (see ``depth_scale_mm``), 0 = no reading.
        color : optional (Hc, Wc, 3) uint8 image; the mask is mapped onto it.
        t_s : frame time in seconds (for the tracker's dt; default 1/30 s steps).

        Raises
        ------
        HandSegError
        """
        tm: dict[str, float] = {}
        t0 = self.clock()
        raw = np.asarray(depth)
        if raw.ndim == 3 and raw.shape[2] == 1:
            raw = raw[..., 0]
        if raw.ndim != 2 or raw.size == 0:
            raise HandSegError(f"depth must be a non-empty 2-D image, got shape {raw.shape}")
        H, W = raw.shape
        if color is not None:
            c = np.asarray(color)
            if c.ndim not in (2, 3):
                raise HandSegError(f"color must be an (H, W, 3) image, got shape {c.shape}")
            if self.calibration is None and c.shape[:2] != (H, W):
                raise HandSegError(
                    f"color {c.shape[1]}x{c.shape[0]} and depth {W}x{H} differ in "
                    "size and no depth-to-color calibration was given"
                )
        intr = self.intrinsics or Intrinsics.default(W, H)
        if (intr.width, intr.height) != (W, H):
            raise HandSegError(
                f"depth is {W}x{H} but the intrinsics are {intr.width}x{intr.height}"
            )
        k = max(1, int(round(W / self.work_width)))
        # only the working image is converted whole; full resolution only around the hand
        work_raw = _to_mm(raw[::k, ::k], self.depth_scale_mm)
        if not np.any(work_raw > 0) and not np.any(_to_mm(raw, self.depth_scale_mm) > 0):
            raise HandSegError("depth frame has no valid reading (all zero)")
        # the 4 x 4 median over the valid readings, computed where it is read (seed windows,
        # the pixels region growing visits; the whole image only for chamfer detection)
        med = LazyMedian(work_raw, 4)
        fx, fy, cx, cy = intr.fx / k, intr.fy / k, intr.cx / k, intr.cy / k
        dt = 1.0 / 30.0 if (t_s is None or self._last_t is None) else max(1e-3, t_s - self._last_t)
        self._last_t = t_s if t_s is not None else (self._last_t or 0.0) + dt
        tm["preprocess"] = self.clock() - t0
        failures: list[str] = []
        result = None
        if self.track and self.tracker.initialised:
            p = self.tracker.predict(dt)
            if p[2] > 0:
                t2 = self.clock()
                u, v = fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy
                sxy = self._find_seed(med, u, v, p[2], int(np.ceil(40.0 * fx / p[2])))
                tm["track"] = self.clock() - t2
                if sxy is not None:
                    t3 = self.clock()
                    result = self._segment(med, sxy, fx, failures)
                    tm["segment"] = self.clock() - t3
                    if result is not None and abs(result[2] - p[2]) > 2 * self.track_gate_mm:
                        failures.append("tracked hand jumped in depth")
                        result = None
        detected = False
        score = None
        if result is None:
            detected = True
            t2 = self.clock()
            n_tried = 0
            for cand in self._candidates(raw, med, intr, k, fx, tm):
                n_tried += 1
                sxy = self._find_seed(med, cand.x, cand.y, cand.v_can_mm, 3)
                if sxy is None:
                    continue
                t3 = self.clock()
                result = self._segment(med, sxy, fx, failures)
                tm["segment"] = tm.get("segment", 0.0) + self.clock() - t3
                if result is not None:
                    score = cand.score
                    break
            tm["detect"] = self.clock() - t2 - tm.get("median", 0.0) - tm.get("segment", 0.0)
            if result is None:
                self.tracker.reset(None)
                if not n_tried:
                    raise HandSegError(
                        "no hand found: "
                        + (failures[0] if failures else "no chamfer match of the hand template")
                    )
                border = [f for f in failures if "border" in f]
                raise HandSegError(
                    border[0]
                    if border
                    else f"no hand found among {n_tried} candidates ({failures[0] if failures else 'no seed'})"
                )
        t4 = self.clock()
        hand_w, _, zmean = result
        # back to full resolution inside the hand's bounding box (plus a margin) only
        bx, by, bw, bh = cv2.boundingRect(hand_w)
        y0, y1 = max(0, (by - 2) * k), min(H, (by + bh + 2) * k)
        x0, x1 = max(0, (bx - 2) * k), min(W, (bx + bw + 2) * k)
        sub = _to_mm(raw[y0:y1, x0:x1], self.depth_scale_mm)
        up = np.zeros((H, W), np.uint8)
        if k > 1:
            hw = hand_w[y0 // k : -(-y1 // k), x0 // k : -(-x1 // k)]
            box = cv2.resize(
                hw, (hw.shape[1] * k, hw.shape[0] * k), interpolation=cv2.INTER_NEAREST
            )
            box = box[: y1 - y0 + (y0 % k), : x1 - x0 + (x0 % k)][y0 % k :, x0 % k :]
            band = (sub > 0) & (np.abs(sub - zmean) < self.t_mean_mm)
            grown = cv2.dilate(box, np.ones((k + 1, k + 1), np.uint8))
            inner = cv2.erode(box, np.ones((k + 1, k + 1), np.uint8))
            up[y0:y1, x0:x1] = ((grown > 0) & band | (inner > 0)).astype(np.uint8)
        else:
            up[:] = hand_w
        ys, xs = np.nonzero(up[y0:y1, x0:x1])
        cxp, cyp = float(xs.mean() + x0), float(ys.mean() + y0)
        centre = intr.backproject(cxp, cyp, zmean)
        if detected:
            self.tracker.reset(centre)
        else:
            self.tracker.correct(centre)
        area = float(len(xs)) * (zmean / intr.fx) * (zmean / intr.fy)
        cmask = None
        if color is not None:
            if self.calibration is None:
                cmask = up  # registered, same size (checked above)
            else:
                full = np.zeros((H, W), np.float32)
                full[y0:y1, x0:x1] = sub
                try:
                    cmask = map_mask_to_color(
                        up, full, np.asarray(color).shape[:2], self.calibration
                    )
                except ValueError as e:
                    raise HandSegError(str(e)) from None
        tm["map"] = self.clock() - t4
        tm["total"] = self.clock() - t0
        return HandMask(up, cmask, (cxp, cyp), centre, zmean, area, detected, score, tm)

    def _candidates(self, raw, med: LazyMedian, intr: Intrinsics, k: int, fx: float, tm: dict):
        """Detection candidates (working-image x, y and expected depth), best first, made only
        as far as they are asked for: ``handloc``'s palm centre, then the chamfer ones."""
        if self.detector in ("handloc", "handloc+chamfer"):
            c = self._handloc_candidate(raw, intr, k)
            if c is not None:
                yield c
        if self.detector in ("chamfer", "handloc+chamfer"):
            t1 = self.clock()
            work = med.full()
            tm["median"] = self.clock() - t1
            yield from detect_candidates(
                work, self.bank, fx, self.v_max_mm, self.n_candidates, edges=depth_edges(work)
            )

    def _handloc_candidate(self, raw, intr: Intrinsics, k: int):
        """The palm centre ``dbtools.handloc.locate_hand`` finds (geodesic hand localisation
        in the nearest depth band), as a candidate at the working resolution; None when it
        finds no hand."""
        from dbtools.handloc import locate_hand

        if self.depth_scale_mm is None:
            d = raw  # integer mm or float metres: locate_hand's conventions too
        else:
            d = _to_mm(raw, self.depth_scale_mm) * np.float32(0.001)
        try:
            loc = locate_hand(d, focal_px=intr.fx)
        except SegmentationError:
            return None
        hz = _to_mm(raw, self.depth_scale_mm)[loc.mask > 0]
        hz = hz[hz > 0]
        if hz.size == 0:
            return None
        cxp, cyp, _ = loc.circle
        return Candidate(
            int(round(cxp / k)), int(round(cyp / k)), -1, 0.0, float(np.median(hz)), 0.0
        )

    # -- helpers --------------------------------------------------------------------------------
    def _find_seed(self, med: LazyMedian, u: float, v: float, z: float, radius: int):
        """The valid pixel nearest to (u, v) whose filtered depth is within the tracking gate of z."""
        h, w = med.shape
        iu, iv = int(round(u)), int(round(v))
        x0, x1 = max(0, iu - radius), min(w, iu + radius + 1)
        y0, y1 = max(0, iv - radius), min(h, iv + radius + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        win = med.box(y0, y1, x0, x1)
        ok = (win > 0) & (np.abs(win - z) < self.track_gate_mm)
        if not ok.any():
            return None
        yy, xx = np.nonzero(ok)
        i = int(np.argmin((xx + x0 - u) ** 2 + (yy + y0 - v) ** 2))
        return int(xx[i] + x0), int(yy[i] + y0)

    def _segment(self, med: LazyMedian, sxy: tuple[int, int], fx: float, failures: list[str]):
        """Region growing + wrist cut + priors at the working resolution; None on failure."""
        z0 = float(med.box(sxy[1], sxy[1] + 1, sxy[0], sxy[0] + 1)[0, 0])
        grown = region_grow(med, sxy, self.t_mean_mm, self.t_step_mm, self.hand_radius_mm * fx / z0)
        bx, by, bw, bh = cv2.boundingRect(grown)
        if bw == 0:
            failures.append("empty region at the seed")
            return None
        # the wrist cut on the region's box (one pixel of margin), pasted back
        x0, y0 = max(bx - 1, 0), max(by - 1, 0)
        x1, y1 = min(bx + bw + 1, grown.shape[1]), min(by + bh + 1, grown.shape[0])
        g_box, z_box = grown[y0:y1, x0:x1], med.values[y0:y1, x0:x1]
        zmean = float(z_box[g_box > 0].mean())
        cut = wrist_cut(g_box, (sxy[0] - x0, sxy[1] - y0), fx / zmean, self.area_range_mm2)
        npx = int(np.count_nonzero(cut.mask))
        if npx == 0:
            failures.append("wrist cut left nothing")
            return None
        zmean = float(z_box[cut.mask > 0].mean())
        hand = np.zeros_like(grown)
        hand[y0:y1, x0:x1] = cut.mask
        area = npx * (zmean / fx) ** 2
        if area < self.area_range_mm2[0]:
            failures.append(f"region too small for a hand ({area / 100:.0f} cm^2)")
            return None
        if area > 1.6 * self.area_range_mm2[1]:
            failures.append(f"region too large for a hand ({area / 100:.0f} cm^2)")
            return None
        bc = border_contact(hand)
        if bc > self.border_max:
            failures.append(f"hand touches the image border ({bc:.0%} of its outline)")
            return None
        return hand, cut, zmean

"""Per-sample segmentation and the joint feature v = [c_p, s_q] of Xu et al. section V.

Segmentation of a sample's depth (the paper segments in depth only), option ``segment``:

``"auto"`` (default)
    the paper's whole pipeline on whole frames (``dbtools.handseg.HandExtractor``:
    4 x 4 median, chamfer detection, Kalman tracking, region growing with the wrist
    cut, mask onto the color image).  A frame that is a *crop* around the hand
    (``crop_reason``: narrower than two hand lengths at the hand's depth, or, without
    intrinsics, smaller than the 320 x 240 depth stream of the paper's Kinect) has no
    room for a sliding-window detector; it gets the 4 x 4 median and then the nearest
    silhouette, and the reason is counted (``info()["segmentation"]``).
``"whole-frame"``
    the whole pipeline on every frame, crop or not.
``"nearest"``
    ``dbtools.silhouette.nearest_silhouette`` on every frame (hand-centred crops).

Tracking (option ``track``): samples of one ``sequence`` whose ``frame`` numbers follow
each other (gap <= ``track_gap``) keep the Kalman track of the previous one (eq. 3;
``time_ns`` gives dt when present, else ``fps``); anything else starts with detection.

The depth mask is mapped onto the color image by the crop (same size) or by
``HandExtractor`` for whole frames -- different sizes without a calibration are a
frame error.

Block weighting: c_p and s_q are each scaled to unit L2 norm and the joint
vector is scaled to unit norm, so the two blocks weigh equally whatever their
lengths; the ratio q/m sets how many dimensions each block gets.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from dbtools.silhouette import SegmentationError, border_contact, nearest_silhouette
from recognizers.base import FrameError
from recognizers.src.bof import Codebook, SiftParams, sift_descriptors
from recognizers.src.fourier import mask_fourier_descriptor

__all__ = ["RawFeatures", "FeatureExtractor", "joint_vector", "split_length", "crop_reason"]


def split_length(m: int, bof_ratio: float) -> tuple[int, int]:
    """(p, q) for a joint length m and BoF ratio q/m (q rounded, both >= 0)."""
    q = int(round(m * float(bof_ratio)))
    q = min(max(q, 0), m)
    return m - q, q


@dataclass
class RawFeatures:
    """What a sample gives before the codebook: the Fourier magnitudes and the SIFT descriptors."""

    fd: np.ndarray  # (p_max,) contour Fourier descriptor
    sift: np.ndarray | None  # (n, 128) float32, None when color is not used
    segmentation: tuple = ()  # how the hand was found ("crop input", "whole frame: tracked", ...)


#: a whole frame spans at least this many mm at the hand's depth (two hand lengths); a
#: narrower image is a crop around the hand
CROP_MAX_EXTENT_MM = 380.0
#: without intrinsics: an image smaller than the paper's 320 x 240 Kinect depth stream is a crop
CROP_MIN_FRAME_PX = (320, 240)


def crop_reason(depth_m: np.ndarray, intrinsics=None) -> str | None:
    """Why a depth image is a crop around the hand rather than a whole frame (None: whole frame).

    With intrinsics: the image width at the depth of its nearest surface (the 10th-smallest
    valid reading) is under ``CROP_MAX_EXTENT_MM``.  Without: the image is smaller than
    ``CROP_MIN_FRAME_PX``.  The rule is geometric (a chamfer window needs room to slide
    around a hand), not fitted to a data set.
    """
    d = np.asarray(depth_m)
    h, w = d.shape[:2]
    if intrinsics is None:
        if w < CROP_MIN_FRAME_PX[0] or h < CROP_MIN_FRAME_PX[1]:
            return f"crop input: {w}x{h} px is smaller than a {CROP_MIN_FRAME_PX[0]}x{CROP_MIN_FRAME_PX[1]} frame"
        return None
    v = d[(d > 0) & np.isfinite(d)]
    if v.size == 0:
        return None
    z = float(np.partition(v, min(9, v.size - 1))[min(9, v.size - 1)])
    z_mm = z * 1000.0 if z < 20 else z
    extent = w * z_mm / float(intrinsics.fx)
    if extent < CROP_MAX_EXTENT_MM:
        return f"crop input: {extent:.0f} mm wide at the hand (< {CROP_MAX_EXTENT_MM:.0f} mm)"
    return None


class FeatureExtractor:
    """Segment a sample and compute its raw features.

    Parameters
    ----------
    p_max : longest Fourier descriptor that will be asked for.
    use_color : compute SIFT (needs a color image).
    segment : "auto", "whole-frame" or "nearest" (module docstring).
    track : Kalman tracking over consecutive frames of a sequence (whole-frame pipeline).
    track_gap : largest frame-number step that keeps the track.
    fps : frame rate assumed for dt when a sample has no ``time_ns``.
    detect_candidates : chamfer minima kept before the eq.-2 ranking (whole frames).  In a
        cluttered room the best few chamfer matches are often background edges; keeping
        more lets eq. 2's depth term bring the hand in front forward.
    detector : how a whole frame's hand is found without a track (``HandExtractor``):
        ``"chamfer"`` (the paper's), ``"handloc"`` (palm centre of the nearest band's
        geodesic localisation) or ``"handloc+chamfer"`` (handloc first, chamfer when
        region growing from it fails).
    median : median window applied to crops before the nearest silhouette (the paper's
        4 x 4 preprocessing, over the valid readings: ``median_filter_valid``; 0 = none).
        Whole frames get ``median_filter`` inside ``HandExtractor``.
    tau_m : depth band of the nearest silhouette, metres.
    max_border : largest fraction of the outline on the image border ("nearest" crops are
        cut tight around the hand, so this is lenient there).
    min_keypoints : fewer SIFT keypoints than this is a frame error.
    sift : ``recognizers.src.bof.SiftParams`` (how descriptors are taken from the color hand).
    n_samples : arc-length resampling of the contour.
    """

    def __init__(
        self,
        p_max: int = 60,
        use_color: bool = True,
        segment: str = "auto",
        tau_m: float = 0.25,
        max_border: float = 0.6,
        min_keypoints: int = 3,
        sift: SiftParams | None = None,
        n_samples: int = 256,
        track: bool = True,
        track_gap: int = 1,
        fps: float = 30.0,
        median: int = 4,
        detect_candidates: int = 40,
        detector: str = "handloc+chamfer",
    ) -> None:
        from dbtools.handseg import DETECTORS

        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {', '.join(DETECTORS)}, got {detector!r}")
        self.detector = detector
        if segment not in ("auto", "nearest", "whole-frame"):
            raise ValueError(f"segment must be 'auto', 'nearest' or 'whole-frame', got {segment!r}")
        if median not in (0, 2, 4, 6):
            raise ValueError(f"median must be 0 (off) or an even window 2, 4 or 6, got {median!r}")
        self.p_max = int(p_max)
        self.use_color = bool(use_color)
        self.segment = segment
        self.tau_m = float(tau_m)
        self.max_border = float(max_border)
        self.min_keypoints = int(min_keypoints)
        self.sift = sift or SiftParams()
        self.n_samples = max(int(n_samples), 2 * self.p_max + 8)
        self.track = bool(track)
        self.track_gap = int(track_gap)
        self.fps = float(fps)
        self.median = int(median)
        self.detect_candidates = int(detect_candidates)
        self._extractor = None
        self._last_key: tuple | None = None
        self._seg: tuple = ()
        self.counts: Counter = Counter()

    def params(self) -> dict:
        return {
            "p_max": self.p_max,
            "segment": self.segment,
            "track": self.track,
            "track_gap": self.track_gap,
            "median": self.median,
            "detect_candidates": self.detect_candidates,
            "detector": self.detector,
            "tau_m": self.tau_m,
            "max_border": self.max_border,
            "min_keypoints": self.min_keypoints,
            "sift": self.sift.params(),
            "n_samples": self.n_samples,
        }

    def __getstate__(self) -> dict:
        st = dict(self.__dict__)
        st["_extractor"], st["_last_key"] = None, None  # a track does not travel to a worker
        return st

    def _whole_frame(self, depth_m, color, intrinsics, key):
        from dbtools.camera import Intrinsics
        from dbtools.handseg import HandExtractor

        h, w = np.asarray(depth_m).shape[:2]
        if intrinsics is not None and (intrinsics.width, intrinsics.height) != (w, h):
            # a frame resized or turned after capture (e.g. the robustness suite): same focal
            # length, principal point at the new image centre
            intrinsics = Intrinsics(w, h, intrinsics.fx, intrinsics.fy, (w - 1) / 2, (h - 1) / 2)
        if self._extractor is None or self._extractor.intrinsics != intrinsics:
            self._extractor = HandExtractor(
                intrinsics,
                track=self.track,
                n_candidates=self.detect_candidates,
                detector=self.detector,
            )
            self._last_key = None
        ex = self._extractor
        seq, frame, t_s = key if key is not None else (None, None, None)
        last = self._last_key
        follows = (
            self.track
            and seq is not None
            and frame is not None
            and last is not None
            and last[0] == seq
            and 0 < frame - last[1] <= self.track_gap
        )
        if not follows:
            ex.reset()
        if t_s is None and frame is not None:
            t_s = frame / self.fps
        self._last_key = (seq, frame) if frame is not None else None
        try:
            hm = ex.extract(depth_m, color, t_s=t_s)
        except Exception:
            self._last_key = None
            raise
        self._seg = ("whole frame: detected" if hm.detected else "whole frame: tracked",)
        return hm.mask, hm.color_mask

    def masks(
        self, depth_m: np.ndarray, color: np.ndarray | None, intrinsics=None, key=None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Hand mask on the depth image and on the color image (None without color).

        ``key`` = (sequence, frame, time in s or None) of the sample, for tracking.
        """
        if depth_m is None:
            raise FrameError("sample has no depth image")
        whole = self.segment == "whole-frame"
        crop: tuple = ()
        if self.segment == "auto":
            why = crop_reason(depth_m, intrinsics)
            whole = why is None
            if why is not None:
                crop = (_stem(why),)
        try:
            if whole:
                return self._whole_frame(depth_m, color, intrinsics, key)
            if color is not None and np.asarray(color).shape[:2] != np.asarray(depth_m).shape[:2]:
                c, d = np.asarray(color).shape, np.asarray(depth_m).shape
                raise FrameError(
                    f"color {c[1]}x{c[0]} and depth {d[1]}x{d[0]} differ in size and no "
                    "depth-to-color calibration was given"
                )
            d = np.asarray(depth_m, dtype=np.float32)
            if self.median:
                from dbtools.handseg import median_filter_valid

                d = median_filter_valid(d, self.median)
            mask = nearest_silhouette(d, self.tau_m)
            bc = border_contact(mask)
            if bc > self.max_border:
                raise FrameError(f"hand touches the image border ({bc:.0%} of its outline)")
            self._seg = crop + ("nearest silhouette",)
        except SegmentationError as e:
            raise FrameError(f"segmentation: {e}") from None
        return mask, (None if color is None else mask)

    def raw(
        self, depth_m: np.ndarray, color: np.ndarray | None, intrinsics=None, key=None
    ) -> RawFeatures:
        """Raw features of one frame pair; FrameError for a frame that cannot be used."""
        if self.use_color and color is None:
            raise FrameError("sample has no color image (BoF-SIFT needs one)")
        self._seg = ()
        mask, cmask = self.masks(depth_m, color if self.use_color else None, intrinsics, key)
        seg = self._seg
        self.counts.update(seg)
        try:
            fd = (
                mask_fourier_descriptor(mask, self.p_max, self.n_samples)
                if self.p_max
                else np.zeros(0)
            )
        except ValueError as e:
            raise FrameError(f"contour: {e}") from None
        sift = None
        if self.use_color:
            if cmask is None or not np.any(cmask):
                raise FrameError("SIFT: the hand mask does not reach the color image")
            try:
                sift = sift_descriptors(color, cmask, self.sift)
            except ValueError as e:
                raise FrameError(f"SIFT: {e}") from None
            if len(sift) < self.min_keypoints:
                raise FrameError(f"too few SIFT keypoints ({len(sift)} < {self.min_keypoints})")
        return RawFeatures(fd, sift, seg)

    def raw_sample(self, sample) -> RawFeatures:
        t = getattr(sample, "time_ns", None)
        key = (
            getattr(sample, "sequence", None),
            getattr(sample, "frame", None),
            None if t is None else t / 1e9,
        )
        return self.raw(
            sample.depth_m,
            sample.color if self.use_color else None,
            getattr(sample, "intrinsics", None),
            key,
        )


def _stem(reason: str) -> str:
    return reason.split(":")[0]


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def joint_vector(
    raw: RawFeatures, p: int, codebook: Codebook | None, block_weight: float = 1.0
) -> np.ndarray:
    """v = [c_p, w * s_q]: each block scaled to unit norm, the BoF block weighted by
    ``block_weight`` (w), the whole scaled to unit norm; q = codebook size (0 without one)."""
    parts = []
    if p > 0:
        if len(raw.fd) < p:
            raise ValueError(f"descriptor has {len(raw.fd)} values, {p} asked")
        parts.append(_unit(raw.fd[:p].astype(np.float64)))
    if codebook is not None:
        if raw.sift is None:
            raise FrameError("no SIFT descriptors for the BoF part")
        parts.append(float(block_weight) * _unit(codebook.histogram(raw.sift)))
    if not parts:
        raise ValueError("joint feature with p = q = 0")
    return _unit(np.concatenate(parts))

"""The two inputs of sync as plain arrays, and the sync parameters.

Sessions (``sync.session_io``) and simulations (``sync.simulate``) both produce
a :class:`CameraStream` and a :class:`GloveStream`; everything in ``sync``
downstream of them works on these arrays only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np

from dbtools.handmodel import N_ANGLES

from .events import DetectParams
from .prior import PRIOR_BINS, PRIOR_QUANTILES
from .refine import RefineParams

__all__ = ["CameraStream", "GloveStream", "SyncParams"]


@dataclass
class CameraStream:
    """Camera frames: ``t_ns`` (N,) capture times on the host clock, ``seq`` (N,) sequence numbers,
    and either ``depth`` (a sequence of (H, W) uint16 mm frames, or a callable ``depth(i)``) or a
    precomputed raw ``openness`` (N,) (convex-hull deficit; NaN = no silhouette), with optionally
    the precomputed second channel ``hull_area`` (N,) (hull area x depth^2,
    ``sync.openness.camera_channels``).  ``labels`` (N,) are the protocol steps if known
    (supervisor prompts), else None."""

    t_ns: np.ndarray
    seq: np.ndarray
    depth: Sequence[np.ndarray] | Callable[[int], np.ndarray] | None = None
    openness: np.ndarray | None = None
    labels: np.ndarray | None = None
    hull_area: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.seq = np.asarray(self.seq, dtype=np.int64)
        if self.t_ns.ndim != 1 or len(self.t_ns) != len(self.seq):
            raise ValueError(f"camera t_ns {self.t_ns.shape} and seq {self.seq.shape} must be (N,)")
        if self.depth is None and self.openness is None:
            raise ValueError("camera stream needs depth frames or a precomputed openness")
        if self.openness is not None and len(self.openness) != len(self.t_ns):
            raise ValueError("camera openness must have one value per frame")
        if self.hull_area is not None and len(self.hull_area) != len(self.t_ns):
            raise ValueError("camera hull_area must have one value per frame")


@dataclass
class GloveStream:
    """Glove samples: ``t_ns`` (M,) stamps (ns, the glove's clock as recorded, roughly host time),
    ``angles`` (M, 21) model joint angles (rad), ``wrist`` (M, 2) flexion/abduction (rad),
    ``palm_arch`` (M,) or None, ``recv_ns`` (M,) host receive times if known (for the clock-mapping
    drift), ``mapping_drift_ppm``: the residual drift the glove driver reports for its
    device-to-host mapping, if any."""

    t_ns: np.ndarray
    angles: np.ndarray
    wrist: np.ndarray | None = None
    palm_arch: np.ndarray | None = None
    recv_ns: np.ndarray | None = None
    mapping_drift_ppm: float | None = None

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.angles = np.asarray(self.angles, dtype=np.float64)
        m = len(self.t_ns)
        if self.angles.shape != (m, N_ANGLES):
            raise ValueError(f"glove angles must be ({m}, {N_ANGLES}), got {self.angles.shape}")
        self.wrist = np.zeros((m, 2)) if self.wrist is None else np.asarray(self.wrist, np.float64)
        if self.wrist.shape != (m, 2):
            raise ValueError(f"glove wrist must be ({m}, 2), got {self.wrist.shape}")
        if self.recv_ns is not None:
            self.recv_ns = np.asarray(self.recv_ns, dtype=np.int64)


@dataclass(frozen=True)
class SyncParams:
    """Where and how sync looks (seconds unless marked).

    ``window_s``: the opening gesture is searched in (start, end) seconds from the first frame;
    ``end_window_s``: the closing gesture in the last this-many seconds (0 = do not look);
    ``max_offset_s``: the largest |offset| accepted from the detector; ``search_s``: the
    correlation scan around the event-based estimate; ``pad_s``: frames within this of the two
    0.5-crossings are correlated; ``min_camera_contrast``: the smallest hull-deficit range that
    counts as hand motion; ``max_gap_ms``: glove intervals longer than this are gaps (None = 2.5 x
    the median period, at least 25 ms); ``ambiguity_warn``: runner-up / best correlation above
    which the fit is flagged low-confidence; ``min_r``: correlation below which it is flagged;
    ``whole_session``: refine offset and drift from every transition of the session
    (``sync.refine``, thresholds in ``refine``) rather than from the gestures alone;
    ``hull_twin``: time the hull-area channel against the glove's own hull area
    (``sync.openness.glove_hull_openness``) rather than its fingertip extension;
    ``glove_lowpass``: time both channels against the glove angles low-passed at the frames'
    Nyquist frequency (zero phase; the gestures and transitions are found in the raw ones);
    ``prior_bins`` / ``prior_quantiles``: the clock-mapping drift prior's time bins and the
    quantiles of ``recv - stamp`` whose lines it chooses among (``sync.prior``; ``(0.0,)`` and
    20 bins: the lower envelope alone, SYNC_VERSION 3).
    """

    window_s: tuple[float, float] = (0.0, 12.0)
    end_window_s: float = 12.0
    max_offset_s: float = 2.0
    search_s: float = 1.0
    pad_s: float = 0.8
    min_camera_contrast: float = 0.08
    max_gap_ms: float | None = None
    ambiguity_warn: float = 0.85
    min_r: float = 0.8
    detect: DetectParams = field(default_factory=DetectParams)
    whole_session: bool = True
    hull_twin: bool = True
    glove_lowpass: bool = True
    prior_bins: int = PRIOR_BINS
    prior_quantiles: tuple[float, ...] = PRIOR_QUANTILES
    refine: RefineParams = field(default_factory=RefineParams)

    def to_dict(self) -> dict:
        return asdict(self)

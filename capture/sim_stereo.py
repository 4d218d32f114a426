"""Stereo depth errors of the simulated camera, as an OAK-D's block matching makes them.

The true depth of a rendered frame becomes what a stereo pair with baseline
``baseline_mm`` reports after matching at ``stereo_width`` pixels across:

1. disparity ``d = f B / z`` (``f`` at the matching resolution) with matching
   noise ``sigma_disp_px`` and sub-pixel quantisation (``subpixel_bits``): the
   depth error grows with ``z^2``; nearer than ``max_disparity_px`` allows
   reads 0;
2. thin structures vanish: the matching window cannot resolve parts of the
   hand narrower than ``thin_px`` (at the matching resolution), so fingertips
   are lost first, and more of them the farther the hand is (the window is
   fixed in pixels, the fingers shrink with distance);
3. edge fattening: the nearer side of a depth edge bleeds ``fatten_px`` into
   the farther side (the window straddling the edge matches the nearer,
   textured surface);
4. holes: the left-right check removes the occlusion shadow (background seen
   by the left camera only, left of every nearer object, as wide as the
   disparity difference), and low-confidence blobs (``hole_fraction`` of the
   image, smooth random shapes) read 0.

``StereoDepth(params, intrinsics, seed).apply(depth_mm, parts, roi)`` does
this for one frame: the static background once per noise-bank entry, the
window around the hand (``roi`` widened by the shadow) every frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from capture.sim_shade import stereo_readout
from dbtools.camera import Intrinsics


@dataclass(frozen=True)
class StereoNoise:
    """Parameters of the stereo depth model (defaults: OAK-D, 640 x 400 matching, 7 x 7 window:
    a finger about 16 mm wide vanishes beyond about 1 m at the default intrinsics)."""

    baseline_mm: float = 75.0
    stereo_width: int = 640
    sigma_disp_px: float = 0.08
    subpixel_bits: int = 3
    max_disparity_px: float = 95.0
    thin_px: float = 7.0
    fatten_px: float = 3.0
    edge_jump_mm: float = 25.0
    hole_fraction: float = 0.02
    hole_size_px: float = 6.0
    occlusion: bool = True

    def __post_init__(self) -> None:
        for name in ("baseline_mm", "stereo_width", "max_disparity_px", "edge_jump_mm"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"stereo {name} must be > 0, got {getattr(self, name)}")
        for name in ("sigma_disp_px", "thin_px", "fatten_px", "hole_size_px"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"stereo {name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= float(self.hole_fraction) < 0.5:
            raise ValueError(f"stereo hole_fraction must be in 0..0.5, got {self.hole_fraction}")
        if not 0 <= int(self.subpixel_bits) <= 8:
            raise ValueError(f"stereo subpixel_bits must be in 0..8, got {self.subpixel_bits}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "StereoNoise":
        known = set(cls.__dataclass_fields__)
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"unknown stereo noise key(s): {', '.join(extra)}")
        return cls(**d)


def _disc(diameter: float) -> np.ndarray | None:
    k = int(round(diameter))
    if k < 2:
        return None
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


class StereoDepth:
    """The stereo model of ``StereoNoise`` for one camera (output ``intrinsics``).

    ``n_bank`` noise fields (matching noise, hole blobs) are drawn once from ``seed``;
    each frame uses one of them, chosen by the caller's generator.
    """

    def __init__(
        self, params: StereoNoise, intrinsics: Intrinsics, seed: int = 0, n_bank: int = 6
    ) -> None:
        self.p = params
        self.intr = intrinsics
        #: matching pixels per output pixel
        self.q = float(params.stereo_width) / float(intrinsics.width)
        #: disparity (output px) times depth (mm)
        self.fb_out = float(intrinsics.fx) * float(params.baseline_mm)
        rng = np.random.default_rng(seed + 104729)
        h, w = intrinsics.height, intrinsics.width
        self._noise = rng.standard_normal((n_bank, h, w)).astype(np.float32)
        self._holes = np.zeros((n_bank, h, w), bool)
        if params.hole_fraction > 0:
            sig = max(params.hole_size_px / self.q, 0.5)
            for k in range(n_bank):
                f = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), sig)
                thr = np.quantile(f, 1.0 - params.hole_fraction)
                self._holes[k] = f > thr
        self._bg: list[np.ndarray | None] = [None] * n_bank

    @property
    def n_bank(self) -> int:
        return len(self._noise)

    def apply(
        self,
        depth: np.ndarray,
        parts: np.ndarray,
        roi: tuple[int, int, int, int] | None,
        k: int,
        background: np.ndarray,
    ) -> np.ndarray:
        """uint16 mm depth of the true ``depth`` (H, W) float mm with bank entry ``k``.

        ``parts`` (H, W) marks the rendered hand/forearm (nonzero); ``roi`` is where they
        were drawn (None: nowhere); ``background`` is the true depth without them.
        """
        if self._bg[k] is None:
            full = (slice(None), slice(None))
            self._bg[k] = self._stereo(background, np.zeros(background.shape, bool), full, k)
        out = self._bg[k].copy()
        if roi is None:
            return out
        u0, v0, u1, v1 = roi
        h, w = depth.shape
        z_near = float(np.min(depth[v0:v1, u0:u1]))
        shadow = int(np.ceil(self.fb_out / max(z_near, 1.0))) if self.p.occlusion else 0
        pad = int(np.ceil(self.p.fatten_px / self.q)) + 2
        sl = (
            slice(max(v0 - pad, 0), min(v1 + pad, h)),
            slice(max(u0 - shadow - pad, 0), min(u1 + pad, w)),
        )
        out[sl] = self._stereo(depth[sl], parts[sl] > 0, sl, k)
        return out

    def _stereo(self, z: np.ndarray, fg: np.ndarray, sl, k: int) -> np.ndarray:
        p = self.p
        z = z.astype(np.float32)
        valid = z > 0
        # 2. thin structures of the rendered hand are lost
        lost = np.zeros(z.shape, bool)
        disc = _disc(p.thin_px / self.q)
        if disc is not None and fg.any():
            opened = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, disc) > 0
            lost = fg & ~opened
            # what the window sees instead at a lost pixel is the far side: no valid match
        # 3. edge fattening: the nearer side wins within fatten_px of a depth edge
        zz = np.where(valid & ~lost, z, np.float32(1e6))
        fat = _disc(2 * p.fatten_px / self.q + 1)
        near = zz if fat is None else cv2.erode(zz, fat)
        # per pixel (capture.sim_shade, one numba pass in float32): the nearer side bleeds
        # into the farther side only (a lost thin part stays lost); 1. disparity with matching
        # noise, sub-pixel quantisation, out of range -> 0; 4. holes: the occlusion shadow
        # (left-right check) and low-confidence blobs
        f = np.float32
        out = np.empty(z.shape, np.uint16)
        stereo_readout(
            zz,
            near,
            lost,
            self._noise[k][sl],
            self._holes[k][sl],
            f(self.fb_out),
            f(p.sigma_disp_px / self.q),
            f(1.0 / (2 ** int(p.subpixel_bits)) / self.q),
            f(self.q),
            f(p.max_disparity_px),
            f(p.edge_jump_mm),
            bool(p.occlusion),
            out,
        )
        return out

"""The simulated RGB-D camera: a rendered hand and forearm in front of a cluttered scene.

``SimRenderer(intrinsics).render(pose)`` returns registered depth (uint16 mm,
0 = no reading), color (uint8 BGR) and a per-pixel part mask.  The capsule
meshes of ``capture.sim_mesh`` are drawn only inside the hand's projected
bounding box, by a z-buffer rasteriser (``capture.sim_raster``, the default
``caster="raster"``) or by casting one ray per pixel with open3d's
``RaycastingScene`` (``caster="raycast"``: the reference the rasteriser is
tested against, and what a frame with a triangle behind the camera falls back
to); the static background (a slanted wall and boxes, textured) is precomputed
once.
Sensor effects (depth noise growing with z^2, dropout at depth edges,
millimetre quantisation) come from ``SensorNoise``, or stereo matching errors
from ``capture.sim_stereo.StereoNoise``; ``hand`` renders a simulated person's
hand (``capture.sim_hand.SubjectHand``) instead of the model's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.sim_hand import SubjectHand
from capture.sim_mesh import PART_INDEX, PART_NAMES, hand_meshes
from capture.sim_raster import hand_roi, raster_depth, shade_raster
from capture.sim_shade import noisy_depth, shade_hits
from capture.sim_stereo import StereoDepth, StereoNoise
from dbtools.camera import Intrinsics
from dbtools.handmodel import DEFAULT_MODEL, HandModel

__all__ = ["CASTERS", "PART_NAMES", "SensorNoise", "SimFrame", "SimRenderer"]

#: how the hand is drawn: z-buffer rasteriser or open3d ray casting (the reference)
CASTERS = ("raster", "raycast")
#: vertices nearer than this (mm) are behind the camera: left out of the region; a triangle
#: reaching there sends its frame to the ray caster
_NEAR_MM = 1.0

_SKIN_BGR = np.array([120.0, 150.0, 205.0])  # light skin tone, BGR
_FOREARM_BGR = np.array([110.0, 140.0, 195.0])


@dataclass(frozen=True)
class SensorNoise:
    """Depth sensor effects.  ``sigma_mm_at_1m``: noise std at 1 m, growing with z^2;
    ``edge_dropout``: probability that a pixel on a depth edge (> 25 mm jump) reads 0."""

    sigma_mm_at_1m: float = 1.5
    edge_dropout: float = 0.3
    enabled: bool = True


@dataclass
class SimFrame:
    """One rendered frame; all arrays are (H, W[, 3]) and registered."""

    depth: np.ndarray  # uint16 mm, 0 = no reading
    color: np.ndarray  # uint8 BGR
    parts: np.ndarray  # uint8 index into PART_NAMES
    roi: tuple[int, int, int, int]  # (u0, v0, u1, v1) where the hand was ray cast


def _background(intr: Intrinsics, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A static scene: slanted wall at ~1.8-2.4 m with boxes and shelves, textured. (depth mm float32, BGR)."""
    h, w = intr.height, intr.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    depth = 2100.0 + 300.0 * (u / w - 0.5) - 120.0 * (v / h - 0.5)
    color = np.empty((h, w, 3), np.float32)
    base = rng.uniform(60, 200, 3)
    color[:] = base
    # wall texture: low-frequency blotches plus fine grain
    coarse = rng.normal(0, 1, (h // 16 + 2, w // 16 + 2, 3)).astype(np.float32)
    import cv2

    color += 25 * cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(14):  # boxes, books, a desk edge: closer rectangles with their own colour
        bw, bh = rng.integers(w // 12, w // 3), rng.integers(h // 12, h // 3)
        x0, y0 = rng.integers(0, w - bw), rng.integers(0, h - bh)
        d = rng.uniform(1000, 2000)
        sl = (slice(y0, y0 + bh), slice(x0, x0 + bw))
        closer = depth[sl] > d
        depth[sl] = np.where(closer, d, depth[sl])
        c = rng.uniform(20, 235, 3)
        stripes = (np.arange(bw)[None, :] // rng.integers(3, 12)) % 2 if rng.random() < 0.4 else 0
        patch = np.broadcast_to(c, (bh, bw, 3)) * (1 - 0.25 * np.asarray(stripes)[..., None])
        color[sl] = np.where(closer[..., None], patch, color[sl])
    color += rng.normal(0, 6, color.shape).astype(np.float32)
    return depth.astype(np.float32), np.clip(color, 0, 255).astype(np.uint8)


def _one_mesh(meshes: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All parts as one mesh: vertices (V, 3) float64, triangles (T, 3) int64 and the part
    index of each triangle (T,) uint8."""
    verts, tris, tri_part, base = [], [], [], 0
    for name, (v, t) in meshes.items():
        verts.append(v)
        tris.append(t.astype(np.int64) + base)
        tri_part.append(np.full(len(t), PART_INDEX[name], np.uint8))
        base += len(v)
    return (
        np.ascontiguousarray(np.concatenate(verts), np.float64),
        np.concatenate(tris),
        np.concatenate(tri_part),
    )


class SimRenderer:
    """Render poses of the hand model into registered depth + color + part masks.

    Parameters
    ----------
    intrinsics : Intrinsics
        Camera of both streams (default 640 x 480).
    model : HandModel
    seed : int
        Seeds the background scene and the sensor noise.
    noise : SensorNoise or None
        None (or ``enabled=False``) gives exact depth, rounded to mm.
    nthreads : int
        Threads for the ray caster (1 = one core; 0 = all); the rasteriser uses one.
    hand : SubjectHand or None
        The simulated person's hand (``capture.sim_hand``); None renders ``model``'s own.
    stereo : StereoNoise or None
        Stereo depth errors (``capture.sim_stereo``) instead of ``noise``.
    caster : one of ``CASTERS``
        ``"raster"`` (default) or ``"raycast"`` (open3d, the reference).
    """

    def __init__(
        self,
        intrinsics: Intrinsics | None = None,
        model: HandModel = DEFAULT_MODEL,
        seed: int = 0,
        noise: SensorNoise | None = SensorNoise(),
        nthreads: int = 1,
        hand: SubjectHand | None = None,
        stereo: StereoNoise | None = None,
        caster: str = "raster",
    ) -> None:
        if caster not in CASTERS:
            raise ValueError(f"caster must be one of {', '.join(CASTERS)}, got {caster!r}")
        self.caster = caster
        self.intrinsics = intrinsics or Intrinsics.default(640, 480)
        self.hand = hand
        self.model = hand.model if hand is not None else model
        self.noise = noise if (noise is not None and noise.enabled) else None
        self.nthreads = nthreads
        self._rng = np.random.default_rng(seed)
        intr = self.intrinsics
        self._bg_depth, self._bg_color = _background(intr, np.random.default_rng(seed + 7919))
        self._depth = self._bg_depth.copy()
        self._rays: np.ndarray | None = None  # the ray caster's, made at its first use
        # a bank of unit noise fields, cheaper than fresh normals every frame
        n_bank = 6
        self._noise_bank = self._rng.standard_normal((n_bank, intr.height, intr.width)).astype(
            np.float32
        )
        self._drop_bank = self._rng.random((n_bank, intr.height, intr.width)).astype(np.float32)
        self._bg_noisy: list[np.ndarray | None] = [None] * n_bank
        self._stereo = None if stereo is None else StereoDepth(stereo, self.intrinsics, seed)

    def render(self, pose: np.ndarray, forearm_dir: np.ndarray | None = None) -> SimFrame:
        """Render one pose (27,) (wrist rotation vector, translation mm, 21 angles)."""
        intr = self.intrinsics
        pose = np.asarray(pose, float)
        if self.hand is not None:
            meshes = self.hand.meshes(pose, forearm_dir)
        else:
            meshes = hand_meshes(pose, self.model, forearm_dir)
        # all parts as one mesh; the part of a pixel comes from its triangle's index
        verts, tris, tri_part = _one_mesh(meshes)
        # the work buffer holds the background outside the last frame's region (put back below)
        depth = self._depth
        color = self._bg_color.copy()
        parts = np.zeros((intr.height, intr.width), np.uint8)
        u0, v0, u1, v1 = hand_roi(
            verts, intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, _NEAR_MM
        )
        roi = (u0, v0, u1, v1) if u1 > u0 else None
        try:
            if roi is not None:
                sl = (slice(v0, v1), slice(u0, u1))
                if self.caster != "raster" or not self._raster(
                    verts, tris, tri_part, roi, depth[sl], parts[sl], color[sl]
                ):
                    self._raycast(verts, tris, tri_part, roi, depth[sl], parts[sl], color[sl])
            if self._stereo is not None:
                k = int(self._rng.integers(self._stereo.n_bank))
                depth_mm = self._stereo.apply(depth, parts, roi, k, self._bg_depth)
            else:
                depth_mm = self._apply_noise(depth, roi)
        finally:
            if roi is not None:
                depth[sl] = self._bg_depth[sl]
        return SimFrame(depth=depth_mm, color=color, parts=parts, roi=roi or (0, 0, 0, 0))

    def _raster(self, verts, tris, tri_part, roi, depth, parts, color) -> bool:
        """Z-buffer the triangles into the region (capture.sim_raster); False (nothing written)
        when a triangle reaches behind the camera, which the ray caster handles."""
        intr = self.intrinsics
        u0, v0, u1, v1 = roi
        zbuf = np.full((v1 - v0, u1 - u0), np.inf, np.float32)
        tri_id = np.full((v1 - v0, u1 - u0), -1, np.int32)
        fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
        if raster_depth(verts, tris, fx, fy, cx, cy, u0, v0, zbuf, tri_id, _NEAR_MM, True):
            return False
        shade_raster(
            zbuf, tri_id, verts, tris, tri_part, fx, fy, cx, cy, u0, v0, depth, parts, color,
            PART_INDEX["forearm"], _SKIN_BGR, _FOREARM_BGR,
        )  # fmt: skip
        return True

    def _raycast(self, verts, tris, tri_part, roi, depth, parts, color) -> None:
        """The reference: one open3d ray per pixel centre of the region."""
        import open3d as o3d  # only here: the rasteriser does not need it

        intr = self.intrinsics
        if self._rays is None:
            v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float32)
            # ray directions with d_z = 1 through pixel centres, so t_hit is planar depth
            self._rays = np.zeros((intr.height, intr.width, 6), np.float32)
            self._rays[..., 3] = (u - intr.cx) / intr.fx
            self._rays[..., 4] = (v - intr.cy) / intr.fy
            self._rays[..., 5] = 1.0
            self._inv_norm = 1.0 / np.linalg.norm(self._rays[..., 3:6], axis=-1)
        u0, v0, u1, v1 = roi
        lut = np.concatenate([tri_part, np.zeros(1, np.uint8)])
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32))
        )
        rays = o3d.core.Tensor(np.ascontiguousarray(self._rays[v0:v1, u0:u1]))
        hit = scene.cast_rays(rays, nthreads=self.nthreads)
        # hits in front of the background: depth, part index, Lambert shading with a
        # light near the camera (one pass, capture.sim_shade)
        shade_hits(
            hit["t_hit"].numpy(),
            hit["primitive_ids"].numpy(),
            hit["primitive_normals"].numpy(),
            self._rays[v0:v1, u0:u1],
            self._inv_norm[v0:v1, u0:u1],
            depth,
            parts,
            color,
            lut,
            PART_INDEX["forearm"],
            _SKIN_BGR,
            _FOREARM_BGR,
        )

    def _noisy(self, depth: np.ndarray, k: int, sl: tuple[slice, slice]) -> np.ndarray:
        """Noisy uint16 depth of ``depth`` (the region ``sl`` of the image) with bank entry k."""
        assert self.noise is not None
        # noise growing with z^2; both pixels of a depth jump (> 25 mm) drop out with
        # probability edge_dropout (capture.sim_shade)
        out = np.empty(depth.shape, np.uint16)
        noisy_depth(
            np.ascontiguousarray(depth, np.float32),
            self._noise_bank[k][sl],
            self._drop_bank[k][sl],
            self.noise.sigma_mm_at_1m,
            self.noise.edge_dropout,
            out,
        )
        return out

    def _apply_noise(self, depth: np.ndarray, roi) -> np.ndarray:
        if self.noise is None:
            return np.round(depth).astype(np.uint16)
        k = int(self._rng.integers(len(self._noise_bank)))
        if self._bg_noisy[k] is None:
            full = (slice(None), slice(None))
            self._bg_noisy[k] = self._noisy(self._bg_depth, k, full)
        out = self._bg_noisy[k].copy()
        if roi is not None:
            u0, v0, u1, v1 = roi
            sl = (slice(max(v0 - 1, 0), v1), slice(max(u0 - 1, 0), u1))
            out[sl] = self._noisy(depth[sl], k, sl)
        return out

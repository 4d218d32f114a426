"""Per-pixel kernels of the simulated camera (numba): hit shading, depth sensor noise, stereo.

They replace chains of whole-array numpy operations (masks, ``where``, fancy indexing, a
temporary per step) by one pass over the rendered region, which is what keeps the renderer
above real time on one shared core.  The arithmetic is the one the numpy formulation did,
in the same float32 / float64 types.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["noisy_depth", "shade_hits", "stereo_readout"]


@nb.njit(cache=True)
def shade_hits(
    t_hit, primitive_ids, normals, rays, inv_norm, depth, parts, color, lut, forearm, skin, arm
):
    """Write the ray hits in front of the background into depth, parts and color (in place).

    Parameters (all over the same (H, W) region of the image)
    ----------
    t_hit : (H, W) float32 planar depth of the hit (inf: no hit)
    primitive_ids : (H, W) uint32 index of the hit element (triangle)
    normals : (H, W, 3) float32 hit normals
    rays : (H, W, 6) float32 rays (origin, direction with d_z = 1)
    inv_norm : (H, W) float32 1 / |direction|
    depth : (H, W) float32 background depth (mm), replaced where a hit is nearer
    parts : (H, W) uint8 part index (0 where nothing is hit)
    color : (H, W, 3) uint8 BGR, Lambert-shaded skin where hit
    lut : (G + 1,) uint8 part index of each element (last entry: none)
    forearm : int part index of the forearm (its own tone)
    skin, arm : (3,) float64 BGR tones
    """
    h, w = t_hit.shape
    n_lut = lut.shape[0] - 1
    for y in range(h):
        for x in range(w):
            t = t_hit[y, x]
            # invariant: pixels left of x on row y and rows above are final
            if not (np.isfinite(t) and t > 0 and t < depth[y, x]):
                parts[y, x] = lut[n_lut]
                continue
            part = lut[min(np.int64(primitive_ids[y, x]), n_lut)]
            parts[y, x] = part
            depth[y, x] = t
            cos = (
                abs(
                    normals[y, x, 0] * rays[y, x, 3]
                    + normals[y, x, 1] * rays[y, x, 4]
                    + normals[y, x, 2] * rays[y, x, 5]
                )
                * inv_norm[y, x]
            )
            lum = np.float32(0.35) + np.float32(0.65) * cos
            tone = arm if part == forearm else skin
            for c in range(3):
                v = tone[c] * np.float64(lum)
                color[y, x, c] = np.uint8(min(max(v, 0.0), 255.0))


@nb.njit(cache=True)
def noisy_depth(depth, bank, drop, sigma_mm_at_1m, edge_dropout, out):
    """out = uint16 depth (mm) with noise growing with z^2 and dropout at depth edges.

    depth, bank (unit normal noise), drop (uniform 0..1): (H, W) float32 of one region; a
    pixel on a jump of more than 25 mm to a 4-neighbour (inside the region) reads 0 when its
    ``drop`` is below ``edge_dropout``.
    """
    h, w = depth.shape
    sigma = np.float32(sigma_mm_at_1m)
    milli = np.float32(1e-3)
    for y in range(h):
        for x in range(w):
            d = depth[y, x]
            z = d * milli
            out[y, x] = np.uint16(np.rint(d + sigma * z * z * bank[y, x]))
    if edge_dropout > 0:
        for y in range(h):
            for x in range(w):
                # invariant: out[y, x] is the noisy reading; zero it on an unreliable edge
                if drop[y, x] >= edge_dropout:
                    continue
                d = depth[y, x]
                jump = (
                    (x + 1 < w and abs(depth[y, x + 1] - d) > 25)
                    or (x > 0 and abs(d - depth[y, x - 1]) > 25)
                    or (y + 1 < h and abs(depth[y + 1, x] - d) > 25)
                    or (y > 0 and abs(d - depth[y - 1, x]) > 25)
                )
                if jump:
                    out[y, x] = 0


@nb.njit(cache=True)
def stereo_readout(zz, near, lost, noise, holes, fb, noise_scale, step, q, max_disp, jump,
                   occlusion, out):  # fmt: skip
    """The stereo model's per-pixel steps after the window operations, in one pass per row.

    In (H, W) arrays of one window: ``zz`` float32 depth seen by the matcher (1e6 = nothing),
    ``near`` float32 its erosion by the fattening disc, ``lost`` bool thin parts lost,
    ``noise`` float32 unit matching noise, ``holes`` bool low-confidence blobs.  Scalars
    (float32): ``fb`` focal length x baseline, ``noise_scale`` disparity noise std, ``step``
    sub-pixel step, ``q`` matching px per output px, ``max_disp`` largest disparity, ``jump``
    depth edge.  Writes uint16 mm into ``out`` (0 = no reading): edge fattening (the nearer
    side bleeds into the farther one), disparity with noise and quantisation, invalid
    readings, the occlusion shadow (if ``occlusion``: the right camera sees pixel x at
    x - d, so a nearer pixel further right landing at or left of it hides it) and holes.
    Every step rounds to float32 as the whole-array float32 formulation does.
    """
    h, w = zz.shape
    big = np.float32(1e6)
    half = np.float32(0.5)
    d = np.empty(w, np.float32)
    bad = np.empty(w, np.bool_)
    for y in range(h):
        for x in range(w):
            z = zz[y, x]
            nr = near[y, x]
            if nr < np.float32(z - jump) and nr < big and not lost[y, x]:
                z = nr
            dv = np.float32(np.float32(fb / z) + np.float32(noise_scale * noise[y, x]))
            dv = np.float32(np.float32(np.rint(np.float32(dv / step))) * step)
            d[x] = dv
            bad[x] = lost[y, x] or z >= big or np.float32(dv * q) > max_disp or dv <= step
        run = np.float32(np.inf)  # smallest right-camera position of the pixels right of x
        for x in range(w - 1, -1, -1):
            xr = np.float32(np.float32(x) - (np.float32(0.0) if bad[x] else d[x]))
            hidden = occlusion and run < np.float32(xr - half)
            run = min(run, xr)
            if bad[x] or hidden or holes[y, x]:
                out[y, x] = 0
            else:
                v = np.float32(np.rint(np.float32(fb / d[x])))
                out[y, x] = np.uint16(min(max(v, np.float32(0.0)), np.float32(65535.0)))

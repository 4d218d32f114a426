"""Z-buffer rasteriser of the simulated hand's triangles (numba): depth, part and shading.

It draws the same picture as casting one ray per pixel centre through the triangles (open3d's
``RaycastingScene``, which ``capture.sim_render`` keeps as its reference path), in a fraction
of the time for meshes of a few thousand small triangles:

- a pixel ``(x, y)`` sees a triangle when its centre lies inside the triangle's projection
  (the ray through the pixel centre meets the triangle);
- the depth there is the planar depth of the triangle's plane along that ray: ``1 / z`` is
  linear in image coordinates over a planar triangle, so interpolating ``1 / z`` with the
  screen-space barycentric weights gives the ray caster's ``t_hit`` (rays with ``d_z = 1``)
  up to rounding;
- the nearest triangle wins (z-buffer), ties go to the first drawn;
- shading is the reference's: Lambert with a light at the camera, ``|n . d| / |d|`` for
  the triangle's unit face normal ``n`` and the ray direction ``d``.

Triangles with a vertex nearer than ``near`` (at or behind the camera) are not clipped here:
``raster_depth`` reports them and the caller renders that frame with the ray caster instead.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["hand_roi", "raster_depth", "shade_raster"]


@nb.njit(cache=True, inline="always")
def _tri_normal(verts, a, b, c):
    """(b - a) x (c - a) of triangle (a, b, c): its outward normal, unnormalised."""
    e1x = verts[b, 0] - verts[a, 0]
    e1y = verts[b, 1] - verts[a, 1]
    e1z = verts[b, 2] - verts[a, 2]
    e2x = verts[c, 0] - verts[a, 0]
    e2y = verts[c, 1] - verts[a, 1]
    e2z = verts[c, 2] - verts[a, 2]
    return e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x


@nb.njit(cache=True)
def hand_roi(verts, fx, fy, cx, cy, width, height, near):
    """Bounding box ``(u0, v0, u1, v1)`` (u1, v1 exclusive) of the projected vertices in front
    of ``near`` (mm), widened by 2 px left/up and 3 px right/down, clipped to the image;
    ``(0, 0, 0, 0)`` when nothing is in view."""
    umin, vmin, umax, vmax = np.inf, np.inf, -np.inf, -np.inf
    n = 0
    for i in range(verts.shape[0]):
        z = verts[i, 2]
        if not z > near:
            continue
        u = fx * verts[i, 0] / z + cx
        v = fy * verts[i, 1] / z + cy
        umin = min(umin, u)
        umax = max(umax, u)
        vmin = min(vmin, v)
        vmax = max(vmax, v)
        n += 1
    if n == 0:
        return 0, 0, 0, 0
    u0 = max(int(np.floor(umin)) - 2, 0)
    v0 = max(int(np.floor(vmin)) - 2, 0)
    u1 = min(int(np.ceil(umax)) + 3, width)
    v1 = min(int(np.ceil(vmax)) + 3, height)
    if u1 <= u0 or v1 <= v0:
        return 0, 0, 0, 0
    return u0, v0, u1, v1


@nb.njit(cache=True)
def raster_depth(verts, tris, fx, fy, cx, cy, u0, v0, zbuf, tri_id, near, cull):
    """Draw triangles into a z-buffer over the image region starting at pixel ``(u0, v0)``.

    Parameters
    ----------
    verts : (V, 3) float64 vertices, mm, camera frame
    tris : (T, 3) integer vertex indices
    fx, fy, cx, cy : float pinhole intrinsics (pixel centres at integer coordinates)
    u0, v0 : int image coordinates of the region's first pixel
    zbuf : (H, W) float32 planar depth, in/out (inf where nothing is drawn yet)
    tri_id : (H, W) int32 index of the visible triangle, in/out (-1: none)
    near : float triangles with a vertex at z <= near are not drawn
    cull : bool skip triangles facing away from the camera; right for closed meshes wound
        counter-clockwise seen from outside (``capture.sim_mesh``'s), whose nearest surface
        along any ray from outside faces the camera

    Returns the number of triangles not drawn because a vertex was nearer than ``near``
    while another was in front of it (0 means the picture is complete).
    """
    h, w = zbuf.shape
    nv = verts.shape[0]
    us = np.empty(nv)
    vs = np.empty(nv)
    iz = np.empty(nv)
    for i in range(nv):
        z = verts[i, 2]
        if z > near:
            iz[i] = 1.0 / z
            us[i] = fx * verts[i, 0] / z + cx - u0
            vs[i] = fy * verts[i, 1] / z + cy - v0
        else:
            iz[i] = -1.0
    skipped = 0
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        if iz[a] < 0 or iz[b] < 0 or iz[c] < 0:
            if iz[a] >= 0 or iz[b] >= 0 or iz[c] >= 0:
                skipped += 1
            continue
        if cull:
            # outward normal (b - a) x (c - a) against the line of sight to a
            nx, ny, nz = _tri_normal(verts, a, b, c)
            facing = nx * verts[a, 0] + ny * verts[a, 1] + nz * verts[a, 2]
            if facing >= 0.0:
                continue
        ax, ay, bx, by, cx_, cy_ = us[a], vs[a], us[b], vs[b], us[c], vs[c]
        area = (bx - ax) * (cy_ - ay) - (by - ay) * (cx_ - ax)
        if area == 0.0:
            continue
        inv_area = 1.0 / area
        x0 = max(int(np.ceil(min(ax, bx, cx_))), 0)
        x1 = min(int(np.floor(max(ax, bx, cx_))), w - 1)
        y0 = max(int(np.ceil(min(ay, by, cy_))), 0)
        y1 = min(int(np.floor(max(ay, by, cy_))), h - 1)
        if x1 < x0 or y1 < y0:
            continue
        za, zb, zc = iz[a], iz[b], iz[c]
        for y in range(y0, y1 + 1):
            py = float(y)
            for x in range(x0, x1 + 1):
                px = float(x)
                # barycentric weights of the pixel centre (signed areas over the total)
                wa = ((bx - px) * (cy_ - py) - (by - py) * (cx_ - px)) * inv_area
                wb = ((cx_ - px) * (ay - py) - (cy_ - py) * (ax - px)) * inv_area
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                inv_z = wa * za + wb * zb + wc * zc
                z = np.float32(1.0 / inv_z)
                if z < zbuf[y, x]:
                    zbuf[y, x] = z
                    tri_id[y, x] = t
    return skipped


@nb.njit(cache=True)
def shade_raster(
    zbuf, tri_id, verts, tris, tri_part, fx, fy, cx, cy, u0, v0, depth, parts, color, forearm,
    skin, arm,
):  # fmt: skip
    """Write the drawn pixels in front of the background into depth, parts and color (in place).

    ``zbuf``, ``tri_id``: the output of ``raster_depth`` over the region; ``depth`` (float32
    background depth, mm), ``parts`` (uint8), ``color`` (uint8 BGR): the same region of the
    image; ``tri_part`` (T,) uint8 part index per triangle; ``forearm`` the forearm's part
    index (its own tone ``arm``; the rest ``skin``, BGR float64).
    """
    h, w = zbuf.shape
    nt = tris.shape[0]
    # unit face normals, computed once per triangle that is seen
    normals = np.zeros((nt, 3))
    done = np.zeros(nt, np.bool_)
    for y in range(h):
        dy = (y + v0 - cy) / fy
        for x in range(w):
            t = tri_id[y, x]
            if t < 0:
                continue
            z = zbuf[y, x]
            if not z < depth[y, x]:
                continue
            if not done[t]:
                a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
                nx, ny, nz = _tri_normal(verts, a, b, c)
                s = np.sqrt(nx * nx + ny * ny + nz * nz)
                if s > 0:
                    normals[t, 0], normals[t, 1], normals[t, 2] = nx / s, ny / s, nz / s
                done[t] = True
            part = tri_part[t]
            parts[y, x] = part
            depth[y, x] = z
            dx = (x + u0 - cx) / fx
            inv_norm = 1.0 / np.sqrt(dx * dx + dy * dy + 1.0)
            cos = abs(normals[t, 0] * dx + normals[t, 1] * dy + normals[t, 2]) * inv_norm
            lum = 0.35 + 0.65 * cos
            tone = arm if part == forearm else skin
            for ch in range(3):
                v = tone[ch] * lum
                color[y, x, ch] = np.uint8(min(max(v, 0.0), 255.0))

"""Triangle meshes of the simulated hand: capsules per finger segment, a palm slab, a forearm.

Everything is in millimetres in the camera frame.  Meshes are grouped by part
so that a ray caster's geometry id is the part (see ``PART_NAMES``).
"""

from __future__ import annotations

from functools import lru_cache

import numba as nb
import numpy as np
from scipy.spatial import ConvexHull

from dbtools.fk import forward_kinematics, wrist_matrix
from dbtools.handmodel import (
    DEFAULT_MODEL,
    FOREARM_LENGTH,
    FOREARM_RADII,
    PALM_HALF_THICKNESS,
    HandModel,
)

PART_NAMES = ("background", "forearm", "palm", "thumb", "index", "middle", "ring", "little")
PART_INDEX = {n: i for i, n in enumerate(PART_NAMES)}


@lru_cache(maxsize=8)
def capsule_template(n_lon: int = 14, n_lat: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A unit sphere split at its equator, ready to be stretched into a capsule.

    Returns ``(unit, upper, tris)``: unit vectors (V, 3) with the capsule axis
    along +y, a boolean (V,) marking the upper hemisphere (moved by the length),
    and triangles (T, 3) uint32.  The equator ring is duplicated so that the
    cylinder between the two caps is made of real triangles.
    """
    # latitudes from the south pole to the north pole, the equator twice
    half = np.linspace(-np.pi / 2, 0.0, n_lat // 2 + 1)
    lats = np.concatenate([half, -half[::-1]])
    upper_ring = np.concatenate([np.zeros(len(half), bool), np.ones(len(half), bool)])
    lons = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    verts, upper = [], []
    for lat, up in zip(lats, upper_ring, strict=True):
        for lon in lons:
            verts.append((np.cos(lat) * np.cos(lon), np.sin(lat), np.cos(lat) * np.sin(lon)))
            upper.append(up)
    verts = np.array(verts)
    tris = []
    n_rings = len(lats)
    for i in range(n_rings - 1):
        for j in range(n_lon):
            a = i * n_lon + j
            b = i * n_lon + (j + 1) % n_lon
            c = a + n_lon
            d = b + n_lon
            tris += [(a, c, b), (b, c, d)]
    return verts, np.array(upper), np.array(tris, dtype=np.uint32)


@nb.njit(cache=True)
def _capsule_vertices(p0, p1, r0, r1, ref, ellipse, unit, upper, out):
    """Vertices of tapered capsules into ``out`` (S, V, 3): the template ``unit`` (V, 3) with
    its cross-section stretched by ``ellipse`` along x, scaled by r0 (lower half) or r1
    (upper half), the upper half moved by the length along y, then turned into the frame
    whose y is the axis p0 -> p1 and whose x is ``ref`` made orthogonal to it."""
    for s in range(p0.shape[0]):
        ax, ay, az = p1[s, 0] - p0[s, 0], p1[s, 1] - p0[s, 1], p1[s, 2] - p0[s, 2]
        length = np.sqrt(ax * ax + ay * ay + az * az)
        yx, yy, yz = ax / length, ay / length, az / length
        # first column: ref without its component along the axis
        rx, ry, rz = ref[s, 0], ref[s, 1], ref[s, 2]
        d = rx * yx + ry * yy + rz * yz
        xx, xy, xz = rx - d * yx, ry - d * yy, rz - d * yz
        nx = np.sqrt(xx * xx + xy * xy + xz * xz)
        if nx < 1e-6:  # ref along the axis: any perpendicular
            if abs(yx) < 0.9:
                rx, ry, rz = 1.0, 0.0, 0.0
            else:
                rx, ry, rz = 0.0, 0.0, 1.0
            d = rx * yx + ry * yy + rz * yz
            xx, xy, xz = rx - d * yx, ry - d * yy, rz - d * yz
            nx = np.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx / nx, xy / nx, xz / nx
        zx, zy, zz = xy * yz - xz * yy, xz * yx - xx * yz, xx * yy - xy * yx
        e = ellipse[s]
        for v in range(unit.shape[0]):
            r = r1[s] if upper[v] else r0[s]
            lx = unit[v, 0] * e * r
            ly = unit[v, 1] * r + (length if upper[v] else 0.0)
            lz = unit[v, 2] * r
            out[s, v, 0] = xx * lx + yx * ly + zx * lz + p0[s, 0]
            out[s, v, 1] = xy * lx + yy * ly + zy * lz + p0[s, 1]
            out[s, v, 2] = xz * lx + yz * ly + zz * lz + p0[s, 2]


@lru_cache(maxsize=64)
def _capsule_triangles(s: int) -> np.ndarray:
    """Triangles of S capsules built from the template (read-only, shared between calls)."""
    unit, _, tris = capsule_template()
    out = (tris[None] + (np.arange(s, dtype=np.uint32) * len(unit))[:, None, None]).reshape(-1, 3)
    out.flags.writeable = False
    return out


def capsules(
    p0: np.ndarray,
    p1: np.ndarray,
    r0: np.ndarray,
    r1: np.ndarray,
    ref: np.ndarray,
    ellipse: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (S*V, 3) and triangles of S tapered capsules from p0 to p1 (S, 3).

    ``ref`` (S, 3) orients the cross-section; ``ellipse`` (S,) stretches it along ``ref``.
    Triangles are wound counter-clockwise seen from outside; the triangle array is shared
    between calls with the same S (read-only).
    """
    unit, upper, _ = capsule_template()
    p0 = np.ascontiguousarray(p0, np.float64)
    s = len(p0)
    e = np.ones(s) if ellipse is None else np.ascontiguousarray(ellipse, np.float64)
    out = np.empty((s, len(unit), 3))
    _capsule_vertices(
        p0,
        np.ascontiguousarray(p1, np.float64),
        np.ascontiguousarray(r0, np.float64),
        np.ascontiguousarray(r1, np.float64),
        np.ascontiguousarray(ref, np.float64),
        e,
        unit,
        upper,
        out,
    )
    return out.reshape(-1, 3), _capsule_triangles(s)


@lru_cache(maxsize=8)
def palm_template(
    model: HandModel = DEFAULT_MODEL, thickness: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Palm slab in the hand frame: convex hull of the palm outline thickened along z
    (``thickness`` times the model's palm thickness)."""
    pts = model.palm_points
    h = PALM_HALF_THICKNESS * model.scale * thickness
    slab = np.vstack([pts + [0, 0, h], pts - [0, 0, h * 0.8]])
    hull = ConvexHull(slab)
    tris = hull.simplices.astype(np.uint32)
    # orient triangles outward
    centre = slab.mean(0)
    v = slab[tris]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = ((v.mean(1) - centre) * n).sum(1) < 0
    tris[flip] = tris[flip][:, ::-1]
    return slab, tris


def hand_meshes(
    pose: np.ndarray, model: HandModel = DEFAULT_MODEL, forearm_dir: np.ndarray | None = None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Meshes (vertices mm, triangles) per part name for one pose (27,), in the camera frame.

    ``forearm_dir`` is the unit vector from the wrist towards the elbow; by
    default it continues the hand backwards (the hand's -y axis).
    """
    pts = forward_kinematics(pose, model)
    m = wrist_matrix(pose)
    rw, t = m[:3, :3], m[:3, 3]
    out = {}
    slab, ptris = palm_template(model)
    out["palm"] = (slab @ rw.T + t, ptris)
    hand_x = rw[:, 0]
    for k, name in enumerate(("thumb", "index", "middle", "ring", "little")):
        chain = pts[4 * k : 4 * k + 4]
        radii = model.radii[k]
        ref = np.broadcast_to(np.cross(rw[:, 2], chain[1] - chain[0]) + 1e-9 * hand_x, (3, 3))
        out[name] = capsules(chain[:-1], chain[1:], radii[:, 0], radii[:, 1], np.array(ref))
    fdir = -rw[:, 1] if forearm_dir is None else np.asarray(forearm_dir, float)
    fdir = fdir / np.linalg.norm(fdir)
    s = model.scale
    p0 = (t + fdir * 10.0 * s)[None]
    p1 = (t + fdir * FOREARM_LENGTH * s)[None]
    out["forearm"] = capsules(
        p0,
        p1,
        np.array([FOREARM_RADII[0] * s]),
        np.array([FOREARM_RADII[1] * s]),
        hand_x[None],
        ellipse=np.array([1.3]),
    )
    return out

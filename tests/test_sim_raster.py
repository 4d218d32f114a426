"""The z-buffer rasteriser against the open3d ray caster it replaced, and its mesh/FK helpers."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from capture.sim_hand import SubjectHand
from capture.sim_mesh import capsule_template, capsules, hand_meshes
from capture.sim_motion import session_motion
from capture.sim_raster import hand_roi, raster_depth
from capture.sim_render import SimRenderer, _one_mesh
from capture.sim_stereo import StereoNoise
from dbtools.camera import Intrinsics
from dbtools.fk import forward_kinematics
from dbtools.handmodel import ANGLE_LOWER, ANGLE_UPPER, N_WRIST
from dbtools.refposes import reference_pose

# asymmetric camera: fx != fy, principal point off-centre, non-4:3 size
INTR = Intrinsics(600, 440, 470.0, 505.0, 290.3, 231.7)
HANDS = {"model": None, "subject": SubjectHand.random(1010)}
#: float32 relative precision times a margin for open3d's float32 intersection arithmetic
REL_TOL = 64 * float(np.finfo(np.float32).eps)


def _poses(n: int, seed: int = 3):
    m = session_motion(20.0, seed=seed)
    return [m.at(int(t)) for t in np.linspace(0, m.duration_ns, n)]


def _rays(intr: Intrinsics, roi) -> np.ndarray:
    u0, v0, u1, v1 = roi
    v, u = np.mgrid[v0:v1, u0:u1].astype(np.float32)
    rays = np.zeros(u.shape + (6,), np.float32)
    rays[..., 3] = (u - intr.cx) / intr.fx
    rays[..., 4] = (v - intr.cy) / intr.fy
    rays[..., 5] = 1.0
    return rays


def _boundary(labels: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood holds more than one label."""
    return maximum_filter(labels, 3) != minimum_filter(labels, 3)


@pytest.mark.parametrize("which", sorted(HANDS))
def test_zbuffer_depth_and_triangles_match_ray_casting(which):
    """Per pixel: the same coverage, the same depth to float precision where the same
    triangle is seen, and where another one is seen (a shared edge through the pixel
    centre), a depth inside both triangles' depth span."""
    hand = HANDS[which]
    n_px = n_cover = n_other = 0
    for pose, _, fd in _poses(10):
        meshes = hand.meshes(pose, fd) if hand else hand_meshes(pose, forearm_dir=fd)
        verts, tris, tri_part = _one_mesh(meshes)
        roi = hand_roi(verts, INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height, 1.0)
        u0, v0, u1, v1 = roi
        assert u1 > u0 and v1 > v0
        zbuf = np.full((v1 - v0, u1 - u0), np.inf, np.float32)
        tri_id = np.full(zbuf.shape, -1, np.int32)
        fx, fy, cx, cy = INTR.fx, INTR.fy, INTR.cx, INTR.cy
        assert raster_depth(verts, tris, fx, fy, cx, cy, u0, v0, zbuf, tri_id, 1.0, True) == 0
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32))
        )
        hit = scene.cast_rays(o3d.core.Tensor(_rays(INTR, roi)), nthreads=1)
        t_hit = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        ours, ref = np.isfinite(zbuf), np.isfinite(t_hit)
        assert (tri_id >= 0).tolist() == ours.tolist()
        n_px += int(ref.sum())
        # coverage differs only where a pixel centre lies on the silhouette
        n_cover += int((ours != ref).sum())
        assert not (ours != ref)[~_boundary(ref.astype(np.uint8))].any()
        both = ours & ref
        same = both & (tri_id == prim)
        np.testing.assert_allclose(zbuf[same], t_hit[same], rtol=REL_TOL, atol=0)
        other = both & ~same
        n_other += int(other.sum())
        for y, x in zip(*np.nonzero(other), strict=True):
            zs = verts[np.r_[tris[tri_id[y, x]], tris[prim[y, x]]], 2]
            eps = REL_TOL * zs.max()
            assert zs.min() - eps <= zbuf[y, x] <= zs.max() + eps
            assert zs.min() - eps <= t_hit[y, x] <= zs.max() + eps
    assert n_px > 50_000
    assert n_cover <= 1e-3 * n_px and n_other <= 1e-3 * n_px


def test_culling_back_faces_changes_nothing():
    """Every mesh is closed and wound outward, so the nearest surface always faces the camera."""
    hand = HANDS["subject"]
    for pose, _, fd in _poses(6, seed=5):
        verts, tris, _ = _one_mesh(hand.meshes(pose, fd))
        roi = hand_roi(verts, INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height, 1.0)
        u0, v0, u1, v1 = roi
        out = []
        for cull in (True, False):
            zbuf = np.full((v1 - v0, u1 - u0), np.inf, np.float32)
            tri_id = np.full(zbuf.shape, -1, np.int32)
            raster_depth(verts, tris, INTR.fx, INTR.fy, INTR.cx, INTR.cy, u0, v0, zbuf, tri_id,
                         1.0, cull)  # fmt: skip
            out.append(zbuf)
        np.testing.assert_array_equal(out[0], out[1])


def test_culling_is_not_a_no_op():
    """A triangle wound the other way round (facing away) is dropped, the same one kept."""
    verts = np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]])
    for tri, drawn in (([0, 2, 1], True), ([0, 1, 2], False)):
        zbuf = np.full((40, 40), np.inf, np.float32)
        tri_id = np.full(zbuf.shape, -1, np.int32)
        tris = np.array([tri])
        raster_depth(verts, tris, 100.0, 100.0, 20.0, 20.0, 0, 0, zbuf, tri_id, 1.0, True)
        # facing: (b - a) x (c - a) . a < 0  <=>  drawn
        a, b, c = verts[tris[0]]
        assert (np.cross(b - a, c - a) @ a < 0) == drawn
        assert np.isfinite(zbuf).any() == drawn
        if drawn:
            # a plane at z = 500 reads 500 everywhere it covers
            assert np.all(zbuf[np.isfinite(zbuf)] == 500.0)


@pytest.mark.parametrize("which", sorted(HANDS))
def test_renderer_raster_matches_raycast_frames(which):
    """Whole frames (noise off): part labels agree except next to a label change, depth (mm)
    within rounding, shading the same but for rounding and pixels on facet edges."""
    hand = HANDS[which]
    a = SimRenderer(INTR, seed=1, noise=None, hand=hand, caster="raster")
    b = SimRenderer(INTR, seed=1, noise=None, hand=hand, caster="raycast")
    n_hand = n_diff = 0
    for pose, _, fd in _poses(8, seed=7):
        fa, fb = a.render(pose, fd), b.render(pose, fd)
        assert fa.roi == fb.roi
        differ = fa.parts != fb.parts
        assert not differ[~_boundary(fb.parts)].any()
        n_diff += int(differ.sum())
        n_hand += int((fb.parts > 0).sum())
        hit = (fa.parts > 0) & ~differ
        assert np.abs(fa.depth.astype(int) - fb.depth)[hit].max() <= 1
        assert np.abs(fa.depth.astype(int) - fb.depth)[fb.parts == 0].max() == 0
        inner = hit & ~_boundary(fb.parts)
        dc = np.abs(fa.color.astype(int) - fb.color).max(-1)[inner]
        # float32 against float64 shading rounds apart by a level at most; more only where
        # a pixel centre on an edge between two facets was given the other facet
        assert (dc > 0).mean() < 1e-3 and (dc > 1).mean() < 2e-4
        np.testing.assert_array_equal(fa.color[fb.parts == 0], fb.color[fb.parts == 0])
    assert n_hand > 20_000 and n_diff <= 1e-3 * n_hand


def test_triangle_behind_the_camera_falls_back_to_ray_casting():
    """A forearm reaching behind the camera: the rasteriser reports the triangles it cannot
    draw and the renderer gives the ray caster's frame."""
    pose = reference_pose("open", wrist=np.r_[np.pi, 0, 0, 0, 0, 150.0])
    fd = np.array([0.0, 0.3, -1.0])
    verts, tris, _ = _one_mesh(hand_meshes(pose, forearm_dir=fd))
    assert verts[:, 2].min() < 0  # the elbow is behind the camera
    roi = hand_roi(verts, INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height, 1.0)
    u0, v0, u1, v1 = roi
    zbuf = np.full((v1 - v0, u1 - u0), np.inf, np.float32)
    tri_id = np.full(zbuf.shape, -1, np.int32)
    skipped = raster_depth(verts, tris, INTR.fx, INTR.fy, INTR.cx, INTR.cy, u0, v0, zbuf,
                           tri_id, 1.0, True)  # fmt: skip
    assert skipped > 0
    fa = SimRenderer(INTR, seed=1, noise=None).render(pose, fd)
    fb = SimRenderer(INTR, seed=1, noise=None, caster="raycast").render(pose, fd)
    assert (fa.parts > 0).sum() > 1000
    for name in ("depth", "color", "parts"):
        np.testing.assert_array_equal(getattr(fa, name), getattr(fb, name))


def test_frames_do_not_leak_into_each_other():
    """The renderer reuses one depth buffer: a frame after another equals a fresh render."""
    (p1, _, f1), (p2, _, f2) = _poses(2, seed=9)
    for kw in ({"noise": None}, {"stereo": StereoNoise(hole_fraction=0.0, sigma_disp_px=0.0)}):
        r = SimRenderer(INTR, seed=4, **kw)
        r.render(p1, f1)
        again = r.render(p2, f2)
        # (no matching noise, no holes: every bank entry gives the same stereo depth)
        want = SimRenderer(INTR, seed=4, **kw).render(p2, f2)
        np.testing.assert_array_equal(again.parts, want.parts)
        np.testing.assert_array_equal(again.color, want.color)
        np.testing.assert_array_equal(again.depth, want.depth)
        np.testing.assert_array_equal(r._depth, r._bg_depth)


def test_hand_roi_is_the_projected_bounding_box():
    rng = np.random.default_rng(2)
    verts = np.c_[rng.uniform(-150, 150, (300, 2)), rng.uniform(300, 900, 300)]
    verts[:5, 2] = -20.0  # behind the camera: left out
    uv = INTR.project(verts[5:])
    want = (
        max(int(np.floor(uv[:, 0].min())) - 2, 0),
        max(int(np.floor(uv[:, 1].min())) - 2, 0),
        min(int(np.ceil(uv[:, 0].max())) + 3, INTR.width),
        min(int(np.ceil(uv[:, 1].max())) + 3, INTR.height),
    )
    got = hand_roi(verts, INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height, 1.0)
    assert tuple(got) == want
    behind = verts.copy()
    behind[:, 2] = -np.abs(behind[:, 2])
    args = (INTR.fx, INTR.fy, INTR.cx, INTR.cy, INTR.width, INTR.height, 1.0)
    assert tuple(hand_roi(behind, *args)) == (0, 0, 0, 0)
    aside = verts[5:] + [5000.0, 0, 0]  # in front of the camera, out of the picture
    assert tuple(hand_roi(aside, *args)) == (0, 0, 0, 0)


def _capsules_numpy(p0, p1, r0, r1, ref, ellipse):
    """The capsule vertices written as whole-array numpy (rotation frames, then einsum)."""
    unit, upper, _ = capsule_template()
    y = (p1 - p0) / np.linalg.norm(p1 - p0, axis=1, keepdims=True)
    x = ref - (ref * y).sum(1, keepdims=True) * y
    bad = np.linalg.norm(x, axis=1) < 1e-6
    alt = np.where(np.abs(y[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]])
    x[bad] = (alt - (alt * y).sum(1, keepdims=True) * y)[bad]
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    frames = np.stack([x, y, np.cross(x, y)], axis=2)
    u = np.broadcast_to(unit, (len(p0),) + unit.shape).copy()
    u[:, :, 0] *= ellipse[:, None]
    local = u * np.where(upper[None], r1[:, None], r0[:, None])[:, :, None]
    local[:, :, 1] += upper[None] * np.linalg.norm(p1 - p0, axis=1)[:, None]
    return (np.einsum("sij,svj->svi", frames, local) + p0[:, None]).reshape(-1, 3)


def test_capsule_vertices_match_numpy_and_are_wound_outward():
    rng = np.random.default_rng(8)
    s = 7
    p0 = rng.normal(0, 50, (s, 3))
    p1 = p0 + rng.normal(0, 30, (s, 3))
    r0, r1 = rng.uniform(5, 12, s), rng.uniform(4, 10, s)
    ref = rng.normal(size=(s, 3))
    ref[2] = p1[2] - p0[2]  # along the axis: another perpendicular is taken
    ell = rng.uniform(1.0, 1.4, s)
    verts, tris = capsules(p0, p1, r0, r1, ref, ellipse=ell)
    np.testing.assert_allclose(verts, _capsules_numpy(p0, p1, r0, r1, ref, ell), atol=1e-9)
    v0, _ = capsules(p0, p1, r0, r1, ref)
    np.testing.assert_allclose(v0, _capsules_numpy(p0, p1, r0, r1, ref, np.ones(s)), atol=1e-9)
    # every non-degenerate triangle's (b - a) x (c - a) points away from its capsule's axis
    n_v = len(capsule_template()[0])
    tri = verts[tris]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    k = tris[:, 0] // n_v
    a, d = p0[k], (p1 - p0)[k]
    c = tri.mean(1)
    foot = a + np.clip(((c - a) * d).sum(1) / (d * d).sum(1), 0, 1)[:, None] * d
    real = np.linalg.norm(normal, axis=1) > 1e-9
    assert ((normal * (c - foot)).sum(1)[real] > 0).all()


def test_fk_of_a_few_poses_equals_the_batch_kernel():
    rng = np.random.default_rng(1)
    poses = np.zeros((200, 27))
    poses[:, N_WRIST:] = rng.uniform(ANGLE_LOWER, ANGLE_UPPER, (200, 21))
    poses[:, :3] = rng.normal(0, 1, (200, 3))
    poses[:, 3:6] = rng.normal(0, 100, (200, 3))
    batch = forward_kinematics(poses)  # the parallel kernel
    np.testing.assert_array_equal(forward_kinematics(poses[:3]), batch[:3])
    np.testing.assert_array_equal(forward_kinematics(poses[17]), batch[17])

"""Forward kinematics against answers derived by hand, and the model's invariants."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dbtools.fk import forward_kinematics
from dbtools.handmodel import (
    ANGLE_LOWER,
    ANGLE_UPPER,
    DEFAULT_MODEL,
    DOF_INDEX,
    DOF_NAMES,
    N_ANGLES,
    N_POINTS,
    N_POSE,
    POINT_INDEX,
    HandModel,
    within_limits,
)
from dbtools.refposes import REFERENCE_NAMES, reference_angles, reference_pose

M = DEFAULT_MODEL


def test_model_counts():
    assert (N_POSE, N_ANGLES, N_POINTS) == (27, 21, 20)
    assert len(set(DOF_NAMES)) == 27


def test_flat_hand_tips_at_summed_bone_lengths():
    pts = forward_kinematics(np.zeros(27))
    for k in range(5):
        base, tip = pts[4 * k], pts[4 * k + 3]
        assert np.linalg.norm(tip - base) == pytest.approx(M.lengths[k].sum(), abs=1e-9)
        # the chain is straight: every joint lies on the base->tip line
        d = (tip - base) / np.linalg.norm(tip - base)
        for j in (1, 2):
            v = pts[4 * k + j] - base
            assert np.linalg.norm(v - (v @ d) * d) < 1e-9
    assert np.allclose(pts[:, 2], 0.0)  # the flat hand lies in the palm plane
    # fingers point along +y, the thumb towards +x (right hand)
    assert pts[POINT_INDEX["middle_tip"], 1] > 150
    assert pts[POINT_INDEX["thumb_tip"], 0] > pts[POINT_INDEX["index_tip"], 0]


def test_mcp_flexion_90_points_finger_into_the_palm_normal():
    p = np.zeros(27)
    p[DOF_INDEX["index_mcp_flex"]] = np.pi / 2
    pts = forward_kinematics(p)
    mcp = pts[POINT_INDEX["index_mcp"]]
    cum = np.cumsum(M.lengths[1])
    for j, name in enumerate(("index_pip", "index_dip", "index_tip")):
        assert np.allclose(pts[POINT_INDEX[name]], mcp + [0, 0, cum[j]], atol=1e-9)


def test_pip_flexion_bends_only_distal_segments():
    p = np.zeros(27)
    p[DOF_INDEX["ring_pip_flex"]] = np.pi / 2
    flat = forward_kinematics(np.zeros(27))
    pts = forward_kinematics(p)
    pip = POINT_INDEX["ring_pip"]
    assert np.allclose(pts[pip], flat[pip])
    l2, l3 = M.lengths[3, 1], M.lengths[3, 2]
    assert np.allclose(pts[pip + 1], pts[pip] + [0, 0, l2])
    assert np.allclose(pts[pip + 2], pts[pip] + [0, 0, l2 + l3])


def test_abduction_spreads_away_from_middle():
    flat = forward_kinematics(np.zeros(27))
    for d, sign in (("index", +1), ("ring", -1), ("little", -1)):
        p = np.zeros(27)
        p[DOF_INDEX[f"{d}_mcp_abd"]] = np.deg2rad(15)
        tip = POINT_INDEX[f"{d}_tip"]
        assert sign * (forward_kinematics(p)[tip, 0] - flat[tip, 0]) > 10


def test_wrist_transform_matches_scipy_rotation():
    # deliberately asymmetric: rotation off every axis, translation in every axis
    rv = np.array([0.4, -1.1, 0.7])
    t = np.array([12.0, -34.0, 560.0])
    rng = np.random.default_rng(1)
    local = np.zeros(27)
    local[6:] = rng.uniform(ANGLE_LOWER, ANGLE_UPPER)
    world = local.copy()
    world[:3], world[3:6] = rv, t
    expect = Rotation.from_rotvec(rv).apply(forward_kinematics(local)) + t
    assert np.allclose(forward_kinematics(world), expect, atol=1e-9)


def test_segment_lengths_are_invariant_and_batches_match():
    rng = np.random.default_rng(2)
    poses = np.zeros((50, 27))
    poses[:, :3] = rng.normal(0, 1, (50, 3))
    poses[:, 3:6] = rng.normal(0, 100, (50, 3))
    poses[:, 6:] = rng.uniform(ANGLE_LOWER, ANGLE_UPPER, (50, 21))
    pts = forward_kinematics(poses)
    assert pts.shape == (50, 20, 3)
    seg = np.linalg.norm(np.diff(pts.reshape(50, 5, 4, 3), axis=2), axis=-1)
    assert np.allclose(seg, M.lengths[None], atol=1e-9)
    assert np.allclose(forward_kinematics(poses.reshape(5, 10, 27)).reshape(50, 20, 3), pts)
    assert np.allclose(forward_kinematics(poses[7]), pts[7])


def test_scale_scales_every_length():
    big = HandModel(scale=1.2)
    pts = forward_kinematics(np.zeros(27), big)
    assert np.allclose(pts, 1.2 * forward_kinematics(np.zeros(27)))
    with pytest.raises(ValueError):
        HandModel(scale=0.0)


def test_bad_shape_is_rejected():
    with pytest.raises(ValueError, match="27"):
        forward_kinematics(np.zeros(21))


def test_reference_poses_within_limits_and_distinct():
    angles = np.array([reference_angles(n) for n in REFERENCE_NAMES])
    assert within_limits(angles).all()
    fist, open_ = reference_angles("fist"), reference_angles("open")
    assert np.rad2deg(np.abs(fist - open_).mean()) > 30
    with pytest.raises(KeyError, match="unknown reference pose"):
        reference_pose("no-such-pose")


def test_fist_brings_tips_close_to_the_palm():
    fist = forward_kinematics(reference_pose("fist"))
    flat = forward_kinematics(np.zeros(27))
    for d in ("index", "middle", "ring", "little"):
        tip = POINT_INDEX[f"{d}_tip"]
        assert np.linalg.norm(fist[tip]) < 0.6 * np.linalg.norm(flat[tip])

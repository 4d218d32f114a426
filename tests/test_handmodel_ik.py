"""Inverse kinematics and the pose distance of SIG eq. (1)."""

import numpy as np
import pytest

from dbtools.fk import forward_kinematics
from dbtools.handmodel import ANGLE_LOWER, ANGLE_UPPER, DOF_INDEX, within_limits
from dbtools.ik import inverse_kinematics, inverse_kinematics_batch
from dbtools.posedist import angle_distance_deg, pose_distance, position_distance_mm
from dbtools.refposes import REFERENCE_NAMES, reference_pose


def _random_poses(n, seed):
    rng = np.random.default_rng(seed)
    p = np.zeros((n, 27))
    p[:, :3] = rng.normal(0, 0.8, (n, 3))
    p[:, 3:6] = rng.normal([0, 0, 500], 80, (n, 3))
    lo, hi = ANGLE_LOWER.copy(), ANGLE_UPPER.copy()
    hi = np.minimum(hi, np.deg2rad(80))  # stay away from the 90-degree gimbal of MCP flex/abd
    p[:, 6:] = rng.uniform(lo, hi, (n, 21))
    return p


def test_ik_of_fk_returns_the_pose():
    poses = _random_poses(25, 3)
    back, rms = inverse_kinematics_batch(forward_kinematics(poses))
    assert np.all(rms < 1e-6)
    assert np.allclose(back, poses, atol=1e-6)


@pytest.mark.parametrize("name", REFERENCE_NAMES[:12])
def test_ik_of_reference_poses(name):
    pose = reference_pose(name, wrist=np.array([2.0, -0.3, 0.5, -20, 35, 610]))
    back, rms = inverse_kinematics(forward_kinematics(pose))
    assert rms < 1e-6 and np.allclose(back, pose, atol=1e-6)


def test_ik_with_noise_stays_within_limits_and_near_truth():
    rng = np.random.default_rng(4)
    pose = _random_poses(1, 5)[0]
    pts = forward_kinematics(pose) + rng.normal(0, 1.0, (20, 3))
    back, rms = inverse_kinematics(pts)
    assert within_limits(back[6:])
    assert rms < 1.5  # about the noise level: the model cannot fit the noise
    assert position_distance_mm(forward_kinematics(back), forward_kinematics(pose)) < 2.0


def test_ik_respects_limits_for_impossible_input():
    pose = np.zeros(27)
    # hyperextension beyond the -5 deg limit: FK draws it, IK must not return it
    pose[DOF_INDEX["index_pip_flex"]] = np.deg2rad(-40)

    back, rms = inverse_kinematics(forward_kinematics(pose))
    assert within_limits(back[6:])
    assert back[DOF_INDEX["index_pip_flex"]] == pytest.approx(np.deg2rad(-5), abs=1e-6)
    assert rms > 1.0


def test_angle_distance_known_answer():
    a = np.zeros(27)
    b = a.copy()
    b[[6, 12, 20]] = np.deg2rad(10)
    assert angle_distance_deg(a, b) == pytest.approx(30 / 21)
    assert angle_distance_deg(a, a) == 0
    assert angle_distance_deg(a[6:], b[6:]) == pytest.approx(30 / 21)


def test_position_distance_known_answer_and_subsets():
    p = forward_kinematics(np.zeros(27))
    q = p.copy()
    q[3] += [3.0, 4.0, 0.0]  # thumb tip moved by 5 mm
    assert position_distance_mm(p, q) == pytest.approx(5 / 20)
    assert position_distance_mm(p, q, "fingertips") == pytest.approx(5 / 5)
    assert position_distance_mm(p.reshape(60), q.reshape(60), "root") == 0
    with pytest.raises(ValueError, match="unknown subset"):
        position_distance_mm(p, q, "knuckles")


def test_pose_distance_in_positions_is_symmetric():
    a, b = reference_pose("fist"), reference_pose("open")
    d1, d2 = pose_distance(a, b, "positions"), pose_distance(b, a, "positions")
    assert d1 == pytest.approx(d2) and d1 > 20
    with pytest.raises(ValueError):
        pose_distance(a, b, "quaternions")

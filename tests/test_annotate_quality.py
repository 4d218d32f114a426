"""Wrong-fit detection and the tracking fallback: flipped / rotated / forearm fits are flagged or replaced.

Simulated frames with known poses, and the real SR305 open-palm sequence (the
failure that motivated the checks: tracked fits that rotated or flipped
while every depth-based score still looked fine).
"""

from __future__ import annotations

import numpy as np
import pytest

from capture.sim_render import SensorNoise, SimRenderer
from dbtools.annotate.fit import FLAG_IMPLAUSIBLE, FitParams, HandFitter, pose_from_matrix
from dbtools.annotate.init import palm_centre_hand
from dbtools.annotate.quality import (
    MIN_SILHOUETTE_EVIDENCE,
    SilhouetteMap,
    outside_evidence,
    outside_fraction,
    tip_distances_mm,
)
from dbtools.annotate.refine import DEFAULT_REFINE
from dbtools.annotate.runner import Annotator
from dbtools.camera import Intrinsics
from dbtools.fk import forward_kinematics, wrist_matrix
from dbtools.refposes import reference_pose


def _pose():
    p = reference_pose("open").copy()
    p[:3] = [np.pi * 0.95, 0.15, -0.1]  # palm towards the camera, tilted off every axis
    p[3:6] = [-15.0, 35.0, 560.0]
    return p


def _rotated(pose, axis, deg):
    """The pose turned by ``deg`` about a hand-frame axis through the palm centre."""
    from scipy.spatial.transform import Rotation

    w = wrist_matrix(pose)
    c = palm_centre_hand(HandFitter(SimRenderer(noise=None).intrinsics).model)
    r = Rotation.from_rotvec(np.deg2rad(deg) * np.asarray(axis, float)).as_matrix()
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = c - r @ c
    return pose_from_matrix(w @ t, pose[6:])


@pytest.fixture(scope="module")
def frame():
    rend = SimRenderer(seed=11, noise=SensorNoise())
    pose = _pose()
    return rend, pose, rend.render(pose)


def test_true_pose_is_plausible_and_flips_and_rotations_are_not(frame):
    rend, pose, f = frame
    fitter = HandFitter(rend.intrinsics)
    good = fitter.evaluate(f.depth, pose)
    assert good.ok and good.outside < 0.03 and good.tip_out_mm < 5.0, good
    flipped = fitter.evaluate(
        f.depth, _rotated(pose, (0, 1, 0), 180)
    )  # palm <-> back: thumb on the other side
    turned = fitter.evaluate(f.depth, _rotated(pose, (0, 0, 1), 40))  # rotated in the palm plane
    for bad in (flipped, turned):
        assert bad.flags & FLAG_IMPLAUSIBLE, bad
        assert bad.outside > good.outside + 0.05
        assert bad.score < good.score


def test_tracking_from_a_wrong_previous_pose_falls_back_to_the_search(frame):
    rend, pose, f = frame
    fitter = HandFitter(rend.intrinsics)
    truth = forward_kinematics(pose)
    for wrong in (_rotated(pose, (0, 1, 0), 180), _rotated(pose, (0, 0, 1), 70)):
        res = fitter.fit(f.depth, pose[6:], prev=wrong)
        assert res.ok and res.init != "previous", res
        assert np.linalg.norm(res.joints - truth, axis=1).mean() < 5.0
    # a good previous pose is kept (no search)
    near = pose.copy()
    near[3:6] += [5.0, -4.0, 6.0]
    res = fitter.fit(f.depth, pose[6:], prev=near)
    assert res.init == "previous" and res.hypotheses == 1
    # the periodic re-check runs the search too; the answer stays on the hand
    chk = fitter.fit(f.depth, pose[6:], prev=near, search=True)
    assert chk.hypotheses > 1 and np.linalg.norm(chk.joints - truth, axis=1).mean() < 3.0


def test_fit_on_the_forearm_end_ranks_below_the_hand(frame):
    """The hand model laid on the forearm (fingers towards the elbow) explains less of the cloud."""
    rend, pose, f = frame
    fitter = HandFitter(rend.intrinsics)
    good = fitter.evaluate(f.depth, pose)
    arm = _rotated(pose, (0, 0, 1), 180)  # same palm plane, fingers pointing back along the arm
    w = wrist_matrix(arm)
    w[:3, 3] += wrist_matrix(pose)[:3, :3] @ np.array([0.0, -170.0, 0.0])  # slid onto the forearm
    bad = fitter.evaluate(f.depth, pose_from_matrix(w, pose[6:]))
    assert bad.support < 0.8 * good.support
    assert bad.score * np.sqrt(bad.support / good.support) < good.score


def test_tip_distance_counts_free_space_only():
    intr = Intrinsics(64, 48, 60.0, 62.0, 31.0, 23.0)
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 10:35] = 1  # the other tips project to the principal point (31, 23): inside
    sil = SilhouetteMap.from_full(mask, 1)
    depth = np.where(mask > 0, 500.0, 0.0)
    joints = np.zeros((20, 3))
    joints[:, 2] = 500.0
    joints[3, :2] = (
        (np.array([45.0, 20.0]) - [31.0, 23.0]) * 500.0 / [60.0, 62.0]
    )  # thumb tip at u=45: 11 px out
    d = tip_distances_mm(joints, sil, intr, depth, 15.0)
    assert d[0] == pytest.approx(11 * 500 / 60.0, rel=0.1) and np.all(d[1:] == 0)
    depth[:, 40:50] = 505.0  # something at the tip's depth there: a finger the segmentation missed
    assert tip_distances_mm(joints, sil, intr, depth, 15.0)[0] == 0


SR305 = "20210326-230536"
SR_INTR = Intrinsics(640, 480, 476.007, 476.007, 313.683, 242.755)


def test_sr305_open_palm_every_frame_converges_and_wrong_tracks_are_replaced(shared_data):
    import cv2

    folder = shared_data / "sr305-depth" / SR305
    files = sorted(folder.glob("*.png"), key=lambda p: int(p.stem))
    if not files:
        pytest.skip(f"no frames in {folder}")
    ann = Annotator(SR_INTR, params=FitParams(refine=DEFAULT_REFINE), depth_scale_mm=0.125)
    ang = reference_pose("open")[6:]
    fits = {}
    for f in files:
        r = ann.annotate(cv2.imread(str(f), cv2.IMREAD_UNCHANGED), ang)
        assert r.ok, (f.name, r.message)
        assert r.explained > 0.9, (f.name, r.explained)  # a hand laid on the torso explained 0.73
        fits[f.stem] = r
    # frame 150 tracked from frame 130's pose (0.67 s earlier, the hand has turned): not kept as is
    d150 = cv2.imread(str(folder / "150.png"), cv2.IMREAD_UNCHANGED)
    fitter = HandFitter(SR_INTR, depth_scale_mm=0.125)
    stale = fitter.evaluate(d150, fits["130"].pose)
    assert stale.flags & FLAG_IMPLAUSIBLE
    res = fitter.fit(d150, ang, prev=fits["130"].pose)
    assert not res.flags & FLAG_IMPLAUSIBLE
    assert (
        np.linalg.norm(res.joints[0] - fits["150"].joints[0]) < 25.0
    )  # same thumb base as the sequence's
    # a palm/back flip of a good fit is flagged
    assert (
        fitter.evaluate(d150, _rotated(fits["150"].pose, (0, 1, 0), 180)).flags & FLAG_IMPLAUSIBLE
    )


# ---------------------------------------------------------------- missing depth outside the hand


def test_outside_evidence_counts_free_space_only_where_the_camera_sees_it():
    intr = Intrinsics(64, 48, 60.0, 62.0, 31.0, 23.0)
    z = np.full(8, 600.0)
    dist = np.array([0.0, 0.5, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0])  # px; 3 px = 30 mm at 600 mm
    obs = np.array([0.0, 0.0, 605.0, 900.0, 0.0, 0.0, 400.0, 0.0])
    hole = np.array([5.0, 5.0, 0.0, 0.0, 1.0, 6.0, 0.0, 1.5])
    ev = outside_evidence(dist, z, obs, hole, intr, 6.0, 15.0, 1.5)
    # on the silhouette (with or without a reading); outside: a missed finger, the background
    # behind, a missing reading beside readings (unknown), deep inside a no-reading area
    # (free), an occluder in front (unknown), a missing reading exactly at the bound (unknown)
    np.testing.assert_array_equal(ev, [1, 1, 1, -1, 0, -1, 0, 0])
    # hole_px_max 0: every missing reading outside is free space, as before
    np.testing.assert_array_equal(
        outside_evidence(dist, z, obs, hole, intr, 6.0, 15.0, 0.0), [1, 1, 1, -1, -1, -1, 0, -1]
    )
    with pytest.raises(ValueError, match="alike"):
        outside_evidence(dist, z, obs, hole[:-1], intr, 6.0, 15.0, 1.5)


def test_outside_fraction_ignores_unknowns_down_to_the_evidence_floor():
    on = np.array([True] * 9 + [False])
    free = ~on
    assert outside_fraction(on, free) == pytest.approx(0.1)
    pad = np.zeros(3, bool)  # a few unknown samples do not move it ...
    assert outside_fraction(np.r_[on, pad], np.r_[free, pad]) == pytest.approx(0.1)
    # ... a fit mostly over unknown pixels is not confirmed by the few samples it has
    n = 40
    pad = np.zeros(n - 10, bool)
    got = outside_fraction(np.r_[on, pad], np.r_[free, pad])
    assert got == pytest.approx(1 - 9 / (MIN_SILHOUETTE_EVIDENCE * n))
    assert outside_fraction(np.r_[on, pad], np.r_[free, pad], 0.0) == pytest.approx(0.1)
    assert outside_fraction(np.zeros(4, bool), np.zeros(4, bool)) == 1.0
    assert outside_fraction(np.zeros(0, bool), np.zeros(0, bool)) == 1.0
    with pytest.raises(ValueError, match="both"):
        outside_fraction(np.ones(3, bool), np.ones(3, bool))


def test_holes_measure_the_depth_into_a_no_reading_area():
    depth = np.full((20, 30), 700.0)
    depth[5:15, 3:6] = 0  # a 3 px wide lost part
    depth[:, 15:] = 0  # a wide area without readings (beyond the sensor's range)
    sil = SilhouetteMap.from_full(depth > 0, 1)
    h = sil.holes(depth)
    assert h[depth > 0].max() == 0
    np.testing.assert_allclose(h[10, 2:7], [0, 1, 2, 1, 0])  # pixel centre to pixel centre
    assert h[5, 3] == 1.0 and h[10, 25] == 11.0
    assert sil.holes(depth) is h  # once per frame


def test_tip_over_a_lost_fingertip_is_not_counted_outside():
    """A stereo camera loses a fingertip (the last 16 px of a 2 px finger read 0): the model's
    tip there, or a pixel beside it over the background, is not the lost length outside; a tip
    over the background far from anything the camera might have lost is."""
    intr = Intrinsics(64, 48, 60.0, 62.0, 31.0, 23.0)
    depth = np.full((48, 64), 1500.0)  # the background, read
    depth[20:40, 30:32] = 500.0  # the finger that is seen, 2 px wide
    depth[4:20, 30:32] = 0  # its lost tip: every pixel touches a reading
    mask = (depth > 0) & (depth < 1000)
    sil = SilhouetteMap.from_full(mask, 1)
    joints = np.zeros((20, 3))
    joints[:, 2] = 500.0
    joints[:, :2] = (np.array([31.0, 30.0]) - [31.0, 23.0]) * 500.0 / [60.0, 62.0]  # on the finger

    def at(u, v):
        j = joints.copy()
        j[3, :2] = (np.array([u, v]) - [31.0, 23.0]) * 500.0 / [60.0, 62.0]
        return tip_distances_mm(j, sil, intr, depth, 15.0, 1.5)[0]

    px = 500.0 / 60.0
    assert at(31.0, 6.0) == 0.0  # on the lost tip
    assert at(32.0, 6.0) == pytest.approx(px, rel=0.05)  # a pixel beside it, over the background
    assert at(50.0, 6.0) > 15 * px  # far from the finger, over the background
    # without the hole bound every missing reading is free space: the lost length counts
    j = joints.copy()
    j[3, :2] = (np.array([31.0, 6.0]) - [31.0, 23.0]) * 500.0 / [60.0, 62.0]
    assert tip_distances_mm(j, sil, intr, depth, 15.0, 0.0)[0] > 12 * px


STEREO_INTR = Intrinsics.default(320, 240)  # the demo's camera


def _far_open(subject: int, z_mm: float):
    from capture.sim_hand import SubjectHand
    from capture.sim_stereo import StereoNoise

    hand = SubjectHand.random(subject)
    rend = SimRenderer(STEREO_INTR, seed=subject, noise=None, stereo=StereoNoise(), hand=hand)
    pose = reference_pose("open").copy()
    pose[:3] = [np.pi * 0.95, 0.15, -0.1]
    pose[3:6] = [-15.0, 30.0, z_mm]
    return pose, hand.model, rend.render(pose)


def _shifted(pose, hand_mm):
    w = wrist_matrix(pose)
    w[:3, 3] += w[:3, :3] @ np.asarray(hand_mm, float)
    return pose_from_matrix(w, pose[6:])


@pytest.mark.parametrize("subject,z_mm", [(5, 900.0), (6, 900.0), (7, 850.0)])
def test_far_stereo_open_hands_right_fits_plausible_wrong_ones_flagged(subject, z_mm):
    """OAK-like stereo loses the fingertips of an open hand at 850-900 mm (thinner than the
    matching window).  Counted as free space they made right fits (of subjects whose hands
    differ from the model) implausible; unknown now, the right fit passes, and fits shifted by
    2 cm, turned by 40 degrees in the palm plane or flipped palm/back stay implausible."""
    pose, true_model, f = _far_open(subject, z_mm)
    fitter = HandFitter(STEREO_INTR)
    r = fitter.fit(f.depth, pose[6:])
    err = np.linalg.norm(r.joints - forward_kinematics(pose, true_model), axis=1).mean()
    assert err < 12.0, err  # the right hand, the right way round
    assert not r.flags & FLAG_IMPLAUSIBLE, (r.outside, r.tip_out_mm, r.message)
    assert r.outside < 0.1, r.outside
    for wrong in (
        _shifted(r.pose, [20.0, 0, 0]),
        _shifted(r.pose, [-20.0, 0, 0]),
        _shifted(r.pose, [0, 20.0, 0]),
        _rotated(r.pose, (0, 0, 1), 40),
        _rotated(r.pose, (0, 0, 1), -40),
        _rotated(r.pose, (0, 1, 0), 180),
    ):
        bad = fitter.evaluate(f.depth, wrong)
        assert bad.flags & FLAG_IMPLAUSIBLE, (bad.outside, bad.tip_out_mm, bad.message)
        assert bad.outside > r.outside + 0.05


def test_wrong_fits_over_sparse_depth_are_not_passed_on_few_samples():
    """Outside the hand only one pixel in nine reads (a dark, low-texture background): every
    missing reading there lies beside a reading and is unknown, so a wrong fit has a third of
    its surface over unknown pixels.  The evidence floor keeps it implausible; the right fit
    stays plausible."""
    from capture.sim_hand import SubjectHand
    from capture.sim_stereo import StereoNoise

    rend = SimRenderer(
        STEREO_INTR, seed=5, noise=None, stereo=StereoNoise(), hand=SubjectHand.random(5)
    )
    pose = reference_pose("open").copy()
    pose[:3] = [np.pi * 0.95, 0.15, -0.1]
    pose[3:6] = [-15.0, 30.0, 650.0]
    f = rend.render(pose)
    sparse = f.depth.copy()
    keep = np.zeros(sparse.shape, bool)
    keep[::3, ::3] = True
    sparse[(f.parts < 2) & ~keep] = 0
    fitter = HandFitter(STEREO_INTR)
    right = fitter.evaluate(sparse, pose)
    assert not right.flags & FLAG_IMPLAUSIBLE and right.outside < 0.05, right.outside
    for wrong in (
        _rotated(pose, (0, 0, 1), 40),
        _rotated(pose, (0, 0, 1), -40),
        _rotated(pose, (0, 1, 0), 180),
    ):
        bad = fitter.evaluate(sparse, wrong)
        assert bad.flags & FLAG_IMPLAUSIBLE and bad.outside > 0.15, (bad.outside, bad.message)


def test_sr305_missing_depth_beyond_range_is_free_space(shared_data):
    """The SR305 reads 0 beyond its range, behind the hand and between its spread fingers: no
    reading deep inside such an area is free space.  Every tracked fit of the open-palm
    sequence stays plausible, and its flipped, turned and shifted versions implausible."""
    import cv2

    folder = shared_data / "sr305-depth" / SR305
    files = sorted(folder.glob("*.png"), key=lambda p: int(p.stem))
    if not files:
        pytest.skip(f"no frames in {folder}")
    ann = Annotator(SR_INTR, params=FitParams(refine=DEFAULT_REFINE), depth_scale_mm=0.125)
    fitter = HandFitter(SR_INTR, depth_scale_mm=0.125)
    ang = reference_pose("open")[6:]
    for path in files:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        r = ann.annotate(raw, ang)
        assert not r.flags & FLAG_IMPLAUSIBLE, (path.name, r.message)
        for wrong in (
            _rotated(r.pose, (0, 1, 0), 180),
            _rotated(r.pose, (0, 0, 1), 40),
            _rotated(r.pose, (0, 0, 1), -40),
            _shifted(r.pose, [0, 20.0, 0]),
        ):
            bad = fitter.evaluate(raw, wrong)
            assert bad.flags & FLAG_IMPLAUSIBLE, (path.name, bad.outside, bad.message)

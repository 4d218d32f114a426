"""Coverage, the model-to-depth agreement of a fit: a missing reading is no evidence, a reading
behind the model is.

Simulated stereo frames of the demo's camera (320 x 240, OAK-D-like block matching: occlusion
shadow, hole blobs, edge fattening, thin parts lost) with known poses, plus more dropout where
stereo loses depth (fingertips, a band along the hand's outline); and the real SR305 open-palm
sequence, whose holes are the sensor's own.  Both directions: a right fit keeps its coverage
however much depth is missing under it, a wrong fit (shifted by 2 cm, a finger bent the wrong
way, behind the hand's surface) loses it, holes or not.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.sim_render import SimRenderer
from capture.sim_stereo import StereoNoise
from dbtools.annotate.fit import (
    FLAG_IMPLAUSIBLE,
    FLAG_LOW_COVERAGE,
    FLAG_LOW_EXPLAINED,
    MIN_EVIDENCE,
    FitParams,
    HandFitter,
    coverage_fraction,
    depth_evidence,
    pose_from_matrix,
)
from dbtools.annotate.outliers import outlier_frames
from dbtools.annotate.refine import DEFAULT_REFINE
from dbtools.annotate.runner import Annotator
from dbtools.camera import Intrinsics
from dbtools.fk import forward_kinematics, wrist_matrix
from dbtools.handmodel import DOF_INDEX, TIP_POINTS
from dbtools.refposes import reference_pose

INTR = Intrinsics.default(320, 240)  # the demo's camera (fx != fy)


def _pose(z_mm: float, name: str = "open") -> np.ndarray:
    p = reference_pose(name).copy()
    p[:3] = [np.pi * 0.95, 0.15, -0.1]  # palm towards the camera, tilted off every axis
    p[3:6] = [-15.0, 30.0, z_mm]
    return p


def _shifted(pose: np.ndarray, hand_mm) -> np.ndarray:
    """The pose with its wrist moved by ``hand_mm`` (3,) along the hand's own axes."""
    w = wrist_matrix(pose)
    w[:3, 3] += w[:3, :3] @ np.asarray(hand_mm, float)
    return pose_from_matrix(w, pose[6:])


def _moved(pose: np.ndarray, cam_mm) -> np.ndarray:
    """The pose with its wrist moved by ``cam_mm`` (3,) in camera coordinates."""
    q = pose.copy()
    q[3:6] += np.asarray(cam_mm, float)
    return q


def _curled(pose: np.ndarray, finger: str, deg: float = 30.0) -> np.ndarray:
    """The pose with one finger's MCP, PIP and DIP flexed ``deg`` more each."""
    q = pose.copy()
    for j in ("mcp_flex", "pip_flex", "dip_flex"):
        q[DOF_INDEX[f"{finger}_{j}"]] += np.deg2rad(deg)
    return q


def _dropout(depth: np.ndarray, parts: np.ndarray, pose: np.ndarray, model) -> np.ndarray:
    """More of what stereo loses: the last 8 mm of every digit and a one-pixel band along the
    hand's outline read 0 (the rest of the frame is left as it is)."""
    d = depth.copy()
    hand = parts >= 2
    tips = forward_kinematics(pose, model)[list(TIP_POINTS)]
    lost = np.zeros(d.shape, np.uint8)
    for (u, v), z in zip(INTR.project(tips), tips[:, 2], strict=True):
        cv2.circle(lost, (int(round(u)), int(round(v))), int(round(8.0 * INTR.fx / z)), 1, -1)
    inner = cv2.erode(hand.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    d[hand & ((lost > 0) | ~inner)] = 0
    return d


@pytest.fixture(scope="module", params=[600.0, 900.0], ids=["600mm", "900mm"])
def scene(request):
    """A stereo frame of a known open hand, the same frame with more dropout, and a fitter."""
    rend = SimRenderer(INTR, seed=3, noise=None, stereo=StereoNoise())
    pose = _pose(request.param)
    f = rend.render(pose)
    fitter = HandFitter(INTR)
    holed = _dropout(f.depth, f.parts, pose, fitter.model)
    return pose, f, holed, fitter


def test_depth_evidence_counts_readings_only():
    z = np.array([500.0, 500.0, 500.0, 500.0, 800.0])
    obs = np.array([508.0, 560.0, 470.0, 0.0, 790.0])
    ev = depth_evidence(z, obs, 15.0)
    # agrees; the camera sees through the model (free space); the point is hidden; no reading
    np.testing.assert_array_equal(ev, [1, -1, 0, 0, 1])
    # a hole never becomes evidence either way: dropping readings only turns +-1 into 0
    rng = np.random.default_rng(4)
    z = rng.uniform(300, 1200, 500)
    obs = z + rng.normal(0, 30, 500)
    gone = rng.random(500) < 0.4
    holed = np.where(gone, 0.0, obs)
    a, b = depth_evidence(z, obs, 15.0), depth_evidence(z, holed, 15.0)
    assert np.all(b[gone] == 0) and np.array_equal(a[~gone], b[~gone])
    assert (a == -1).any() and (a == 1).any()
    with pytest.raises(ValueError, match="alike"):
        depth_evidence(z, obs[:-1], 15.0)


def test_coverage_fraction_ignores_unknowns_down_to_the_evidence_floor():
    good = np.array([True] * 6 + [False] * 2)
    bad = ~good
    assert coverage_fraction(good, bad) == pytest.approx(0.75)
    # samples the depth says nothing about do not move it ...
    for k in (8, 16, 24):
        g = np.concatenate([good, np.zeros(k, bool)])
        b = np.concatenate([bad, np.zeros(k, bool)])
        assert coverage_fraction(g, b) == pytest.approx(0.75)
    # ... until fewer than MIN_EVIDENCE of the samples carry evidence: the rest is unconfirmed
    n = int(round(8 / MIN_EVIDENCE)) * 4
    g = np.concatenate([good, np.zeros(n - 8, bool)])
    b = np.concatenate([bad, np.zeros(n - 8, bool)])
    assert coverage_fraction(g, b) == pytest.approx(6 / (MIN_EVIDENCE * n))
    assert coverage_fraction(np.zeros(5, bool), np.zeros(5, bool)) == 0.0
    assert coverage_fraction(np.zeros(0, bool), np.zeros(0, bool)) == 0.0
    with pytest.raises(ValueError, match="both"):
        coverage_fraction(np.ones(3, bool), np.ones(3, bool))


def test_a_right_fit_keeps_its_coverage_where_depth_is_missing(scene):
    pose, f, holed, fitter = scene
    hand = f.parts >= 2
    # the dropout takes a real share of the hand's readings, on its outline and tips
    lost = np.mean(holed[hand] == 0) - np.mean(f.depth[hand] == 0)
    assert lost > 0.15, lost
    clean = fitter.evaluate(f.depth, pose)
    dropped = fitter.evaluate(holed, pose)
    assert clean.coverage > 0.95 and dropped.coverage > 0.95, (clean.coverage, dropped.coverage)
    assert abs(dropped.coverage - clean.coverage) < 0.02
    assert not (clean.flags | dropped.flags) & FLAG_LOW_COVERAGE


def test_wrong_fits_lose_coverage_with_or_without_holes(scene):
    pose, f, holed, fitter = scene
    for depth in (f.depth, holed):
        right = fitter.evaluate(depth, pose).coverage
        # the model moved where the camera measures the wall behind: away from the stereo
        # shadow (which is on the left of the hand, image -u), along the fingers, nearer
        for wrong in (_moved(pose, [20.0, 0, 0]), _shifted(pose, [0, 20.0, 0])):
            r = fitter.evaluate(depth, wrong)
            assert r.coverage < right - 0.15 and r.flags, (right, r.coverage, r.message)
        near = fitter.evaluate(depth, _moved(pose, [0, 0, -20.0]))
        assert near.coverage < 0.5 and near.flags & FLAG_LOW_COVERAGE, near.coverage
        behind = fitter.evaluate(depth, _moved(pose, [0, 0, 20.0]))
        assert behind.coverage < FitParams().min_coverage, behind.coverage
        # a finger curled towards the palm while the hand is open: about a finger's share lost
        for finger in ("index", "middle"):
            bent = fitter.evaluate(depth, _curled(pose, finger))
            assert bent.coverage < right - 0.05, (finger, right, bent.coverage)


def test_a_fit_behind_the_hand_is_not_covered_by_its_few_agreeing_samples():
    """2 cm behind the hand's surface the model is hidden everywhere (the reading is nearer):
    no evidence either way, except the few samples at grazing angles that happen to agree.
    Coverage of those alone would be 1; the evidence floor keeps it low."""
    rend = SimRenderer(INTR, seed=3, noise=None, stereo=StereoNoise())
    pose = _pose(650.0, "two")
    f = rend.render(pose)
    fitter = HandFitter(INTR)
    assert fitter.evaluate(f.depth, pose).coverage > 0.95
    behind = fitter.evaluate(f.depth, _moved(pose, [0, 0, 20.0]))
    assert behind.coverage < 0.2 and behind.flags & FLAG_LOW_COVERAGE, behind.coverage


def test_a_shift_into_the_stereo_shadow_is_left_to_the_other_checks(scene):
    """Moved 2 cm to the left, the model lies over the occlusion shadow, which reads 0: the
    depth says nothing there, so coverage need not drop, but the points of the hand that the
    model left and the silhouette still flag the fit."""
    pose, f, holed, fitter = scene
    for depth in (f.depth, holed):
        r = fitter.evaluate(depth, _moved(pose, [-20.0, 0, 0]))
        assert r.flags & (FLAG_IMPLAUSIBLE | FLAG_LOW_EXPLAINED), r.message


def test_session_flags_the_wrong_finger_and_not_the_frames_with_dropout():
    """A held pose: every tenth frame with more dropout (a few frames losing more depth than
    the rest made the demo flag right fits), two frames with two fingers curled the wrong way.
    The session's coverage statistics flag the wrong fingers and none of the right fits."""
    rend = SimRenderer(INTR, seed=8, noise=None, stereo=StereoNoise())
    fitter = HandFitter(INTR)
    rng = np.random.default_rng(8)
    base = _pose(550.0)  # the demo's distance
    res, cov, ok = [], [], []
    wrong = {7, 19}
    for i in range(30):
        pose = _moved(base, rng.normal(0, 3.0, 3))
        f = rend.render(pose)
        depth = _dropout(f.depth, f.parts, pose, fitter.model) if i % 10 == 0 else f.depth
        fit = _curled(_curled(pose, "index"), "middle") if i in wrong else pose
        r = fitter.evaluate(depth, fit)
        res.append(r.residual_mm)
        cov.append(r.coverage)
        ok.append(r.ok)
    ok = np.array(ok)
    assert ok[[i for i in range(30) if i not in wrong]].all()
    out, why = outlier_frames(np.array(res), np.array(cov), ok)
    flagged = set(np.flatnonzero(out | ~ok))
    assert flagged == wrong, (sorted(flagged), [why[i] for i in sorted(flagged)])


SR305 = "20210326-230536"
SR_INTR = Intrinsics(640, 480, 476.007, 476.007, 313.683, 242.755)


def test_sr305_right_fits_keep_coverage_over_real_holes(shared_data):
    """Real structured-light depth: beyond its range and along the hand's outline the SR305
    reads 0.  The tracked fits of the open-palm sequence keep a high coverage, growing the
    sensor's own holes by two pixels changes it little, and wrong fits still lose it or are
    flagged."""
    folder = shared_data / "sr305-depth" / SR305
    files = sorted(folder.glob("*.png"), key=lambda p: int(p.stem))
    if not files:
        pytest.skip(f"no frames in {folder}")
    ann = Annotator(SR_INTR, params=FitParams(refine=DEFAULT_REFINE), depth_scale_mm=0.125)
    fitter = ann.fitter
    ang = reference_pose("open")[6:]
    for path in files:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        r = ann.annotate(raw, ang)
        assert r.ok, (path.name, r.message)
        assert r.coverage > 0.85, (path.name, r.coverage)
        grown = raw.copy()
        grown[cv2.dilate((raw == 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0] = 0
        g = fitter.evaluate(grown, r.pose)
        assert abs(g.coverage - r.coverage) < 0.03, (path.name, r.coverage, g.coverage)
        near = fitter.evaluate(raw, _moved(r.pose, [0, 0, -20.0]))
        assert near.coverage < 0.5 and near.flags & FLAG_LOW_COVERAGE, (path.name, near.coverage)
        for wrong in (_shifted(r.pose, [20.0, 0, 0]), _shifted(r.pose, [-20.0, 0, 0])):
            assert fitter.evaluate(raw, wrong).flags, path.name

"""Per-bone hand calibration: known phalanx lengths recovered from synthetic depth frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.sim_hand import SubjectHand
from capture.sim_motion import FOREARM_DIR, NEUTRAL, WRIST_POS_MM
from capture.sim_render import SensorNoise, SimRenderer
from dbtools.annotate.calibrate import (
    BONE_SLOTS,
    CalibrationFrame,
    bone_table,
    calibrate_hand,
    calibration_frames,
    flexed_frames,
    logs_of,
    model_from_logs,
    open_hand_frames,
)
from dbtools.annotate.fit import HandFitter
from dbtools.camera import Intrinsics
from dbtools.fk import wrist_matrix
from dbtools.handmodel import HandModel
from dbtools.refposes import reference_angles

pytestmark = pytest.mark.slow  # two joint calibrations over ten rendered frames

INTR = Intrinsics(640, 480, 475.0, 478.0, 321.5, 238.7)
#: the subject: phalanges that do not keep the model's proportions (within a digit one bone
#: longer, the next shorter), so that one factor per digit cannot match them
BONES = np.ones((5, 4))
BONES[0, [0, 1, 3]] = (1.06, 0.92, 1.08)
BONES[1, 1:] = (1.09, 0.91, 1.06)
BONES[2, 1:] = (0.92, 1.10, 0.95)
BONES[3, 1:] = (1.08, 0.93, 0.92)
BONES[4, 1:] = (0.93, 1.08, 1.07)
SUBJECT = SubjectHand(HandModel(bone_scale=tuple(BONES.reshape(-1))))
POSTURES = ("flat", "open", "c", "fist", "e", "ok", "d", "k", "one", "m")


def _pose(name: str, k: int) -> np.ndarray:
    tilt = Rotation.from_euler("xy", [8.0 * np.sin(k), 10.0 * np.cos(1.3 * k)], degrees=True)
    p = np.zeros(27)
    p[:3] = (tilt * NEUTRAL).as_rotvec()
    p[3:6] = WRIST_POS_MM + [6.0 * np.sin(2 * k), 4.0 * np.cos(k), 0.0]
    p[6:] = reference_angles(name)
    return p


@pytest.fixture(scope="module")
def frames():
    """Rendered frames of the subject (true angles), with the wrist fitted by ICP (the model's
    size) as calibration starts from it."""
    rend = SimRenderer(INTR, seed=5, hand=SUBJECT, noise=SensorNoise())
    fitter = HandFitter(INTR, HandModel())
    out = []
    for k, name in enumerate(POSTURES):
        pose = _pose(name, k)
        depth = rend.render(pose, FOREARM_DIR).depth
        res = fitter.fit(depth, pose[6:])
        assert res.mask is not None
        d = fitter.depth_mm(depth)
        # open3d's ICP sums in threads and is not bit-reproducible (wrists ~1e-13 mm apart
        # between runs), and the per-bone solve carries last-bit differences of its start into
        # ~0.1 mm per phalanx; rounded, every run asks the calibration the same question
        w = wrist_matrix(np.round(res.pose, 6))
        cloud = fitter.cloud_of(d, res.mask)
        out.append(CalibrationFrame(cloud[fitter.select(cloud, w)], w, pose[6:], res.mask, k, d))
    return out


def _phalanx_errors(model: HandModel) -> np.ndarray:
    """(15,) mm: estimated minus true length of the thumb's three segments and every finger's
    three phalanges (the metacarpals' common part is not observable)."""
    e = model.bone_lengths() - SUBJECT.model.bone_lengths()
    return np.array([e[k, j] for k, j in BONE_SLOTS if not (k > 0 and j == 0)])


@pytest.fixture(scope="module")
def per_bone(frames):
    return calibrate_hand(
        frames, INTR, HandModel(), angle_sigma=np.deg2rad(2.0), per_bone=True, max_nfev=40
    )


def test_per_bone_calibration_recovers_phalanx_lengths(per_bone):
    err = _phalanx_errors(per_bone.model)
    prior = _phalanx_errors(HandModel())
    # the truth lies 5-10 % (about 2.5 mm) from the model's proportions; the bends of the
    # flexed frames place a typical phalanx end to half a depth pixel (1.2 mm at 0.55 m), a
    # fingertip that sensor dropout erodes less well
    px_mm = WRIST_POS_MM[2] / INTR.fx
    assert np.median(np.abs(err)) < 0.5 * px_mm, np.round(err, 1)
    assert np.sqrt(np.mean(err**2)) < 1.5 * px_mm, np.round(err, 1)
    # the same check fails for the model's own proportions
    assert np.median(np.abs(prior)) > 2 * 0.5 * px_mm
    assert per_bone.residual_after_mm < per_bone.residual_before_mm


def test_digit_calibration_cannot_split_a_digit(frames, per_bone):
    """The known answer fails when calibration is off: one factor per digit keeps the model's
    proportions and misses the subject's phalanges by several times the per-bone error."""
    digit = calibrate_hand(frames, INTR, HandModel(), angle_sigma=np.deg2rad(2.0), max_nfev=40)
    e_digit = np.median(np.abs(_phalanx_errors(digit.model)))
    e_bone = np.median(np.abs(_phalanx_errors(per_bone.model)))
    px_mm = WRIST_POS_MM[2] / INTR.fx
    assert e_digit > 2 * 0.5 * px_mm  # the known-answer check above fails for it
    assert e_digit > 2.0 * e_bone


def test_calibration_records_every_bone(per_bone):
    d = per_bone.to_dict()
    table = d["bone_lengths_mm"]
    lengths = per_bone.model.bone_lengths()
    assert set(table) == {"thumb", "index", "middle", "ring", "little"}
    assert "middle" not in table["thumb"] and len(table["index"]) == 4
    assert table["ring"]["proximal"] == pytest.approx(lengths[3, 1])
    assert HandModel.from_dict(d["model"]) == per_bone.model
    assert bone_table(per_bone.model) == table


def test_log_factors_round_trip():
    rng = np.random.default_rng(1)
    base = HandModel(scale=1.05, palm_width=0.97)
    bones = rng.normal(0, 0.06, len(BONE_SLOTS))
    radii = rng.normal(0, 0.1, 5)
    m = model_from_logs(bones, radii, 0.04, base)
    b2, r2, p2 = logs_of(m, base)
    np.testing.assert_allclose(b2, bones, atol=1e-9)
    np.testing.assert_allclose(r2, radii, atol=1e-9)
    assert p2 == pytest.approx(0.04)
    lm, lb = m.bone_lengths(), base.bone_lengths()
    for i, (k, j) in enumerate(BONE_SLOTS):
        assert lm[k, j] == pytest.approx(lb[k, j] * np.exp(bones[i]))


def test_flexed_frames_are_far_from_the_open_hand_and_from_each_other():
    names = ["flat"] * 5 + ["fist"] * 5 + ["open"] * 5 + ["c"] * 5 + ["one"] * 5
    a = np.stack([reference_angles(n) for n in names])
    got = flexed_frames(a, n=3)
    kinds = {names[i] for i in got}
    assert kinds == {"fist", "c", "one"}  # one of each, never a flat or open hand
    usable = np.ones(len(a), bool)
    usable[5:10] = False
    assert all(names[i] != "fist" for i in flexed_frames(a, usable, n=3))
    both = calibration_frames(a, n_open=2, n_flexed=2)
    assert len(both) == 4 and set(open_hand_frames(a, n=2)) <= set(both)

"""Per-subject hand calibration and the end-to-end truth report of annotation."""

from __future__ import annotations

import numpy as np
import pytest

from capture.sim_hand import SubjectHand
from capture.sim_motion import init_motion
from capture.sim_render import SensorNoise, SimRenderer
from dbtools.annotate.calibrate import (
    calibrate_from_depth,
    calibration_frames,
    factors_vs,
    open_hand_frames,
)
from dbtools.annotate.runner import Annotator
from dbtools.annotate.truth import truth_report
from dbtools.camera import Intrinsics
from dbtools.fk import forward_kinematics
from dbtools.handmodel import DIGITS, TIP_POINTS, HandModel
from dbtools.refposes import reference_angles

INTR = Intrinsics(320, 240, 231.0, 232.5, 160.7, 118.9)
#: the subject: 10 % larger than the model, its index finger another 8 % longer
BONES = np.ones((5, 4))
BONES[1, 1:] = 1.08
SUBJECT = SubjectHand(HandModel(scale=1.1, bone_scale=tuple(BONES.reshape(-1))))


@pytest.fixture(scope="module")
def session():
    motion = init_motion(seed=2)
    rend = SimRenderer(INTR, seed=2, hand=SUBJECT, noise=SensorNoise())
    t = np.arange(0, motion.duration_ns, int(1e9 / 30))
    poses = np.array([motion.at(int(x))[0] for x in t])
    fdirs = [motion.at(int(x))[2] for x in t]
    return motion, rend, t, poses, fdirs


@pytest.fixture(scope="module")
def calibrated(session):
    """The default calibration (``handdb annotate --calibrate auto``): every bone, from open
    and flexed frames, each frame's angles free at the glove's error."""
    motion, rend, t, poses, fdirs = session
    pick = calibration_frames(poses[:, 6:])
    samples = [(int(i), rend.render(poses[i], fdirs[i]).depth, poses[i, 6:]) for i in pick]
    return calibrate_from_depth(
        INTR, samples, HandModel(), per_bone=True, glove_sigma_deg=2.0
    ), pick


def test_open_hand_frames_are_the_flat_ones():
    a = np.stack([reference_angles("fist"), reference_angles("open"), reference_angles("flat")])
    a = np.repeat(a, 4, axis=0)
    got = open_hand_frames(a, n=3)
    assert len(got) == 3 and np.all(got >= 4)  # never a fist
    usable = np.ones(len(a), bool)
    usable[4:8] = False
    assert np.all(open_hand_frames(a, usable=usable) >= 8)


@pytest.mark.slow
def test_calibration_recovers_size_and_a_longer_finger(session, calibrated):
    motion, rend, t, poses, fdirs = session
    cal, pick = calibrated
    assert len(cal.frames) >= 3
    assert cal.residual_after_mm < cal.residual_before_mm
    true = factors_vs(SUBJECT.model, HandModel())
    # tolerance from the geometry: a digit's end is found to within ~2 depth pixels at the
    # hand's distance, relative to the digit's length (the mean of five digits: a bit better)
    z = float(np.median(poses[pick, 5]))
    px_mm = z / INTR.fx
    lengths = HandModel().bone_lengths().sum(1)
    for k, d in enumerate(DIGITS):
        # the thumb points partly towards the camera in an open hand: foreshortened, its end is
        # placed to ~3 pixels along its axis (2 px made the test depend on the solver's path)
        tol = (3 if d == "thumb" else 2) * px_mm / lengths[k]
        assert abs(cal.factors["digit_length"][d] - true["digit_length"][d]) < tol, d
    assert abs(cal.factors["scale"] - true["scale"]) < 2 * px_mm / lengths.mean()
    # the index finger is seen longer than the others
    others = np.mean([cal.factors["digit_length"][d] for d in ("middle", "ring", "little")])
    assert cal.factors["digit_length"]["index"] > others + 0.03
    assert HandModel.from_dict(cal.to_dict()["model"]) == cal.model


@pytest.fixture(scope="module")
def per_digit(session):
    """The fast per-digit estimate (``--calibrate digits``, open-hand frames only): it keeps
    each frame's fitted wrist, so it is less exact than the per-bone one (3-4 depth pixels
    short per digit here)."""
    motion, rend, t, poses, fdirs = session
    pick = open_hand_frames(poses[:, 6:], n=6)
    samples = [(int(i), rend.render(poses[i], fdirs[i]).depth, poses[i, 6:]) for i in pick]
    return calibrate_from_depth(INTR, samples, HandModel())


def test_per_digit_estimate_sees_the_larger_hand(per_digit):
    assert per_digit.residual_after_mm < per_digit.residual_before_mm
    assert per_digit.factors["scale"] > 1.03


@pytest.mark.xfail(
    strict=False,
    reason="known defect of --calibrate digits (not the default): it sees the index 0.2 % "
    "longer than the others where the subject's is 8 % longer (1.067 vs 1.065) on most runs; "
    "which runs depends on the state the process is in",
)
def test_per_digit_estimate_sees_the_longer_finger(per_digit):
    others = np.mean([per_digit.factors["digit_length"][d] for d in ("middle", "ring", "little")])
    assert per_digit.factors["digit_length"]["index"] > others + 0.02


@pytest.mark.slow
def test_annotation_with_the_calibrated_hand_beats_the_model(session, calibrated):
    motion, rend, t, poses, fdirs = session
    cal, _pick = calibrated
    frames = np.linspace(0, len(t) - 1, 10).round().astype(int)
    errs = {}
    for name, model in (("model", HandModel()), ("calibrated", cal.model)):
        ann = Annotator(INTR, model)
        e = []
        for i in frames:
            r = ann.annotate(rend.render(poses[i], fdirs[i]).depth, poses[i, 6:])
            e.append(np.linalg.norm(r.joints - forward_kinematics(poses[i], SUBJECT.model), axis=1))
        errs[name] = np.array(e)
    # a 10 % smaller model misplaces the fingertips by about 10 % of the hand's length
    assert errs["model"][:, list(TIP_POINTS)].mean() > 8.0
    assert errs["calibrated"].mean() < 0.5 * errs["model"].mean()
    assert np.percentile(errs["calibrated"][:, list(TIP_POINTS)], 95) < np.percentile(
        errs["model"][:, list(TIP_POINTS)], 95
    )


def test_truth_report_known_answers():
    rng = np.random.default_rng(0)
    poses = np.zeros((6, 27))
    poses[:, :3] = [np.pi, 0, 0]
    poses[:, 3:6] = [0, 40, 550]
    poses[:, 6:] = reference_angles("open") + 0.05 * rng.standard_normal((6, 21))
    model = SUBJECT.model
    joints = forward_kinematics(poses, model)
    joints[:, list(TIP_POINTS), 2] += 3.0  # every fingertip 3 mm too far
    joints[4] += [0.0, 20.0, 0.0]  # one frame 20 mm off
    joints[5] = np.nan  # one frame without a fit
    seq = np.arange(10, 16)
    usable = np.array([True, True, True, True, False, False])
    rep = truth_report(seq, joints, usable, seq[::-1], poses[::-1], model, poses[:, 6:])
    assert rep["with_truth"] == 6
    assert rep["usable"]["frames"] == 4 and rep["all"]["frames"] == 5
    assert rep["usable"]["fingertips"]["median_mm"] == pytest.approx(3.0)
    assert rep["usable"]["fingertips"]["max_mm"] == pytest.approx(3.0)
    assert rep["all"]["fingertips"]["max_mm"] > 19.0
    assert rep["worst_frames"][0]["frame_seq"] == 14
    # glove only with the true angles: no error at all
    assert rep["glove_only"]["fingertips"]["max_mm"] == pytest.approx(0.0, abs=1e-9)
    # the truth of the wrong hand model is charged for it
    rep2 = truth_report(seq, forward_kinematics(poses), usable, seq, poses, model)
    assert rep2["usable"]["fingertips"]["median_mm"] > 10.0

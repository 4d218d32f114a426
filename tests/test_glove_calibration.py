"""glove.calibration / glove.calfit: forward/inverse, files (own JSON/TOML, asr .cal), least-squares fit."""

from __future__ import annotations

import numpy as np
import pytest

from dbtools.errors import DataError
from dbtools.handmodel import ANGLE_DOF
from dbtools.refposes import XU_POSTURES, reference_pose
from glove.calfit import fit_calibration
from glove.calibration import COUPLINGS, Calibration, load_calibration, normalise


def _true_cal(n=22, seed=0):
    rng = np.random.default_rng(seed)
    cal = Calibration.default(n)
    cal.gain *= rng.uniform(0.8, 1.2, n)
    cal.offset += rng.uniform(-0.1, 0.1, n)
    names = cal.names
    for s, src in COUPLINGS:
        if s in names and src in names:
            cal.coupling[names.index(s), names.index(src)] = rng.uniform(-0.15, 0.15)
    return cal


@pytest.mark.parametrize("n", [22, 18])
def test_inverse_is_exact_and_quantisation_bounded(n):
    cal = _true_cal(n)
    rng = np.random.default_rng(1)
    u = rng.uniform(0.05, 0.95, (40, n))
    s = cal.sensor_angles(u)
    np.testing.assert_allclose(cal.u_from_sensor_angles(s), u, atol=1e-12)
    for raw_max in (254, 4094):
        raw = cal.raw_from_sensor_angles(s, raw_max)
        back = cal.sensor_angles(normalise(raw, raw_max))
        assert np.all(np.abs(back - s) <= cal.quantisation_rad(raw_max) + 1e-12)
    # 16-bit is much finer than 8-bit
    assert cal.quantisation_rad(4094).max() < cal.quantisation_rad(254).max() / 10


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_own_format_round_trip(tmp_path, suffix):
    cal = _true_cal()
    cal.info["note"] = "test"
    p = cal.save(tmp_path / f"c{suffix}")
    back = load_calibration(p)
    np.testing.assert_allclose(back.gain, cal.gain)
    np.testing.assert_allclose(back.offset, cal.offset)
    np.testing.assert_allclose(back.coupling, cal.coupling)
    assert back.info["note"] == "test"


def test_asr_two_point_round_trip_and_known_answer(tmp_path):
    cal = Calibration.default(22)
    p = cal.save(tmp_path / "g.cal")
    back = load_calibration(p)
    np.testing.assert_allclose(back.gain, cal.gain, rtol=1e-7)
    np.testing.assert_allclose(back.offset, cal.offset, atol=1e-7)
    # the notes' example line: 0.3 rad at raw 46, -0.5 rad at raw 164
    lines = ["0.300000:46.000000 -0.500000:164.000000"] * 22
    p2 = tmp_path / "asr.cal"
    p2.write_text("# asr example\n" + "\n".join(lines) + "\n")
    c2 = load_calibration(p2)
    raw = np.full(22, 105.0)  # 59 counts from raw1
    ang = c2.sensor_angles(normalise(raw, 254))
    np.testing.assert_allclose(ang, 0.3 + (-0.8) * (105 - 46) / (164 - 46))


@pytest.mark.parametrize(
    "content,suffix,line",
    [
        (
            '{"format": "handdb-glove-calibration",\n "version": 1,\n "n_sensors": 22,\n "gain": [1, 2],\n}',
            ".json",
            5,
        ),
        (
            '{"format": "handdb-glove-calibration",\n "version": 1,\n "n_sensors": 22,\n "gain": [1, 2]\n}',
            ".json",
            4,
        ),
        ('{"format": "something-else"}', ".json", 1),
        (
            'format = "handdb-glove-calibration"\nversion = 1\nn_sensors = 22\ngain = [1, 2\n',
            ".toml",
            4,
        ),
        ('format = "handdb-glove-calibration"\nversion = 7\n', ".toml", 2),
        ("0.3:46 -0.5:164\n0.3:46 -0.5:50\n", ".cal", 2),
        ("0.3:46 -0.5:164\nhello world\n", ".cal", 2),
    ],
)
def test_malformed_files_name_the_line(tmp_path, content, suffix, line):
    p = tmp_path / f"bad{suffix}"
    p.write_text(content)
    with pytest.raises(DataError, match=rf"bad{suffix}:{line}:"):
        load_calibration(p)


def test_missing_file():
    with pytest.raises(DataError, match="no such calibration file"):
        load_calibration("/nonexistent/x.json")


def _poses():
    names = ["fist", "open", *XU_POSTURES]
    a = np.array([reference_pose(n)[6:] for n in names])
    rng = np.random.default_rng(3)
    extra = np.column_stack(
        [
            rng.uniform(-0.2, 0.3, len(a)),
            rng.uniform(-0.6, 0.6, len(a)),
            rng.uniform(-0.3, 0.3, len(a)),
        ]
    )
    return a, extra


@pytest.mark.parametrize("n", [22, 18])
def test_fit_recovers_true_calibration(n):
    cal = _true_cal(n, seed=5)
    a, e = _poses()
    rng = np.random.default_rng(6)
    # add random wiggles so that every coupling is identifiable
    a = np.repeat(a, 4, axis=0) + rng.normal(0, 0.08, (4 * len(a), 21))
    e = np.repeat(e, 4, axis=0) + rng.normal(0, 0.05, (4 * len(e), 3))
    s = cal.sensor_angles_from_model(a, e)
    u = cal.u_from_sensor_angles(s)
    fit, rep = fit_calibration(u, a, e, ridge=1e-8)
    np.testing.assert_allclose(fit.gain, cal.gain, rtol=1e-4)
    np.testing.assert_allclose(fit.coupling, cal.coupling, atol=1e-4)
    measured = [
        nm
        for nm in ANGLE_DOF
        if nm != "thumb_mcp_abd" and not (n == 18 and nm.endswith("dip_flex"))
    ]
    assert max(rep.sensor_rms.values()) < 1e-6
    assert max(rep.joint_rms[nm] for nm in measured if "abd" not in nm) < 1e-6
    # with sensor noise the residual shows up, per joint
    fit2, rep2 = fit_calibration(u + rng.normal(0, 0.01, u.shape), a, e)
    assert 1e-3 < max(rep2.sensor_rms.values()) < 0.2
    assert rep2.worst(1)[0][1] > 1e-3


def test_fit_refuses_unmoved_sensor():
    a, e = _poses()
    cal = Calibration.default(22)
    u = cal.u_from_sensor_angles(cal.sensor_angles_from_model(a, e))
    u[:, 5] = 0.5
    with pytest.raises(DataError, match="index_pip"):
        fit_calibration(u, a, e)

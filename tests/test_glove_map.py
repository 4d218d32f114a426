"""dbtools.glovemap: sensor <-> model mapping, round trips, the real LIBRAS CyberGlove data."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_subdir

from dbtools import glovemap as gm
from dbtools.fk import forward_kinematics
from dbtools.handmodel import ANGLE_DOF, N_ANGLES, N_POSE, N_WRIST, within_limits


def load_libras(folder) -> np.ndarray:
    rows = []
    for f in sorted(folder.glob("*.csv")):
        for line in f.read_bytes().decode().split("\r"):
            line = line.strip()
            if line:
                rows.append([float(x) for x in line.split(",")[:22]])
    return np.asarray(rows)


@pytest.fixture(scope="module")
def libras(shared_data):
    return load_libras(shared_subdir(shared_data, "libras-cyberglove"))


@pytest.mark.parametrize("fs,ab", [(-1, 1), (1, 1), (-1, -1)])
def test_sensor_model_sensor_exact(fs, ab):
    rng = np.random.default_rng(3)
    s = rng.uniform(-1.5, 1.5, (50, 22))
    zero = rng.uniform(-0.3, 0.3, 22)
    a, e = gm.sensor22_to_model(s, fs, ab, zero)
    assert a.shape == (50, 21) and e.shape == (50, 3)
    np.testing.assert_allclose(gm.model_to_sensor22(a, e, fs, ab, zero), s, atol=1e-12)
    a2, e2 = gm.sensor22_to_model(gm.model_to_sensor22(a, e, fs, ab, zero), fs, ab, zero)
    np.testing.assert_allclose(a2, a, atol=1e-12)
    np.testing.assert_allclose(e2, e, atol=1e-12)


def test_known_answers_flexion_and_spread():
    s = np.zeros(22)
    s[gm.SENSOR22_NAMES.index("index_pip")] = -0.5  # flexion negative in the sensor data
    s[gm.SENSOR22_NAMES.index("ring_middle_abd")] = 0.2  # ring and middle 0.2 rad apart
    s[gm.SENSOR22_NAMES.index("wrist_pitch")] = -0.3
    a, e = gm.sensor22_to_model(s, flexion_sign=-1)
    assert a[ANGLE_DOF.index("index_pip_flex")] == pytest.approx(0.5)
    mid, ring = a[ANGLE_DOF.index("middle_mcp_abd")], a[ANGLE_DOF.index("ring_mcp_abd")]
    assert ring - mid == pytest.approx(0.2)
    # minimum-norm split: m = (0 - 2*0.2 - 0) / 4
    assert mid == pytest.approx(-0.1)
    assert e[1] == pytest.approx(0.3)
    # flipped convention gives the opposite flexion
    a_pos, _ = gm.sensor22_to_model(s, flexion_sign=1)
    assert a_pos[ANGLE_DOF.index("index_pip_flex")] == pytest.approx(-0.5)


def test_spread_is_geometric_gap():
    """The index-middle spread sensor equals the angle between the two fingers' directions in FK."""
    s = np.zeros(22)
    s[gm.SENSOR22_NAMES.index("middle_index_abd")] = 0.25
    a, _ = gm.sensor22_to_model(s)
    pose = np.zeros(N_POSE)
    pose[N_WRIST:] = a
    p0 = forward_kinematics(np.zeros(N_POSE))
    p1 = forward_kinematics(pose)

    def gap(p):
        di = p[7] - p[4]  # index tip - index MCP
        dm = p[11] - p[8]
        c = di @ dm / np.linalg.norm(di) / np.linalg.norm(dm)
        return np.arccos(np.clip(c, -1, 1))

    assert gap(p1) - gap(p0) == pytest.approx(0.25, abs=0.02)


def test_model_sensor_model_projection():
    rng = np.random.default_rng(5)
    a = rng.uniform(-0.5, 0.5, (20, N_ANGLES))
    a2, _ = gm.sensor22_to_model(gm.model_to_sensor22(a))
    a3, _ = gm.sensor22_to_model(gm.model_to_sensor22(a2))
    np.testing.assert_allclose(a3, a2, atol=1e-12)  # idempotent
    assert np.all(a2[:, ANGLE_DOF.index("thumb_mcp_abd")] == 0)
    flex = [i for i, n in enumerate(ANGLE_DOF) if n.endswith("_flex")]
    np.testing.assert_allclose(a2[:, flex], a[:, flex], atol=1e-12)


def test_18_sensor_round_trip():
    rng = np.random.default_rng(7)
    s18 = rng.uniform(-1.2, 0.2, (10, 18))
    a, e = gm.sensor18_to_model(s18)
    np.testing.assert_allclose(gm.model_to_sensor18(a, e), s18, atol=1e-12)
    pip, dip = ANGLE_DOF.index("ring_pip_flex"), ANGLE_DOF.index("ring_dip_flex")
    np.testing.assert_allclose(a[:, dip], gm.DIP_RATIO * a[:, pip])
    assert len(gm.SENSOR18_NAMES) == 18 and "index_dip" not in gm.SENSOR18_NAMES


def test_bad_shapes():
    with pytest.raises(ValueError, match="22"):
        gm.sensor22_to_model(np.zeros(21))
    with pytest.raises(ValueError, match="flexion_sign"):
        gm.sensor22_to_model(np.zeros(22), flexion_sign=0)


def test_libras_round_trip_and_limits(libras):
    assert libras.shape == (3100, 22)
    for fn in (gm.sensor22_to_model, gm.virtualhand22_to_model):
        a, e = fn(libras)
        clipped, counts = gm.clip_count(a)
        assert within_limits(clipped).all()
        assert counts.shape == (21,) and counts.sum() > 0  # the real data does exceed the limits
        frac = counts / len(a)
        # most DoF of real signing stay inside the natural limits most of the time
        assert np.median(frac) < 0.2
    a, e = gm.sensor22_to_model(libras)
    np.testing.assert_allclose(gm.model_to_sensor22(a, e), libras, atol=1e-12)
    a2, e2 = gm.sensor22_to_model(gm.model_to_sensor22(a, e))
    np.testing.assert_array_equal(a2.shape, a.shape)
    np.testing.assert_allclose(a2, a, atol=1e-12)
    np.testing.assert_allclose(e2, e, atol=1e-12)


def test_libras_layout_evidence(libras):
    """The LIBRAS columns follow the VirtualHand layout: fewer finger values leave the limits."""
    _, c_std = gm.clip_count(gm.sensor22_to_model(libras)[0])
    _, c_vh = gm.clip_count(gm.virtualhand22_to_model(libras)[0])
    fingers = [i for i, n in enumerate(ANGLE_DOF) if not n.startswith("thumb")]
    assert c_vh[fingers].sum() < 0.7 * c_std[fingers].sum()
    mcp = [gm.VIRTUALHAND22_NAMES.index(f"{d}_mcp") for d in ("index", "middle", "ring", "little")]
    c = np.corrcoef(libras[:, mcp].T)
    assert c[np.triu_indices(4, 1)].min() > 0.3

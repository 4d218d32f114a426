"""Signature extraction on synthetic silhouettes, invariance, bad frames, the debug view."""

from __future__ import annotations

import numpy as np
import pytest
from _sig_synth import synth_hand

from recognizers.base import FrameError
from recognizers.sig.emd import sig_distance
from recognizers.sig.signature import PERS, PHI_M, SigParams, extract_signature


@pytest.mark.parametrize(
    "fingers", [(-90,), (-60, -90), (-40, -70, -100, -130), (0, -45, -90, -135, 180)]
)
def test_fingers_become_segments(fingers):
    res = extract_signature(synth_hand(fingers))
    sig = res.signature
    persistent = sig[sig[:, PERS] > 0.5]
    assert len(persistent) == len(fingers)
    # the arm (pointing down, +90 deg in the image) is the wrist: φ=0 there, and each finger's
    # peak sits at its angle from the arm, measured in the direction φ increases
    want = sorted(((f - 90.0) / 360.0) % 1.0 for f in fingers)
    got = np.sort(persistent[:, PHI_M])
    assert np.allclose(got, want, atol=0.02)


def test_boundary_runs_with_increasing_phi():
    res = extract_signature(synth_hand())
    b = res.boundary
    steps = (np.diff(b.phi) + 0.5) % 1.0 - 0.5
    assert steps.sum() > 0.99  # one positive turn
    assert (
        b.points[0]
        == [int(np.flatnonzero(res.mask[int(round(res.circle[1]))])[0]), int(round(res.circle[1]))]
    ).all()
    for s in res.segments:  # no segment wraps round to almost a full turn
        assert (s.phi_b - s.phi_a) % 1.0 < 0.6


def test_rotation_and_scale_invariance():
    a = extract_signature(synth_hand((-50, -80, -110)))
    b = extract_signature(
        synth_hand((-50, -80, -110), rotation=37.0, radius=29.0, centre=(150, 120))
    )
    other = extract_signature(synth_hand((-80,)))
    assert len(a.signature) == len(b.signature)
    assert np.allclose(
        a.signature[:, PHI_M], b.signature[:, PHI_M], atol=0.03
    )  # peak = a fingertip corner: ±0.015
    d_same, d_other = (
        sig_distance(a.signature, b.signature),
        sig_distance(a.signature, other.signature),
    )
    assert d_same < 0.1 * d_other


def test_cropped_forearm_cut_by_border_is_the_arm():
    # the forearm leaves through the bottom edge; two long fingers would outweigh it otherwise
    d = synth_hand(
        (-75, -105), size=(120, 110), centre=(55, 80), radius=22, finger_len=3.0, arm_len=3.0
    )
    res = extract_signature(d)
    assert res.segments[res.arm].on_border
    ang = res.wrist_phi * 2 * np.pi - np.pi  # wrist direction points down (+y)
    assert np.sin(ang) > 0.9
    assert len(res.signature[res.signature[:, PERS] > 0.5]) == 2


def test_depth_term_relative_to_palm():
    d = synth_hand((-60, -120), finger_depths=(0.04, 0.0))  # first finger 40 mm nearer
    res = extract_signature(d, SigParams(depth_features=True, z_units="mm", z_ref="median"))
    z = res.signature[res.signature[:, PERS] > 0.5][:, 6]
    assert z.min() == pytest.approx(-40, abs=3) and abs(z.max()) < 3
    # in palm radii: 40 mm over the circle's metric radius r * Z / f at the palm's 0.8 m
    rad = extract_signature(d, SigParams(depth_features=True, z_ref="median"), focal_px=500.0)
    zr = rad.signature[rad.signature[:, PERS] > 0.5][:, 6]
    r_mm = rad.circle[2] * 800.0 / 500.0
    assert zr.min() == pytest.approx(-40.0 / r_mm, abs=3.0 / r_mm) and abs(zr.max()) < 3 / r_mm
    # the same hand seen with twice the focal length is twice as large in pixels, same metric
    big = extract_signature(
        synth_hand(
            (-60, -120),
            finger_depths=(0.04, 0.0),
            radius=44.0,
            finger_len=2.3,
            size=(480, 640),
            centre=(320, 260),
        ),
        SigParams(depth_features=True, z_ref="median"),
        focal_px=1000.0,
    )
    zb = big.signature[big.signature[:, PERS] > 0.5][:, 6]
    assert zb.min() == pytest.approx(zr.min(), rel=0.15)


def test_depth_term_against_the_palm_plane():
    # the whole hand tilted: depth grows 1 mm per pixel downwards, fingers in the palm's plane
    d = synth_hand((-60, -120))
    rows = np.arange(d.shape[0], dtype=np.float32)[:, None]
    tilted = np.where(d < 2.0, d + (rows - 130.0) * 0.001, d).astype(np.float32)
    med = extract_signature(tilted, SigParams(depth_features=True, z_units="mm", z_ref="median"))
    pla = extract_signature(tilted, SigParams(depth_features=True, z_units="mm", z_ref="plane"))
    zm = med.signature[med.signature[:, PERS] > 0.5][:, 6]
    zp = pla.signature[pla.signature[:, PERS] > 0.5][:, 6]
    assert zm.max() < -25  # fingers up the image are nearer than the palm's median
    assert np.abs(zp).max() < 4  # ... but lie in its plane


def test_depth_term_against_the_finger_base():
    # finger at -60 deg leans towards the camera: 20 mm nearer per radius beyond the circle;
    # the finger at -120 deg lies 40 mm nearer as a whole (like fingers folded in front of a palm)
    r, c = 22.0, np.array([160.0, 130.0])
    d = synth_hand((-60, -120), finger_depths=(0.0, 0.04), radius=r)
    yy, xx = np.mgrid[: d.shape[0], : d.shape[1]]
    rho = np.hypot(xx - c[0], yy - c[1]) / r
    ang = np.degrees(np.arctan2(yy - c[1], xx - c[0]))
    lean = (d < 2.0) & (np.abs(ang + 60) < 20) & (rho > 1.0)
    d = np.where(lean, d - 0.02 * (rho - 1.0), d).astype(np.float32)
    res = extract_signature(d, SigParams(depth_features=True, z_units="mm", z_ref="base"))
    fingers = res.signature[res.signature[:, PERS] > 0.5]
    z = fingers[np.argsort(fingers[:, PHI_M])][:, 6]  # φ from the wrist: -120 deg first
    rho_m = fingers[np.argsort(fingers[:, PHI_M])][1, 3]
    # outer half (ρ from (1 + ρm)/2 to ρm) against the base quarter (ρ from 1 to 1 + (ρm - 1)/4)
    want = -20.0 * ((0.75 * (rho_m - 1.0)) - (0.125 * (rho_m - 1.0)))
    assert z[1] == pytest.approx(want, abs=4.0)
    assert abs(z[0]) < 3.0  # a finger offset as a whole does not lean
    med = extract_signature(d, SigParams(depth_features=True, z_units="mm", z_ref="median"))
    zm = med.signature[med.signature[:, PERS] > 0.5]
    assert zm[np.argsort(zm[:, PHI_M])][0, 6] == pytest.approx(-40.0, abs=3.0)


def test_area_weight_is_the_area_outside_the_circle():
    # one finger (a bar 0.42 r wide reaching L = 2.5 r from the palm centre) beside long flat
    # stretches of palm outline: the paper's rectangle counts the whole valley-to-valley
    # stretch at the finger's height, the area weight the finger's ∫ (ρ - 1) dφ only
    d = synth_hand((-90,), finger_len=2.5)
    paper = extract_signature(d, SigParams(weight="paper")).signature
    area = extract_signature(d, SigParams(weight="area")).signature
    assert len(paper) == len(area) == 1
    h, big_l = 0.21, 2.5  # half-width and length in radii; both long sides and the tip, analytic
    t = np.linspace(1.0, big_l, 20001)
    side = np.trapezoid((np.hypot(t, h) - 1) * h / (t * t + h * h), t)
    u = np.linspace(-h, h, 2001)
    tip = np.trapezoid((np.hypot(big_l, u) - 1) * big_l / (big_l**2 + u * u), u)
    want = (2 * side + tip) / (2 * np.pi)
    assert area[0, 5] == pytest.approx(want, rel=0.15)
    assert paper[0, 5] == pytest.approx((area[0, 1] - area[0, 0]) * (area[0, 3] - 1.0))
    assert paper[0, 5] > 2 * area[0, 5]
    with pytest.raises(ValueError, match="weight"):
        extract_signature(d, SigParams(weight="volume"))


@pytest.mark.parametrize(
    "depth, words",
    [
        (np.zeros((240, 320), np.float32), "no valid reading"),
        (np.zeros((0, 0), np.float32), "empty"),
        (np.full((240, 320), 1.1, np.float32), "nothing nearer|no object nearer"),
    ],
)
def test_bad_frames(depth, words):
    with pytest.raises(FrameError, match=words):
        extract_signature(depth)


def test_hand_cut_off_by_border():
    d = synth_hand((-90, 0), size=(60, 80), centre=(2, 58), radius=30)  # palm in a corner
    with pytest.raises(FrameError, match="touches the image border"):
        extract_signature(d)


def test_boundary_too_short():
    d = np.full((100, 100), 3.0, np.float32)
    d[40:46, 40:48] = 0.8  # 48 pixels: a silhouette with a 24-pixel outline
    with pytest.raises(FrameError, match="boundary too short"):
        extract_signature(d)


def test_sig_show_writes_png(tmp_path):
    import cv2

    from handdb.cli import main

    png = tmp_path / "frame.png"
    cv2.imwrite(str(png), np.round(synth_hand() * 1000).astype(np.uint16))
    out = tmp_path / "dbg.png"
    assert main(["sig", "show", str(png), "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 200
    bad = tmp_path / "zero.png"
    cv2.imwrite(str(bad), np.zeros((50, 50), np.uint16))
    assert main(["sig", "show", str(bad), "--out", str(tmp_path / "x.png")]) == 3

"""The depth sensor's edge fattening: what the recording says, what the simulator does, and
what the calibration and the fits take out of the hand (dbtools.annotate.sensor)."""

from __future__ import annotations

import numpy as np
import pytest

from capture.camera import RenderedCamera, RenderedCameraConfig
from capture.sim_motion import session_motion
from capture.sim_stereo import StereoDepth, StereoNoise
from dbtools.annotate.fit import fattened_edge
from dbtools.annotate.sensor import edge_fatten_px, sensor_edge_fatten
from dbtools.camera import Intrinsics


def test_band_converts_by_width_and_by_focal_length():
    assert edge_fatten_px(3, 640, 320) == pytest.approx(1.5)
    assert edge_fatten_px(3, 640, 1280) == pytest.approx(6.0)
    info = {"depth": "stereo", "stereo_fatten_px": "3", "stereo_width": "640"}
    px, why = sensor_edge_fatten(info, 320)
    assert px == pytest.approx(1.5) and "640" in why
    # registered to another camera: the focal lengths' ratio, not the widths'
    px, why = sensor_edge_fatten(info | {"stereo_fx": "400"}, 640, depth_fx=500.0)
    assert px == pytest.approx(3.75) and "focal" in why
    with pytest.raises(ValueError, match="> 0"):
        edge_fatten_px(3, 0, 640)


def test_cameras_that_are_not_stereo_have_no_band_and_bad_info_is_named():
    assert sensor_edge_fatten({}, 640)[0] == 0.0
    assert sensor_edge_fatten({"depth": "tof"}, 640)[0] == 0.0
    with pytest.raises(ValueError, match="stereo_fatten_px"):
        sensor_edge_fatten({"depth": "stereo", "stereo_width": "640"}, 640)
    with pytest.raises(ValueError, match="not numbers"):
        sensor_edge_fatten(
            {"depth": "stereo", "stereo_fatten_px": "three", "stereo_width": "640"}, 640
        )
    with pytest.raises(ValueError, match=">= 0"):
        sensor_edge_fatten(
            {"depth": "stereo", "stereo_fatten_px": "-1", "stereo_width": "640"}, 640
        )


def test_simulated_camera_records_its_stereo_band():
    motion = session_motion(2.0, seed=0)
    st = StereoNoise(stereo_width=640, fatten_px=3.0)
    cam = RenderedCamera(
        motion, 0, RenderedCameraConfig(width=320, height=240, stereo=st.to_dict())
    )
    px, _ = sensor_edge_fatten(cam.info(), 320, cam.intrinsics.fx)
    assert px == pytest.approx(1.5)
    plain = RenderedCamera(motion, 0, RenderedCameraConfig(width=320, height=240))
    assert sensor_edge_fatten(plain.info(), 320)[0] == 0.0


def test_oak_info_states_the_census_window_it_sets():
    dai = pytest.importorskip("depthai")
    from capture.oak import CENSUS_KERNEL, OakConfig, set_census_kernel, stereo_info

    cfg = dai.StereoDepthConfig()
    set_census_kernel(dai, cfg)
    assert str(cfg.censusTransform.kernelSize).endswith("x".join(map(str, CENSUS_KERNEL)))
    info = stereo_info(OakConfig(), 75.0, 400.0)
    px, _ = sensor_edge_fatten(info, 640, depth_fx=500.0)
    assert px == pytest.approx(CENSUS_KERNEL[0] // 2 * 500.0 / 400.0)


def test_the_band_the_simulator_makes_is_the_band_annotate_removes():
    # a 128 x 128 px plate at 650 mm before a wall at 1700 mm, through the stereo model; the
    # band measured on its output is what the recorded camera info predicts, and
    # fit.fattened_edge at that width finds those pixels (and leaves the plate's own).
    # At the matching width (640): at other widths the simulator's discs have an even size
    # and the band comes out one pixel uneven between sides
    width = 640
    intr = Intrinsics.default(width, width * 3 // 4)
    st = StereoNoise(sigma_disp_px=0.0, subpixel_bits=8, hole_fraction=0.0)
    sd = StereoDepth(st, intr, seed=1)
    h, w = intr.height, intr.width
    s = width // 10
    v0, u0 = h // 2 - s, w // 2 - s
    wall = np.full((h, w), 1700.0, np.float32)
    depth = wall.copy()
    plate = np.zeros((h, w), np.uint8)
    plate[v0 : v0 + 2 * s, u0 : u0 + 2 * s] = 1
    depth[plate > 0] = 650.0
    out = sd.apply(depth, plate, (u0, v0, u0 + 2 * s, v0 + 2 * s), 0, wall).astype(np.float32)
    near = (out > 0) & (out < 1000)
    row = near[h // 2]
    right_band = int(np.nonzero(row)[0].max()) - (u0 + 2 * s - 1)
    col = near[:, w // 2]
    top_band = v0 - int(np.nonzero(col)[0].min())
    info = RenderedCamera(
        session_motion(1.0, seed=0),
        0,
        RenderedCameraConfig(width=w, height=h, stereo=st.to_dict()),
    ).info()
    px, _ = sensor_edge_fatten(info, w, intr.fx)
    assert abs(right_band - px) <= 0.5 and abs(top_band - px) <= 0.5
    band = near & (plate == 0)
    band[:, :u0] = False  # the band on the left borders the occlusion shadow: not found
    found = fattened_edge(out, px, st.edge_jump_mm)
    assert band.sum() >= 0.9 * 3 * px * 2 * s and (found & band).sum() >= 0.9 * band.sum()
    assert (found & (plate > 0)).sum() <= 0.02 * plate.sum()


def test_unfattened_gives_the_band_the_farther_sides_reading():
    # a finger before the palm, read 3 px too wide by the matcher, and a finger at the palm's
    # top edge before the wall: the band over the palm gets the palm's depth, the band over
    # the wall the wall's; the true parts keep theirs; the fitter's depth does it only when
    # told the band's width
    from dbtools.annotate.fit import FitParams, HandFitter, unfattened

    h, w = 60, 80
    depth = np.full((h, w), 1700.0, np.float32)
    depth[10:50, 10:70] = 700.0  # the palm
    depth[20:40, 30:50] = 650.0  # the finger before it, band included
    depth[3:10, 10:70] = 650.0  # a finger along the palm's top edge, bands on both sides
    true = np.zeros((h, w), bool)
    true[23:37, 33:47] = True
    over_palm = (depth == 650.0) & ~true
    over_palm[:10] = False
    out = unfattened(depth, 3, 25.0)
    assert (out[over_palm] == 700.0).all() and (out[true] == 650.0).all()
    assert (out[3:6, 13:67] == 1700.0).all() and (out[6, 13:67] == 650.0).all()
    assert (out[7:10, 13:67] == 700.0).all()
    assert (out[12:18, 55:65] == 700.0).all() and (out[0:3] == 1700.0).all()
    intr = Intrinsics.default(w, h)
    raw = depth.astype(np.uint16)  # what a camera records: uint16 mm
    assert (HandFitter(intr, params=FitParams()).depth_mm(raw) == depth).all()
    got = HandFitter(intr, params=FitParams(edge_fatten_px=3)).depth_mm(raw)
    assert (got == out).all()

"""Luxonis OAK RGB-D source (depthai 3.x); depthai is imported only inside this module's functions.

Pipeline (v3 style, after ``luxonis/depthai-core: examples/python/ImageAlign/depth_align.py``):
color ``Camera`` (CAM_A) output at the requested size; left/right ``Camera`` (CAM_B/CAM_C)
into ``StereoDepth``; depth aligned to color with ``rgbOut.link(stereo.inputAlignTo)`` on
RVC2, an ``ImageAlign`` node on RVC4; a ``Sync`` node groups color + aligned depth
(threshold half a frame period) into one ``MessageGroup`` read from a bounded
non-blocking host queue (sequence gaps are counted as drops).

Presence is checked with ``dai.Device.getAllAvailableDevices()`` (about a second) before
anything that would wait the 11-second default search time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import timedelta

import numpy as np

from capture.camera import CameraFrame, CameraSource
from dbtools.camera import Intrinsics
from dbtools.errors import DeviceError


@dataclass
class OakConfig:
    """OAK settings: output size, fps, stereo preset, device id (None = the first found)."""

    width: int = 640
    height: int = 480
    fps: float = 30.0
    mono_width: int = 640
    mono_height: int = 400
    preset: str = "DEFAULT"
    extended_disparity: bool = True
    device_id: str | None = None
    queue_size: int = 8


def list_devices() -> list[dict[str, str]]:
    """OAK devices present (cheap: ``getAllAvailableDevices``); [] when none or depthai is missing."""
    try:
        import depthai as dai
    except ImportError:
        return []
    out = []
    for d in dai.Device.getAllAvailableDevices():
        out.append(
            {
                "kind": "oak",
                "id": d.getDeviceId(),
                "name": d.name,
                "state": str(d.state),
                "platform": str(d.platform),
                "protocol": str(d.protocol),
            }
        )
    return out


def intrinsics_from_calibration(calib, socket, width: int, height: int) -> Intrinsics:
    """Intrinsics of ``socket`` at the output size ``width`` x ``height`` from a CalibrationHandler.

    Distortion: depthai's 14 coefficients (k1,k2,p1,p2,k3,k4,k5,k6,s1..s4,tx,ty), trailing
    zeros dropped.
    """
    K = np.asarray(calib.getCameraIntrinsics(socket, width, height), float)
    dist = list(map(float, calib.getDistortionCoefficients(socket)))
    while dist and dist[-1] == 0.0:
        dist.pop()
    return Intrinsics(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(dist))


#: the stereo matcher's census window, set explicitly (the preset's AUTO picks by resolution):
#: the edge fattening it causes, about half its width at the mono resolution, is what
#: annotate can undo (``stereo_info``, ``dbtools.annotate.sensor``)
CENSUS_KERNEL = (7, 7)


def set_census_kernel(dai, config) -> None:
    """Set ``CENSUS_KERNEL`` on a ``StereoDepthConfig`` (e.g. ``stereo.initialConfig``)."""
    w, h = CENSUS_KERNEL
    config.censusTransform.kernelSize = getattr(
        dai.StereoDepthConfig.CensusTransform.KernelSize, f"KERNEL_{w}x{h}"
    )


def stereo_info(cfg: OakConfig, baseline_mm: float, mono_fx: float) -> dict[str, str]:
    """The camera-info keys annotate reads about the depth's matcher (``dbtools.annotate.sensor``):
    stereo depth, matched at the mono resolution (focal length ``mono_fx`` px) with
    ``CENSUS_KERNEL``."""
    return {
        "depth": "stereo",
        "stereo_width": str(int(cfg.mono_width)),
        "stereo_fx": f"{mono_fx:.3f}",
        "stereo_census_kernel": "x".join(map(str, CENSUS_KERNEL)),
        "stereo_fatten_px": str(CENSUS_KERNEL[0] // 2),
        "stereo_baseline_mm": f"{baseline_mm:.2f}",
    }


def build_pipeline(dai, pipeline, cfg: OakConfig, platform):
    """Create the v3 nodes on ``pipeline`` and return the Sync output queue."""
    fps = float(cfg.fps)
    cam = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    stereo = pipeline.create(dai.node.StereoDepth)
    stereo.setDefaultProfilePreset(getattr(dai.node.StereoDepth.PresetMode, cfg.preset))
    set_census_kernel(dai, stereo.initialConfig)
    stereo.setLeftRightCheck(True)
    if cfg.extended_disparity:
        stereo.setExtendedDisparity(True)  # close range: a hand 0.3-1 m away
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(timedelta(seconds=1.0 / (2.0 * fps)))
    rgb_out = cam.requestOutput(
        size=(cfg.width, cfg.height),
        type=dai.ImgFrame.Type.BGR888i,
        fps=fps,
        enableUndistortion=True,
    )
    left.requestOutput(size=(cfg.mono_width, cfg.mono_height), fps=fps).link(stereo.left)
    right.requestOutput(size=(cfg.mono_width, cfg.mono_height), fps=fps).link(stereo.right)
    rgb_out.link(sync.inputs["rgb"])
    if platform == dai.Platform.RVC4:
        align = pipeline.create(dai.node.ImageAlign)
        stereo.depth.link(align.input)
        rgb_out.link(align.inputAlignTo)
        align.outputAligned.link(sync.inputs["depth"])
    else:
        rgb_out.link(stereo.inputAlignTo)
        stereo.depth.link(sync.inputs["depth"])
    return sync.out.createOutputQueue(maxSize=cfg.queue_size, blocking=False)


class OakCamera(CameraSource):
    """Color + depth aligned to color from an OAK camera."""

    name = "oak"

    def __init__(self, cfg: OakConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or OakConfig()
        self._pipeline = None
        self._queue = None
        self._info: dict[str, str] = {"source": "oak"}
        self._last_seq: int | None = None

    def open(self) -> None:
        try:
            import depthai as dai
        except ImportError as e:
            raise DeviceError(
                f"depthai is not installed ({e}); install depthai>=3 for OAK cameras"
            ) from None
        self._dai = dai
        found = dai.Device.getAllAvailableDevices()
        if not found:
            raise DeviceError(
                "no OAK camera found (dai.Device.getAllAvailableDevices() is empty); "
                "check the USB cable, or record with --camera sim"
            )
        info = found[0]
        if self.cfg.device_id:
            match = [d for d in found if d.getDeviceId() == self.cfg.device_id]
            if not match:
                raise DeviceError(
                    f"OAK {self.cfg.device_id} not found; present: "
                    + ", ".join(d.getDeviceId() for d in found)
                )
            info = match[0]
        try:
            device = dai.Device(info)
            self._pipeline = dai.Pipeline(device)
            platform = device.getPlatform()
            self._queue = build_pipeline(dai, self._pipeline, self.cfg, platform)
            calib = device.readCalibration()
            self.intrinsics = intrinsics_from_calibration(
                calib, dai.CameraBoardSocket.CAM_A, self.cfg.width, self.cfg.height
            )
            self._info = {
                "source": "oak",
                "device_id": info.getDeviceId(),
                "name": info.name,
                "platform": device.getPlatformAsString(),
                "product": str(device.getProductName()),
                "bootloader": str(device.getBootloaderVersion()),
                "sensors": str(device.getCameraSensorNames()),
                "calibration_json": str(calib.eepromToJson()),
                "depthai": dai.__version__,
                "fps": str(self.cfg.fps),
                "size": f"{self.cfg.width}x{self.cfg.height}",
            } | stereo_info(
                self.cfg,
                10.0 * float(calib.getBaselineDistance()),  # cm -> mm
                intrinsics_from_calibration(
                    calib, dai.CameraBoardSocket.CAM_B, self.cfg.mono_width, self.cfg.mono_height
                ).fx,
            )
            self._pipeline.start()
        except RuntimeError as e:
            raise DeviceError(
                f"OAK {info.getDeviceId()}: could not start the pipeline: {e}"
            ) from None

    def info(self) -> dict[str, str]:
        return dict(self._info)

    def read(self, timeout_s: float = 1.0) -> CameraFrame | None:
        dai = self._dai
        if self._pipeline is None or not self._pipeline.isRunning():
            raise DeviceError("OAK pipeline stopped (device unplugged or crashed)")
        try:
            group = self._queue.get(timeout=timedelta(seconds=timeout_s))
        except RuntimeError as e:
            raise DeviceError(f"OAK read failed: {e}") from None
        if group is None:  # no frame within the timeout (a live camera never ends by itself)
            return None
        recv = time.monotonic_ns()
        rgb, depth = group["rgb"], group["depth"]
        seq = int(rgb.getSequenceNum())
        if self._last_seq is not None and seq > self._last_seq + 1:
            for s in range(self._last_seq + 1, seq):
                self._note_drop(s, "host queue overflow or unsynced group")
        self._last_seq = seq
        mid = rgb.getTimestamp(dai.CameraExposureOffset.MIDDLE)
        dev = rgb.getTimestampDevice(dai.CameraExposureOffset.MIDDLE)
        intr = self.intrinsics
        try:  # the per-frame transformation accounts for crop/scale of this very frame
            K = np.asarray(rgb.getTransformation().getIntrinsicMatrix(), float)
            intr = Intrinsics(
                rgb.getWidth(),
                rgb.getHeight(),
                K[0, 0],
                K[1, 1],
                K[0, 2],
                K[1, 2],
                self.intrinsics.dist if self.intrinsics else (),
            )
        except (RuntimeError, AttributeError):
            pass
        d = depth.getFrame()
        if d.dtype != np.uint16:
            d = d.astype(np.uint16)
        return CameraFrame(
            seq=seq,
            host_ns=int(mid.total_seconds() * 1e9),
            recv_ns=recv,
            depth=d,
            color=rgb.getCvFrame(),
            intrinsics=intr,
            device_ns=int(dev.total_seconds() * 1e9),
            exposure_us=rgb.getExposureTime().total_seconds() * 1e6,
        )

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except RuntimeError:
                pass
            self._pipeline = None

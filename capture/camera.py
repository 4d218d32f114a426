"""The camera interface every RGB-D source implements, and the simulated source.

A source yields :class:`CameraFrame` objects: registered color + depth (uint16 mm,
0 = no reading), the intrinsics at the output size, the capture time on the host
monotonic clock (mid-exposure), the device's own timestamp, a sequence number and
the exposure.  ``read`` returns None when no frame arrived within its timeout (a live
camera: try again) and raises :class:`EndOfStream` once the source has nothing more
to give (a simulation or a replay that reached its end).
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field

import numpy as np

from dbtools.camera import Intrinsics


@dataclass
class CameraFrame:
    """One registered RGB-D frame.

    ``depth`` (H, W) uint16 mm; ``color`` (H, W, 3) uint8 BGR or None; ``host_ns`` capture time
    (host monotonic ns, mid-exposure); ``recv_ns`` host receive time; ``device_ns`` the device
    clock (ns) or None; ``truth`` (simulated sources) ``{"pose": (27,), "label": str,
    "forearm_dir": (3,)}``.  The arrays belong to the frame: a source never reuses or changes
    them after ``read`` returns (the session writer keeps them until they are written).
    """

    seq: int
    host_ns: int
    recv_ns: int
    depth: np.ndarray
    color: np.ndarray | None
    intrinsics: Intrinsics
    device_ns: int | None = None
    exposure_us: float | None = None
    truth: dict | None = None


class EndOfStream(Exception):
    """Raised by ``CameraSource.read`` once the source will never give another frame."""


class CameraSource(abc.ABC):
    """An RGB-D camera: ``open()``, ``read()`` until ``EndOfStream``, ``close()`` (or ``with``).

    What the capture daemon relies on besides ``read``:

    ``t0_ns``, ``end_ns``   the recording window on the host clock (``set_window``; a source
                            that makes its own time line starts at ``t0_ns`` and ends at
                            ``end_ns``; a live camera ignores both).
    ``exhausted``           True once ``read`` has raised ``EndOfStream``.
    ``queue_depth``         frames waiting on the host side (0 if the source has no queue).
    ``intrinsics``          the intrinsics at the output size, or None until known.
    """

    name: str = "camera"

    def __init__(self) -> None:
        self.dropped = 0  # frames the source knows it lost (sequence gaps, renderer behind)
        self._new_drops: list[tuple[int, str]] = []  # (seq, reason) not yet reported, bounded
        self.t0_ns: int | None = None
        self.end_ns: int | None = None
        self.intrinsics: Intrinsics | None = None
        self.queue_depth = 0
        self._exhausted = False

    @property
    def exhausted(self) -> bool:
        return self._exhausted

    def _end(self) -> EndOfStream:
        """Mark the source exhausted; ``raise self._end()`` in ``read``."""
        self._exhausted = True
        return EndOfStream(f"{self.name}: no more frames")

    def set_window(self, t0_ns: int, end_ns: int | None) -> None:
        """The session window: start ``t0_ns`` and end ``end_ns`` (None = none given)."""
        self.t0_ns = int(t0_ns)
        if end_ns is not None:
            self.end_ns = int(end_ns)

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the device (raise DeviceError with a one-line reason when absent)."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> CameraFrame | None:
        """The next frame, or None if none arrived within ``timeout_s`` (try again).

        Raises ``EndOfStream`` when there will be no more frames, ``DeviceError`` on a fault.
        """

    def close(self) -> None:  # noqa: B027 (optional hook: sources without resources keep it)
        """Release the device."""

    def info(self) -> dict[str, str]:
        """Device identity for the session metadata (model, serial, firmware, ...)."""
        return {"source": self.name}

    def _note_drop(self, seq: int, reason: str) -> None:
        self.dropped += 1
        self._new_drops.append((seq, reason))
        del self._new_drops[:-1000]

    def pop_drops(self) -> list[tuple[int, str]]:
        """The drops (seq, reason) noted since the last call (at most the newest 1000)."""
        out, self._new_drops = self._new_drops, []
        return out

    def __enter__(self) -> "CameraSource":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RenderedCameraConfig:
    """Settings of the simulated camera.

    ``drop_prob`` drops frames at random (logged, as a real queue overflow would be);
    ``jitter_ns`` is the standard deviation of the capture-timestamp noise (clipped to a
    quarter period so timestamps stay monotonic); ``max_lag_s`` is how far the renderer may
    fall behind real time before frames are dropped.
    """

    fps: float = 30.0
    width: int = 640
    height: int = 480
    realtime: bool = True
    drop_prob: float = 0.0
    jitter_ns: int = 0
    max_lag_s: float = 2.0
    device_clock_offset_ns: int = 7_300_000_000
    exposure_us: float = 8000.0
    noise: bool = True
    seed: int = 0
    extra: dict = field(default_factory=dict)
    #: the subject's hand (``capture.sim_hand.SubjectHand.to_dict``); None: the model's own
    hand: dict | None = None
    #: stereo depth errors (``capture.sim_stereo.StereoNoise.to_dict``) instead of ``noise``
    stereo: dict | None = None


class RenderedCamera(CameraSource):
    """The simulated RGB-D camera: renders ``motion`` at ``t0_ns + k / fps`` (host clock).

    Frame ``k`` shows the pose ``motion.at(k / fps)``; the ground truth travels with the frame.
    Realtime mode waits for each capture instant; otherwise frames come as fast as they render
    (the timestamps stay nominal).  ``end_ns`` (host clock; default: the end of the motion)
    ends the stream.
    """

    name = "sim"

    def __init__(
        self,
        motion,
        t0_ns: int,
        cfg: RenderedCameraConfig | None = None,
        end_ns: int | None = None,
    ) -> None:
        super().__init__()
        self.motion = motion
        self.cfg = cfg or RenderedCameraConfig()
        self.set_window(t0_ns, end_ns)
        self.period_ns = int(round(1e9 / self.cfg.fps))
        self._k = 0
        self._rng = np.random.default_rng(self.cfg.seed + 17)
        self._renderer = None
        self.intrinsics = Intrinsics.default(self.cfg.width, self.cfg.height)

    def set_window(self, t0_ns: int, end_ns: int | None) -> None:
        self.t0_ns = int(t0_ns)
        self.end_ns = int(end_ns) if end_ns is not None else self.t0_ns + self.motion.duration_ns

    def open(self) -> None:
        from capture.sim_hand import SubjectHand
        from capture.sim_render import SensorNoise, SimRenderer
        from capture.sim_stereo import StereoNoise

        noise = SensorNoise() if self.cfg.noise else SensorNoise(enabled=False)
        hand = SubjectHand.from_dict(self.cfg.hand) if self.cfg.hand else None
        stereo = StereoNoise.from_dict(self.cfg.stereo) if self.cfg.stereo is not None else None
        self._renderer = SimRenderer(
            self.intrinsics, seed=self.cfg.seed, noise=noise, hand=hand, stereo=stereo
        )

    def info(self) -> dict[str, str]:
        from capture.sim_stereo import StereoNoise

        c = self.cfg
        out = {
            "source": "sim",
            "model": "handdb SimRenderer",
            "fps": str(c.fps),
            "size": f"{c.width}x{c.height}",
            "realtime": str(c.realtime),
            "drop_prob": str(c.drop_prob),
            "jitter_ns": str(c.jitter_ns),
            "device_clock_offset_ns": str(c.device_clock_offset_ns),
            "seed": str(c.seed),
            "depth": "simulated",
        }
        if c.stereo is not None:  # what annotate needs of the matcher (dbtools.annotate.sensor)
            st = StereoNoise.from_dict(c.stereo)
            out |= {
                "depth": "stereo",
                "stereo_width": str(st.stereo_width),
                "stereo_fatten_px": str(st.fatten_px),
                "stereo_baseline_mm": str(st.baseline_mm),
            }
        return out

    def read(self, timeout_s: float = 1.0) -> CameraFrame | None:
        if self._renderer is None:
            raise RuntimeError("RenderedCamera.read before open")
        while True:
            k = self._k
            t_nom = self.t0_ns + int(round(k * 1e9 / self.cfg.fps))
            if t_nom >= self.end_ns:
                raise self._end()
            self._k += 1
            if self.cfg.realtime:
                lag = time.monotonic_ns() - t_nom
                if lag > self.cfg.max_lag_s * 1e9:
                    self._note_drop(k, f"renderer {lag / 1e9:.2f} s behind real time")
                    continue
                if lag < 0:
                    time.sleep(-lag / 1e9)
            if self.cfg.drop_prob > 0 and self._rng.random() < self.cfg.drop_prob:
                self._note_drop(k, "simulated drop")
                continue
            break
        t_rel = t_nom - self.t0_ns
        pose, label, fdir = self.motion.at(t_rel)
        frame = self._renderer.render(pose, fdir)
        jitter = 0
        if self.cfg.jitter_ns:
            jitter = int(
                np.clip(
                    self._rng.normal(0, self.cfg.jitter_ns), -self.period_ns / 4, self.period_ns / 4
                )
            )
        host_ns = t_nom + jitter
        recv = time.monotonic_ns() if self.cfg.realtime else host_ns + 5_000_000
        return CameraFrame(
            seq=k,
            host_ns=host_ns,
            recv_ns=max(recv, host_ns),
            depth=frame.depth,
            color=frame.color,
            intrinsics=self.intrinsics,
            device_ns=t_rel + self.cfg.device_clock_offset_ns,
            exposure_us=self.cfg.exposure_us,
            truth={"pose": pose, "label": label, "forearm_dir": fdir},
        )

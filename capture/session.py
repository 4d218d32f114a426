"""A recorded session folder: layout, manifest and :class:`SessionReader`.

Layout::

    SESSION/
      manifest.json        written atomically at start, every few seconds, at the end
      camera.mcap          the camera daemon's file (camera-1.mcap, ... after restarts)
      glove.mcap           the glove daemon's file
      supervisor.mcap      prompts and supervisor events
      config.json          the resolved rig configuration
      .lock                held (flock) by the supervisor while it records
      .status/, logs/      daemon status files and logs

Camera messages per frame, all with MCAP ``sequence`` = frame seq, written in this
order: ``/camera/color`` (CompressedImage), ``/camera/depth`` (RawImage 16UC1),
``/camera/calibration`` (CameraCalibration), ``/sim/ground_truth`` (JSON, simulated
sources only) and last ``/camera/frame_info`` (JSON: seq, host/device time,
exposure), which commits the frame.  Log time = host receive time; publish
time = capture time on the host clock.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.records import Channel, Message, Metadata, Schema

from capture import messages as M
from capture.camera import CameraFrame
from capture.mcap_scan import ScanReport, iter_records
from dbtools.errors import DataError

MANIFEST = "manifest.json"
FORMAT = "handdb-session"
FORMAT_VERSION = 1
TOPIC_GLOVE_JOINTS = M.TOPIC_GLOVE_JOINTS
TOPIC_GLOVE_RAW = M.TOPIC_GLOVE_RAW


def write_manifest(folder: str | os.PathLike, manifest: dict) -> None:
    """Write ``manifest.json`` atomically (temp file, fsync, rename)."""
    from capture.diskio import write_atomic

    text = json.dumps(manifest, indent=1, sort_keys=True, default=_jsonable)
    write_atomic(Path(folder) / MANIFEST, text, fsync=True)


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


@dataclass
class RecordedGloveSample:
    """One glove reading as read back from a session: ``host_ns`` the sampling instant on the
    host clock (the message's publish time), device time (ns, device clock) and sequence, the
    raw sensor values and the joint angles (radians) with their names (``glove.driver.JOINT_NAMES``).

    (``glove.samples.GloveSample`` is what a driver hands out while recording.)"""

    host_ns: int
    device_ns: int | None
    seq: int
    raw: np.ndarray | None
    angles: np.ndarray
    names: list[str]


@dataclass
class GroundTruth:
    """Simulated-session truth: per frame seq/host time, pose (N, 27), label, and the injected
    glove clock (``glove_clock``: offset_ns, drift_ppm, ...) and motion spec."""

    frame_seq: np.ndarray
    frame_host_ns: np.ndarray
    poses: np.ndarray
    labels: np.ndarray
    glove_clock: dict
    motion: dict


_DECODERS = {
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.RawImage": RawImage,
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.JointStates": JointStates,
}


def decode(schema: Schema | None, channel: Channel, message: Message):
    """Decode one message of a session file (Foxglove protobuf or JSON)."""
    if channel.message_encoding == "json":
        return json.loads(message.data)
    if channel.message_encoding == "protobuf" and schema is not None:
        cls = _DECODERS.get(schema.name)
        if cls is None:
            from mcap_protobuf.decoder import DecoderFactory

            return DecoderFactory().decoder_for("protobuf", schema)(message.data)
        return cls.FromString(message.data)
    raise DataError(f"channel {channel.topic}: cannot decode encoding {channel.message_encoding!r}")


def iter_messages(
    path: Path, report: ScanReport | None = None, topics: set[str] | None = None
) -> Iterator[tuple[str, Message, object]]:
    """(topic, raw message, decoded) for every message of one file, in file order."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in iter_records(path, report):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise DataError(f"{path}: message on unknown channel {rec.channel_id}")
            if topics is not None and ch.topic not in topics:
                continue
            try:
                yield ch.topic, rec, decode(schemas.get(ch.schema_id), ch, rec)
            except DataError:
                raise
            except Exception as e:
                raise DataError(
                    f"{path}: {ch.topic} message seq {rec.sequence} does not decode: "
                    f"{type(e).__name__}: {e}"
                ) from None


class SessionReader:
    """Read a session folder (finished, crashed or recovered).

    Raises DataError when ``path`` is not a session (no/invalid manifest.json).
    ``reports`` collects one :class:`ScanReport` per file read, for damage reporting.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        mp = self.path / MANIFEST
        if not self.path.is_dir():
            raise DataError(f"{self.path}: not a session folder (no such directory)")
        try:
            self.manifest = json.loads(mp.read_text())
        except FileNotFoundError:
            hint = (
                f"; `handdb recover {self.path}` rebuilds it from the MCAP files"
                if any(self.path.glob("*.mcap"))
                else ""
            )
            raise DataError(f"{self.path}: not a session folder (no {MANIFEST}){hint}") from None
        except json.JSONDecodeError as e:
            raise DataError(
                f"{mp}: not valid JSON ({e}); `handdb recover {self.path}` rebuilds it"
            ) from None
        except OSError as e:
            raise DataError(f"{mp}: cannot read: {e.strerror or e}") from None
        if not isinstance(self.manifest, dict):
            raise DataError(
                f"{mp}: holds a JSON {type(self.manifest).__name__}, not an object; "
                f"`handdb recover {self.path}` rebuilds it"
            )
        if self.manifest.get("format") != FORMAT:
            raise DataError(f"{mp}: format is {self.manifest.get('format')!r}, expected {FORMAT!r}")
        if int(self.manifest.get("format_version", 0)) > FORMAT_VERSION:
            raise DataError(
                f"{mp}: format_version {self.manifest['format_version']} is newer than "
                f"this handdb reads ({FORMAT_VERSION})"
            )
        self.reports: dict[str, ScanReport] = {}

    # ------------------------------------------------------------------ files
    def device_files(self, device: str) -> list[Path]:
        """The MCAP files of ``device`` in recording order (existing ones only)."""
        dev = self.manifest.get("devices", {}).get(device, {})
        return [self.path / f for f in dev.get("files", []) if (self.path / f).exists()]

    def all_files(self) -> list[Path]:
        names = [f for d in self.manifest.get("devices", {}).values() for f in d.get("files", [])]
        sup = self.manifest.get("supervisor_file")
        if sup:
            names.append(sup)
        return [self.path / n for n in names if (self.path / n).exists()]

    def _iter(self, path: Path, topics: set[str] | None = None):
        rep = ScanReport(path)
        self.reports[path.name] = rep
        yield from iter_messages(path, rep, topics)

    # ------------------------------------------------------------------ streams
    def frames(self, color: bool = True, depth: bool = True) -> Iterator[CameraFrame]:
        """Camera frames in recording order; a frame whose commit record is missing is skipped."""
        from capture.messages import (
            decode_compressed_image,
            decode_depth_image,
            intrinsics_from_calibration,
        )

        for path in self.device_files("camera"):
            parts: dict[str, object] = {}
            intr = None
            for topic, msg, dec in self._iter(path):
                if topic == M.TOPIC_COLOR:
                    parts = {
                        "seq": msg.sequence,
                        "color": dec if color else None,
                        "recv": msg.log_time,
                    }
                elif topic == M.TOPIC_DEPTH:
                    parts["depth"] = dec if depth else None
                    parts.setdefault("recv", msg.log_time)
                elif topic == M.TOPIC_CALIBRATION:
                    intr = intrinsics_from_calibration(dec)
                elif topic == M.TOPIC_GROUND_TRUTH:
                    parts["truth"] = {
                        "pose": np.asarray(dec["pose"], float),
                        "label": dec["label"],
                        "forearm_dir": np.asarray(dec["forearm_dir"], float),
                    }
                elif topic == M.TOPIC_FRAME_INFO:
                    if "depth" not in parts or intr is None:
                        parts = {}
                        continue
                    c = parts.get("color")
                    d = parts["depth"]
                    yield CameraFrame(
                        seq=int(dec["seq"]),
                        host_ns=int(dec["host_ns"]),
                        recv_ns=int(parts["recv"]),
                        depth=decode_depth_image(d) if d is not None else None,
                        color=decode_compressed_image(c) if c is not None else None,
                        intrinsics=intr,
                        device_ns=dec.get("device_ns"),
                        exposure_us=dec.get("exposure_us"),
                        truth=parts.get("truth"),
                    )
                    parts = {}

    def frame_times(self) -> list[dict]:
        """The frame_info records only (fast: no image decoding)."""
        out = []
        for path in self.device_files("camera"):
            for _t, msg, dec in self._iter(path, {M.TOPIC_FRAME_INFO}):
                out.append({**dec, "log_ns": msg.log_time})
        return out

    def glove_samples(self) -> Iterator[RecordedGloveSample]:
        """Glove samples: ``/glove/joints`` (JointStates, model angles) joined with ``/glove/raw``."""
        for path in self.device_files("glove"):
            raw: dict[int, dict] = {}
            for topic, msg, dec in self._iter(path, {TOPIC_GLOVE_JOINTS, TOPIC_GLOVE_RAW}):
                if topic == TOPIC_GLOVE_RAW:
                    raw[msg.sequence] = dec
                    continue
                r = raw.pop(msg.sequence, {})
                names, ang = M.decode_joint_states(dec)
                dev = r.get("device_ns", r.get("device_time_ns"))
                vals = r.get("raw", r.get("values"))
                yield RecordedGloveSample(
                    host_ns=msg.publish_time,
                    device_ns=None if dev is None else int(dev),
                    seq=msg.sequence,
                    raw=None if vals is None else np.asarray(vals),
                    angles=ang,
                    names=names,
                )

    def events(self) -> list[dict]:
        """Every ``/events`` record of every file, with ``t_ns`` and ``file``, sorted by time."""
        out = []
        for path in self.all_files():
            for _t, msg, dec in self._iter(path, {M.TOPIC_EVENTS}):
                out.append({**dec, "t_ns": msg.publish_time, "file": path.name})
        out.sort(key=lambda e: e["t_ns"])
        return out

    def metadata(self, path: Path) -> dict[str, dict[str, str]]:
        return {r.name: r.metadata for r in iter_records(path) if isinstance(r, Metadata)}

    def camera_info(self) -> dict[str, str]:
        """The camera's ``info()`` as its daemon recorded it (the ``camera`` metadata record
        of the first camera file that has one; {} when none has)."""
        for path in self.device_files("camera"):
            info = self.metadata(path).get("camera")
            if info:
                return dict(info)
        return {}

    def ground_truth(self) -> GroundTruth:
        """Truth of a simulated session (DataError if the session is not simulated)."""
        gt = self.manifest.get("ground_truth")
        if not gt:
            raise DataError(f"{self.path}: no ground truth (not a simulated session)")
        seq, host, poses, labels = [], [], [], []
        info = {}
        for path in self.device_files("camera"):
            for topic, msg, dec in self._iter(path, {M.TOPIC_GROUND_TRUTH, M.TOPIC_FRAME_INFO}):
                if topic == M.TOPIC_GROUND_TRUTH:
                    info[msg.sequence] = dec
                elif msg.sequence in info:
                    g = info.pop(msg.sequence)
                    seq.append(dec["seq"])
                    host.append(dec["host_ns"])
                    poses.append(g["pose"])
                    labels.append(g["label"])
        clock = dict(gt.get("glove_clock", {}))
        for path in self.device_files("glove"):  # what the emulator actually injected, if it says
            for name, rec in self.metadata(path).items():
                if name in ("ground_truth", "glove_clock_truth"):
                    clock.update({f"emulator_{k}": v for k, v in rec.items()})
        return GroundTruth(
            np.asarray(seq, np.int64),
            np.asarray(host, np.int64),
            np.asarray(poses, float).reshape(-1, 27),
            np.asarray(labels, dtype=str),
            clock,
            dict(gt.get("motion", {})),
        )

"""Build and decode the Foxglove protobuf messages a session holds.

Color: ``foxglove.CompressedImage`` (JPEG by default, PNG lossless); depth:
``foxglove.RawImage`` ``16UC1`` little-endian millimetres (0 = no reading);
calibration: ``foxglove.CameraCalibration``; glove angles: ``foxglove.JointStates``.
Timestamps are host-monotonic nanoseconds (see DESIGN.md, "Time").
"""

from __future__ import annotations

import json
from typing import Sequence

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.well_known import MessageEncoding

from dbtools.camera import Intrinsics

#: Topic names used by the camera daemon and read by :class:`capture.session.SessionReader`.
TOPIC_COLOR = "/camera/color"
TOPIC_DEPTH = "/camera/depth"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_FRAME_INFO = "/camera/frame_info"
TOPIC_GROUND_TRUTH = "/sim/ground_truth"
TOPIC_EVENTS = "/events"
TOPIC_GLOVE_JOINTS = "/glove/joints"
TOPIC_GLOVE_RAW = "/glove/raw"


class MessageDecodeError(ValueError):
    """A message whose payload is not what its schema says."""


def compressed_image(
    bgr: np.ndarray, t_ns: int, frame_id: str = "camera_color", fmt: str = "jpeg", quality: int = 90
) -> CompressedImage:
    """Encode a (H, W, 3) uint8 BGR image as a CompressedImage (``fmt`` = ``jpeg`` or ``png``)."""
    msg, buf = compressed_image_parts(bgr, t_ns, frame_id, fmt, quality)
    msg.data = buf.tobytes()
    return msg


def compressed_image_parts(
    bgr: np.ndarray, t_ns: int, frame_id: str = "camera_color", fmt: str = "jpeg", quality: int = 90
) -> tuple[CompressedImage, np.ndarray]:
    """:func:`compressed_image` as (the message without ``data``, the encoded bytes as an array).

    For ``McapDeviceWriter.write_proto(..., payload=buf)``, which writes the same message
    without copying the encoded image.
    """
    img = np.asarray(bgr)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"color must be (H, W, 3) uint8 BGR, got {img.shape} {img.dtype}")
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"color format must be jpeg or png, got {fmt!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.shape} image as {fmt}")
    msg = CompressedImage(frame_id=frame_id, format=fmt)
    msg.timestamp.FromNanoseconds(int(t_ns))
    return msg, buf


def decode_compressed_image(msg: CompressedImage) -> np.ndarray:
    """CompressedImage -> (H, W, 3) uint8 BGR."""
    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise MessageDecodeError(
            f"CompressedImage ({msg.format}, {len(msg.data)} bytes) does not decode"
        )
    return img


def depth_image(depth_mm: np.ndarray, t_ns: int, frame_id: str = "camera_color") -> RawImage:
    """A (H, W) uint16 depth map in millimetres as a RawImage ``16UC1`` (little-endian)."""
    msg, rows = depth_image_parts(depth_mm, t_ns, frame_id)
    msg.data = rows.tobytes()
    return msg


def depth_image_parts(
    depth_mm: np.ndarray, t_ns: int, frame_id: str = "camera_color"
) -> tuple[RawImage, np.ndarray]:
    """:func:`depth_image` as (the message without ``data``, the little-endian C-order rows).

    The rows are ``depth_mm`` itself when it is already little-endian and C-contiguous.
    """
    d = np.asarray(depth_mm)
    if d.dtype != np.uint16 or d.ndim != 2:
        raise ValueError(f"depth must be (H, W) uint16 mm, got {d.shape} {d.dtype}")
    h, w = d.shape
    msg = RawImage(frame_id=frame_id, width=w, height=h, encoding="16UC1", step=2 * w)
    msg.timestamp.FromNanoseconds(int(t_ns))
    return msg, np.ascontiguousarray(d.astype("<u2", copy=False))


def decode_depth_image(msg: RawImage) -> np.ndarray:
    """RawImage ``16UC1``/``mono16`` -> (H, W) uint16 millimetres."""
    if msg.encoding not in ("16UC1", "mono16"):
        raise MessageDecodeError(f"depth RawImage has encoding {msg.encoding!r}, expected 16UC1")
    if msg.step < 2 * msg.width or len(msg.data) != msg.step * msg.height:
        raise MessageDecodeError(
            f"depth RawImage {msg.width}x{msg.height} step {msg.step} holds {len(msg.data)} bytes"
        )
    rows = np.frombuffer(msg.data, "<u2").reshape(msg.height, msg.step // 2)
    return rows[:, : msg.width].astype(np.uint16)


def camera_calibration(
    intr: Intrinsics, t_ns: int, frame_id: str = "camera_color"
) -> CameraCalibration:
    """Intrinsics -> CameraCalibration (K, R = I, P = [K | 0], row-major).

    ``dist`` of up to 5 coefficients is stored as ``plumb_bob``, up to 8 as ``rational_polynomial``;
    longer vectors keep the model name ``rational_polynomial`` only when the extra terms are zero.
    """
    dist = list(intr.dist)
    if len(dist) > 8:
        if any(abs(x) > 0 for x in dist[8:]):
            raise ValueError(
                f"{len(dist)} distortion coefficients with non-zero thin-prism/tilt "
                "terms do not fit a Foxglove distortion model"
            )
        dist = dist[:8]
    model = "plumb_bob" if len(dist) <= 5 else "rational_polynomial"
    if model == "plumb_bob":
        dist = dist + [0.0] * (5 - len(dist))
    else:
        dist = dist + [0.0] * (8 - len(dist))
    K = intr.K
    P = np.hstack([K, np.zeros((3, 1))])
    msg = CameraCalibration(
        frame_id=frame_id,
        width=intr.width,
        height=intr.height,
        distortion_model=model,
        D=dist,
        K=K.ravel().tolist(),
        R=np.eye(3).ravel().tolist(),
        P=P.ravel().tolist(),
    )
    msg.timestamp.FromNanoseconds(int(t_ns))
    return msg


def intrinsics_from_calibration(msg: CameraCalibration) -> Intrinsics:
    """CameraCalibration -> Intrinsics (trailing zero distortion terms dropped)."""
    if len(msg.K) != 9:
        raise MessageDecodeError(f"CameraCalibration K has {len(msg.K)} values, expected 9")
    dist = list(msg.D)
    while dist and dist[-1] == 0.0:
        dist.pop()
    return Intrinsics(msg.width, msg.height, msg.K[0], msg.K[4], msg.K[2], msg.K[5], tuple(dist))


def joint_states(names: Sequence[str], positions: Sequence[float], t_ns: int) -> JointStates:
    """Joint angles (radians) with their names as a JointStates message."""
    if len(names) != len(positions):
        raise ValueError(f"{len(names)} joint names but {len(positions)} positions")
    msg = JointStates(
        joints=[
            JointState(name=n, position=float(p)) for n, p in zip(names, positions, strict=True)
        ]
    )
    msg.timestamp.FromNanoseconds(int(t_ns))
    return msg


def decode_joint_states(msg: JointStates) -> tuple[list[str], np.ndarray]:
    """JointStates -> (names, positions (J,) float64 radians)."""
    return [j.name for j in msg.joints], np.array([j.position for j in msg.joints], np.float64)


def event(kind: str, message: str = "", **fields: object) -> dict:
    """An events-channel record: ``{"kind": ..., "message": ..., **fields}`` (JSON-serialisable)."""
    return {"kind": kind, "message": message, **fields}


class JsonDecoderFactory(McapDecoderFactory):
    """Decode ``json`` channels for ``mcap`` readers' ``iter_decoded_messages``."""

    def decoder_for(self, message_encoding: str, schema: object):
        if message_encoding != MessageEncoding.JSON:
            return None
        return lambda data: json.loads(data)


def decoder_factories() -> list[McapDecoderFactory]:
    """Decoder factories for every encoding a handdb session uses (protobuf, JSON)."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

    return [ProtobufDecoderFactory(), JsonDecoderFactory()]

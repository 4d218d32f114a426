"""Rows of ``annotations.parquet`` from fit results; writing and reading the file.

The columns are documented in ``dbtools.annotate`` (the package docstring).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from dbtools.annotate.render import project_points
from dbtools.annotate.result import EXCLUDE_FLAGS, FitResult, flag_names
from dbtools.camera import Intrinsics
from dbtools.errors import DataError
from dbtools.handmodel import ANGLE_DOF, POINT_NAMES

SCHEMA_VERSION = 2
FILENAME = "annotations.parquet"
WRIST_COLUMNS = ("w_rx", "w_ry", "w_rz", "w_tx", "w_ty", "w_tz")
ANGLE_COLUMNS = tuple(f"a_{n}" for n in ANGLE_DOF)
CAMERA_COLUMNS = tuple(f"c_{n}_{c}" for n in POINT_NAMES for c in "xyz")
DEPTH_UV_COLUMNS = tuple(f"d_{n}_{c}" for n in POINT_NAMES for c in "uv")
COLOR_UV_COLUMNS = tuple(f"i_{n}_{c}" for n in POINT_NAMES for c in "uv")
BASE_COLUMNS = ("frame_index", "frame_seq", "frame_time_ns", "ok", "flags", "status")
#: the fit's quality figures (numbers); QUALITY_COLUMNS adds how the fit started and its cost
FIT_NUMBER_COLUMNS = (
    "residual_mm",
    "coverage",
    "explained",
    "explained_wide",
    "outside",
    "tip_out_mm",
    "n_points",
)
QUALITY_COLUMNS = FIT_NUMBER_COLUMNS + ("init", "fit_ms")
REQUIRED_COLUMNS = (
    BASE_COLUMNS
    + WRIST_COLUMNS
    + ANGLE_COLUMNS
    + CAMERA_COLUMNS
    + DEPTH_UV_COLUMNS
    + COLOR_UV_COLUMNS
    + QUALITY_COLUMNS
    + ("mask_png",)
)


def encode_mask(mask: np.ndarray | None) -> bytes:
    """A part-id mask (H, W) uint8 as PNG bytes (b"" for None)."""
    if mask is None:
        return b""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(mask, dtype=np.uint8))
    if not ok:
        raise ValueError("could not encode the mask as PNG")
    return buf.tobytes()


def decode_mask(data: bytes) -> np.ndarray | None:
    """The (H, W) uint8 part-id mask of a ``mask_png`` cell (None when empty)."""
    if not data:
        return None
    m = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise DataError("annotations.parquet: a mask_png cell is not a PNG image")
    return m


def set_flags(row: dict, flags: int) -> None:
    """Set a row's ``flags`` and the ``ok`` and ``status`` columns that follow from them."""
    row["flags"] = int(flags)
    row["ok"] = bool((row["flags"] & EXCLUDE_FLAGS) == 0)
    row["status"] = "ok" if row["ok"] else ",".join(flag_names(row["flags"]))


def pose_columns(
    pose: np.ndarray,
    joints: np.ndarray,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics | None = None,
    color_extrinsic: np.ndarray | None = None,
) -> dict:
    """The pose, joint and 2-D keypoint columns (column -> float) of a row.

    ``pose`` (27,): wrist rotation vector and translation (mm), 21 joint angles (rad);
    ``joints`` (20, 3) mm in the depth camera frame.  The keypoints in the depth image
    (``d_*``) and the color image (``i_*``: ``color_intrinsics``, default the depth
    camera's, after ``color_extrinsic``) are there only when every joint is finite and in
    front of the camera (z > 0); otherwise those columns are left out, for the caller to
    fill or keep.
    """
    cols = dict(zip(WRIST_COLUMNS + ANGLE_COLUMNS, map(float, pose), strict=True))
    cols.update(zip(CAMERA_COLUMNS, map(float, joints.reshape(-1)), strict=True))
    if np.all(np.isfinite(joints)) and np.all(joints[:, 2] > 0):
        duv = project_points(joints, depth_intrinsics)
        cuv = project_points(joints, color_intrinsics or depth_intrinsics, color_extrinsic)
        cols.update(zip(DEPTH_UV_COLUMNS, map(float, duv.reshape(-1)), strict=True))
        cols.update(zip(COLOR_UV_COLUMNS, map(float, cuv.reshape(-1)), strict=True))
    return cols


def row_times_s(rows: list[dict]) -> np.ndarray:
    """(N,) capture times (s) of rows of ``annotations.parquet`` (0 where a row has none)."""
    return np.array([r.get("frame_time_ns", 0) for r in rows], float) * 1e-9


def result_row(
    result: FitResult,
    frame_index: int,
    frame_seq: int,
    frame_time_ns: int,
    depth_intrinsics: Intrinsics,
    color_intrinsics: Intrinsics | None = None,
    color_extrinsic: np.ndarray | None = None,
    model_mask: np.ndarray | None = None,
) -> dict:
    """One row (dict of column -> value) for a fit result."""
    row: dict = {
        "frame_index": int(frame_index),
        "frame_seq": int(frame_seq),
        "frame_time_ns": int(frame_time_ns),
    }
    set_flags(row, result.flags)
    row.update(
        pose_columns(
            result.pose, result.joints, depth_intrinsics, color_intrinsics, color_extrinsic
        )
    )
    for c in DEPTH_UV_COLUMNS + COLOR_UV_COLUMNS:  # no keypoints: NaN, in the columns' order
        row.setdefault(c, float("nan"))
    row.update(
        {
            "residual_mm": float(result.residual_mm),
            "coverage": float(result.coverage),
            "explained": float(result.explained),
            "explained_wide": float(result.explained_wide),
            "outside": float(result.outside),
            "tip_out_mm": float(result.tip_out_mm),
            "n_points": int(result.n_points),
            "init": result.init,
            "fit_ms": float(result.timings_ms.get("total", np.nan)),
            "mask_png": encode_mask(model_mask),
        }
    )
    return row


def write_annotations(path: str | Path, rows: list[dict], metadata: dict) -> Path:
    """Write rows to a parquet file atomically, with ``metadata`` (JSON) in the file's key-value metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    table = pd.DataFrame(rows, columns=list(REQUIRED_COLUMNS))
    at = pa.Table.from_pandas(table, preserve_index=False)
    meta = dict(at.schema.metadata or {})
    meta[b"handdb.annotations"] = json.dumps(
        {"schema_version": SCHEMA_VERSION, **metadata}, default=str
    ).encode()
    at = at.replace_schema_metadata(meta)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(at, tmp)
    tmp.replace(path)
    return path


def read_annotations(path: str | Path) -> tuple[pd.DataFrame, dict]:
    """(table, metadata) of an ``annotations.parquet``; DataError naming the file if it is not one."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    try:
        at = pq.read_table(path)
    except Exception as e:  # pyarrow raises several types for a damaged file
        raise DataError(f"{path}: not a readable parquet file ({e})") from None
    raw = (at.schema.metadata or {}).get(b"handdb.annotations")
    meta = json.loads(raw) if raw else {}
    table = at.to_pandas()
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(missing[:5])} (not an annotations.parquet "
            f"of schema {SCHEMA_VERSION})"
        )
    if int(meta.get("schema_version", SCHEMA_VERSION)) > SCHEMA_VERSION:
        raise DataError(
            f"{path}: schema_version {meta['schema_version']} is newer than this handdb reads"
        )
    return table, meta


def usable(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of good fits (no exclusion flag): what ``handdb build`` keeps by default."""
    return table[(table["flags"].to_numpy() & EXCLUDE_FLAGS) == 0]


def camera_positions(table: pd.DataFrame) -> np.ndarray:
    """(N, 20, 3) joint positions in the camera frame, mm."""
    return table[list(CAMERA_COLUMNS)].to_numpy(dtype=np.float64).reshape(-1, len(POINT_NAMES), 3)


def poses(table: pd.DataFrame) -> np.ndarray:
    """(N, 27) full poses (wrist rotation vector + translation mm, 21 angles)."""
    return table[list(WRIST_COLUMNS + ANGLE_COLUMNS)].to_numpy(dtype=np.float64)

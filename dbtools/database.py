"""Reading (and, via ``DatabaseWriter``, writing) handdb databases.

A database is a folder with ``manifest.json``, ``poses.parquet`` and ``frames/``
(format in ``docs/database-format.md``).  ``Database.open(path)`` reads the
table; frames are loaded lazily by the ``Sample`` objects it hands out::

    db = Database.open("db/asl")
    train = db.filter(split="train", has_color=True)
    for s in train:
        s.label, s.pose, s.depth_m, s.color
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from dbtools import dbformat as F
from dbtools.camera import Intrinsics
from dbtools.dbwriter import DatabaseWriter, check_output_folder, depth_mm_to_m
from dbtools.errors import DataError
from dbtools.exr import read_depth_exr
from dbtools.handmodel import N_POINTS, N_WRIST

__all__ = ["Database", "DatabaseWriter", "Sample", "check_output_folder", "depth_mm_to_m"]


def _none(x: Any) -> Any:
    """pandas missing values (None, NaN, pd.NA) -> None."""
    if x is None:
        return None
    try:
        import pandas as pd

        if pd.isna(x):
            return None
    except (TypeError, ValueError):
        pass
    return x


class Sample:
    """One database sample; frames are read from disk on first access.

    Attributes
    ----------
    id, label, split, source, sequence : str (label/split/sequence may be None)
    frame : int or None
        Frame number in the source recording.
    time_ns : int or None
    pose : ndarray (27,) float64
        NaN where unknown.
    positions : ndarray (20, 3) float64, mm
        NaN where unknown; ``positions_frame`` says "camera" or "hand".
    intrinsics : Intrinsics or None
    extra : dict
    """

    def __init__(self, root: Path, row: dict, pose: np.ndarray, positions: np.ndarray) -> None:
        self._root = root
        self.id: str = row["id"]
        self.label: str | None = _none(row.get("label"))
        self.split: str | None = _none(row.get("split"))
        self.source: str = _none(row.get("source")) or ""
        self.sequence: str | None = _none(row.get("sequence"))
        fr = _none(row.get("frame"))
        self.frame: int | None = None if fr is None else int(fr)
        t = _none(row.get("time_ns"))
        self.time_ns: int | None = None if t is None else int(t)
        self.pose = pose
        self.positions = positions
        self.positions_frame: str | None = _none(row.get("positions_frame"))
        self._paths = {k: _none(row.get(k)) for k in ("depth", "color", "mask")}
        intr = _none(row.get("intrinsics"))
        self.intrinsics: Intrinsics | None = (
            None if intr is None else Intrinsics.from_dict(json.loads(intr))
        )
        ex = _none(row.get("extra"))
        self.extra: dict = {} if ex is None else json.loads(ex)

    def __repr__(self) -> str:
        return f"Sample(id={self.id!r}, label={self.label!r}, split={self.split!r}, source={self.source!r})"

    @property
    def has_depth(self) -> bool:
        return self._paths["depth"] is not None

    @property
    def has_color(self) -> bool:
        return self._paths["color"] is not None

    @property
    def has_mask(self) -> bool:
        return self._paths["mask"] is not None

    def frame_path(self, kind: str) -> Path | None:
        """Absolute path of the "depth", "color" or "mask" file, or None."""
        rel = self._paths[kind]
        return None if rel is None else self._root / rel

    def _read_image(self, kind: str) -> np.ndarray | None:
        import cv2

        p = self.frame_path(kind)
        if p is None:
            return None
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"{p}: cannot read the {kind} image of sample {self.id}")
        return img

    @cached_property
    def depth_m(self) -> np.ndarray | None:
        """(H, W) float32 depth in metres, 0 = no reading; None if the sample has no depth."""
        p = self.frame_path("depth")
        if p is None:
            return None
        try:
            return read_depth_exr(p)
        except (OSError, ValueError) as e:
            raise DataError(f"{p}: cannot read the depth of sample {self.id}: {e}") from None

    @cached_property
    def color(self) -> np.ndarray | None:
        """(H, W, 3) uint8 BGR, or None."""
        img = self._read_image("color")
        if img is not None and img.ndim == 2:
            import cv2

            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return img

    @cached_property
    def mask(self) -> np.ndarray | None:
        """(H, W) uint8 (0/1 or part ids), or None."""
        return self._read_image("mask")


class Database:
    """A database folder (or a filtered view of one).  Use ``Database.open(path)``."""

    def __init__(self, root: Path, manifest: dict, table) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.table = table

    # -- opening ----------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike) -> "Database":
        """Open a database folder.

        Raises
        ------
        DataError
            If the folder is not a handdb database, has another format version,
            or its table is missing columns.
        """
        import pandas as pd

        root = Path(path)
        if not root.is_dir():
            raise DataError(f"{root}: not a database folder (does not exist or is not a folder)")
        mpath = root / F.MANIFEST
        if not mpath.is_file():
            raise DataError(f"{root}: not a handdb database (no {F.MANIFEST})")
        try:
            manifest = json.loads(mpath.read_text())
        except (OSError, ValueError) as e:
            raise DataError(f"{mpath}: unreadable manifest ({e})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != F.FORMAT_NAME:
            raise DataError(
                f"{mpath}: not a handdb database manifest (format is "
                f"{manifest.get('format') if isinstance(manifest, dict) else None!r})"
            )
        ver = manifest.get("format_version")
        if ver != F.FORMAT_VERSION:
            raise DataError(
                f"{mpath}: database format version {ver!r}, this handdb reads version "
                f"{F.FORMAT_VERSION}"
            )
        ppath = root / F.POSES
        try:
            table = pd.read_parquet(ppath)
        except Exception as e:  # pyarrow raises several types for missing/corrupt files
            raise DataError(f"{ppath}: cannot read the sample table ({e})") from None
        missing = [c for c in F.ALL_COLUMNS if c not in table.columns]
        if missing:
            raise DataError(
                f"{ppath}: missing columns {missing[:5]}{' ...' if len(missing) > 5 else ''}"
            )
        if table["id"].duplicated().any():
            raise DataError(f"{ppath}: duplicate sample ids")
        return cls(root, manifest, table.reset_index(drop=True))

    # -- table access ----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.table)

    def __repr__(self) -> str:
        return f"Database({str(self.root)!r}, {len(self)} samples)"

    @property
    def ids(self) -> list[str]:
        return self.table["id"].tolist()

    def _strings(self, col: str) -> np.ndarray | None:
        vals = [_none(x) for x in self.table[col].tolist()]
        if all(v is None for v in vals):
            return None
        if any(v is None for v in vals):
            return np.array(vals, dtype=object)
        return np.array(vals, dtype=str)

    @property
    def labels(self) -> np.ndarray | None:
        """(N,) str labels; None if no sample has a label (object array with None if only some do)."""
        return self._strings("label")

    @property
    def splits(self) -> np.ndarray | None:
        """(N,) split tags like ``labels``."""
        return self._strings("split")

    @property
    def sources(self) -> list[str]:
        return self.table["source"].tolist()

    @property
    def frames(self) -> np.ndarray:
        """(N,) int64 source frame numbers, -1 where unknown."""
        return self.table["frame"].fillna(-1).to_numpy(np.int64)

    @property
    def poses(self) -> np.ndarray:
        """(N, 27) float64 poses (radians, wrist translation mm), NaN where unknown."""
        return self.table[list(F.POSE_COLUMNS)].to_numpy(np.float64)

    @property
    def angles(self) -> np.ndarray:
        """(N, 21) float64 joint angles in radians (NaN where unknown)."""
        return self.poses[:, N_WRIST:]

    @property
    def positions(self) -> np.ndarray:
        """(N, 20, 3) float64 positions in mm, NaN where unknown."""
        return self.table[list(F.POSITION_COLUMNS)].to_numpy(np.float64).reshape(-1, N_POINTS, 3)

    def _has(self, col: str) -> np.ndarray:
        return self.table[col].notna().to_numpy()

    @property
    def has_pose(self) -> np.ndarray:
        """(N,) bool: all 21 joint angles known."""
        return np.all(np.isfinite(self.angles), axis=1)

    # -- views ----------------------------------------------------------------------
    def _view(self, keep: np.ndarray) -> "Database":
        return Database(self.root, self.manifest, self.table[keep].reset_index(drop=True))

    def filter(
        self,
        label: str | Iterable[str] | None = None,
        split: str | Iterable[str] | None = None,
        ids: Iterable[str] | None = None,
        *,
        has_depth: bool | None = None,
        has_color: bool | None = None,
        has_mask: bool | None = None,
        has_pose: bool | None = None,
        sequence: str | Iterable[str] | None = None,
    ) -> "Database":
        """A view with the samples matching every given criterion (``None`` = no constraint).

        ``label``, ``split``, ``sequence``: one value or several; ``ids``: sample ids;
        ``has_*``: keep samples with (True) or without (False) that kind of data.
        """
        keep = np.ones(len(self), dtype=bool)

        def isin(col: str, v) -> np.ndarray:
            vals = [v] if isinstance(v, str) else list(v)
            return self.table[col].isin(vals).to_numpy()

        if label is not None:
            keep &= isin("label", label)
        if split is not None:
            keep &= isin("split", split)
        if sequence is not None:
            keep &= isin("sequence", sequence)
        if ids is not None:
            keep &= isin("id", ids)
        for flag, col in ((has_depth, "depth"), (has_color, "color"), (has_mask, "mask")):
            if flag is not None:
                keep &= self._has(col) == bool(flag)
        if has_pose is not None:
            keep &= self.has_pose == bool(has_pose)
        return self._view(keep)

    def take(self, indices: Iterable[int]) -> "Database":
        """A view of the samples at these row indices, in that order."""
        idx = np.asarray(list(indices), dtype=np.int64)
        return Database(self.root, self.manifest, self.table.iloc[idx].reset_index(drop=True))

    # -- samples ----------------------------------------------------------------------
    def __getitem__(self, key: int | str) -> Sample:
        if isinstance(key, str):
            hits = np.flatnonzero(self.table["id"].to_numpy() == key)
            if not len(hits):
                raise KeyError(key)
            i = int(hits[0])
        else:
            i = int(key)
            if i < 0:
                i += len(self)
            if not 0 <= i < len(self):
                raise IndexError(f"sample index {key} out of range for {len(self)} samples")
        row = self.table.iloc[i]
        vals = row.to_numpy()
        cols = self.table.columns
        d = dict(zip(cols, vals, strict=True))
        pose = np.array([d[c] for c in F.POSE_COLUMNS], dtype=np.float64)
        pos = np.array([d[c] for c in F.POSITION_COLUMNS], dtype=np.float64).reshape(N_POINTS, 3)
        return Sample(self.root, d, pose, pos)

    def records(self) -> Iterator[tuple[dict, np.ndarray, np.ndarray]]:
        """(row, pose, positions) of every sample, in table order.

        ``row`` is the table row as a dict (column -> value), ``pose`` a (27,) float64 row of
        :attr:`poses` and ``positions`` a (20, 3) float64 row of :attr:`positions` (views of
        arrays built once for the whole table).  One table-to-records pass, not a pandas row
        lookup per sample.
        """
        records = self.table.to_dict("records")
        poses = self.poses
        positions = self.positions
        for i, d in enumerate(records):
            yield d, poses[i], positions[i]

    def __iter__(self) -> Iterator[Sample]:
        for d, pose, pos in self.records():
            yield Sample(self.root, d, pose, pos)

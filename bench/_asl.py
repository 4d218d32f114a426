"""ASL finger-spelling crops read in place (../shared/data/asl-fingerspelling-a) for the SRC benches.

``load_asl(db=None)`` returns (train, test) lists of samples with color, split by
contiguous frame ranges per letter (first 2/3 train, last 1/3 test).  With
``db`` (a database folder made by ``handdb import asl``) the samples come from
``dbtools.database``; otherwise the PNG files are read directly.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from dbtools.datapaths import shared_data_dir


class PngSample:
    """A database-like sample over one ASL depth/color PNG pair."""

    def __init__(self, depth_path: Path, color_path: Path | None, label: str, frame: int) -> None:
        self._d, self._c = depth_path, color_path
        self.label, self.frame = label, frame
        self.id = f"{label}_{frame:04d}"
        self.intrinsics = None

    def frame_path(self, kind: str):
        return {"depth": self._d, "color": self._c, "mask": None}[kind]

    @cached_property
    def depth_m(self) -> np.ndarray:
        return cv2.imread(str(self._d), cv2.IMREAD_UNCHANGED).astype(np.float32) * np.float32(0.001)

    @cached_property
    def color(self) -> np.ndarray | None:
        return None if self._c is None else cv2.imread(str(self._c), cv2.IMREAD_COLOR)


def _contiguous(samples: list, frac: float = 2 / 3) -> tuple[list, list]:
    train, test = [], []
    by = {}
    for s in samples:
        by.setdefault(s.label, []).append(s)
    for lab in sorted(by):
        ss = sorted(by[lab], key=lambda s: s.frame)
        k = int(round(frac * len(ss)))
        train += ss[:k]
        test += ss[k:]
    return train, test


def load_asl(db: str | None = None, every: int = 1) -> tuple[list, list]:
    """(train, test) samples with color; ``every`` keeps every n-th frame of each letter (quick runs)."""
    if db:
        from dbtools.database import Database

        d = Database.open(db)
        samples = [s for s in d if s.has_color]
    else:
        root = shared_data_dir() / "asl-fingerspelling-a"
        if not root.is_dir():
            raise SystemExit(f"ASL data not found at {root} (set HANDDB_DATA)")
        samples = []
        pat = re.compile(r"color_(\d+)_(\d+)\.png$")
        for letter in sorted(p.name for p in root.iterdir() if p.is_dir()):
            for cp in sorted((root / letter).glob("color_*.png")):
                m = pat.search(cp.name)
                dp = cp.with_name(cp.name.replace("color_", "depth_"))
                if m and dp.exists():
                    samples.append(PngSample(dp, cp, letter, int(m.group(2))))
    train, test = _contiguous(samples)
    if every > 1:
        train, test = train[::every], test[::every]
    return train, test

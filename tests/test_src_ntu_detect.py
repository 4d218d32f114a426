"""Whole-frame hand detection of the Xu pipeline on real NTU Kinect frames (palms marked by eye)."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from dbtools.camera import Intrinsics
from dbtools.handseg import HandExtractor, HandSegError

MARKS = Path(__file__).parent / "data" / "ntu_palm_marks.csv"
KINECT = Intrinsics(640, 480, 575.8, 575.8, 319.5, 239.5)  # the importer's nominal intrinsics


def _frames(shared_data):
    src = shared_data / "ntu-hand-digits" / "Depth"
    if not src.is_dir():
        pytest.skip(f"NTU hand digits not found under {shared_data}")
    with MARKS.open() as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")][1:]
    out = []
    for name, px, py, *_ in rows:
        d = cv2.imread(str(src / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        if d is not None:
            out.append((name, d, (int(px), int(py))))
    if len(out) < 40:
        pytest.skip(f"only {len(out)} of the marked NTU frames found")
    return out


def _hits(frames, detector):
    hits = 0
    for _, d, (px, py) in frames:
        ex = HandExtractor(KINECT, detector=detector, track=False, n_candidates=40)
        try:
            m = ex.extract(d).mask
        except HandSegError:
            continue
        # the marked palm centre lies inside (or within 1 cm of) the extracted hand
        near = cv2.dilate(m, np.ones((9, 9), np.uint8))
        hits += bool(near[py, px])
    return hits


def test_default_detector_finds_the_marked_palm_in_whole_kinect_frames(shared_data):
    frames = _frames(shared_data)
    n = len(frames)
    default = _hits(frames, "handloc+chamfer")
    assert default >= 0.9 * n, f"palm inside the mask on {default}/{n} frames"
    # the paper's chamfer detector alone lands on background or the arm on most of them
    # (17 of the 50; a third of them here, it is slow)
    few = frames[::3]
    assert _hits(few, "chamfer") < _hits(few, "handloc+chamfer")

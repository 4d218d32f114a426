"""SIG on the real Kinect ASL crops (read in place from the shared data folder)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import shared_subdir

from recognizers.sig.signature import PERS, extract_signature


def _frames(root, letter, n=6):
    fs = sorted((root / letter).glob("depth_*.png"))
    return [cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in fs[:: max(len(fs) // n, 1)][:n]]


@pytest.fixture(scope="module")
def asl(shared_data):
    return shared_subdir(shared_data, "asl-fingerspelling-a")


def test_extended_fingers_counted(asl):
    # persistent segments (> 0.8 radii) are extended fingers: V two, W three, I one (little
    # finger), B one (four fingers held together), A and S none (fists)
    def n_fingers(letter):
        return np.array(
            [
                int(np.sum(extract_signature(d).signature[:, PERS] > 0.8))
                for d in _frames(asl, letter, 12)
            ]
        )

    assert np.mean(n_fingers("v") >= 2) >= 0.5
    assert np.mean(n_fingers("w") >= 3) >= 0.5
    assert np.median(n_fingers("i")) == 1 and np.median(n_fingers("b")) == 1
    assert n_fingers("a").max() == 0 and n_fingers("s").max() == 0


def test_deterministic_and_wrist_at_the_cut(asl):
    for d in _frames(asl, "b", 4) + _frames(asl, "y", 4):
        a, b = extract_signature(d), extract_signature(d.copy())
        assert a.circle == b.circle and np.array_equal(a.signature, b.signature)
        # crops: the forearm leaves through the lower part of the image; the wrist points down
        ang = a.wrist_phi * 2 * np.pi - np.pi
        assert np.sin(ang) > 0.3


def test_ntu_v_sign_fingers_get_like_masses_by_area(shared_data):
    """NTU G3 (index and middle finger up, whole 640x480 Kinect frames): the two fingers are alike,
    so their masses should be; the paper's rectangle gives the finger beside a flat stretch of
    palm outline the mass of the whole stretch, the area weight does not."""
    from dbtools.importers.ntu import KINECT_V1_NOMINAL
    from recognizers.sig.signature import SigParams, W

    ntu = shared_subdir(shared_data, "ntu-hand-digits")
    ratios = {"paper": [], "area": []}
    for k in range(1, 6):
        for f in sorted((ntu / "Depth" / f"P{k}" / "G3").glob("*.png"))[::2]:
            d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            for rule in ratios:
                sig = extract_signature(d, SigParams(weight=rule), KINECT_V1_NOMINAL.fx).signature
                fingers = np.sort(sig[sig[:, PERS] > 0.8][:, W])
                if len(fingers) >= 2:
                    ratios[rule].append(fingers[-1] / fingers[-2])
    assert len(ratios["area"]) >= 20 and len(ratios["paper"]) >= 20
    assert np.median(ratios["area"]) < 1.4
    assert np.median(ratios["area"]) < np.median(ratios["paper"]) - 0.15


def test_ntu_one_subject_left_out(shared_data):
    """Fit on NTU P2-P5 (whole frames), query P1: the SIG methods' own signature and index."""
    from dbtools.importers.ntu import KINECT_V1_NOMINAL
    from recognizers.sig.emd import EmdParams
    from recognizers.sig.index import IndexParams, SignatureIndex
    from recognizers.sig.methods import SIG_INDEX
    from recognizers.sig.signature import SigParams

    ntu = shared_subdir(shared_data, "ntu-hand-digits") / "Depth"
    sp, rows = SigParams(), []
    for f in sorted(ntu.glob("P[1-5]/G*/*.png")):
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        rows.append(
            (
                f.parent.parent.name,
                f.parent.name,
                extract_signature(d, sp, KINECT_V1_NOMINAL.fx).signature,
            )
        )
    assert len(rows) == 500
    train = [(g, s) for p, g, s in rows if p != "P1"]
    test = [(g, s) for p, g, s in rows if p == "P1"]
    for params, floor in ((SIG_INDEX, 0.97), (IndexParams(speedups=False), 0.97)):
        index = SignatureIndex([s for _, s in train], params)
        hits = [train[int(index.query(s, 1, EmdParams())[0][0])][0] == g for g, s in test]
        assert np.mean(hits) >= floor, params

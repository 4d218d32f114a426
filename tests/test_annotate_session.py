"""`handdb annotate SESSION` end to end on a short recorded simulated session, then `handdb build` on it.

aligned.parquet is made from the simulator's ground truth (what a perfect sync
gives), with one frame marked as a glove gap and one frame without joint
angles, so that the flags of both paths are exercised.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _aligned_truth import write_aligned_truth
from _sim_session import record_sim

from capture.session import SessionReader
from dbtools.annotate.fit import FLAG_ALIGNED_EXCLUDED, FLAG_NO_ANGLES
from dbtools.annotate.table import camera_positions, decode_mask, read_annotations, usable
from dbtools.database import Database
from dbtools.errors import UserError
from dbtools.fk import forward_kinematics
from handdb.cli import main

GAP, NO_ANGLES = 7, 11  # frame positions given a glove gap / NaN joint angles


def _write_aligned(session) -> pd.DataFrame:
    return write_aligned_truth(session, gap_frames=[GAP], no_angle_frames=[NO_ANGLES])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("ann") / "s"
    assert record_sim(out, "--fast", "--seed", "7", duration=1.2) == 0
    _write_aligned(out)
    return out


def test_annotate_session_matches_ground_truth_and_flags(session, capsys):
    assert main(["annotate", str(session), "--preview", "3"]) == 0
    text = capsys.readouterr().out
    table, meta = read_annotations(session / "annotations.parquet")
    g = SessionReader(session).ground_truth()
    assert len(table) == len(g.frame_seq) >= 20
    assert table["frame_seq"].tolist() == g.frame_seq.tolist()
    assert meta["segmenter"] == "auto" and "open3d" in meta["versions"]
    # held postures fitted with the mean glove reading; the gap and the NaN row break stretches
    assert meta["glove_average"] == "held"
    assert 0 < meta["glove_held_frames"] <= len(table) - 2 * 7
    # no edge fattening taken out by default; auto reads the recording's camera info, which
    # says its depth is not stereo
    assert meta["edge_fatten"]["px"] == 0.0
    from handdb.commands.annotate import _edge_fatten

    reader = SessionReader(session)
    assert reader.camera_info()["depth"] == "simulated"
    intr = next(iter(reader.frames(color=False))).intrinsics
    px, why = _edge_fatten("auto", reader, intr)
    assert px == 0.0 and "simulated" in why
    assert _edge_fatten("2.5", reader, intr)[0] == 2.5
    with pytest.raises(UserError, match="--edge-fatten-px"):
        _edge_fatten("wide", reader, intr)
    # the two injected failures are flagged, everything else fits
    assert table["flags"].iloc[GAP] & FLAG_ALIGNED_EXCLUDED
    assert table["flags"].iloc[NO_ANGLES] & FLAG_NO_ANGLES
    assert np.all(np.isnan(camera_positions(table)[NO_ANGLES]))
    good = usable(table)
    assert len(good) == len(table) - 2, table.loc[~table["ok"], ["frame_index", "status"]]
    assert f"{len(good)} good, 2 flagged" in text
    # fitted joints against the true poses (camera frame, mm)
    err = np.linalg.norm(
        camera_positions(good) - forward_kinematics(g.poses[good.index]), axis=2
    ).mean(1)
    assert err.mean() < 3.0 and err.max() < 8.0, err
    m = decode_mask(good["mask_png"].iloc[0])
    assert m.shape == (480, 640) and (m >= 2).sum() > 1000
    prev = sorted(p.name for p in (session / "annotate_preview").iterdir())
    assert "worst.png" in prev and len(prev) == 4


def test_build_excludes_flagged_annotations(session, tmp_path, capsys):
    if not (session / "annotations.parquet").exists():
        assert main(["annotate", str(session)]) == 0
    table, _ = read_annotations(session / "annotations.parquet")
    assert main(["build", str(tmp_path / "db"), str(session), "--epsilon-deg", "0"]) == 0
    db = Database.open(tmp_path / "db")
    ex = db.manifest["sampling"]["excluded"]
    # the glove gap is excluded by the aligned flags, the frame without angles by the annotation
    assert ex.get("flagged glove_gap") == 1 and ex.get("annotation not valid") == 1, ex
    assert len(db) == len(usable(table))
    # the database carries the annotation's wrist pose and camera-frame positions
    assert np.all(np.isfinite(db.poses)) and all(s.positions_frame == "camera" for s in db)
    by_seq = table.set_index("frame_seq")
    seqs = [int(s.source.rsplit("#seq", 1)[1]) for s in db]  # build's source is "<session>#seq<N>"
    assert not set(seqs) & set(table["frame_seq"].iloc[[GAP, NO_ANGLES]])
    np.testing.assert_allclose(
        db.positions, camera_positions(by_seq.loc[seqs].reset_index()), atol=1e-9
    )

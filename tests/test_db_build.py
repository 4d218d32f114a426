"""handdb build on a recorded simulated session (aligned.parquet made from the simulator's ground truth)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _aligned_truth import write_aligned_truth
from _sim_session import record_sim

from capture.session import SessionReader
from dbtools import aligned as A
from dbtools.database import Database
from dbtools.errors import DataError, UserError
from dbtools.fk import forward_kinematics
from dbtools.handmodel import WRIST_DOF
from dbtools.posedist import angle_distance_deg
from handdb.cli import main


def _write_aligned(session, flag_every: int = 0) -> pd.DataFrame:
    n = len(SessionReader(session).ground_truth().frame_seq)
    return write_aligned_truth(session, gap_frames=range(0, n, flag_every) if flag_every else ())


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("sess") / "s1"
    assert record_sim(out, "--fast", "--seed", "4") == 0
    _write_aligned(out, flag_every=5)
    return out


def test_build_samples_and_exports_frames(session, tmp_path, capsys):
    aligned = pd.read_parquet(session / "aligned.parquet")
    n_flagged = int((aligned["flags"] != 0).sum())
    out = tmp_path / "db"
    assert main(["build", str(out), str(session), "--epsilon-deg", "2"]) == 0
    text = capsys.readouterr().out
    assert f"{n_flagged} flagged glove_gap" in text
    db = Database.open(out)
    s = db.manifest["sampling"]
    assert s["n_omega"] == len(aligned) - n_flagged and s["n_lambda"] == len(db) == s["written"]
    assert s["dispersion"] < 2.0 and s["epsilon"] == 2.0 and s["metric"] == "angles"
    assert s["excluded"] == {"flagged glove_gap": n_flagged}
    # every pair in the database is at least the dispersion apart (eq. 1, degrees)
    a = db.poses
    D = angle_distance_deg(a[:, None], a[None]) + np.eye(len(db)) * 1e9
    assert D.min() >= s["dispersion"] - 1e-9
    # frames are the session's frames at the chosen seq, depth in metres
    frames = {f.seq: f for f in SessionReader(session).frames()}
    for smp in db:
        seq = int(smp.source.rsplit("#seq", 1)[1])
        f = frames[seq]
        assert np.array_equal(smp.depth_m, (f.depth.astype(np.float64) / 1000).astype(np.float32))
        assert np.array_equal(smp.color, f.color) and smp.intrinsics == f.intrinsics
        row = aligned[aligned["frame_seq"] == seq].iloc[0]
        assert row["flags"] == 0 and smp.frame == row["frame_index"]
        assert np.allclose(smp.pose[6:], row[list(A.ANGLE_COLUMNS)].to_numpy(float))
    # the farthest pair of Omega is in the database
    good = aligned[aligned["flags"] == 0]
    om = good[list(A.ANGLE_COLUMNS)].to_numpy(float)
    Do = angle_distance_deg(om[:, None], om[None])
    ranks = {smp.extra["lambda_rank"]: smp for smp in db}
    assert angle_distance_deg(ranks[0].pose, ranks[1].pose) == pytest.approx(Do.max())


def test_build_max_and_positions(session, tmp_path):
    out = tmp_path / "db"
    assert main(["build", str(out), str(session), "--max", "5", "--metric", "positions"]) == 0
    db = Database.open(out)
    assert len(db) == 5 and db.manifest["sampling"]["stop_reason"] == "max_samples"
    assert db.manifest["sampling"]["unit"] == "mm"


def test_build_bad_input(session, tmp_path, capsys):
    bare = tmp_path / "bare"
    assert record_sim(bare, "--fast", duration=1) == 0
    capsys.readouterr()
    assert main(["build", str(tmp_path / "db"), str(session), str(bare)]) == 3
    assert "no aligned.parquet" in capsys.readouterr().err
    assert not (tmp_path / "db").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bare"]  # nothing half-written
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("x")
    assert main(["build", str(full), str(session)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (
        main(
            [
                "build",
                str(tmp_path / "db"),
                str(session),
                "--metric",
                "positions",
                "--epsilon-deg",
                "3",
            ]
        )
        == 2
    )
    from dbtools.build import build_database

    with pytest.raises(UserError, match="twice"):
        build_database(tmp_path / "db", [session, session], lambda s: iter(()))
    with pytest.raises(DataError, match="none of the chosen frames"):
        build_database(tmp_path / "db", [session], lambda s: iter(()))
    assert not (tmp_path / "db").exists()


def test_build_uses_annotations_when_present(session, tmp_path):
    aligned = pd.read_parquet(session / "aligned.parquet")
    ann_dir = tmp_path / "s2"
    ann_dir.mkdir()
    for f in session.iterdir():
        if f.is_file():
            (ann_dir / f.name).write_bytes(f.read_bytes())
    g = SessionReader(session).ground_truth()
    ann = pd.DataFrame(
        {
            "frame_seq": g.frame_seq.astype(np.int64),
            **{f"a_{n}": g.poses[:, i] for i, n in enumerate(WRIST_DOF)},
            "valid": np.arange(len(g.frame_seq)) % 3 != 0,
        }
    )
    ann.to_parquet(ann_dir / "annotations.parquet")
    out = tmp_path / "db"
    assert main(["build", str(out), str(ann_dir)]) == 0
    db = Database.open(out)
    ex = db.manifest["sampling"]["excluded"]
    assert ex["annotation not valid"] == int(
        ((np.arange(len(aligned)) % 3 == 0) & (aligned["flags"] == 0)).sum()
    )
    assert np.all(np.isfinite(db.poses)) and all(s.positions_frame == "camera" for s in db)
    assert np.allclose(db.positions, forward_kinematics(db.poses))
    json.dumps(db.manifest)

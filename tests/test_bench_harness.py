"""The benchmark harness and ``handdb bench`` on small synthetic databases."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _sig_synth import synth_hand

from dbtools.database import Database
from dbtools.dbwriter import DatabaseWriter
from recognizers.base import FrameError, Prediction, Recognizer
from recognizers.harness import predict_timed, run_benchmark
from recognizers.metrics import classification_scores, confusion_matrix, regression_errors

SHAPES = {"one": (-90,), "two": (-30, -150), "side": (-10,)}


def _make_db(path, n_per, seed, bad=0):
    rng = np.random.default_rng(seed)
    with DatabaseWriter(path, sources=["synthetic"], params={"seed": seed}) as w:
        for lab, fingers in SHAPES.items():
            for k in range(n_per):
                rot = rng.uniform(-10, 10)
                d = synth_hand(fingers, rotation=rot, radius=rng.uniform(18, 26))
                pose = np.zeros(27)
                pose[6:] = rng.normal(0, 0.02, 21) + {"one": 0.1, "two": 0.5, "side": 1.0}[lab]
                w.add(id=f"{lab}_{k:03d}", label=lab, source="synthetic", depth_m=d, pose=pose)
        if bad:  # no pose on these: the NN bound cannot answer them either
            tiny = np.full((240, 320), 3.0, np.float32)
            tiny[100:106, 100:108] = 0.8
            frames = {
                "zero": np.zeros((240, 320), np.float32),  # no reading at all
                "wall": np.full((240, 320), 1.2, np.float32),  # nothing nearer than the background
                "cut": synth_hand(
                    (-90, 0), size=(60, 80), centre=(2, 58), radius=30
                ),  # off the border
                "tiny": tiny,
            }  # boundary too short
            for k, d in frames.items():
                w.add(id=f"bad_{k}", label="one", source="synthetic", depth_m=d)
    return Database.open(path)


@pytest.fixture(scope="module")
def dbs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    return _make_db(root / "train", 6, 1), _make_db(root / "test", 3, 2, bad=True), root


def test_classify_report(dbs):
    train, test, root = dbs
    out = root / "out_cls"
    res = run_benchmark(
        train, test, ["sig", "sig-exact", "nn-pose"], "classify", out, log=lambda s: None
    )
    saved = json.loads((out / "results.json").read_text())
    for name in ("sig", "sig-exact"):
        r = saved[name]
        # 9 good queries, all right; the 4 bad frames are errors counted as wrong
        assert r["n_queries"] == 13 and r["errors"]["count"] == 4
        assert r["accuracy"] == pytest.approx(9 / 13) and r["accuracy_answered"] == 1.0
        reasons = " | ".join(r["errors"]["reasons"])
        for words in (
            "no valid reading",
            "no object nearer than the background",
            "touches the image border",
            "boundary too short",
        ):
            assert words in reasons
        assert (out / r["confusion_png"]).is_file()
        assert r["timings"]["query"]["n"] == 9 and r["timings"]["query"]["p95_ms"] > 0
        assert r["per_class"]["two"]["accuracy"] == 1.0
    nn = saved["nn-pose"]  # the bound uses the true pose: right on every frame that has one
    assert nn["accuracy"] == pytest.approx(9 / 13) and nn["accuracy_answered"] == 1.0
    assert "no ground-truth pose" in " ".join(nn["errors"]["reasons"])
    md = (out / "report.md").read_text()
    assert "| sig |" in md and "| sig-exact |" in md
    assert res["_run"]["task"] == "classify"


def test_regress_report(dbs):
    train, test, root = dbs
    out = root / "out_reg"
    run_benchmark(train, test, ["sig", "nn-pose"], "regress", out, log=lambda s: None)
    saved = json.loads((out / "results.json").read_text())
    sig, nn = saved["sig"], saved["nn-pose"]
    assert sig["fingertip_mm"]["n"] == 9
    assert sig["fingertip_best_of_5_mm"]["mean"] <= sig["fingertip_mm"]["mean"] + 1e-9
    assert nn["fingertip_mm"]["mean"] <= sig["fingertip_mm"]["mean"] + 1e-9
    assert (out / "fingertip_errors.png").is_file()


class _Flaky(Recognizer):
    name = "flaky"
    tasks = ("classify",)

    def fit(self, db):
        return self

    def predict_one(self, sample):
        if sample.id.endswith("1"):
            raise FrameError("cannot do odd frames: id ends in 1")
        if sample.id.endswith("2"):
            raise RuntimeError("boom")
        return Prediction(label=sample.label)


def test_predict_timed_turns_failures_into_errors(dbs):
    _, test, _ = dbs
    rec = _Flaky()
    preds = [predict_timed(rec, s)[0] for s in test]
    errs = [p.error for p in preds if p.error]
    assert any("cannot do odd frames" in e for e in errs)
    assert any(e.startswith("unexpected RuntimeError") for e in errs)
    assert sum(p.error is None for p in preds) > 0


def test_metrics_known_answers():
    sc = classification_scores(["a", "a", "b", "b"], ["a", "b", "b", None])
    assert sc["accuracy"] == 0.5 and sc["accuracy_answered"] == pytest.approx(2 / 3)
    assert sc["per_class"]["b"]["confused_with"] == {"(error)": 1}
    cm, labels = confusion_matrix(["a", "a", "b", "b"], ["a", "b", "b", None])
    assert labels == ["a", "b"] and cm.tolist() == [[1, 1, 0], [0, 1, 1]]
    p = np.zeros((2, 27))
    q = p.copy()
    q[1, 6:] = 0.3
    e = regression_errors(p, q)
    assert e["fingertip_mm"][0] == 0 and e["fingertip_mm"][1] > 5
    q[0, 3:6] = [100, -50, 400]  # translation alone is not an error
    assert regression_errors(p, q)["fingertip_mm"][0] == pytest.approx(0, abs=1e-9)


def test_cli(dbs, capsys):
    from handdb.cli import main

    train, test, root = dbs
    out = root / "cli"
    rc = main(
        [
            "bench",
            "--train",
            str(train.root),
            "--test",
            str(test.root),
            "--method",
            "sig",
            "--method",
            "thumb-nn",
            "--task",
            "classify",
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and (out / "results.json").is_file()
    ran = set(json.loads((out / "results.json").read_text())) - {"_run"}
    assert ran == {"sig", "thumb-nn"}  # a repeated --method adds to the list
    assert (
        main(
            [
                "bench",
                "--train",
                str(train.root),
                "--test",
                str(test.root),
                "--method",
                "nope",
                "--task",
                "classify",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    rc = main(
        [
            "bench",
            "--train",
            str(train.root),
            "--test",
            str(train.root),
            "--holdout",
            "0.34",
            "--method",
            "sig",
            "--task",
            "classify",
            "--out",
            str(root / "hold"),
        ]
    )
    r = json.loads((root / "hold" / "results.json").read_text())
    assert rc == 0 and r["_run"]["test"]["n"] == 6 and r["_run"]["train"]["n"] == 12


def test_glove_only_poses_are_compared_in_the_hand_frame():
    from dbtools.refposes import reference_pose

    rot = np.r_[0.3, -1.2, 0.4, 10.0, 20.0, 500.0]
    a, b = reference_pose("fist", wrist=rot), reference_pose("open", wrist=rot)
    full = regression_errors(a[None], b[None])
    glove_only = b.copy()
    glove_only[:6] = np.nan  # a glove gives the joint angles, not the hand's orientation
    e = regression_errors(a[None], glove_only[None])
    # the same finger articulation error, measured in the hand frame
    assert e["fingertip_mm"][0] == pytest.approx(full["fingertip_mm"][0], rel=1e-9)
    assert e["hand_frame"][0] and not full["hand_frame"][0]
    broken = b.copy()
    broken[10] = np.nan
    assert np.isnan(regression_errors(a[None], broken[None])["fingertip_mm"][0])

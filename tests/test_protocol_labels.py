"""Protocol labels cover held poses only: a frame on the way into a pose is not labelled as it.

The simulator's truth (the Motion's per-sample label) says ``transition`` between targets; the
prompts a protocol schedules must label exactly the frames whose truth is the prompted pose.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _sim_session import record_sim

from capture.manifest_rebuild import rebuild_manifest
from capture.protocol import Protocol, build_motion, default_prompts
from capture.session import SessionReader

PROTOCOLS = Path(__file__).resolve().parents[1] / "capture" / "protocols"
FPS = 30.0


def _frame_times(t0_s: float, t1_s: float) -> np.ndarray:
    """Camera frame times (s) of a 30 fps grid inside [t0_s, t1_s)."""
    k = np.arange(np.ceil(t0_s * FPS - 1e-9), np.ceil(t1_s * FPS - 1e-9))
    return k / FPS


@pytest.mark.parametrize("name", ["xu_eight_postures.toml", "sig_paper.toml"])
def test_every_labelled_frame_of_a_protocol_holds_its_pose(name):
    proto = Protocol.load(PROTOCOLS / name)
    keys, prompts = proto.keyframes(seed=4)
    motion = build_motion({"kind": "protocol", "file": str(PROTOCOLS / name), "seed": 4})
    held = [p for p in prompts if p.label not in ("wrist_sweep", "random")]
    assert len(held) >= 6
    for p in held:
        assert p.t_s < p.t_label_s < p.t_end_s, p
        inside = _frame_times(p.t_label_s, p.t_end_s)
        truth = {motion.at(int(round(t * 1e9)))[1] for t in inside}
        assert truth == {p.label}, (p, truth)
        # the span before it (shown, hand still moving) is the transition, left unlabelled
        before = _frame_times(p.t_s + 0.05, p.t_label_s - 0.05)
        assert len(before) and {motion.at(int(round(t * 1e9)))[1] for t in before} == {
            "transition"
        }, p
    # the held span is the step's hold_s; the transition_s before it is not labelled
    six = [p for p in prompts if p.label == "six"]
    if name.startswith("xu"):
        assert [round(p.t_end_s - p.t_label_s, 6) for p in six] == [2.0, 2.0]
        assert [round(p.t_label_s - p.t_s, 6) for p in six] == [1.0, 1.0]


def test_unguided_prompts_label_the_gesture_after_the_move():
    d = default_prompts(60.0)
    assert all(p.t_s < p.t_label_s < p.t_end_s for p in d)
    assert all(abs((p.t_end_s - p.t_label_s) - 0.8) < 1e-9 for p in d)


@pytest.fixture(scope="module")
def two_pose_session(tmp_path_factory):
    """A simulated `handdb record --protocol` session: fist, then thumb, 0.6 s holds."""
    tmp = tmp_path_factory.mktemp("protolabels")
    proto = tmp / "p.toml"
    proto.write_text(
        "init = false\nclosing_init = false\n"
        '[[step]]\npose = "fist"\nhold_s = 0.6\ntransition_s = 0.5\n'
        '[[step]]\npose = "thumb"\nhold_s = 0.6\ntransition_s = 0.5\n'
    )
    out = tmp / "s"
    assert record_sim(out, "--fast", "--protocol", str(proto), "--seed", "2", duration=2.8) == 0
    return out


def test_recorded_protocol_labels_match_the_simulated_truth(two_pose_session):
    """`handdb record --protocol` on the simulated rig: the prompt events, applied to the frames
    as sync applies them ([t_start_ns, t_end_ns) on the host clock), give each labelled frame
    its true pose; frames in transitions stay unlabelled; a rebuilt manifest keeps both times."""
    out = two_pose_session
    r = SessionReader(out)
    gt = r.ground_truth()
    host = {int(f["seq"]): int(f["host_ns"]) for f in r.frame_times()}
    t = np.array([host[int(s)] for s in gt.frame_seq])
    labels = np.full(len(t), "", dtype=object)
    prompts = [e for e in r.events() if e["kind"] == "prompt"]
    assert [e["label"] for e in prompts] == ["fist", "thumb"]
    for e in prompts:
        labels[(t >= int(e["t_start_ns"])) & (t < int(e["t_end_ns"]))] = e["label"]
        assert e["t_shown_s"] < e["t_start_s"]
    for pose in ("fist", "thumb"):
        sel = labels == pose
        assert sel.sum() >= 12, pose  # 0.6 s at 30 fps, less a frame at either end
        assert set(gt.labels[sel]) == {pose}, (pose, set(gt.labels[sel]))
    # unlabelled: the transitions and the rest, and at most the one frame on a hold's closing
    # instant (the span is half-open, the simulator's hold closed)
    missed = (labels == "") & ~np.isin(gt.labels, ["rest", "transition"])
    assert missed.sum() <= len(prompts), gt.labels[missed]
    assert (gt.labels[labels == ""] == "transition").sum() >= 20  # two 0.5 s transitions
    rebuilt = rebuild_manifest(out)["prompts"]
    assert [(p["label"], p["t_s"] < p["t_hold_s"]) for p in rebuilt] == [
        ("fist", True),
        ("thumb", True),
    ]


def test_demo_label_check_counts_frames_whose_truth_is_their_label(two_pose_session):
    from handdb.demo import label_check

    gt = SessionReader(two_pose_session).ground_truth()
    lab = dict(zip(gt.frame_seq.tolist(), gt.labels.tolist(), strict=True))
    held = [q for q, v in lab.items() if v == "thumb"][:5]
    moving = [q for q, v in lab.items() if v == "transition"][:3]
    view = SimpleNamespace(
        sources=[f"s#seq{q}" for q in held + moving], labels=["thumb"] * (len(held) + len(moving))
    )
    assert label_check(view, two_pose_session) == (5, 8)


def test_demo_per_label_spreads_k_samples_over_every_hold(tmp_path):
    from dbtools.database import Database
    from dbtools.dbwriter import DatabaseWriter
    from handdb.demo import per_label

    # two holds of "a" (frames 0-9 and 40-49), one of "b" (20-29), unlabelled frames between;
    # written out of time order
    spans = {"a": [*range(0, 10), *range(40, 50)], "b": list(range(20, 30))}
    rows = [(f, lab) for lab, fr in spans.items() for f in fr] + [(f, None) for f in range(30, 40)]
    with DatabaseWriter(tmp_path / "db", sources=["synthetic"], params={}) as w:
        for f, lab in reversed(rows):
            w.add(
                id=f"f{f:03d}", label=lab, depth_m=np.full((8, 8), 0.5), frame=f, time_ns=f * 10**6
            )
    db = Database.open(tmp_path / "db")
    got = per_label(db, ["a", "b", "missing"], 4)
    frames = {
        lab: sorted(int(i[1:]) for i, x in zip(got.ids, got.labels, strict=True) if x == lab)
        for lab in "ab"
    }
    # evenly over the 20 frames of "a" in time order (0-9, 40-49): ranks 0, 6, 13, 19
    assert frames == {"a": [0, 6, 43, 49], "b": [20, 23, 26, 29]}
    assert len(got) == 8
    # fewer frames than asked: all of them, once
    assert len(per_label(db, ["b"], 50)) == 10

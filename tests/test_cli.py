"""The command line: every verb listed, user errors as one line, exit codes."""

import subprocess
import sys

import pytest

from dbtools.errors import UserError
from handdb import cli


def test_help_lists_every_registered_verb(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    parser = cli.build_parser()
    verbs = [a for a in parser._subparsers._group_actions[0].choices]  # noqa: SLF001
    assert "demo" in verbs
    for v in verbs:
        assert v in out


def test_no_verb_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_user_error_is_one_line_without_traceback(monkeypatch, capsys):
    import handdb.demo

    def boom(*a, **k):
        raise UserError("cannot create output folder /x: Permission denied")

    monkeypatch.setattr(handdb.demo, "run_demo", boom)
    assert cli.main(["demo", "--out", "/x"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "handdb demo: error: cannot create output folder /x: Permission denied"
    assert "Traceback" not in err


def test_debug_shows_the_traceback(monkeypatch, capsys):
    import handdb.demo

    monkeypatch.setattr(
        handdb.demo, "run_demo", lambda *a, **k: (_ for _ in ()).throw(UserError("bad"))
    )
    assert cli.main(["--debug", "demo"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_demo_runs_the_whole_flow_and_recovers_the_injected_latency(tmp_path):
    """The main job end to end (quick mode): two recorded sessions, sync, build, benches, report."""
    import json

    out = tmp_path / "demo"
    r = subprocess.run(
        [sys.executable, "-m", "handdb", "demo", "--out", str(out), "--quick"],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "[7/7]" in r.stdout and "demo finished" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["summary"]) == 5
    page = (out / "report" / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 8  # sync plots, coverage, confusions, boxes
    for name in ("train", "test"):
        sync = json.loads((out / "sessions" / name / "sync.json").read_text())
        latency = {"train": 120.0, "test": 80.0}[name]  # injected by the demo's rig files
        # within 1 ms (a broken alignment is off by tens of ms), and sync's own stated sigma at
        # the reference time stays small and covers the error
        sigma = sync["mapping_uncertainty"]["var_offset_ms2"] ** 0.5
        err = abs(sync["offset_ms"] + latency)
        assert sigma < 5.0 and err < 1.0 and err <= 3 * sigma, (name, sync["offset_ms"], sigma)
    assert (out / "sessions" / "test" / "annotations.parquet").is_file()
    cls = json.loads((out / "bench_classify" / "results.json").read_text())
    for m in ("sig", "src", "thumb-nn"):
        assert 0.0 <= cls[m]["accuracy"] <= 1.0 and cls[m]["n_queries"] > 0
    assert cls["sig"]["accuracy"] > 1 / 8  # better than chance over the eight postures
    # classification asks about held postures only: every label of the database and of the
    # queries is the simulator's true pose of that frame (no transition frames labelled)
    import re

    md = (out / "report" / "report.md").read_text()
    held = dict(
        (n, (int(h), int(m))) for n, h, m in re.findall(r"(train|test) (\d+) of (\d+) held", md)
    )
    assert set(held) == {"train", "test"} and all(h == m > 0 for h, m in held.values()), held
    rob = json.loads((out / "bench_robust" / "results.json").read_text())
    assert "rotate:90" in rob["sig"]["robustness"]
    # a second run into the same folder is refused instead of mixing two runs
    again = subprocess.run(
        [sys.executable, "-m", "handdb", "demo", "--out", str(out), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 2 and "not empty" in again.stderr

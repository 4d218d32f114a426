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

    monkeypatch.setattr(handdb.demo, "run_demo", lambda *a, **k: (_ for _ in ()).throw(UserError("bad")))
    assert cli.main(["--debug", "demo"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_demo_renders_and_writes_a_contact_sheet(tmp_path):
    r = subprocess.run([sys.executable, "-m", "handdb", "demo", "--out", str(tmp_path), "--seconds", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "contact_sheet.png").stat().st_size > 10_000
    assert len(list((tmp_path / "sim_frames").glob("depth_*.png"))) == 30
    assert "demo finished" in r.stdout

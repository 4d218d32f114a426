"""`handdb record` of a short session on the simulated rig, as the session tests make them."""

from __future__ import annotations

from pathlib import Path

from handdb.cli import main


def record_sim(out: Path, *extra: str, duration: float = 2.0, glove: str = "none") -> int:
    """Record ``duration`` seconds from the simulated camera (and ``glove``) into ``out``;
    ``extra`` are further `handdb record` options.  Returns the CLI's exit code."""
    argv = ["record", str(out), "--camera", "sim", "--glove", glove, "--duration", str(duration)]
    return main([*argv, *extra])

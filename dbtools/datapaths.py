"""Where the shared real data lives: ``$HANDDB_DATA`` or ``../shared/data`` next to the project checkout."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def shared_data_dir() -> Path:
    """The folder of real recordings (asl-fingerspelling-a, libras-cyberglove, sr305-depth)."""
    env = os.environ.get("HANDDB_DATA")
    return Path(env) if env else (PROJECT_ROOT.parent / "shared" / "data")

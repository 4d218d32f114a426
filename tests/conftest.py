"""Shared fixtures: the real-data folder (skipped with a clear reason when absent)."""

from __future__ import annotations

import pytest

import handdb  # noqa: F401  (sets OMP_WAIT_POLICY before numba starts its threads)
from dbtools.datapaths import shared_data_dir


@pytest.fixture(scope="session")
def shared_data():
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data not found at {d} (set HANDDB_DATA to the shared/data folder)")
    return d


def shared_subdir(shared_data, name):
    p = shared_data / name
    if not p.is_dir():
        pytest.skip(f"real data {name} not found under {shared_data}")
    return p

"""Shared helpers of the Python package's tests (they start real engines)."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def alive(pid):
    """Whether a process (or a zombie not yet reaped) with this id exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return False
    return state != "Z"


@pytest.fixture
def detector():
    path = REPO / "models" / "detector"
    assert path.is_dir(), f"the published detector is missing at {path}"
    return str(path)

"""Where the real sensor samples live (../shared/data, or $GSF_TEST_DATA) for tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(
    os.environ.get("GSF_TEST_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")
)


def real_file(relative: str) -> Path:
    """The sample at DATA/relative, or skip the test saying what is missing."""
    path = DATA / relative
    if not path.exists():
        pytest.skip(f"real sensor sample {path} is absent (set GSF_TEST_DATA to its folder)")
    return path

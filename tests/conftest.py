from __future__ import annotations

from pathlib import Path

import pytest
from dataset_factory import Log, make_logs, write_dataset


@pytest.fixture(scope="session")
def logs() -> list[Log]:
    return make_logs()


@pytest.fixture
def dataset_path(tmp_path: Path, logs: list[Log]) -> Path:
    root = tmp_path / "dataset"
    write_dataset(root, logs)
    return root

"""gsf-data validate / info through click."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner
from dataset_factory import CAMERA, LIDAR

from gsf_data.cli import main


def test_validate_ok(dataset_path: Path) -> None:
    result = CliRunner().invoke(main, ["validate", str(dataset_path)])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"OK {dataset_path}: 10 frames")


def test_validate_error_without_traceback(dataset_path: Path) -> None:
    boxes = dataset_path / "boxes" / "part-00001.parquet"
    boxes.unlink()
    result = CliRunner().invoke(main, ["validate", str(dataset_path)])
    assert result.exit_code == 1
    assert f"error: {boxes}: missing" in result.output
    assert "Traceback" not in result.output


def test_info_text_and_json(dataset_path: Path) -> None:
    text = CliRunner().invoke(main, ["info", str(dataset_path)])
    assert text.exit_code == 0, text.output
    assert "frames    10 in 2 shards, 2 logs; train: 5, val: 5" in text.output
    result = CliRunner().invoke(main, ["info", str(dataset_path), "--json"])
    summary = json.loads(result.output)
    assert summary["splits"] == {"train": 5, "val": 5} and summary["logs"] == 2
    assert summary["lidar"][LIDAR]["scans"] == 10
    assert summary["camera"][CAMERA]["resolutions"] == {"8x6": 10}
    assert summary["boxes"]["count"] == sum(summary["boxes"]["per_category"].values())
    assert summary["components"]["frames"]["files"] == 2


def test_info_on_a_non_dataset(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["info", str(tmp_path)])
    assert result.exit_code == 1 and "no manifest" in result.output
    assert "Traceback" not in result.output

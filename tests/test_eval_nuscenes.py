"""The nuScenes protocol against nuscenes-devkit's own numbers (tests/data/nuscenes_reference.json,
made by scripts/nuscenes_reference.py in the devkit's environment), plus its rules by hand."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from devkit_env import run_script_in_devkit

from gsf_eval.ground_truth import GroundTruth, ground_truth_from_table
from gsf_eval.predictions import Predictions, predictions_from_table
from gsf_eval.protocols.nuscenes import evaluate_nuscenes

REFERENCE = Path(__file__).parent / "data" / "nuscenes_reference.json"
TOLERANCE = 1e-6


def load_case(case: dict[str, Any]) -> tuple[GroundTruth, Predictions]:
    """The case's frames, ground truth and detections as gsf reads them (bare tables)."""
    frames = pa.Table.from_pylist(
        [{"log_id": f["log_id"], "frame_id": f["frame_id"]} for f in case["frames"]]
    )
    # the generator gives every frame a ground-truth row: a bare table lists frames by rows
    gt = ground_truth_from_table(pa.Table.from_pylist(case["gt"]), "reference gt")
    poses = np.array([f["world_from_ego"] for f in case["frames"]]).reshape(-1, 4, 4)
    at = gt.frames.locate(frames.column("log_id"), frames.column("frame_id").to_numpy())
    world_from_ego = np.empty((len(gt.frames), 4, 4))
    world_from_ego[at[at >= 0]] = poses[at >= 0]
    gt = dataclasses.replace(gt, world_from_ego=world_from_ego)
    pred = predictions_from_table(
        pa.Table.from_pylist(case["pred"]), gt.frames, "reference pred", "gt"
    )
    return gt, pred


def cases() -> list[dict[str, Any]]:
    if not REFERENCE.is_file():
        pytest.skip(f"{REFERENCE} missing")
    data: list[dict[str, Any]] = json.loads(REFERENCE.read_text())["cases"]
    return data


@pytest.mark.parametrize("index", range(12))
def test_equals_the_devkit(index: int) -> None:
    case = cases()[index]
    gt, pred = load_case(case)
    result = evaluate_nuscenes(gt, pred).to_json()
    devkit = case["devkit"]
    assert len(pred) == len(case["pred"])
    for key in ("mAP", "NDS", "mATE", "mASE", "mAOE"):
        assert result[key] == pytest.approx(devkit[key], abs=TOLERANCE), key
    assert result["mAVE"] is None and result["mAAE"] is None
    assert devkit["mAVE"] == 1.0 and devkit["mAAE"] == 1.0
    assert sorted(result["per_class"]) == sorted(devkit["per_class"])
    for name, theirs in devkit["per_class"].items():
        mine = result["per_class"][name]
        for threshold in ("0.5", "1.0", "2.0", "4.0"):
            assert mine["ap_by_threshold"][threshold] == pytest.approx(
                theirs[threshold], abs=TOLERANCE
            ), (name, threshold)
        for key in ("ate", "ase", "aoe"):
            if theirs[key] is None:
                assert mine[key] is None
            else:
                assert mine[key] == pytest.approx(theirs[key], abs=TOLERANCE), (name, key)


def test_the_committed_reference_is_the_devkits(tmp_path: Path) -> None:
    """Rerun the devkit on the same cases: the committed numbers are its numbers."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "nuscenes_reference.py"
    run_script_in_devkit(script, str(tmp_path / "again.json"))
    again = json.loads((tmp_path / "again.json").read_text())["cases"]
    for mine, theirs in zip(cases(), again, strict=True):
        # equal to the last few bits: numpy's trigonometry (the orientation errors) rounds
        # differently on other CPU kinds (AVX-512 vs AVX2 kernels), by ~1e-16
        _assert_close(mine["devkit"], theirs["devkit"], "devkit")


def _assert_close(mine: Any, theirs: Any, where: str) -> None:
    """Equal structure and values, floats to 1e-12 relative."""
    if isinstance(mine, dict):
        assert isinstance(theirs, dict) and sorted(mine) == sorted(theirs), where
        for key in mine:
            _assert_close(mine[key], theirs[key], f"{where}/{key}")
    elif isinstance(mine, float) and isinstance(theirs, float):
        assert mine == pytest.approx(theirs, rel=1e-12, abs=1e-15), where
    else:
        assert mine == theirs, where

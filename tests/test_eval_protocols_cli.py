"""`gsf-eval report/compare --protocol nuscenes|waymo` end to end on a synthetic dataset."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_eval.cli import main

COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("protocols") / "synth"
    synthesize(root, SynthSpec(logs=1, frames=3, rig="none"))
    return root


def make_run(synth: Path, where: Path, boxes: pa.Table) -> Path:
    where.mkdir(parents=True)
    scores = pa.array(np.linspace(0.99, 0.5, boxes.num_rows))
    pq.write_table(
        boxes.select(COLUMNS).append_column("score", scores), where / "predictions.parquet"
    )
    (where / "run.json").write_text(json.dumps({"dataset": str(synth), "name": where.name}))
    return where


def invoke(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_perfect_detections_by_every_protocol(synth: Path, tmp_path: Path) -> None:
    boxes = Dataset.open(synth).read_component("boxes")
    # the devkit removes ground truth without points but keeps the detections there (false
    # positives): a perfect detector detects only boxes with points
    seen = boxes.filter(pc.greater(boxes.column("num_lidar_points"), 0))
    assert seen.num_rows < boxes.num_rows
    run = make_run(synth, tmp_path / "perfect", seen)
    result = invoke("report", run, "--protocol", "nuscenes", "--protocol", "waymo")
    assert result.exit_code == 0, result.output
    assert "nuScenes: mAP 100.0 NDS 80.0" in result.output
    data = json.loads((run / "eval" / "metrics.json").read_text())
    assert data["settings"]["protocols"] == ["gsf", "nuscenes", "waymo"]
    nus = data["nuscenes"]
    # AP 1 per class; translation, scale and orientation errors 0; velocity and attribute
    # errors taken as 1: NDS = (5 * 1 + 3) / 10
    assert nus["mAP"] == pytest.approx(1.0) and nus["NDS"] == pytest.approx(0.8)
    assert nus["mATE"] == pytest.approx(0.0, abs=1e-9) and nus["mAVE"] is None
    assert nus["class"] == "car" and nus["ap"] == pytest.approx(1.0)
    waymo = data["waymo"]
    assert waymo["class"] == "vehicle" and waymo["iou"] == "3d"
    for level in ("L1", "L2"):
        assert waymo[level]["ap"] == pytest.approx(1.0)
        assert waymo[level]["aph"] == pytest.approx(1.0)
    points = seen.column("num_lidar_points").to_numpy()
    vehicles = pc.is_in(seen.column("category"), pa.array(["car", "truck"])).to_numpy(
        zero_copy_only=False
    )
    assert waymo["L2"]["num_gt"] == int((vehicles & (points > 0)).sum())
    assert waymo["L1"]["num_gt"] == int((vehicles & (points > 5)).sum())
    report = (run / "eval" / "report.md").read_text()
    assert "## nuScenes protocol" in report and "## Waymo protocol" in report
    for figure in ("nuscenes.png", "waymo.png"):
        assert f"]({figure})" in report
        assert (run / "eval" / figure).read_bytes()[:4] == b"\x89PNG"


def test_gsf_alone_is_todays_report(synth: Path, tmp_path: Path) -> None:
    run = make_run(synth, tmp_path / "plain", Dataset.open(synth).read_component("boxes"))
    assert invoke("report", run).exit_code == 0
    data = json.loads((run / "eval" / "metrics.json").read_text())
    assert "nuscenes" not in data and "waymo" not in data
    assert not (run / "eval" / "nuscenes.png").exists()


def test_bev_iou_for_waymo_and_compare_columns(synth: Path, tmp_path: Path) -> None:
    boxes = Dataset.open(synth).read_component("boxes")
    perfect = make_run(synth, tmp_path / "perfect", boxes)
    # every box lifted by its height: BEV IoU 1, 3D IoU 0
    lifted = boxes.set_column(
        boxes.column_names.index("z"), "z", pc.add(boxes.column("z"), boxes.column("height"))
    )
    lifted_run = make_run(synth, tmp_path / "lifted", lifted)
    out = tmp_path / "cmp"
    result = invoke("compare", perfect, lifted_run, "--out", out, "--protocol", "waymo")
    assert result.exit_code == 0, result.output
    table = (out / "comparison.md").read_text()
    assert "Waymo L1 AP (%)" in table and "Waymo L2 APH (%)" in table
    with (out / "comparison.csv").open() as f:
        rows = {r["run"]: r for r in csv.DictReader(f)}
    assert float(rows["perfect"]["waymo_l1_ap"]) == pytest.approx(1.0)
    assert float(rows["lifted"]["waymo_l1_ap"]) == 0.0
    bev = invoke("report", lifted_run, "--protocol", "waymo", "--waymo-iou", "bev")
    assert bev.exit_code == 0, bev.output
    data = json.loads((lifted_run / "eval" / "metrics.json").read_text())
    assert data["waymo"]["iou"] == "bev" and data["waymo"]["L1"]["ap"] == pytest.approx(1.0)


def test_protocol_errors(synth: Path, tmp_path: Path) -> None:
    boxes = Dataset.open(synth).read_component("boxes")
    run = make_run(synth, tmp_path / "run", boxes)
    bad = invoke("report", run, "--protocol", "kitti")
    assert bad.exit_code == 2 and "kitti" in bad.output
    # a bare boxes table without point counts cannot be scored by the benchmarks' rules
    bare = tmp_path / "gt.parquet"
    pq.write_table(boxes.select(COLUMNS), bare)
    result = invoke("report", run, "--gt", bare, "--protocol", "nuscenes")
    assert result.exit_code == 1
    assert result.output.startswith("error: ") and "num_lidar_points" in result.output
    assert "Traceback" not in result.output

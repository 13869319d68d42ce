"""`gsf-eval export --format nuscenes|kitti|av2`: files the benchmarks' tools read, naming the
source samples of converted logs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from devkit_env import run_in_devkit
from real_data import real_file

from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.convert.sources.kitti import read_calib
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_eval.cli import main
from gsf_eval.exports.av2_detections import AV2_COLUMNS
from gsf_eval.exports.kitti_labels import read_kitti_labels

AV2_NAMES = {"car": "REGULAR_VEHICLE", "truck": "TRUCK", "pedestrian": "PEDESTRIAN"}
COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


def perfect_run(
    dataset: Path, where: Path, split: str | None = None, *, seen_only: bool = False
) -> Path:
    """A run whose detections are the dataset's boxes (those with LiDAR points for
    seen_only), score 1 - row / N."""
    boxes = Dataset.open(dataset).read_component("boxes")
    if seen_only:
        boxes = boxes.filter(pc.greater(boxes.column("num_lidar_points"), 0))
    boxes = boxes.select(COLUMNS)
    scores = pa.array(1.0 - np.arange(boxes.num_rows) / max(boxes.num_rows, 1))
    where.mkdir(parents=True)
    pq.write_table(boxes.append_column("score", scores), where / "predictions.parquet")
    (where / "run.json").write_text(json.dumps({"dataset": str(dataset), "split": split}))
    return where


def export(run: Path, fmt: str, out: Path, *extra: str) -> str:
    result = CliRunner().invoke(
        main, ["export", str(run), "--format", fmt, "--out", str(out), *extra]
    )
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("exports") / "synth"
    synthesize(root, SynthSpec(logs=2, frames=2, rig="panoramic", image_width=64, image_height=36))
    return root


def test_nuscenes_results_in_the_global_frame(synth: Path, tmp_path: Path) -> None:
    run = perfect_run(synth, tmp_path / "run")
    out = tmp_path / "results.json"
    output = export(run, "nuscenes", out)
    assert "no source sample token" in output
    data = json.loads(out.read_text())
    assert set(data["meta"]) == {"use_camera", "use_lidar", "use_radar", "use_map", "use_external"}
    ds = Dataset.open(synth)
    assert len(data["results"]) == len(ds)  # every frame, detections or not
    frame = ds.frame(0, components=["boxes"])
    token = f"{frame.log_id}_{frame.frame_id:06d}"
    listed = data["results"][token]
    assert len(listed) == len(frame.boxes)
    by_score = sorted(listed, key=lambda b: -b["detection_score"])
    first = by_score[0]
    centre = frame.world_from_ego @ np.append(frame.boxes.centres[0], 1.0)
    np.testing.assert_allclose(first["translation"], centre[:3], atol=1e-9)
    w, x, y, z = first["rotation"]
    # heading of the quaternion's x axis in the global frame
    heading = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    expected = frame.boxes.yaw[0] + math.atan2(
        frame.world_from_ego[1, 0], frame.world_from_ego[0, 0]
    )
    assert math.remainder(heading - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert first["size"] == pytest.approx(list(frame.boxes.dims[0, [1, 0, 2]]))


def test_nuscenes_results_load_in_the_devkit(synth: Path, tmp_path: Path) -> None:
    run = perfect_run(synth, tmp_path / "run")
    out = tmp_path / "results.json"
    export(run, "nuscenes", out)
    code = f"""
import json
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.detection.data_classes import DetectionBox
data = json.load(open({str(out)!r}))
boxes = EvalBoxes.deserialize(data["results"], DetectionBox)
print(len(boxes.sample_tokens), len(boxes.all), boxes.all[0].detection_name)
"""
    tokens, count, name = run_in_devkit(code).split()
    data = json.loads(out.read_text())
    assert int(tokens) == len(data["results"])
    assert int(count) == sum(len(v) for v in data["results"].values()) and name in (
        "car",
        "truck",
        "pedestrian",
    )


def test_a_converted_nuscenes_sample_keeps_its_token(tmp_path: Path) -> None:
    root = real_file("nuscenes")
    convert(plan_inputs([root], "nuscenes", None), tmp_path / "ds", progress=False)
    sample = json.loads((root / "sample.json").read_text())
    frame = Dataset.open(tmp_path / "ds").frame(0, components=["boxes"])
    assert frame.source_id == sample["token"]
    run = perfect_run(tmp_path / "ds", tmp_path / "run")
    export(run, "nuscenes", tmp_path / "results.json")
    results = json.loads((tmp_path / "results.json").read_text())["results"]
    assert list(results) == [sample["token"]]
    # the annotation's global centre, straight from the sample's matrices
    world_from_lidar = np.array(sample["world_from_ego"]) @ np.array(sample["ego_from_lidar"])
    mapped = [b for b in sample["boxes"] if b["category"] != "ignored_class"]
    centres = [
        world_from_lidar @ np.append(b["box_lidar_centre_xyz_lwh_yaw"][:3], 1.0) for b in mapped
    ]
    exported = np.array([b["translation"] for b in results[sample["token"]]])
    for c in centres:
        assert np.min(np.linalg.norm(exported - c[:3], axis=1)) < 1e-6


def test_kitti_labels_reproduce_the_label_file(tmp_path: Path) -> None:
    root = real_file("kitti")
    convert(plan_inputs([root], "kitti", None), tmp_path / "ds", progress=False)
    run = perfect_run(tmp_path / "ds", tmp_path / "run")
    export(run, "kitti", tmp_path / "labels")
    assert [p.name for p in (tmp_path / "labels").iterdir()] == ["000000.txt"]
    (mine,) = read_kitti_labels(tmp_path / "labels" / "000000.txt")
    (label,) = read_kitti_labels(root / "training" / "label_2" / "000000.txt")
    assert mine["type"] == label["type"] == "Pedestrian" and mine["score"] == 1.0
    for key in ("height", "width", "length", "rotation_y"):
        assert mine[key] == pytest.approx(label[key], abs=2e-3), key
    # image_2's rectified frame is camera 0's shifted by K^-1 P2[:, 3] (the docs say so)
    p2 = read_calib(root / "training" / "calib" / "000000.txt")["P2"].reshape(3, 4)
    baseline = np.linalg.solve(p2[:, :3], p2[:, 3])
    for axis, key in enumerate(("x", "y", "z")):
        assert mine[key] == pytest.approx(label[key] + baseline[axis], abs=2e-3), key
    # alpha: the observation angle from that camera's centre (labels round it to 0.01)
    seen_from = math.atan2(float(mine["x"]), float(mine["z"]))
    assert mine["alpha"] == pytest.approx(float(label["rotation_y"]) - seen_from, abs=1e-3)
    assert mine["alpha"] == pytest.approx(label["alpha"], abs=0.02)
    # the projected 3D box against the annotated 2D box: a few pixels
    for key in ("left", "top", "right", "bottom"):
        assert mine[key] == pytest.approx(label[key], abs=15), key
    # with KITTI's calib folder, the label file's own frame: camera 0, rectified
    export(run, "kitti", tmp_path / "cam0", "--kitti-calib", str(root / "training" / "calib"))
    (exact,) = read_kitti_labels(tmp_path / "cam0" / "000000.txt")
    for key in ("x", "y", "z", "alpha", "rotation_y", "height", "width", "length"):
        # the label file rounds to 0.01
        assert exact[key] == pytest.approx(label[key], abs=0.006), key
    assert exact["left"] == mine["left"]  # the 2D box is image_2's either way


def test_kitti_labels_name_every_frame_and_a_camera(synth: Path, tmp_path: Path) -> None:
    run = perfect_run(synth, tmp_path / "run")
    bad = CliRunner().invoke(
        main,
        ["export", str(run), "--format", "kitti", "--out", str(tmp_path / "x"), "--camera", "nope"],
    )
    assert bad.exit_code == 1 and bad.output.startswith("error: ") and "nope" in bad.output
    calib = tmp_path / "no-calib"
    missing = CliRunner().invoke(
        main,
        ["export", str(run), "--format", "kitti", "--out", str(tmp_path / "y"),
         "--kitti-calib", str(calib)],
    )  # fmt: skip
    assert missing.exit_code == 1 and f"--kitti-calib: {calib}: does not exist" in missing.output
    assert not (tmp_path / "y").exists()
    camera = Dataset.open(synth).camera_sensors[0]
    export(run, "kitti", tmp_path / "labels", "--camera", camera)
    files = sorted(p.name for p in (tmp_path / "labels").iterdir())
    assert len(files) == len(Dataset.open(synth))
    lines = [read_kitti_labels(tmp_path / "labels" / f) for f in files]
    assert sum(len(f) for f in lines) > 0
    assert all(-math.pi <= row["rotation_y"] <= math.pi for f in lines for row in f)  # type: ignore[operator]
    # an export into an earlier one replaces it whole: a KITTI evaluator scores every file
    stale = tmp_path / "labels" / "999999.txt"
    stale.write_text("")
    export(run, "kitti", tmp_path / "labels", "--camera", camera)
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == files
    (tmp_path / "labels" / "notes.md").write_text("mine")
    kept = CliRunner().invoke(
        main, ["export", str(run), "--format", "kitti", "--out", str(tmp_path / "labels")]
    )
    assert kept.exit_code == 1 and "holds ['notes.md'] besides label files" in kept.output
    assert (tmp_path / "labels" / "notes.md").read_text() == "mine"


def test_av2_detections_feather(synth: Path, tmp_path: Path) -> None:
    run = perfect_run(synth, tmp_path / "run")
    out = tmp_path / "detections.feather"
    export(run, "av2", out)
    table = feather.read_table(out)
    assert tuple(table.column_names) == AV2_COLUMNS
    boxes = Dataset.open(synth).read_component("boxes")
    assert table.num_rows == boxes.num_rows
    yaw = 2 * np.arctan2(table.column("qz").to_numpy(), table.column("qw").to_numpy())
    np.testing.assert_allclose(np.cos(yaw), np.cos(boxes.column("yaw").to_numpy()), atol=1e-9)
    assert set(table.column("category").to_pylist()) <= {"REGULAR_VEHICLE", "TRUCK", "PEDESTRIAN"}
    frames = Dataset.open(synth).read_component("frames")
    assert set(table.column("timestamp_ns").to_pylist()) <= set(
        frames.column("timestamp_ns").to_pylist()
    )
    assert pa.types.is_int64(table.schema.field("timestamp_ns").type)


def test_av2_detections_evaluate_in_av2(synth: Path, tmp_path: Path) -> None:
    """av2's own reader and detection evaluation take the file: a perfect detector scores
    AP 1 on the classes it has (ground truth given to av2 in its annotation columns; like the
    nuScenes devkit, av2 drops boxes without points but not the detections there)."""
    from av2.evaluation.detection.eval import evaluate
    from av2.evaluation.detection.utils import DetectionCfg
    from av2.utils.io import read_feather

    run = perfect_run(synth, tmp_path / "run", seen_only=True)
    out = tmp_path / "detections.feather"
    export(run, "av2", out)
    dts = read_feather(out)
    # the ground truth in av2's annotation columns, straight from the dataset
    ds = Dataset.open(synth)
    boxes = ds.read_component("boxes").to_pandas()
    frames = ds.read_component("frames").to_pandas().set_index(["log_id", "frame_id"])
    keys = list(zip(boxes["log_id"], boxes["frame_id"], strict=True))
    gts = pd.DataFrame(
        {
            "tx_m": boxes["x"], "ty_m": boxes["y"], "tz_m": boxes["z"],
            "length_m": boxes["length"], "width_m": boxes["width"], "height_m": boxes["height"],
            "qw": np.cos(boxes["yaw"] / 2), "qx": 0.0, "qy": 0.0, "qz": np.sin(boxes["yaw"] / 2),
            "num_interior_pts": boxes["num_lidar_points"],
            "log_id": boxes["log_id"],
            "timestamp_ns": frames.loc[keys, "timestamp_ns"].to_numpy(),
            "category": boxes["category"].map(AV2_NAMES),
        }
    )  # fmt: skip
    cfg = DetectionCfg(eval_only_roi_instances=False)
    _, _, metrics = evaluate(dts, gts, cfg, n_jobs=1)
    for category in set(dts["category"]):
        assert metrics.loc[category, "AP"] == pytest.approx(1.0), category

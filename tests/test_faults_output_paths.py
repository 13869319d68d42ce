"""No command writes onto, into or around what it reads, nor through a symlink, FIFO, device
or directory where it writes a file, and a failed command leaves no empty folder behind
(`gsf_data.jobs.output_paths`, `gsf_data.store.atomic.check_replaceable`): each refusal is
one `error:` line naming both paths, exit 1, and the inputs are left byte for byte."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result

from gsf_data.cli import main as data_main
from gsf_data.errors import GsfError
from gsf_data.store.atomic import check_replaceable
from gsf_data.store.dataset import Dataset
from gsf_eval.cli import main as eval_main

OUTSIDE = "expected an output outside every input"
BOX_COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


def _state(root: Path) -> dict[str, str]:
    """Every entry under `root`: a file by its bytes' hash, a folder or link by its kind."""
    found = {}
    for path in sorted(root.rglob("*")):
        name = str(path.relative_to(root))
        if path.is_symlink():
            found[name] = f"link {os.readlink(path)}"
        elif path.is_file():
            found[name] = hashlib.sha256(path.read_bytes()).hexdigest()
        else:
            found[name] = "dir"
    return found


def _refused(result: Result, *needles: str, status: int = 1) -> str:
    """The one `error:` line of a refused command, checked to hold every needle."""
    assert result.exit_code == status, result.output
    assert "Traceback" not in result.output, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.output
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def _data(*args: object) -> Result:
    return CliRunner().invoke(data_main, [str(a) for a in args])


def _run(dataset: Path, where: Path, kind: str = "predict") -> Path:
    """A run directory whose detections are the dataset's boxes (score 1)."""
    boxes = Dataset.open(dataset).read_component("boxes").select(BOX_COLUMNS)
    where.mkdir(parents=True)
    scores = pa.array(np.ones(boxes.num_rows))
    pq.write_table(boxes.append_column("score", scores), where / "predictions.parquet")
    (where / "run.json").write_text(json.dumps({"dataset": str(dataset), "kind": kind}))
    return where


def _a_shard_file(dataset: Path) -> Path:
    return sorted((dataset / "lidar").rglob("part-00000.parquet"))[0]


def test_export_mcap_onto_the_manifest_of_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "manifest.json"
    result = _data("export-mcap", dataset_path, "--log", "log-a", "--out", out)
    _refused(result, f"{out}: inside the input dataset {dataset_path}", OUTSIDE)
    assert _state(dataset_path) == before


def test_export_mcap_onto_a_shard_of_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = _a_shard_file(dataset_path)
    result = _data("export-mcap", dataset_path, "--log", "log-a", "--out", out)
    _refused(result, f"{out}: inside the input dataset {dataset_path}")
    assert _state(dataset_path) == before


def test_export_mcap_into_its_predictions_run(dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run")
    before = _state(run)
    out = run / "predictions.parquet"
    args = ("export-mcap", dataset_path, "--log", "log-a", "--predictions", run, "--out", out)
    _refused(_data(*args), f"{out}: inside the input run directory {run}")
    assert _state(run) == before


def test_export_rerun_onto_the_manifest_of_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "manifest.json"
    result = _data("export-rerun", dataset_path, "--log", "log-a", "--out", out)
    _refused(result, f"{out}: inside the input dataset {dataset_path}")
    assert _state(dataset_path) == before


def test_views_onto_the_manifest_of_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "manifest.json"
    _refused(_data("views", dataset_path, "--out", out), f"{out}: inside the input dataset")
    assert _state(dataset_path) == before


def test_views_through_a_symlink_to_its_manifest(dataset_path: Path, tmp_path: Path) -> None:
    """A second name of an input is the input: the link resolves inside the dataset."""
    before = _state(dataset_path)
    link = tmp_path / "views.sql"
    link.symlink_to(dataset_path / "manifest.json")
    _refused(_data("views", dataset_path, "--out", link), f"{link}: inside the input dataset")
    assert _state(dataset_path) == before and link.is_symlink()


def test_views_onto_a_symlink_is_refused(dataset_path: Path, tmp_path: Path) -> None:
    """A rename would replace the link itself rather than write the file it names."""
    target = tmp_path / "elsewhere.sql"
    target.write_text("kept\n")
    link = tmp_path / "views.sql"
    link.symlink_to(target)
    result = _data("views", dataset_path, "--out", link)
    _refused(result, f"{link}: is a symlink; expected a regular file or a new path")
    assert link.is_symlink() and target.read_text() == "kept\n"


def test_views_onto_a_fifo_is_refused(dataset_path: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "views.fifo"
    os.mkfifo(fifo)
    _refused(_data("views", dataset_path, "--out", fifo), f"{fifo}: is a FIFO; expected a")
    assert fifo.is_fifo()


def test_views_onto_a_directory_is_refused(dataset_path: Path, tmp_path: Path) -> None:
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "kept.txt").write_text("kept\n")
    _refused(_data("views", dataset_path, "--out", folder), f"{folder}: is a directory")
    assert _state(folder) == {"kept.txt": hashlib.sha256(b"kept\n").hexdigest()}


def test_a_device_is_no_file_to_replace() -> None:
    """Checked without writing: as root, a regression would replace /dev/null itself."""
    with pytest.raises(GsfError, match="/dev/null: is a device; expected a regular file"):
        check_replaceable(Path("/dev/null"))


def test_eval_export_onto_the_manifest_of_its_dataset(dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run")
    before = _state(dataset_path)
    out = dataset_path / "manifest.json"
    args = ["export", str(run), "--format", "nuscenes", "--dataset", str(dataset_path)]
    result = CliRunner().invoke(eval_main, [*args, "--out", str(out)])
    _refused(result, f"{out}: inside the input dataset {dataset_path}", OUTSIDE)
    assert _state(dataset_path) == before


def test_eval_export_kitti_over_its_run(dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run")
    before = _state(run)
    args = ["export", str(run), "--format", "kitti", "--dataset", str(dataset_path)]
    result = CliRunner().invoke(eval_main, [*args, "--out", str(tmp_path)])
    _refused(result, f"{tmp_path}: holds the input run directory {run}")
    assert _state(run) == before


def test_eval_report_into_its_ground_truth(dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run")
    before = _state(dataset_path)
    out = dataset_path / "eval"
    args = ["report", str(run), "--gt", str(dataset_path), "--gallery", "0", "--out", str(out)]
    result = CliRunner().invoke(eval_main, args)
    _refused(result, f"{out}: inside the input ground truth {dataset_path}", OUTSIDE)
    assert _state(dataset_path) == before


def test_eval_compare_onto_a_compared_run(dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run")
    before = _state(run)
    args = ["compare", str(run), "--gt", str(dataset_path), "--out", str(run)]
    result = CliRunner().invoke(eval_main, args)
    _refused(result, f"{run}: is the input run directory {run}")
    assert _state(run) == before


def test_simulate_lidar_into_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "ld"
    result = _data("simulate-lidar", dataset_path, "--out", out, "--pd-map", "none")
    _refused(result, f"{out}: inside the input dataset {dataset_path}")
    assert _state(dataset_path) == before


def test_visibility_into_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "vis"
    _refused(_data("visibility", dataset_path, "--out", out), f"{out}: inside the input dataset")
    assert _state(dataset_path) == before


def test_render_into_its_dataset(dataset_path: Path) -> None:
    before = _state(dataset_path)
    out = dataset_path / "boxes"
    _refused(_data("render", dataset_path, "--out", out), f"{out}: inside the input dataset")
    assert _state(dataset_path) == before


def test_a_failed_render_leaves_no_empty_folder(dataset_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "renders" / "new"
    _refused(_data("render", dataset_path, "--lidar", "nosuch", "--out", out), "nosuch")
    assert not (tmp_path / "renders").exists()


# gsf-model: its checks run before any model is built, so no training is needed


@pytest.fixture
def model_main() -> Any:
    pytest.importorskip("torch")
    from gsf_model.cli import main

    return main


def _train(model_main: Any, data: Path, out: Path) -> Result:
    args = ["train", "--config", "hd_lidar_tiny", "--data", str(data), "--out", str(out)]
    return CliRunner().invoke(model_main, args)


def test_train_into_its_dataset(model_main: Any, dataset_path: Path) -> None:
    before = _state(dataset_path)
    result = _train(model_main, dataset_path, dataset_path)
    _refused(result, f"{dataset_path}: is the input dataset {dataset_path}")
    out = dataset_path / "frames"
    _refused(_train(model_main, dataset_path, out), f"{out}: inside the input dataset")
    assert _state(dataset_path) == before


def test_train_into_a_folder_of_other_files(
    model_main: Any, dataset_path: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "papers"
    folder.mkdir()
    (folder / "notes.txt").write_text("kept\n")
    result = _train(model_main, dataset_path, folder)
    _refused(result, f"{folder}: exists and is not empty, and is no gsf run directory")
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def _predict(model_main: Any, run: Path, data: Path, out: Path) -> Result:
    args = ["predict", "--run", str(run), "--data", str(data), "--out", str(out)]
    return CliRunner().invoke(model_main, [*args, "--split", "train"])


def test_predict_onto_its_training_run(model_main: Any, dataset_path: Path, tmp_path: Path) -> None:
    run = _run(dataset_path, tmp_path / "run", kind="train")
    before = _state(run)
    result = _predict(model_main, run, dataset_path, run)
    _refused(result, f"{run}: is the input run directory {run}", OUTSIDE)
    assert _state(run) == before


def test_predict_onto_another_training_run(
    model_main: Any, dataset_path: Path, tmp_path: Path
) -> None:
    run = _run(dataset_path, tmp_path / "run", kind="train")
    other = _run(dataset_path, tmp_path / "other", kind="train")
    before = _state(other)
    result = _predict(model_main, run, dataset_path, other)
    _refused(result, f"{other}: is a training run directory")
    assert _state(other) == before


def test_convert_counts_its_topic_map_and_sensor_file_as_inputs(tmp_path: Path) -> None:
    """A conversion into the folder that holds its sensor file would write the dataset
    around that file: refused naming it, the file left as it was."""
    scans, config = tmp_path / "scans", tmp_path / "config"
    scans.mkdir()
    config.mkdir()
    points = np.zeros((100, 4), np.float32)
    points[:, 0] = np.linspace(1, 50, 100)
    points.tofile(scans / "000000.bin")
    sensor = config / "sensor.toml"
    sensor.write_text('bin_fields = ["x", "y", "z", "intensity"]\n')
    before = _state(tmp_path)
    args = ("convert", scans, "--from", "pcd", "--sensor-file", sensor, "--out", config)
    _refused(_data(*args), OUTSIDE, f"holds the input sensor file {sensor}")
    assert _state(tmp_path) == before

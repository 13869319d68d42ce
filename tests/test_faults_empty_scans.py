"""Issue #16: scans without a single point pass through every command (convert, LD
simulation, ring recovery, visibility, info, training, prediction and evaluation), giving
empty outputs rather than errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from dataset_factory import LIDAR, Log, make_logs, write_dataset
from test_faults_options import PROGRAMS, invoke

from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.lidar_scan import LidarScan


def _kitti_like_scan(stamp: int) -> LidarScan:
    """32 beams x 128 columns at 20 m, reported beam after beam (KITTI's order), no ring
    field: ring recovery has to find the beams."""
    elevation, azimuth = np.meshgrid(
        np.linspace(-0.4, 0.1, 32), np.linspace(-np.pi, np.pi, 128, endpoint=False), indexing="ij"
    )
    xyz = 20.0 * np.stack(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ],
        axis=-1,
    ).reshape(-1, 3)
    return LidarScan.from_points(xyz, np.full(len(xyz), 0.3), timestamp_ns=stamp)


def _cars(log_id: str) -> Boxes:
    """Two valid cars (10 m ahead, 15 m behind-left) so that evaluation has ground truth."""
    return Boxes.create(
        track_id=[f"{log_id}-a", f"{log_id}-b"],
        category=["car", "car"],
        centres=np.array([[10.0, 0.0, 0.9], [-15.0, 5.0, 0.9]]),
        dims=np.array([[4.0, 2.0, 1.6]] * 2),
        yaw=np.zeros(2),
        num_lidar_points_by_sensor={LIDAR: np.array([10, 0])},
        valid=np.array([True, True]),
    )


def _with_empty_scans(root: Path, *, ring_field: bool, every_scan: bool = False) -> Path:
    """The factory's two logs (train, val; 3 frames each) whose frame 0 (every frame with
    every_scan) has a LiDAR scan of 0 points. Without ring_field the scans have no ring or
    azimuth column and calibration no beam table or azimuth step."""
    logs: list[Log] = []
    for log in make_logs(num_frames=3):
        frames = []
        for frame in log.frames:
            scan = frame.lidar[LIDAR]
            if frame.frame_id == 0 or every_scan:
                none = np.zeros(0, np.float32)
                ring = np.zeros(0, np.int16) if ring_field else None
                column = np.zeros(0, np.int32) if ring_field else None
                scan = LidarScan(none, none, none, none, ring, column, scan.timestamp_ns)
            elif not ring_field:
                scan = _kitti_like_scan(scan.timestamp_ns)
            frames.append(dataclasses.replace(frame, lidar={LIDAR: scan}, boxes=_cars(log.log_id)))
        calibration = [
            dataclasses.replace(c, beam_elevations=None, azimuth_step=None)
            if c.kind == "lidar" and not ring_field
            else c
            for c in log.calibration
        ]
        logs.append(dataclasses.replace(log, frames=frames, calibration=calibration))
    write_dataset(root, logs)
    return root


def _points_per_scan(root: Path) -> list[int]:
    ds = Dataset.open(root)
    return [len(frame.lidar[LIDAR]) for frame in ds.iter_frames([f"lidar/{LIDAR}"])]


def _strict_json(text: str) -> object:
    def no_constants(name: str) -> None:
        raise AssertionError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=no_constants)


@pytest.mark.parametrize(
    ("ring_field", "every_scan"),
    [(True, False), (False, False), (False, True)],
    ids=["ring-field", "no-ring-field", "all-empty"],
)
def test_empty_scans_pass_through_the_dataset_commands(
    tmp_path: Path, ring_field: bool, every_scan: bool
) -> None:
    src = _with_empty_scans(tmp_path / "hd", ring_field=ring_field, every_scan=every_scan)
    assert invoke("gsf-data", "validate", src).exit_code == 0
    assert invoke("gsf-data", "info", src, "--json").exit_code == 0
    stats = invoke("gsf-data", "lidar-stats", src, "--json")
    assert stats.exit_code == 0, stats.stderr
    assert isinstance(_strict_json(stats.stdout), list)

    ld = tmp_path / "ld"
    result = invoke(
        "gsf-data",
        "simulate-lidar",
        src,
        "--out",
        ld,
        "--beams",
        "4",
        "--azimuth-subsample",
        "2",
        "--quiet",
    )
    assert result.exit_code == 0, result.stderr
    points = _points_per_scan(ld)
    assert points[0] == points[3] == 0 and (every_scan or min(points[1:3]) > 0)
    # the LD calibration's beams come from the first scan with points, not the empty frame 0
    beams = Dataset.open(ld).frame(0, []).calibration[LIDAR].beam_elevations
    assert beams is not None and len(beams) == (0 if every_scan and not ring_field else 4)
    for dataset in (src, ld):
        out = tmp_path / f"{dataset.name}_vis"
        result = invoke("gsf-data", "visibility", dataset, "--out", out, "--quiet")
        assert result.exit_code == 0, result.stderr
        assert invoke("gsf-data", "validate", out, "--quiet").exit_code == 0
    assert invoke("gsf-data", "lidar-stats", ld).exit_code == 0
    # and out to MCAP and back
    mcap, back = tmp_path / "log.mcap", tmp_path / "back"
    result = invoke("gsf-data", "export-mcap", src, "--log", "log-a", "--out", mcap, "--quiet")
    assert result.exit_code == 0, result.stderr
    result = invoke("gsf-data", "convert", mcap, "--out", back, "--quiet")
    assert result.exit_code == 0, result.stderr
    assert _points_per_scan(back) == _points_per_scan(src)[:3]


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
def test_empty_scans_pass_through_training_prediction_and_evaluation(tmp_path: Path) -> None:
    data = _with_empty_scans(tmp_path / "data", ring_field=True)
    run, again = tmp_path / "run", tmp_path / "again"
    fast = ("--batch-size", "1", "--epochs", "1", "--loader-workers", "0", "--quiet")
    # the factory's logs are a train and a val log: the val log is also scored
    result = invoke(
        "gsf-model", "train", "--config", "hd_lidar_tiny", "--data", data, "--out", run,
        "--eval-split", "val", *fast,
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and (run / info["checkpoint"]).is_file()
    result = invoke(
        "gsf-model",
        "predict",
        "--run",
        run,
        "--data",
        data,
        "--out",
        again,
        "--split",
        "val",
        "--loader-workers",
        "0",
        "--quiet",
    )
    assert result.exit_code == 0, result.stderr
    for run_dir in (run, again):
        result = invoke("gsf-eval", "report", run_dir, "--quiet")
        assert result.exit_code == 0, result.stderr
        metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
        assert metrics["num_frames"] == 3

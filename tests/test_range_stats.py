"""`gsf-data lidar-stats --by-range`: points per object by range bin and category, checked
against a direct count of each box's points in the scans."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.geometry.points_in_boxes import count_points_in_boxes_xyz
from gsf_data.lidar.range_stats import points_by_range
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset


def test_by_range_equals_a_direct_count(tmp_path: Path) -> None:
    synthesize(tmp_path / "ds", SynthSpec(logs=1, frames=3, rig="none"), progress=False)
    ds = Dataset.open(tmp_path / "ds")
    sensor = ds.lidar_sensors[0]
    # every box's points counted from the scans here, its BEV range from the ego origin
    direct: dict[tuple[str, int], list[int]] = {}
    for i in range(len(ds)):
        frame = ds.frame(i)
        boxes, scan = frame.boxes, frame.lidar[sensor]
        assert boxes is not None
        ego_from_sensor = frame.calibration[sensor].ego_from_sensor
        counts = count_points_in_boxes_xyz(
            scan.x, scan.y, scan.z, boxes.centres, boxes.dims, boxes.yaw,
            boxes_from_points=ego_from_sensor,
        )  # fmt: skip
        distance = np.hypot(boxes.centres[:, 0], boxes.centres[:, 1])
        for category, d, n, valid in zip(
            boxes.category, distance, counts, boxes.valid, strict=True
        ):
            if valid and d < 60:
                direct.setdefault((str(category), int(d // 20)), []).append(int(n))
    rows = points_by_range(ds, (sensor,), bin_m=20.0, max_range=60.0)
    assert rows and {(r.category, int(r.range_min // 20)) for r in rows} == set(direct)
    for r in rows:
        values = direct[(r.category, int(r.range_min // 20))]
        assert r.objects == len(values)
        assert r.median == float(np.median(values))
        assert (r.q1, r.q3) == tuple(float(q) for q in np.percentile(values, [25, 75]))
        assert r.share_empty == float(np.mean(np.array(values) == 0))
    # every box, not only the valid ones, holds at least as many objects per bin
    everything = points_by_range(ds, (sensor,), bin_m=20.0, max_range=60.0, valid_only=False)
    assert sum(r.objects for r in everything) >= sum(r.objects for r in rows)


def test_the_command_prints_a_table_and_json(tmp_path: Path) -> None:
    synthesize(tmp_path / "ds", SynthSpec(logs=1, frames=2, rig="none"), progress=False)
    runner = CliRunner()
    table = runner.invoke(
        main, ["lidar-stats", str(tmp_path / "ds"), "--by-range", "--category", "car"]
    )
    assert table.exit_code == 0, table.output
    assert table.output.startswith("| LiDAR | category | range |") and "| car |" in table.output
    raw = runner.invoke(
        main, ["lidar-stats", str(tmp_path / "ds"), "--by-range", "--bin", "25", "--json"]
    )
    assert raw.exit_code == 0, raw.output
    cells = json.loads(raw.output)
    assert cells and {c["range_max"] - c["range_min"] for c in cells} == {25.0}
    usage = runner.invoke(main, ["lidar-stats", str(tmp_path / "ds"), "--bin", "5"])
    assert usage.exit_code == 2 and "--bin applies only with --by-range" in usage.output

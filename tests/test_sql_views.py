"""`gsf-data views`: DuckDB views that open every component of a derived dataset by name,
compared with gsf's own reader."""

from __future__ import annotations

import json
from pathlib import Path

import duckdb
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdSpec
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.sql_views import component_files, view_name


def test_views_of_a_derived_dataset_read_what_gsf_reads(tmp_path: Path) -> None:
    spec = SynthSpec(logs=2, frames=2, rig="panoramic", image_width=32, image_height=18)
    synthesize(tmp_path / "hd", spec, progress=False)
    simulate_lidar(tmp_path / "hd", tmp_path / "ld", LdSpec(pd_map="none"), progress=False)
    result = CliRunner().invoke(
        main, ["views", str(tmp_path / "ld"), "--out", str(tmp_path / "v.sql")]
    )
    assert result.exit_code == 0, result.output
    con = duckdb.connect()
    con.execute((tmp_path / "v.sql").read_text())
    ds = Dataset.open(tmp_path / "ld")
    for name in ds.components:
        count = con.execute(f'SELECT count(*) FROM "{view_name(name)}"').fetchone()
        assert count is not None and count[0] == ds.read_component(name).num_rows, name
    # the LD dataset's own LiDAR (13 beams), its parent's frames and cameras
    ours = ds.read_component("lidar/lidar_top")
    lengths = dict(
        zip(
            zip(
                ours.column("log_id").to_pylist(), ours.column("frame_id").to_pylist(), strict=True
            ),
            pc.list_value_length(ours.column("x")).to_pylist(),
            strict=True,
        )
    )
    rows = con.execute('SELECT log_id, frame_id, len(x) FROM "lidar_lidar_top"').fetchall()
    assert {(log, frame): n for log, frame, n in rows} == lengths
    boxes = con.execute("SELECT log_id, frame_id, track_id, num_lidar_points FROM boxes").fetchall()
    table = ds.read_component("boxes")
    assert sorted(boxes) == sorted(
        zip(
            table.column("log_id").to_pylist(),
            table.column("frame_id").to_pylist(),
            table.column("track_id").to_pylist(),
            table.column("num_lidar_points").to_pylist(),
            strict=True,
        )
    )
    # calibration: the LD rows over the parent's, per (log, sensor), as the reader merges
    calibration = con.execute(
        "SELECT log_id, sensor, len(beam_elevations) FROM calibration WHERE kind = 'lidar'"
    ).fetchall()
    assert sorted(calibration) == sorted(
        (log, "lidar_top", len(ds.calibration(log)["lidar_top"].beam_elevations))
        for log in ds.log_ids
    )
    assert {n for _, _, n in calibration} == {13}
    cameras = con.execute("SELECT count(*) FROM calibration WHERE kind = 'camera'").fetchone()
    assert cameras is not None and cameras[0] == 2 * len(
        Dataset.open(tmp_path / "hd").camera_sensors
    )
    # a join across components as a user would write it
    joined = con.execute(
        "SELECT count(*) FROM boxes JOIN frames USING (log_id, frame_id) "
        "WHERE frames.split IS NOT NULL"
    ).fetchone()
    assert joined is not None and joined[0] == table.num_rows
    assert np.isfinite(con.execute("SELECT avg(x) FROM boxes").fetchone()[0])  # type: ignore[index]


def test_the_manifest_lists_every_components_resolved_files(tmp_path: Path) -> None:
    """A grandchild's manifest names, per component, the files that hold it wherever in the
    chain they are (relative to it), which plain tools can open without gsf; the views use
    them, and a manifest written before gsf recorded them still resolves through the chain."""
    synthesize(tmp_path / "hd", SynthSpec(logs=1, frames=2, rig="none"), progress=False)
    simulate_lidar(tmp_path / "hd", tmp_path / "ld", LdSpec(pd_map="none"), progress=False)
    simulate_lidar(
        tmp_path / "ld", tmp_path / "ld2", LdSpec(beams=4, pd_map="none"), progress=False
    )
    manifest = json.loads((tmp_path / "ld2" / "manifest.json").read_text())
    resolved = manifest["resolved"]
    ds = Dataset.open(tmp_path / "ld2")
    assert set(resolved) == set(ds.components)
    assert resolved["frames"] == ["../hd/frames/part-00000.parquet"]
    assert resolved["lidar/lidar_top"] == ["lidar/lidar_top/part-00000.parquet"]
    assert [Path(p).parts[0] for p in resolved["calibration"]] == [
        "calibration.parquet",
        "..",
        "..",
    ]
    for name, paths in resolved.items():
        rows = sum(pq.read_metadata(tmp_path / "ld2" / p).num_rows for p in paths)
        if name != "calibration":
            assert rows == ds.read_component(name).num_rows, name
    # an older manifest (no "resolved") reads the same files through the parent chain
    del manifest["resolved"]
    (tmp_path / "ld2" / "manifest.json").write_text(json.dumps(manifest))
    old = Dataset.open(tmp_path / "ld2")
    assert old.manifest.resolved == {}
    for name in ds.components:
        if name != "calibration":  # the calibration view walks the levels itself
            assert component_files(old, name) == component_files(ds, name), name

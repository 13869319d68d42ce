"""The notebooks in notebooks/ run top to bottom on tiny generated data, and are committed
without outputs.

Each notebook reads its inputs from variables in its first cell, whose defaults point at what
`make demo` writes (../demo_out/ from the notebooks' folder). The test lays out a tiny
demo-shaped folder (demo_out/synth_hd_vis, synth_ld, run_hd_tiny, run_hd_on_ld beside a
notebooks/ folder) and executes each notebook there with its defaults untouched, with nbclient,
which raises on the first cell error.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import nbformat
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from nbclient import NotebookClient

from gsf_data.store.dataset import Dataset
from gsf_data.store.tables import boxes_from_table

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("ap_vs_distance", "lidar_density", "sensor_ablation")


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder shaped as `make demo` leaves the repository: demo_out/ with an HD dataset
    (1 log x 3 frames, 64x36 cameras), its LD simulation and one run on each (fake
    detections: the notebooks only read the run-dir contract), and an empty notebooks/."""
    from gsf_data.lidar.ld_job import simulate_lidar
    from gsf_data.lidar.ld_simulation import LdSpec
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    root = tmp_path_factory.mktemp("demo_like")
    demo = root / "demo_out"
    hd, ld = demo / "synth_hd_vis", demo / "synth_ld"
    synthesize(
        hd,
        SynthSpec(logs=1, frames=3, rig="panoramic", image_width=64, image_height=36),
        progress=False,
    )
    simulate_lidar(hd, ld, LdSpec(), progress=False)
    for i, (name, data) in enumerate((("run_hd_tiny", hd), ("run_hd_on_ld", ld))):
        _fake_run(demo / name, data, seed=i, latency_ms=10.0 + i)
    (root / "notebooks").mkdir()
    return root


def _fake_run(run: Path, data: Path, *, seed: int, latency_ms: float) -> None:
    """A run dir whose detections are the ground truth, jittered and some dropped: the
    notebooks only read the run-dir contract, so no model needs training here."""
    rng = np.random.default_rng(seed)
    boxes = boxes_from_table(Dataset.open(data).read_component("boxes"))
    keys = Dataset.open(data).read_component("boxes", columns=["log_id", "frame_id"])
    kept = rng.random(len(boxes)) < 0.8
    n = int(kept.sum())
    columns: dict[str, Any] = {
        "log_id": keys.column("log_id").to_numpy(zero_copy_only=False)[kept].astype(str),
        "frame_id": keys.column("frame_id").to_numpy()[kept].astype(np.int64),
        "category": boxes.category[kept].astype(str),
    }
    for name in ("x", "y", "z", "length", "width", "height", "yaw"):
        columns[name] = getattr(boxes, name)[kept].astype(np.float64)
    columns["x"] = columns["x"] + rng.normal(0, 0.2, n)
    columns["score"] = rng.random(n)
    run.mkdir(parents=True)
    pq.write_table(pa.table(columns), run / "predictions.parquet")
    info = {
        "format": "gsf-run",
        "version": 1,
        "kind": "predict",
        "name": run.name,
        "dataset": str(data),
        "split": None,
        "config": {"encoders": [{"name": "lidar", "type": "pointnet", "sensor": "lidar_top"}]},
        "latency_ms": {"mean": latency_ms, "p95": latency_ms * 1.2, "device": "cpu"},
    }
    (run / "run.json").write_text(json.dumps(info))


def run_notebook(
    path: Path, cwd: Path, inputs: dict[str, Any] | None = None
) -> nbformat.NotebookNode:
    """Execute `path` in `cwd`, as it is on disk or with `inputs` assigned after its first
    cell; raises on a cell error."""
    book = nbformat.read(path, as_version=4)
    if inputs:
        source = "\n".join(f"{key} = {value!r}" for key, value in inputs.items())
        injected = nbformat.v4.new_code_cell(source)
        injected.id = "injected-inputs"
        book.cells.insert(1, injected)
    client = NotebookClient(
        book, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}
    )
    client.execute()
    return book


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_the_demo_outputs(name: str, demo_root: Path) -> None:
    book = run_notebook(NOTEBOOKS / f"{name}.ipynb", demo_root / "notebooks")
    outputs = [o for cell in book.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    # every notebook draws at least one figure
    assert any("image/png" in o.get("data", {}) for o in outputs), name


@pytest.mark.parametrize("name", NAMES)
def test_notebook_committed_without_outputs(name: str) -> None:
    book = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    nbformat.validate(book)
    assert book.cells[0].cell_type == "code", "inputs must be the first cell"
    for i, cell in enumerate(book.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{name}: cell {i} has outputs; clear them"
            assert cell.execution_count is None, f"{name}: cell {i} has an execution count"

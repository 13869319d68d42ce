"""Pictures checked by their pixels: a box at a known place colours the expected pixels in the
bird's-eye view and in a camera; `gsf-data render` writes them, a GIF, a comparison and a
scored run's roles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image

from gsf_data.cli import main
from gsf_data.render.bev import BevGrid, BoxLayer, draw_bev
from gsf_data.render.camera_view import draw_camera
from gsf_data.render.styles import BACKGROUND, STYLES
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.dataset import Dataset
from gsf_data.store.sensor_calibration import SensorCalibration


def one_box(x: float, y: float, yaw: float = 0.0, z: float = 0.8) -> Boxes:
    return Boxes.create(
        np.array(["t"], dtype=object),
        np.array(["car"], dtype=object),
        np.array([[x, y, z]]),
        np.array([[4.0, 2.0, 1.6]]),
        np.array([yaw]),
    )


def colour(image: Image.Image, col: int, row: int) -> tuple[int, int, int]:
    value = image.getpixel((col, row))
    assert isinstance(value, tuple)
    return (int(value[0]), int(value[1]), int(value[2]))


def test_bev_box_at_a_known_place_colours_its_outline() -> None:
    grid = BevGrid(extent_m=20.0, pixels_per_m=10.0)  # 400 x 400, ego at (200, 200)
    layers = [
        BoxLayer(one_box(10.0, 5.0), "ground_truth"),
        BoxLayer(one_box(-10.0, 0.0), "prediction"),
    ]
    image = draw_bev(grid, None, None, layers)
    assert image.size == (400, 400)
    green, orange = STYLES["ground_truth"].rgb, STYLES["prediction"].rgb
    # forward is up and left is left: x = 10 m is row 100, y = 5 m is column 150; the box's
    # front edge (x = 12 m) is row 80, its left edge (y = 6 m) column 140
    assert colour(image, 150, 80) == green  # front edge, middle
    assert colour(image, 140, 100) == green  # left edge, middle
    assert colour(image, 150, 90) == green  # heading line, centre to front
    assert colour(image, 145, 110) == BACKGROUND  # inside the box, off the heading line
    # the prediction behind the ego: x = -10 m is row 300, front edge row 280
    assert colour(image, 200, 280) == orange
    assert colour(image, 200, 320) == orange  # rear edge
    assert colour(image, 260, 100) == BACKGROUND


def test_bev_points_land_on_their_pixels() -> None:
    grid = BevGrid(extent_m=10.0, pixels_per_m=10.0)
    points = np.array([[5.0, 0.0, 0.0], [0.0, -5.0, 1.0]])
    rgb = np.array([[255, 0, 0], [0, 0, 255]], dtype=np.uint8)
    image = draw_bev(grid, points, rgb, [])
    assert colour(image, 100, 50) == (255, 0, 0)  # 5 m ahead
    assert colour(image, 150, 100) == (0, 0, 255)  # 5 m to the right


def forward_camera(width: int = 200, height: int = 100) -> SensorCalibration:
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # OpenCV axes looking along +x
    pose[:3, 3] = [0.0, 0.0, 1.0]
    return SensorCalibration(
        sensor="front",
        kind="camera",
        ego_from_sensor=pose,
        K=np.array([[100.0, 0, 100.0], [0, 100.0, 50.0], [0, 0, 1]]),
        width=width,
        height=height,
        distortion_model="none",
        distortion=np.zeros(0),
    )


def test_camera_box_at_a_known_place_colours_its_edges() -> None:
    calibration = forward_camera()
    grey = CameraImage.from_array(np.full((100, 200, 3), 40, np.uint8), timestamp_ns=0)
    # a box 10 m ahead, its centre at the camera's height: the front face (x = 8 m) spans
    # y in [-1, 1] m, z in [0.2, 1.8] m, i.e. u = 100 -+ 100 / 8 and v = 50 -+ 0.8 * 100 / 8
    box = one_box(10.0, 0.0, z=1.0)
    image = draw_camera(grey, calibration, None, [BoxLayer(box, "missed")])
    red = STYLES["missed"].rgb
    # front face's left edge, u = 87.5 (image-area pixel 88), halfway up
    assert colour(image, 88, 50) == red
    assert colour(image, 100, 40) == red  # its top edge, v = 50 - 10 + 0.5
    assert colour(image, 100, 50) == (40, 40, 40)  # the face's middle is left as it was
    assert colour(image, 20, 50) == (40, 40, 40)


def test_camera_points_through_the_calibration() -> None:
    calibration = forward_camera()
    dark = CameraImage.from_array(np.zeros((100, 200, 3), np.uint8), timestamp_ns=0)
    # a point 10 m ahead at camera height lands on the principal point (100, 50) + half a
    # pixel: image-area pixel (100, 50)
    image = draw_camera(dark, calibration, np.array([[10.0, 0.0, 1.0]]), [], point_size=1)
    assert colour(image, 100, 50) != (0, 0, 0)
    assert colour(image, 102, 50) == (0, 0, 0)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("render") / "synth"
    synthesize(
        root,
        SynthSpec(logs=1, frames=3, rig="panoramic", image_width=96, image_height=48),
        progress=False,
    )
    return root


def invoke(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_render_command_frames_gif_and_compare(synth: Path, tmp_path: Path) -> None:
    result = invoke("render", synth, "--frames", "0:3", "--gif", "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    log = Dataset.open(synth).log_ids[0]
    pngs = sorted((tmp_path / "r").glob("*.png"))
    assert [p.name for p in pngs] == [f"{log}_{i:06d}.png" for i in range(3)]
    gif = Image.open(tmp_path / "r" / f"{log}_0-2.gif")
    assert gif.n_frames == 3
    single = Image.open(pngs[0])
    compared = invoke("render", synth, "--frame", "1", "--compare", synth, "--out", tmp_path / "c")
    assert compared.exit_code == 0, compared.output
    # two bird's-eye views side by side: wider than one
    assert Image.open(tmp_path / "c" / f"{log}_000001.png").width > single.width
    bad = invoke("render", synth, "--frames", "7:9", "--out", tmp_path / "x")
    assert bad.exit_code == 1 and bad.output.startswith("error: --frames:")


def test_render_a_scored_run_by_role(synth: Path, tmp_path: Path) -> None:
    """A run whose detections are the ground truth called "bus" (a class the world has none
    of): every detection a false positive, every counted box missed, once scored."""
    from gsf_eval.cli import main as eval_main

    ds = Dataset.open(synth)
    boxes = ds.read_component("boxes")
    columns = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]
    shifted = boxes.select(columns).to_pandas()
    shifted["category"] = "bus"
    shifted["score"] = 0.5
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(pa.Table.from_pandas(shifted, preserve_index=False), run / "predictions.parquet")
    (run / "run.json").write_text(json.dumps({"dataset": str(synth)}))
    scored = CliRunner().invoke(eval_main, ["report", str(run), "--bootstrap", "0"])
    assert scored.exit_code == 0, scored.output
    matches = pq.read_table(run / "eval" / "matches.parquet").to_pandas()
    assert set(matches["status"].astype(str)) <= {"missed", "ignored", "false_positive"}
    assert (run / "eval" / "gallery").is_dir()
    grid_extent = 400.0  # so that the shifted detections are in the picture
    result = invoke(
        "render", synth, "--predictions", run, "--extent", grid_extent, "--out", tmp_path / "r"
    )
    assert result.exit_code == 0, result.output
    picture = np.asarray(Image.open(next((tmp_path / "r").glob("*.png"))).convert("RGB"))
    packed = np.unique(picture.reshape(-1, 3).astype(np.int64) @ [65536, 256, 1])
    present = {(int(v) >> 16, (int(v) >> 8) & 255, int(v) & 255) for v in packed}
    assert STYLES["false_positive"].rgb in present and STYLES["missed"].rgb in present
    assert STYLES["prediction"].rgb not in present  # scored: no plain prediction colour
    # predicted again (another file at the same path): the report's statuses no longer
    # belong to these detections, and drawing them would colour the wrong boxes
    shifted["score"] = 0.25
    pq.write_table(pa.Table.from_pandas(shifted, preserve_index=False), run / "predictions.parquet")
    result = invoke("render", synth, "--predictions", run, "--out", tmp_path / "stale")
    assert result.exit_code == 1 and "scored another predictions.parquet" in result.output
    assert "run gsf-eval report" in result.output


def test_a_run_of_other_logs_is_an_error_not_an_empty_picture(synth: Path, tmp_path: Path) -> None:
    """`--predictions` of a run that has detections, none of them of the drawn log: render,
    export-mcap and export-rerun say so instead of drawing no detection."""
    boxes = Dataset.open(synth).read_component("boxes").to_pandas()
    columns = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]
    other = boxes[columns].copy()
    other["log_id"] = "another-log"
    other["score"] = 0.5
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(pa.Table.from_pandas(other, preserve_index=False), run / "predictions.parquet")
    log = Dataset.open(synth).log_ids[0]
    for command, out in (
        ("render", tmp_path / "r"),
        ("export-mcap", tmp_path / "x.mcap"),
        ("export-rerun", tmp_path / "x.rrd"),
    ):
        args = [command, synth, "--log", log, "--predictions", run, "--out", out]
        if command == "export-rerun":
            pytest.importorskip("rerun")
        result = invoke(*args)
        assert result.exit_code == 1, (command, result.output)
        assert f"no detections of log {log!r} (it has detections of ['another-log'])" in (
            result.output
        )
        assert not out.exists()

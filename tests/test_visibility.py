"""Range-image visibility: known scenes (walls, boxes, cameras), the component, the job."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from click.testing import CliRunner
from dataset_factory import LIDAR, Log, all_frames, log_components

from gsf_data.cli import main
from gsf_data.counter_rng import stream_key
from gsf_data.errors import DatasetError, GsfError
from gsf_data.sim import meshes
from gsf_data.sim.camera import camera_rig
from gsf_data.sim.lidar import simulate_scan
from gsf_data.sim.lidar_rig import load_lidar_rig
from gsf_data.sim.materials import Material
from gsf_data.sim.road import RoadLayout
from gsf_data.sim.scene import Actor, Scene, SurfaceSet
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.sim.world import FrameWorld
from gsf_data.store import shard
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.finalize import finalize
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.schema import VISIBILITY
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import shard_name, write_shard
from gsf_data.store.tables import visibility_from_table, visibility_table
from gsf_data.store.validate import validate
from gsf_data.store.visibility import Visibility
from gsf_data.visibility.range_image import build_range_image
from gsf_data.visibility.visibility_job import default_output, run_visibility
from gsf_data.visibility.visible_fraction import (
    VisibilityConfig,
    box_visibility,
    frame_visibility,
)

ROOF = load_lidar_rig("hd64").units[0]  # the paper's HD LiDAR on the roof
HD64, EGO_FROM_ROOF_LIDAR = ROOF.model, ROOF.ego_from_sensor

GREY = np.array([0.5, 0.5, 0.5], np.float32)
CAR = (4.5, 1.8, 1.5)

# ---------------------------------------------------------------------------------------------
# scenes: the sensor at the ego origin (world = ego frame), flat ground, walls and box cars


def _ground() -> SurfaceSet:
    g = 500.0
    mesh = meshes.Mesh(
        np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], np.float32),
        np.array([[0, 1, 2], [0, 2, 3]], np.int32),
        np.zeros(2, np.int8),
    )
    return SurfaceSet.from_mesh(mesh, GREY)


def _wall(x: float, y0: float, y1: float, height: float = 5.0) -> SurfaceSet:
    """A 0.3 m thick wall across the x axis at `x`, from y0 to y1 (metres)."""
    mesh = meshes.box(0.3, y1 - y0, height, Material.FACADE).translated((x, (y0 + y1) / 2, 0))
    return SurfaceSet.from_mesh(mesh, GREY)


def _car(x: float, y: float, yaw: float = 0.0, index: int = 0) -> Actor:
    return Actor(f"t{index}", "car", CAR, x, y, yaw, 0.0, (0.5, 0.5, 0.5))


def _scan(actors: list[Actor], walls: list[SurfaceSet]) -> LidarScan:
    """A 64-beam scan of box-shaped cars (the meshes fill their boxes) among walls."""
    ego = Actor("ego", "car", (4.7, 1.9, 1.6), 0.0, 0.0, 0.0, 0.0, (0.5, 0.5, 0.5))
    scene = Scene(RoadLayout(None), SurfaceSet.concatenate([_ground(), *walls]), tuple(actors), ego)
    surfaces = [
        SurfaceSet.from_mesh(meshes.box(*a.size, Material.PAINT), np.asarray(a.colour, np.float32))
        for a in actors
    ]
    world = FrameWorld(scene, 0.0, surfaces)
    return simulate_scan(HD64, world, EGO_FROM_ROOF_LIDAR, stream_key(0, "visibility-test"), 0)


def _boxes(actors: list[Actor]) -> Boxes:
    return Boxes.create(
        [a.track_id for a in actors],
        [a.category for a in actors],
        np.array([[a.x, a.y, a.size[2] / 2] for a in actors]),
        np.array([a.size for a in actors]),
        np.array([a.yaw for a in actors]),
    )


LIDAR_CAL = SensorCalibration(
    "lidar_top",
    "lidar",
    EGO_FROM_ROOF_LIDAR,
    beam_elevations=HD64.beam_elevations,
    azimuth_step=HD64.azimuth_step,
)


def _cameras(width: int = 64, height: int = 36) -> list[SensorCalibration]:
    return [
        SensorCalibration(
            c.name,
            "camera",
            c.ego_from_camera,
            K=c.K,
            width=c.width,
            height=c.height,
            distortion_model="none",
        )
        for c in camera_rig("panoramic", width, height)
    ]


def _fractions(visibility: Visibility, boxes: Boxes) -> dict[str, np.ndarray]:
    sensors = visibility.sensors
    table = visibility.fractions(boxes.track_id, sensors)
    return {s: table[:, j] for j, s in enumerate(sensors)}


@pytest.fixture(scope="module")
def scenes() -> dict[str, tuple[LidarScan, Boxes]]:
    """Named scenes, each cast once: a car 15 m ahead, clear / behind a wall / half hidden,
    a car behind the ego, a car off to the left, and two cars in a row."""
    ahead = [_car(15, 0)]
    built = {
        "clear": (ahead, []),
        "wall": (ahead, [_wall(8, -10, 10)]),
        "half": (ahead, [_wall(8, -10, 0)]),
        "behind": ([_car(-15, 0)], []),
        "left": ([_car(5, 30)], []),
        "queue": ([_car(12, 0, index=0), _car(20, 0, index=1)], []),
    }
    return {name: (_scan(a, w), _boxes(a)) for name, (a, w) in built.items()}


def _visibility(scan: LidarScan, boxes: Boxes, **kwargs: object) -> dict[str, np.ndarray]:
    return _fractions(frame_visibility(scan, LIDAR_CAL, _cameras(**kwargs), boxes), boxes)


def test_box_fully_behind_a_wall_reads_zero(scenes) -> None:
    f = _visibility(*scenes["wall"])
    assert f["lidar_top"][0] == pytest.approx(0.0, abs=0.02)
    assert f["cam_front"][0] == pytest.approx(0.0, abs=0.02)
    assert f["cam_front_narrow"][0] == pytest.approx(0.0, abs=0.02)


def test_unoccluded_box_in_front_reads_one(scenes) -> None:
    f = _visibility(*scenes["clear"])
    assert f["lidar_top"][0] == pytest.approx(1.0, abs=0.02)
    assert f["cam_front"][0] == pytest.approx(1.0, abs=0.02)
    for camera in ("cam_back", "cam_back_left", "cam_back_right"):
        assert f[camera][0] == 0.0


def test_half_hidden_box_reads_half(scenes) -> None:
    f = _visibility(*scenes["half"])
    assert f["lidar_top"][0] == pytest.approx(0.5, abs=0.05)
    assert f["cam_front"][0] == pytest.approx(0.5, abs=0.05)


def test_half_hidden_without_rings_uses_the_spherical_projection(scenes) -> None:
    scan, boxes = scenes["half"]
    ringless = LidarScan(scan.x, scan.y, scan.z, scan.intensity, None, None, scan.timestamp_ns)
    bare = SensorCalibration("lidar_top", "lidar", EGO_FROM_ROOF_LIDAR)  # no beam table either
    image = build_range_image(ringless, bare)
    assert image.projection == "spherical"
    visibility = frame_visibility(ringless, bare, [], boxes)
    assert visibility.visible_fraction[0] == pytest.approx(0.5, abs=0.06)


def test_a_car_hides_most_of_the_one_behind_it(scenes) -> None:
    scan, boxes = scenes["queue"]
    f = _visibility(scan, boxes)
    # the front car (12 m) is clear; the one behind (20 m) shows only its roof above it
    assert f["lidar_top"][0] == pytest.approx(1.0, abs=0.02)
    assert f["lidar_top"][1] < 0.35 and f["cam_front"][1] < 0.35


def test_camera_fractions_behind_and_outside_the_frustum(scenes) -> None:
    f = _visibility(*scenes["behind"])
    assert f["cam_front"][0] == 0.0 and f["cam_front_narrow"][0] == 0.0
    assert f["cam_back"][0] == pytest.approx(1.0, abs=0.02)
    assert f["lidar_top"][0] == pytest.approx(1.0, abs=0.02)
    f = _visibility(*scenes["left"])  # azimuth 76-85 deg: only the left cameras see it
    assert f["cam_front"][0] == 0.0 and f["cam_front_right"][0] == 0.0
    assert f["cam_front_left"][0] == pytest.approx(1.0, abs=0.02)
    assert 0.1 < f["cam_back_left"][0] < 0.9  # the 80-100 deg overlap holds part of it


def test_fine_images_agree_with_coarse_ones(scenes) -> None:
    """The depth buffer's cells follow the LiDAR's spacing, not the pixels."""
    for name in ("wall", "half", "clear"):
        coarse = _visibility(*scenes[name])["cam_front"][0]
        fine = _visibility(*scenes[name], width=1280, height=720)["cam_front"][0]
        assert fine == pytest.approx(coarse, abs=0.03), name


def test_undefined_fractions_and_box_visibility() -> None:
    scan = LidarScan(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), None, None, 0)
    boxes = _boxes([_car(15, 0)])
    visibility = frame_visibility(scan, LIDAR_CAL, _cameras(), boxes)
    f = _fractions(visibility, boxes)
    assert np.isnan(f["lidar_top"][0])  # no return: nothing hit or occluded
    assert f["cam_front"][0] == 1.0  # nothing known to occlude it
    value, valid = box_visibility(visibility, boxes, 0.3)
    assert value[0] == 1.0 and valid[0]
    lidar_only = visibility.select(visibility.kind == "lidar")
    value, valid = box_visibility(lidar_only, boxes, 0.3)
    assert np.isnan(value[0]) and not valid[0]


def test_range_image_of_a_ring_scan_is_its_ring_and_column_grid(scenes) -> None:
    scan, _ = scenes["clear"]
    image = build_range_image(scan, LIDAR_CAL)
    assert image.projection == "ring" and image.shape == (64, 1800)
    rows, cols = image.locate(scan.x, scan.y, scan.z)
    np.testing.assert_array_equal(rows, scan.ring)
    np.testing.assert_array_equal(cols, scan.azimuth_idx)
    filled = image.point_index >= 0
    assert filled.sum() == len(scan)
    r = np.sqrt(scan.x**2 + scan.y**2 + scan.z**2)
    np.testing.assert_allclose(image.range[filled], r[image.point_index[filled]], rtol=1e-6)
    # another index origin and spin direction fit just as well
    flipped = LidarScan(
        scan.x,
        scan.y,
        scan.z,
        scan.intensity,
        scan.ring,
        (1799 - scan.azimuth_idx + 300) % 1800,
        0,
    )
    image = build_range_image(flipped, LIDAR_CAL)
    assert image.projection == "ring" and image.column_sign == -1
    np.testing.assert_array_equal(image.locate(scan.x, scan.y, scan.z)[1], flipped.azimuth_idx)
    # rings without azimuth_idx or calibration: columns from the azimuth, ring elevations
    # measured (up to the highest ring that returned anything: the sky gives nothing)
    rings_only = LidarScan(scan.x, scan.y, scan.z, scan.intensity, scan.ring, None, 0)
    image = build_range_image(rings_only, None)
    rings = int(scan.ring.max()) + 1
    assert image.projection == "ring" and image.shape == (rings, 1800)
    np.testing.assert_allclose(image.row_elevation, HD64.beam_elevations[:rings], atol=1e-6)
    np.testing.assert_array_equal(image.locate(scan.x, scan.y, scan.z)[1], scan.azimuth_idx)
    # ring-less with a beam table: the spherical projection finds the same cells
    ringless = LidarScan(scan.x, scan.y, scan.z, scan.intensity, None, None, 0)
    image = build_range_image(ringless, LIDAR_CAL)
    assert image.projection == "spherical"
    rows, cols = image.locate(scan.x, scan.y, scan.z)
    np.testing.assert_array_equal(rows, scan.ring)
    np.testing.assert_array_equal(cols, scan.azimuth_idx)


def test_config_and_threshold_are_checked() -> None:
    with pytest.raises(ValueError, match="tolerance"):
        VisibilityConfig(tolerance=-1)
    with pytest.raises(ValueError, match="threshold"):
        box_visibility(Visibility.empty(), Boxes.empty(), 1.5)


# ---------------------------------------------------------------------------------------------
# the component


def _visibility_rows(boxes: Boxes, sensors: tuple[str, ...], seed: int) -> Visibility:
    rng = np.random.default_rng(seed)
    n = len(boxes) * len(sensors)
    fraction = rng.random(n).astype(np.float32)
    fraction[::3] = np.nan
    return Visibility(
        track_id=np.tile(boxes.track_id, len(sensors)),
        sensor=np.repeat(np.array(sensors, object), len(boxes)),
        kind=np.repeat(np.array(["lidar", *["camera"] * (len(sensors) - 1)], object), len(boxes)),
        visible_fraction=fraction,
        num_samples=rng.integers(0, 200, n),
    )


def _assert_visibility_equal(a: Visibility, b: Visibility) -> None:
    for name in ("track_id", "sensor", "kind", "visible_fraction", "num_samples"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_visibility_table_round_trip() -> None:
    boxes = _boxes([_car(1, 2, index=0), _car(3, 4, index=1)])
    rows = _visibility_rows(boxes, ("lidar_top", "front"), 0)
    table = visibility_table("log", [7, 8], [rows, Visibility.empty()])
    assert table.schema.equals(VISIBILITY) and table.num_rows == 4
    assert table.column("frame_id").to_pylist() == [7] * 4
    _assert_visibility_equal(visibility_from_table(table), rows)
    with pytest.raises(ValueError, match="kind"):
        Visibility(["a"], ["s"], ["radar"], [0.5], [1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Visibility(["a"], ["s"], ["lidar"], [1.5], [1])


def test_visibility_component_round_trip_and_derived_child(tmp_path: Path, logs: list[Log]) -> None:
    """A dataset written with visibility reads it back; a child holding only visibility
    resolves everything else from its parent and validates."""
    sensors = (LIDAR, "front")
    parent = tmp_path / "parent"
    for i, log in enumerate(logs):
        tables = log_components(log)
        parts = [_visibility_rows(f.boxes, sensors, f.frame_id) for f in log.frames]
        table = visibility_table(log.log_id, [f.frame_id for f in log.frames], parts)
        tables["visibility"] = table.take(pa.array(np.arange(table.num_rows)[::-1]))  # sorted back
        write_shard(parent, shard_name(i), tables)
    finalize(parent, [shard_name(0), shard_name(1)], sensors={}, provenance={})
    ds = Dataset.open(parent)
    assert "visibility" in ds.components and validate(parent).ok
    for i, source in enumerate(all_frames(logs)):
        frame = ds.frame(i, ["visibility"])
        assert frame.boxes is None and frame.lidar == {}
        expected = _visibility_rows(source.boxes, sensors, source.frame_id)
        # written reversed; the writer regroups by frame stably, keeping each frame's order
        _assert_visibility_equal(frame.visibility, expected.select(np.arange(len(expected))[::-1]))
        assert ds.frame(i, ["boxes"]).visibility is None

    child = tmp_path / "child"
    for i, log in enumerate(logs):
        parts = [_visibility_rows(f.boxes, (LIDAR,), 100 + f.frame_id) for f in log.frames]
        write_shard(
            child,
            shard_name(i),
            {"visibility": visibility_table(log.log_id, [f.frame_id for f in log.frames], parts)},
        )
    finalize(child, [shard_name(0), shard_name(1)], sensors={}, provenance={}, parent=parent)
    derived = Dataset.open(child)
    assert set(derived.manifest.components) == {"visibility"}
    assert derived.owner("boxes") is derived.parent
    frame = derived.frame(3, ["visibility", "boxes"])
    source = all_frames(logs)[3]
    _assert_visibility_equal(
        frame.visibility, _visibility_rows(source.boxes, (LIDAR,), 100 + source.frame_id)
    )
    assert len(frame.boxes) == len(source.boxes)
    report = validate(child)
    assert report.ok, report.errors
    whole = derived.read_component("visibility")
    assert whole.num_rows == sum(len(f.boxes) for f in all_frames(logs))


def test_visibility_rows_must_belong_to_the_shard(tmp_path: Path, logs: list[Log]) -> None:
    log = logs[0]
    tables = log_components(log)
    rows = [_visibility_rows(f.boxes, (LIDAR,), 0) for f in log.frames]
    tables["visibility"] = visibility_table(log.log_id, [f.frame_id + 50 for f in log.frames], rows)
    if tables["visibility"].num_rows == 0:
        pytest.skip("the factory made a log without boxes")
    with pytest.raises(DatasetError, match=r"component 'visibility'.*not in"):
        write_shard(tmp_path / "bad", shard_name(0), tables)


# ---------------------------------------------------------------------------------------------
# the job


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synthetic") / "street"
    spec = SynthSpec(logs=2, frames=1, rig="panoramic", image_width=64, image_height=36)
    synthesize(root, spec, progress=False)
    return root


def test_job_writes_a_valid_derived_dataset(synthetic: Path, tmp_path: Path) -> None:
    out = tmp_path / "vis"
    manifest = run_visibility(synthetic, out, threshold=0.4, progress=False)
    assert manifest.parent is not None and manifest.provenance["spec"]["threshold"] == 0.4
    assert sorted(p.name for p in out.iterdir()) == ["boxes", "manifest.json", "visibility"]
    report = validate(out)
    assert report.ok, report.errors
    ds = Dataset.open(out)
    source = Dataset.open(synthetic)
    boxes = ds.read_component("boxes")
    before = source.read_component("boxes")
    assert boxes.drop_columns(["visibility", "valid"]).equals(
        before.drop_columns(["visibility", "valid"])
    )
    visibility = boxes.column("visibility").to_numpy(zero_copy_only=False)
    valid = boxes.column("valid").to_numpy()
    np.testing.assert_array_equal(valid, np.nan_to_num(visibility, nan=-1) >= 0.4)
    assert 0 < valid.sum() < len(valid)  # a street has both
    rows = ds.read_component("visibility")
    assert rows.num_rows == boxes.num_rows * (1 + len(source.camera_sensors))
    frame = ds.frame(1, ["boxes", "visibility"])
    value, flag = box_visibility(frame.visibility, frame.boxes, 0.4)
    np.testing.assert_array_equal(value, frame.boxes.visibility)
    np.testing.assert_array_equal(flag, frame.boxes.valid)
    lidar = frame.visibility.select(frame.visibility.kind == "lidar")
    assert set(lidar.sensor) == {"lidar_top"} and len(lidar) == len(frame.boxes)
    # boxes with many LiDAR points are seen by the LiDAR
    counts = frame.boxes.num_lidar_points
    fractions = lidar.fractions(frame.boxes.track_id, ("lidar_top",))[:, 0]
    assert np.all(fractions[counts >= 50] > 0.5)


def test_job_resumes_and_reruns_do_nothing(
    synthetic: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "vis"
    calls: list[str] = []
    original = shard.write_shard

    def crash_on_second(root: Path, name: str, tables: dict) -> shard.ShardRecord:
        calls.append(name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(root, name, tables)

    monkeypatch.setattr("gsf_data.visibility.visibility_job.write_shard", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_visibility(synthetic, out, progress=False)
    assert not (out / "manifest.json").exists()
    first = out / "visibility" / "part-00000.parquet"
    stamp = first.stat().st_mtime_ns
    calls.clear()
    with pytest.raises(DatasetError, match="an interrupted job"):
        run_visibility(synthetic, out, threshold=0.9, progress=False)
    manifest = run_visibility(synthetic, out, progress=False)
    assert calls == ["part-00001"] and first.stat().st_mtime_ns == stamp
    assert validate(out).ok
    again = run_visibility(synthetic, out, progress=False)
    assert again == manifest and calls == ["part-00001"]
    with pytest.raises(DatasetError, match="already holds a dataset"):
        run_visibility(synthetic, out, threshold=0.5, progress=False)


def test_job_on_a_derived_dataset(synthetic: Path, tmp_path: Path) -> None:
    """An LD-like child (every 4th point of the LiDAR): the job reads its LiDAR and boxes."""
    child = tmp_path / "ld"
    source = Dataset.open(synthetic)
    from gsf_data.store.tables import lidar_table

    for k, name in enumerate(source.shard_names):
        keys = source.shard_frame_keys(k)
        start = int(sum(s.rows for s in source.manifest.shards[:k]))
        scans = []
        for i in range(len(keys)):
            scan = source.frame(start + i, ["lidar/lidar_top"]).lidar["lidar_top"]
            scans.append(
                LidarScan(
                    scan.x[::4],
                    scan.y[::4],
                    scan.z[::4],
                    scan.intensity[::4],
                    scan.ring[::4],
                    scan.azimuth_idx[::4],
                    scan.timestamp_ns,
                )
            )
        write_shard(
            child, name, {"lidar/lidar_top": lidar_table(keys.log_id[0], keys.frame_id, scans)}
        )
    finalize(child, list(source.shard_names), sensors={}, provenance={}, parent=synthetic)
    manifest = run_visibility(child, progress=False)
    out = default_output(child)
    assert out.name == "ld_vis" and manifest.parent == "../ld"
    assert validate(out).ok
    ds = Dataset.open(out)
    assert ds.parent is not None and ds.parent.root == child.absolute()
    assert ds.read_component("visibility").num_rows > 0


def test_cli(synthetic: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli_vis"
    result = CliRunner().invoke(main, ["visibility", str(synthetic), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output and "valid" in result.output
    provenance = json.loads((out / "manifest.json").read_text())["provenance"]
    assert provenance["spec"]["threshold"] == 0.3 and provenance["spec"]["lidar"] == "lidar_top"
    valid = Dataset.open(out).read_component("boxes", columns=["valid"])
    assert f"{pc.sum(valid.column('valid')).as_py()} valid" in result.output

    result = CliRunner().invoke(main, ["visibility", str(synthetic), "--lidar", "nope"])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "no LiDAR 'nope'; available LiDARs: ['lidar_top']" in result.output
    result = CliRunner().invoke(main, ["visibility", str(synthetic), "--threshold", "2"])
    assert result.exit_code == 2


def test_job_without_cameras_uses_the_lidar_fraction(tmp_path: Path) -> None:
    root = tmp_path / "lidar_only"
    synthesize(root, SynthSpec(logs=1, frames=1, rig="none"), progress=False)
    with pytest.raises(GsfError, match="is the input dataset"):
        run_visibility(root, root, progress=False)
    run_visibility(root, progress=False)
    ds = Dataset.open(default_output(root))
    frame = ds.frame(0, ["boxes", "visibility"])
    assert set(frame.visibility.kind) == {"lidar"}
    lidar = frame.visibility.fractions(frame.boxes.track_id, ("lidar_top",))[:, 0]
    np.testing.assert_array_equal(frame.boxes.visibility, lidar)
    np.testing.assert_array_equal(frame.boxes.valid, np.nan_to_num(lidar, nan=-1) >= 0.3)

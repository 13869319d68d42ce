"""`gsf-data convert --from av2`: the shared Argoverse 2 log checked against the av2 package's
own reader, and logs the tests write in AV2's layout (cameras, splits, faults)."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.compute as pc
import pytest
from click.testing import CliRunner
from PIL import Image
from real_data import real_file
from scipy.spatial.transform import Rotation

from gsf_data.cli import main
from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.convert.sources.av2 import LIDARS, VLP32C_ELEVATION_DEG
from gsf_data.geometry.se3 import transform_points
from gsf_data.store.dataset import Dataset
from gsf_data.store.validate import validate

av2_io = pytest.importorskip("av2.utils.io", reason="the av2 package is the reference reader")
from av2.structures.cuboid import CuboidList  # noqa: E402
from av2.structures.sweep import Sweep  # noqa: E402

LOG = "av2/adcf7d18-0510-35b0-a2fa-b4cea13a6d76"


def converted(tmp_path: Path, source: Path, name: str = "ds") -> Dataset:
    convert(plan_inputs([source], "av2", None), tmp_path / name, progress=False)
    return Dataset.open(tmp_path / name)


def ego_points(ds: Dataset, frame: int) -> dict[str, np.ndarray]:
    """Each unit's points moved back into the ego frame, (N, 3)."""
    f = ds.frame(frame)
    cal = ds.calibration(f.log_id)
    return {
        name: transform_points(cal[name].ego_from_sensor, f.lidar[name].xyz.astype(np.float64))
        for name in LIDARS
    }


def test_shared_log_matches_the_av2_reader(tmp_path: Path) -> None:
    log = real_file(LOG)
    ds = converted(tmp_path, log)
    assert validate(tmp_path / "ds").ok
    sweep_path = next((log / "sensors" / "lidar").glob("*.feather"))
    sweep = Sweep.from_feather(sweep_path)
    frame = ds.frame(0)
    assert frame.timestamp_ns == sweep.timestamp_ns and frame.split == "train"
    assert frame.log_id == log.name and frame.source_id == sweep_path.stem
    # every point in its unit, back in the ego frame where AV2 has it (float16 there)
    points = ego_points(ds, 0)
    for unit, name in enumerate(LIDARS):
        mine = sweep.laser_number // 32 == unit
        np.testing.assert_allclose(points[name], sweep.xyz[mine], atol=2e-5)
        scan = frame.lidar[name]
        np.testing.assert_array_equal(scan.intensity, sweep.intensity[mine])
        np.testing.assert_array_equal(scan.time_offset_ns, sweep.offset_ns[mine])
        # a ring per laser, numbered by elevation: the VLP-32C table's order
        lasers = sweep.laser_number[mine] % 32
        for laser in np.unique(lasers):
            assert len(np.unique(scan.ring[lasers == laser])) == 1
        horizontal = np.hypot(scan.x, scan.y)
        far = horizontal > 10
        medians = [
            np.median(np.rad2deg(np.arctan2(scan.z, horizontal))[far & (scan.ring == r)])
            for r in np.unique(scan.ring[far])
        ]
        assert np.all(np.diff(medians) > 0)
        table = np.rad2deg(ds.calibration(frame.log_id)[name].beam_elevations)
        np.testing.assert_allclose(table, np.sort(VLP32C_ELEVATION_DEG))
        np.testing.assert_allclose(medians, table[np.unique(scan.ring[far])], atol=0.1)
    # poses as the av2 package reads them
    city = av2_io.read_city_SE3_ego(log)[sweep.timestamp_ns]
    np.testing.assert_allclose(frame.world_from_ego[:3, :3], city.rotation, atol=1e-12)
    np.testing.assert_allclose(frame.world_from_ego[:3, 3], city.translation, atol=1e-9)
    ego_from = av2_io.read_ego_SE3_sensor(log)
    for name in LIDARS:
        np.testing.assert_allclose(
            ds.calibration(frame.log_id)[name].ego_from_sensor[:3, :3], ego_from[name].rotation
        )
        assert ds.calibration(frame.log_id)[name].intensity_units == "uint8"


def test_shared_log_boxes_count_as_av2_does(tmp_path: Path) -> None:
    """The done-when check: recounted points equal num_interior_pts for >= 95 % of cuboids
    (here all 47), and equal av2's own Cuboid.compute_interior_points."""
    log = real_file(LOG)
    ds = converted(tmp_path, log)
    sweep = Sweep.from_feather(next((log / "sensors" / "lidar").glob("*.feather")))
    cuboids = [
        c
        for c in CuboidList.from_feather(log / "annotations.feather").cuboids
        if c.timestamp_ns == sweep.timestamp_ns
    ]
    boxes = ds.frame(0).boxes
    assert boxes is not None and len(boxes) == len(cuboids) == 47
    table = pd.read_feather(log / "annotations.feather")
    at = table[table.timestamp_ns == sweep.timestamp_ns]
    by_track = dict(zip(at.track_uuid, at.num_interior_pts, strict=True))
    ours = dict(zip(boxes.track_id, boxes.num_lidar_points, strict=True))
    agree = np.mean([ours[t] == n for t, n in by_track.items()])
    assert agree >= 0.95
    for cuboid, track in zip(cuboids, at.track_uuid, strict=True):
        _, inside = cuboid.compute_interior_points(sweep.xyz)
        assert ours[track] == int(inside.sum())
    i = list(boxes.track_id).index(at.track_uuid.iloc[0])
    np.testing.assert_allclose(boxes.centres[i], cuboids[0].xyz_center_m)
    np.testing.assert_allclose(boxes.dims[i], cuboids[0].dims_lwh_m)
    assert boxes.category[i] == cuboids[0].category.lower()


def test_av2_ld_simulation_reads_reflectance(tmp_path: Path) -> None:
    """AV2's 0-255 bytes reach the detection map as reflectance: fewer points survive than
    when the bytes pass for reflectance (every return a perfect reflector)."""
    converted(tmp_path, real_file(LOG), "hd")
    runner = CliRunner()
    both = runner.invoke(
        main, ["simulate-lidar", str(tmp_path / "hd"), "--out", str(tmp_path / "x")]
    )
    assert both.exit_code != 0 and "--lidar:" in both.output and "up_lidar" in both.output
    common = ["--beams", "16", "--azimuth-subsample", "1", "--pd-map", "builtin:ld"]
    common += ["--lidar", "up_lidar"]
    hd = str(tmp_path / "hd")
    ld = runner.invoke(
        main, ["simulate-lidar", str(tmp_path / "hd"), "--out", str(tmp_path / "ld"), *common]
    )
    assert ld.exit_code == 0, ld.output
    # the bytes read as reflectance would pass most returns for perfect reflectors: refused
    raw = runner.invoke(
        main,
        ["simulate-lidar", hd, "--out", str(tmp_path / "raw"), *common, "--intensity-scale", "1"],
    )
    assert raw.exit_code == 1 and "--intensity-scale: LiDAR 'up_lidar'" in raw.output
    # bytes scaled to reflectance drop returns that the brightest reading the check allows
    # keeps (96 % of the returns at reflectance 1.5 or less)
    scan = Dataset.open(tmp_path / "hd").read_component("lidar/up_lidar", columns=["intensity"])
    bytes_ = pc.list_flatten(scan.column("intensity")).to_numpy()
    brightest = 1.5 / float(np.percentile(bytes_, 96))
    bright = runner.invoke(
        main,
        ["simulate-lidar", hd, "--out", str(tmp_path / "bright"), *common, "--intensity-scale",
         str(brightest)],
    )  # fmt: skip
    assert bright.exit_code == 0, bright.output

    def count(name: str) -> int:
        table = Dataset.open(tmp_path / name).read_component("lidar/up_lidar", columns=["x"])
        return int(pc.sum(pc.list_value_length(table.column("x"))).as_py())

    assert count("ld") < 0.97 * count("bright")


# --- logs written here in AV2's layout ------------------------------------------------------


def pose_columns(rotation: Rotation, translation: np.ndarray) -> dict[str, object]:
    x, y, z, w = rotation.as_quat()
    return {
        "qw": w,
        "qx": x,
        "qy": y,
        "qz": z,
        "tx_m": translation[0],
        "ty_m": translation[1],
        "tz_m": translation[2],
    }


EGO_FROM_CAMERA = Rotation.from_matrix(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]))


def write_log(
    root: Path,
    sweeps: int = 2,
    camera_images: bool = True,
    elevation_shift_deg: float = 0.0,
    name: str = "0000aaaa-1111-2222-3333-444455556666",
) -> Path:
    """An AV2-layout log: walls of points at every laser's elevation for both units, one car
    cuboid per sweep, a pose per sweep and one front camera with a JPEG beside each sweep."""
    log = root / name
    (log / "sensors" / "lidar").mkdir(parents=True)
    (log / "calibration").mkdir()
    up = (Rotation.identity(), np.array([1.35, 0.0, 1.64]))
    down = (Rotation.from_euler("z", -11.5, degrees=True), np.array([1.35, 0.0, 1.52]))
    camera = (EGO_FROM_CAMERA, np.array([1.6, 0.0, 1.4]))
    pd.DataFrame(
        [
            {"sensor_name": name, **pose_columns(*pose)}
            for name, pose in (
                ("up_lidar", up),
                ("down_lidar", down),
                ("ring_front_center", camera),
            )
        ]
    ).to_feather(log / "calibration" / "egovehicle_SE3_sensor.feather")
    pd.DataFrame(
        [
            {
                "sensor_name": "ring_front_center",
                **dict(
                    fx_px=800.0, fy_px=800.0, cx_px=320.0, cy_px=240.0, k1=-0.2, k2=0.05, k3=0.0
                ),
                "height_px": np.uint16(480),
                "width_px": np.uint16(640),
            }
        ]
    ).to_feather(log / "calibration" / "intrinsics.feather")
    stamps = [1_000_000_000 + i * 100_000_000 for i in range(sweeps)]
    rng = np.random.default_rng(0)
    poses, boxes = [], []
    for i, stamp in enumerate(stamps):
        parts = []
        for unit, (rotation, translation) in enumerate((up, down)):
            for laser in range(32):
                azimuth = rng.uniform(-np.pi, np.pi, 200)
                elevation = np.deg2rad(VLP32C_ELEVATION_DEG[laser] + elevation_shift_deg)
                distance = 25.0
                sensor = np.column_stack(
                    [
                        distance * np.cos(elevation) * np.cos(azimuth),
                        distance * np.cos(elevation) * np.sin(azimuth),
                        distance * np.sin(elevation) * np.ones_like(azimuth),
                    ]
                )
                ego = rotation.apply(sensor) + translation
                parts.append(
                    pd.DataFrame(
                        {
                            "x": ego[:, 0].astype(np.float16),
                            "y": ego[:, 1].astype(np.float16),
                            "z": ego[:, 2].astype(np.float16),
                            "intensity": rng.integers(0, 256, len(ego)).astype(np.uint8),
                            "laser_number": np.full(len(ego), laser + 32 * unit, np.uint8),
                            "offset_ns": rng.integers(0, 100_000_000, len(ego)).astype(np.int32),
                        }
                    )
                )
        sweep = pd.concat(parts, ignore_index=True)
        sweep.to_feather(log / "sensors" / "lidar" / f"{stamp}.feather")
        poses.append(
            {"timestamp_ns": stamp, **pose_columns(Rotation.identity(), np.array([i * 1.0, 0, 0]))}
        )
        yaw = Rotation.from_euler("z", 0.3)
        ego = sweep[["x", "y", "z"]].to_numpy(np.float64)
        centre = np.array([10.0, 2.0, 0.5])
        local = yaw.inv().apply(ego - centre)
        inside = np.all(np.abs(local) < np.array([4.5, 1.8, 1.6]) / 2, axis=1)
        boxes.append(
            {
                "timestamp_ns": stamp,
                "track_uuid": "car-1",
                "category": "REGULAR_VEHICLE",
                "length_m": 4.5,
                "width_m": 1.8,
                "height_m": 1.6,
                **pose_columns(yaw, centre),
                "num_interior_pts": int(inside.sum()),
            }
        )
        if camera_images:
            folder = log / "sensors" / "cameras" / "ring_front_center"
            folder.mkdir(parents=True, exist_ok=True)
            buffer = io.BytesIO()
            Image.new("RGB", (640, 480), (i * 40, 100, 200)).save(buffer, format="JPEG")
            (folder / f"{stamp + 12_000_000}.jpg").write_bytes(buffer.getvalue())
    pd.DataFrame(poses).to_feather(log / "city_SE3_egovehicle.feather")
    pd.DataFrame(boxes).to_feather(log / "annotations.feather")
    return log


def test_a_root_of_split_folders_with_a_camera(tmp_path: Path) -> None:
    """A root with train/ and val/ logs: one input per log (converted in parallel), the split
    from the folder, the camera's image nearest each sweep."""
    write_log(tmp_path / "av2" / "train", sweeps=1, camera_images=False, name="train-log")
    log = write_log(tmp_path / "av2" / "val")
    result = CliRunner().invoke(
        main, ["convert", str(tmp_path / "av2"), "--out", str(tmp_path / "ds"), "--workers", "2"]
    )
    assert result.exit_code != 0 and "different sensors" in result.output  # one has a camera
    shutil.rmtree(tmp_path / "av2" / "train")
    write_log(tmp_path / "av2" / "train", sweeps=1, name="train-log")
    result = CliRunner().invoke(
        main, ["convert", str(tmp_path / "av2"), "--out", str(tmp_path / "ds"), "--workers", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "2 of 2 cuboids" in result.output and "1 of 1 cuboids" in result.output
    ds = Dataset.open(tmp_path / "ds")
    assert sorted(ds.log_ids) == sorted([log.name, "train-log"]) and len(ds) == 3
    assert {ds.frame(i).log_id: ds.frame(i).split for i in range(3)} == {
        log.name: "val",
        "train-log": "train",
    }
    frames = [ds.frame(i) for i in range(3) if ds.frame(i).log_id == log.name]
    assert [f.frame_id for f in frames] == [0, 1]
    frame = frames[1]
    assert sorted(frame.camera) == ["ring_front_center"]
    assert frame.camera["ring_front_center"].timestamp_ns == frame.timestamp_ns + 12_000_000
    cal = ds.calibration(log.name)["ring_front_center"]
    np.testing.assert_allclose(cal.K, [[800, 0, 320], [0, 800, 240], [0, 0, 1]])
    assert cal.distortion_model == "plumb_bob" and cal.distortion.tolist() == [-0.2, 0.05, 0, 0, 0]
    assert (cal.width, cal.height) == (640, 480)
    # the camera's optical axis (OpenCV z) looks along the ego's +x
    np.testing.assert_allclose(cal.ego_from_sensor[:3, 2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(frame.world_from_ego[:3, 3], [1, 0, 0])
    for name in LIDARS:
        assert sorted(np.unique(frame.lidar[name].ring)) == list(range(32))
    assert frame.boxes is not None and frame.boxes.track_id.tolist() == ["car-1"]
    assert frame.boxes.category.tolist() == ["regular_vehicle"]
    np.testing.assert_allclose(frame.boxes.yaw, [0.3])


def cli(*args: object) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


def test_faults_are_one_error_line(tmp_path: Path) -> None:
    log = write_log(tmp_path / "a", camera_images=False)
    (log / "calibration" / "egovehicle_SE3_sensor.feather").unlink()
    code, out = cli("convert", log, "--from", "av2", "--out", tmp_path / "out1")
    assert code != 0 and "error:" in out and "egovehicle_SE3_sensor.feather" in out
    assert "Traceback" not in out and not (tmp_path / "out1" / "manifest.json").exists()

    shifted = write_log(tmp_path / "b", camera_images=False, elevation_shift_deg=3.0)
    code, out = cli("convert", shifted, "--from", "av2", "--out", tmp_path / "out2")
    assert code != 0 and "VLP-32C table" in out and "laser" in out

    late = write_log(tmp_path / "c")
    image = next((late / "sensors" / "cameras" / "ring_front_center").glob("*.jpg"))
    image.rename(image.with_name("1.jpg"))
    code, out = cli("convert", late, "--from", "av2", "--out", tmp_path / "out3")
    assert code != 0 and "ring_front_center" in out and "no image within" in out

    code, out = cli(
        "convert", tmp_path / "a" / "nothing", "--from", "av2", "--out", tmp_path / "o4"
    )
    assert code != 0 and "error:" in out


def test_av2_categories_have_benchmark_classes() -> None:
    """Converted AV2 boxes (lower-case AV2 names) are scored by the nuScenes and Waymo
    protocols as their classes; an AV2 category without one is left out."""
    from gsf_eval.protocols.classes import nuscenes_class, waymo_class

    expected = {
        "regular_vehicle": ("car", "vehicle"),
        "box_truck": ("truck", "vehicle"),
        "articulated_bus": ("bus", "vehicle"),
        "vehicular_trailer": ("trailer", "vehicle"),
        "pedestrian": ("pedestrian", "pedestrian"),
        "bicyclist": ("bicycle", "cyclist"),
        "construction_cone": ("traffic_cone", None),
        "bollard": (None, None),
        "sign": (None, None),
    }
    for category, (nuscenes, waymo) in expected.items():
        assert (nuscenes_class(category), waymo_class(category)) == (nuscenes, waymo), category

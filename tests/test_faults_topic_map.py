"""A topic map (`gsf-data convert LOG.mcap --map m.toml`) as a hostile user writes it: each
mistake named (the map's table and key, the topic, the log's topics of the expected type)
before anything is converted, and nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from real_data import real_file

from gsf_data.cli import main

LOG = "mcap/kitti_000000_ros2.mcap"
LIDAR = "/kitti/velo/pointcloud"
IMAGE = "/kitti/camera_color_left/image_raw/compressed"
INFO = "/kitti/camera_color_left/camera_info"


def convert(tmp_path: Path, topic_map: str) -> tuple[int, str, Path]:
    log = real_file(LOG)
    path = tmp_path / "m.toml"
    path.write_text(topic_map)
    out = tmp_path / "X"
    args = ["convert", str(log), "--out", str(out), "--map", str(path)]
    result = CliRunner().invoke(main, args)
    return result.exit_code, result.output, out


def refused(tmp_path: Path, topic_map: str, *parts: str) -> None:
    code, output, out = convert(tmp_path, topic_map)
    assert code == 1, output
    assert output.startswith(f"error: {tmp_path / 'm.toml'}: "), output
    for part in parts:
        assert part in output, output
    assert len(output.splitlines()) == 1 and "Traceback" not in output
    assert not out.exists()


def test_the_right_map_converts(tmp_path: Path) -> None:
    code, output, out = convert(tmp_path, f'[lidar.x]\ntopic = "{LIDAR}"\nreference = true\n')
    assert code == 0, output
    assert "1 frames" in output and (out / "manifest.json").exists()


def test_a_lidar_topic_the_log_lacks(tmp_path: Path) -> None:
    refused(
        tmp_path,
        '[lidar.x]\ntopic = "/nonexist"\nreference = true\n',
        "[lidar.x] topic '/nonexist' is not in ",
        "kitti_000000_ros2.mcap (its PointCloud2 topics: /kitti/velo/pointcloud)",
    )


def test_a_lidar_topic_of_another_type(tmp_path: Path) -> None:
    refused(
        tmp_path,
        f'[lidar.x]\ntopic = "{INFO}"\nreference = true\n',
        f"[lidar.x] topic '{INFO}' has type sensor_msgs/CameraInfo; "
        "expected sensor_msgs/PointCloud2",
    )


def test_camera_topics_the_log_lacks_or_of_another_type(tmp_path: Path) -> None:
    lidar = f'[lidar.x]\ntopic = "{LIDAR}"\n'
    refused(
        tmp_path,
        f'{lidar}[camera.c]\ntopic = "{IMAGE}2"\ninfo_topic = "{INFO}"\n',
        f"[camera.c] topic '{IMAGE}2' is not in ",
        f"(its Image/CompressedImage topics: {IMAGE})",
    )
    refused(
        tmp_path,
        f'{lidar}[camera.c]\ntopic = "/tf_static"\ninfo_topic = "{INFO}"\n',
        "[camera.c] topic '/tf_static' has type tf2_msgs/TFMessage; "
        "expected sensor_msgs/Image or sensor_msgs/CompressedImage",
    )
    refused(
        tmp_path,
        f'{lidar}[camera.c]\ntopic = "{IMAGE}"\ninfo_topic = "{IMAGE}"\n',
        f"[camera.c] info_topic '{IMAGE}' is also [camera.c] topic; expected each topic once",
    )


def test_an_odometry_topic_the_log_lacks(tmp_path: Path) -> None:
    refused(
        tmp_path,
        f'odometry_topic = "/odom"\n[lidar.x]\ntopic = "{LIDAR}"\n',
        "odometry_topic '/odom' is not in ",
        "(its Odometry topics: none)",
    )


@pytest.mark.parametrize("value", ["-5", "nan", "inf", "1e300", '"50"', "true"])
def test_a_tolerance_that_is_no_number_of_milliseconds(tmp_path: Path, value: str) -> None:
    shown = {"nan": "nan", "inf": "inf", '"50"': "'50'", "true": "True"}.get(value, value)
    if value == "1e300":
        shown = "1e+300"
    refused(
        tmp_path,
        f'[lidar.x]\ntopic = "{LIDAR}"\nreference = true\n'
        f'[lidar.y]\ntopic = "{LIDAR}"\ntolerance_ms = {value}\n',
        f"[lidar.y] key 'tolerance_ms': expected a finite number >= 0 and <= 10000 (ms), "
        f"got {shown}",
    )


def test_a_camera_tolerance_is_checked_too(tmp_path: Path) -> None:
    refused(
        tmp_path,
        f'[lidar.x]\ntopic = "{LIDAR}"\n'
        f'[camera.c]\ntopic = "{IMAGE}"\ninfo_topic = "{INFO}"\ntolerance_ms = -5\n',
        "[camera.c] key 'tolerance_ms': expected a finite number >= 0",
        "got -5",
    )


def test_two_lidars_on_one_topic(tmp_path: Path) -> None:
    refused(
        tmp_path,
        f'[lidar.x]\ntopic = "{LIDAR}"\nreference = true\n[lidar.y]\ntopic = "{LIDAR}"\n',
        f"[lidar.y] topic '{LIDAR}' is also [lidar.x] topic; expected each topic once",
    )


def test_reference_is_true_or_false(tmp_path: Path) -> None:
    refused(
        tmp_path,
        f'[lidar.x]\ntopic = "{LIDAR}"\nreference = "yes"\n',
        "[lidar.x] key 'reference': expected true or false, got 'yes'",
    )

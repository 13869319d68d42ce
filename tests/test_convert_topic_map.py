"""Topic maps: derived from a log's topics, written as TOML, read back; bad keys named."""

from __future__ import annotations

import pytest
import tomllib

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.messages import TopicInfo
from gsf_data.convert.topic_map import default_topic_map, load_topic_map, parse_topic_map

TOPICS = [
    TopicInfo("/tf", "tf2_msgs/TFMessage", 100),
    TopicInfo("/tf_static", "tf2_msgs/TFMessage", 1),
    TopicInfo("/velodyne/points", "sensor_msgs/PointCloud2", 100),
    TopicInfo("/front/points", "sensor_msgs/PointCloud2", 50),
    TopicInfo("/radar/points", "sensor_msgs/PointCloud2", 100),
    TopicInfo("/front_cam/image_raw/compressed", "sensor_msgs/CompressedImage", 100),
    TopicInfo("/front_cam/image_raw", "sensor_msgs/Image", 100),
    TopicInfo("/front_cam/camera_info", "sensor_msgs/CameraInfo", 100),
    TopicInfo("/depth/image", "sensor_msgs/Image", 100),
    TopicInfo("/odom", "nav_msgs/Odometry", 100),
    TopicInfo("/boxes", "visualization_msgs/MarkerArray", 100),
    TopicInfo("/predictions", "visualization_msgs/MarkerArray", 100),
]


def test_the_derived_map_follows_the_documented_rules() -> None:
    derived = default_topic_map(TOPICS, "log.mcap")
    assert [(lidar.name, lidar.topic) for lidar in derived.lidars] == [
        ("velodyne", "/velodyne/points"),  # the most messages: the reference
        ("front", "/front/points"),
    ]
    (cam,) = derived.cameras  # raw and compressed are one camera; depth is none
    assert (cam.name, cam.topic, cam.info_topic) == (
        "front_cam",
        "/front_cam/image_raw/compressed",
        "/front_cam/camera_info",
    )
    assert derived.odometry_topic == "/odom" and derived.boxes_topic == "/boxes"


def test_a_map_reads_back_from_its_toml(tmp_path) -> None:
    derived = default_topic_map(TOPICS, "log.mcap")
    path = tmp_path / "topics.toml"
    path.write_text(derived.to_toml())
    assert load_topic_map(path) == derived


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"lidars": 1}, r"m.toml: unknown keys \['lidars'\]"),
        (
            {"lidar": {"top": {"topic": "/p", "tolerence_ms": 5}}},
            r"m.toml: \[lidar.top\]: unknown keys \['tolerence_ms'\]",
        ),
        (
            {"camera": {"f": {"topic": "/i", "info": "/c"}}},
            r"m.toml: \[camera.f\]: unknown keys \['info'\]",
        ),
        ({"lidar": {"top": {"reference": True}}}, r"\[lidar.top\]: expected a string 'topic'"),
        (
            {
                "lidar": {
                    "a": {"topic": "/a", "reference": True},
                    "b": {"topic": "/b", "reference": True},
                }
            },
            r"LiDARs \['a', 'b'\] are all marked reference = true",
        ),
        ({"lidar": {}}, r"m.toml: no \[lidar.NAME\] table"),
    ],
)
def test_bad_maps_name_the_file_and_key(edit, message) -> None:
    data = tomllib.loads(default_topic_map(TOPICS, "log.mcap").to_toml()) | edit
    with pytest.raises(ConversionError, match=message):
        parse_topic_map(data, "m.toml")

"""The topic map: which topics are which sensors, which frames are ego and world, tolerances.

A TOML file (docs/convert.md); without one, `default_topic_map` derives one from the message
types of the log, which the CLI prints so it can be saved and edited.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, before it joined the standard library
    import tomli as tomllib

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.messages import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    MARKER_ARRAY,
    ODOMETRY,
    POINTCLOUD2,
    TopicInfo,
)

DEFAULT_TOLERANCE_MS = 50.0
# topic path segments that say what a topic carries rather than which sensor it is
_GENERIC_SEGMENTS = {
    "points", "pointcloud", "point_cloud", "pointcloud2", "image", "image_raw", "image_rect",
    "image_color", "image_rect_color", "image_mono", "compressed", "camera_info", "raw",
}  # fmt: skip
_SKIP_BY_DEFAULT = ("radar", "depth")


@dataclass(frozen=True)
class LidarTopic:
    """A LiDAR: its sensor name, PointCloud2 topic, and tolerance (ms) to the reference sweep."""

    name: str
    topic: str
    tolerance_ms: float = DEFAULT_TOLERANCE_MS


@dataclass(frozen=True)
class CameraTopic:
    """A camera: its sensor name, Image or CompressedImage topic, CameraInfo topic and the
    tolerance (ms) within which its nearest image to a sweep is taken."""

    name: str
    topic: str
    info_topic: str
    tolerance_ms: float = DEFAULT_TOLERANCE_MS


@dataclass(frozen=True)
class TopicMap:
    """reference: the LiDAR whose sweeps make frames (lidars[0]); ego_frame: the tf frame
    that is the ego (None: "base_link" if the tf tree has it, else the reference LiDAR's
    frame); world_frame: the pose root (None: the root above the ego in the dynamic tf tree);
    odometry_topic: nav_msgs/Odometry used for poses when tf has none; boxes_topic:
    MarkerArray of 3D labels (cubes); split: the split of every converted frame."""

    lidars: tuple[LidarTopic, ...]
    cameras: tuple[CameraTopic, ...] = ()
    ego_frame: str | None = None
    world_frame: str | None = None
    odometry_topic: str | None = None
    boxes_topic: str | None = None
    split: str = "train"
    source: str | None = field(default=None, compare=False)  # the file it was read from

    @property
    def reference(self) -> LidarTopic:
        return self.lidars[0]

    def topics(self) -> set[str]:
        names = {lidar.topic for lidar in self.lidars}
        names |= {c.topic for c in self.cameras} | {c.info_topic for c in self.cameras}
        names |= {t for t in (self.odometry_topic, self.boxes_topic) if t}
        return names | {"/tf", "/tf_static"}

    def to_toml(self) -> str:
        lines = [f"split = {_q(self.split)}"]
        for key in ("ego_frame", "world_frame", "odometry_topic", "boxes_topic"):
            value = getattr(self, key)
            lines.append(f"{key} = {_q(value)}" if value else f'# {key} = "..."')
        for i, lidar in enumerate(self.lidars):
            lines += ["", f"[lidar.{lidar.name}]", f"topic = {_q(lidar.topic)}"]
            if i == 0:
                lines.append("reference = true")
            else:
                lines.append(f"tolerance_ms = {lidar.tolerance_ms:g}")
        for cam in self.cameras:
            lines += [
                "",
                f"[camera.{cam.name}]",
                f"topic = {_q(cam.topic)}",
                f"info_topic = {_q(cam.info_topic)}",
                f"tolerance_ms = {cam.tolerance_ms:g}",
            ]
        return "\n".join(lines) + "\n"


def _q(value: str) -> str:
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def sensor_name(topic: str) -> str:
    """A gsf sensor name from a topic: "/kitti/camera_color_left/image_raw/compressed" ->
    "kitti_camera_color_left"; generic segments (image_raw, compressed, points ...) dropped."""
    parts = [p for p in topic.strip("/").split("/") if p]
    kept = [p for p in parts if p.lower() not in _GENERIC_SEGMENTS] or parts[-1:] or ["sensor"]
    name = re.sub(r"[^A-Za-z0-9._-]", "_", "_".join(kept)).strip("._-")
    return name or "sensor"


def _parent(topic: str) -> str:
    parts = topic.rstrip("/").split("/")
    segments = parts[:-1]
    while segments and segments[-1].lower() in _GENERIC_SEGMENTS - {"camera_info"}:
        segments = segments[:-1]
    return "/".join(segments)


def default_topic_map(topics: Sequence[TopicInfo], where: str) -> TopicMap:
    """The map a log's topics suggest: every PointCloud2 not named like radar is a LiDAR (the
    one with most messages is the reference), every Image/CompressedImage not named like depth
    is a camera with the CameraInfo topic beside it.

    Raises ConversionError when no PointCloud2 topic qualifies; CorruptInputError (the
    damage, at its byte) when the listing ended at damage (`TopicList.damage`) before one.
    """
    clouds = [
        t
        for t in topics
        if t.msgtype == POINTCLOUD2 and not any(s in t.topic.lower() for s in _SKIP_BY_DEFAULT)
    ]
    if not clouds:
        found = sorted(f"{t.topic} ({t.msgtype})" for t in topics)
        damage = getattr(topics, "damage", None)
        if isinstance(damage, CorruptInputError):
            # the listing stopped at the damage: what is missing may lie beyond it
            raise CorruptInputError(
                damage.path,
                damage.position,
                f"{damage.reason}, before any sensor_msgs/PointCloud2 LiDAR message (the topics "
                f"before it: {found})",
            )
        raise ConversionError(
            f"{where}: no sensor_msgs/PointCloud2 LiDAR topic to make frames from; topics: "
            f"{found or 'none'}. Name the reference LiDAR in a topic map file"
        )
    clouds.sort(key=lambda t: (-(t.count or 0), t.topic))
    infos = {t.topic for t in topics if t.msgtype == CAMERA_INFO}
    cameras = []
    for t in sorted(topics, key=lambda t: t.topic):
        if t.msgtype not in (IMAGE, COMPRESSED_IMAGE) or any(
            s in t.topic.lower() for s in _SKIP_BY_DEFAULT
        ):
            continue
        info = f"{_parent(t.topic)}/camera_info"
        near = sorted(i for i in infos if _parent(i) == _parent(t.topic)) or [info]
        cameras.append(CameraTopic(sensor_name(t.topic), t.topic, near[0]))
    odometry = next((t.topic for t in topics if t.msgtype == ODOMETRY), None)
    # predictions exported beside ground truth are not labels
    boxes = next(
        (t.topic for t in topics if t.msgtype == MARKER_ARRAY and "pred" not in t.topic.lower()),
        None,
    )
    return TopicMap(
        lidars=tuple(LidarTopic(sensor_name(t.topic), t.topic) for t in clouds),
        cameras=_unique_cameras(cameras),
        odometry_topic=odometry,
        boxes_topic=boxes,
    )


def _unique_cameras(cameras: list[CameraTopic]) -> tuple[CameraTopic, ...]:
    # a camera published both raw and compressed appears once, preferring the compressed
    by_name: dict[str, CameraTopic] = {}
    for cam in cameras:
        if cam.name not in by_name or cam.topic.endswith("compressed"):
            by_name[cam.name] = cam
    return tuple(by_name.values())


def load_topic_map(path: Path) -> TopicMap:
    """Read a topic map TOML file; errors name the file and the key."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConversionError(f"{path}: cannot read topic map ({e})") from None
    return replace(parse_topic_map(data, str(path)), source=str(path))


def parse_topic_map(data: dict[str, Any], where: str) -> TopicMap:
    known = {
        "lidar",
        "camera",
        "ego_frame",
        "world_frame",
        "odometry_topic",
        "boxes_topic",
        "split",
    }
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConversionError(f"{where}: unknown keys {unknown}; expected some of {sorted(known)}")
    lidar_tables = data.get("lidar", {})
    if not isinstance(lidar_tables, dict) or not lidar_tables:
        raise ConversionError(f"{where}: no [lidar.NAME] table; expected at least one LiDAR")
    lidars: list[LidarTopic] = []
    reference: list[LidarTopic] = []
    for name, table in lidar_tables.items():
        _known_keys(table, {"topic", "reference", "tolerance_ms"}, f"{where}: [lidar.{name}]")
        topic = _string(table, "topic", f"{where}: [lidar.{name}]")
        context = f"{where}: [lidar.{name}]"
        lidar = LidarTopic(name, topic, _tolerance(table, context))
        is_reference = table.get("reference", False)
        if not isinstance(is_reference, bool):
            raise ConversionError(
                f"{context} key 'reference': expected true or false, got {is_reference!r}"
            )
        (reference if is_reference else lidars).append(lidar)
    if len(reference) > 1:
        raise ConversionError(
            f"{where}: LiDARs {[r.name for r in reference]} are all marked reference = true; "
            "expected one"
        )
    cameras = []
    camera_tables = data.get("camera", {})
    if not isinstance(camera_tables, dict):
        raise ConversionError(
            f"{where}: key 'camera': expected [camera.NAME] tables, got {camera_tables!r}"
        )
    for name, table in camera_tables.items():
        context = f"{where}: [camera.{name}]"
        _known_keys(table, {"topic", "info_topic", "tolerance_ms"}, context)
        cameras.append(
            CameraTopic(
                name,
                _string(table, "topic", context),
                _string(table, "info_topic", context),
                _tolerance(table, context),
            )
        )
    for key in ("ego_frame", "world_frame", "odometry_topic", "boxes_topic", "split"):
        if key in data:
            _string(data, key, where)
    topic_map = TopicMap(
        lidars=tuple(reference + lidars),
        cameras=tuple(cameras),
        ego_frame=data.get("ego_frame"),
        world_frame=data.get("world_frame"),
        odometry_topic=data.get("odometry_topic"),
        boxes_topic=data.get("boxes_topic"),
        split=str(data.get("split", "train")),
    )
    _check_distinct_topics(topic_map, where)
    return topic_map


MAX_TOLERANCE_MS = 10_000.0  # messages this far from a sweep are buffered while it waits


def _tolerance(table: dict[str, Any], where: str) -> float:
    """A table's tolerance_ms: a finite number of milliseconds, 0 to MAX_TOLERANCE_MS."""
    value = table.get("tolerance_ms", DEFAULT_TOLERANCE_MS)
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not 0 <= value <= MAX_TOLERANCE_MS  # False for NaN
    ):
        raise ConversionError(
            f"{where} key 'tolerance_ms': expected a finite number >= 0 and <= "
            f"{MAX_TOLERANCE_MS:g} (ms), got {value!r}"
        )
    return float(value)


def _sensor_topics(topic_map: TopicMap) -> list[tuple[str, str, str, tuple[str, ...]]]:
    """(table, key, topic, accepted message types) of every topic the map names."""
    named: list[tuple[str, str, str, tuple[str, ...]]] = []
    for lidar in topic_map.lidars:
        named.append((f"[lidar.{lidar.name}]", "topic", lidar.topic, (POINTCLOUD2,)))
    for cam in topic_map.cameras:
        table = f"[camera.{cam.name}]"
        named.append((table, "topic", cam.topic, (IMAGE, COMPRESSED_IMAGE)))
        named.append((table, "info_topic", cam.info_topic, (CAMERA_INFO,)))
    if topic_map.odometry_topic:
        named.append(("", "odometry_topic", topic_map.odometry_topic, (ODOMETRY,)))
    if topic_map.boxes_topic:
        named.append(("", "boxes_topic", topic_map.boxes_topic, (MARKER_ARRAY,)))
    return named


def _check_distinct_topics(topic_map: TopicMap, where: str) -> None:
    """No topic is two sensors' (a camera's info_topic may not be a sensor's topic either)."""
    seen: dict[str, str] = {}
    for table, key, topic, _ in _sensor_topics(topic_map):
        here = f"{table} {key}".strip()
        if topic in seen:
            raise ConversionError(
                f"{where}: {here} {topic!r} is also {seen[topic]}; expected each topic once"
            )
        seen[topic] = here


def check_topic_map(topic_map: TopicMap, topics: Sequence[TopicInfo], log: str) -> None:
    """ConversionError, before anything is converted, where a given topic map names a topic
    that log `log` lacks, or one of another message type than its key takes: the message
    names the map's file and table, the topic, and the log's topics of the expected type.

    A listing that ended at damage (`TopicList.damage`) may lack topics that come after it:
    only the types of the topics it has are checked then. A missing info_topic is left to
    the assembler, whose error names the camera whose calibration is missing.
    """
    where = topic_map.source or "the topic map"
    types = {t.topic: t.msgtype for t in topics}
    damaged = getattr(topics, "damage", None) is not None
    for table, key, topic, accepted in _sensor_topics(topic_map):
        here = f"{where}: {f'{table} ' if table else ''}{key} {topic!r}"
        expected = " or ".join(accepted)
        if topic not in types:
            if damaged or key == "info_topic":
                # beyond the damage, maybe; a camera without CameraInfo is reported by the
                # assembler as the calibration it lacks, before anything is written
                continue
            kind = "/".join(a.rsplit("/", 1)[-1] for a in accepted)
            alike = sorted(t for t, m in types.items() if m in accepted)
            raise ConversionError(
                f"{here} is not in {log} (its {kind} topics: {', '.join(alike) or 'none'})"
            )
        if types[topic] not in accepted:
            raise ConversionError(f"{here} has type {types[topic]}; expected {expected}")


def _known_keys(table: Any, known: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise ConversionError(f"{where}: expected a table of keys, got {table!r}")
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConversionError(f"{where}: unknown keys {unknown}; expected some of {sorted(known)}")


def _string(table: Any, key: str, where: str) -> str:
    value = table.get(key) if isinstance(table, dict) else None
    if not isinstance(value, str) or not value:
        raise ConversionError(f"{where}: expected a string {key!r}, got {value!r}")
    return value

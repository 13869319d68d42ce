"""What a conversion will read: each input's kind, log id, topic map, skipped topics and labels
file (`plan_inputs`), the sensors each input gives (`input_sensors`, checked alike for all
inputs before anything is written: `check_same_sensors`), and the fingerprint of those inputs
that decides whether a rerun may resume (`fingerprint`, each input's identity as
`jobs.input_identity` defines it), by which no log may be given twice (`check_distinct`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsf_data.convert.detect import detect
from gsf_data.convert.errors import ConversionError
from gsf_data.convert.labels import check_labels
from gsf_data.convert.messages import TopicInfo
from gsf_data.convert.sensor_file import SensorFile, find_sensor_file
from gsf_data.convert.topic_map import TopicMap, check_topic_map, default_topic_map
from gsf_data.jobs.input_identity import file_identity
from gsf_data.store.splits import check_split_name


@dataclass(frozen=True)
class InputPlan:
    """One input: its index (shard prefix), path, kind, log id, and for logs the topic map,
    the topics it skips ((topic, type) pairs) and the labels file its boxes come from; split:
    the split of all its frames (None: the source's own, e.g. a topic map's `split`); for
    scan folders (PCD, .bin) the sensor file that describes them."""

    index: int
    path: str
    kind: str
    log_id: str
    topic_map: TopicMap | None = None
    skipped: tuple[tuple[str, str], ...] = ()
    derived_map: bool = False
    labels: str | None = None
    split: str | None = None
    sensor_file: SensorFile | None = None


DATASET_KINDS = ("kitti", "nuscenes", "av2", "pcd")
"""Inputs that are datasets in their own layout (their own labels, no topic map)."""


def _log_id(path: Path, taken: set[str]) -> str:
    stem = path.name
    for suffix in (".mcap", ".bag", ".db3", ".pcd", ".bin"):
        stem = stem.removesuffix(suffix)
    base = re.sub(r"[^A-Za-z0-9._-]", "_", stem).strip("._-") or "log"
    name, i = base, 1
    while name in taken:
        i += 1
        name = f"{base}-{i}"
    taken.add(name)
    return name


def open_source(path: Path, kind: str) -> Any:
    """The message source of a log input (mcap, ros1, ros2)."""
    if kind == "mcap":
        from gsf_data.convert.sources.mcap_source import McapSource

        return McapSource(path)
    from gsf_data.convert.sources.rosbag_source import RosbagSource

    return RosbagSource(path)


def plan_inputs(
    paths: Sequence[Path],
    from_kind: str | None,
    topic_map: TopicMap | None,
    labels: Path | str | None = None,
    splits: Sequence[tuple[str | None, str]] = (),
    sensor_file: Path | None = None,
) -> list[InputPlan]:
    """Detect each input's kind and its topic map (the given one, or one derived per log).

    labels: a labels file in the boxes schema (`convert.labels`) whose boxes replace the
    logs' MarkerArray boxes; for message logs only (KITTI and nuScenes bring their own).
    splits: (input, split) pairs, `split_of_inputs`'s rule.
    sensor_file: the sensor file of PCD/.bin inputs (default: each folder's sensor.toml).
    """
    chosen_splits = split_of_inputs(paths, splits)
    plans: list[InputPlan] = []
    taken: set[str] = set()
    for given, path in enumerate(paths):
        path = Path(path)
        kind = from_kind or detect(path)
        index = len(plans)
        if kind in DATASET_KINDS:
            if labels is not None:
                raise ConversionError(
                    f"{path}: labels from a file apply to MCAP and bag logs; {kind} inputs "
                    "bring their own labels",
                    field="labels_path",
                )
            split = chosen_splits[given]
            if kind == "av2":
                # one input per log folder: logs convert in parallel and resume one by one
                from gsf_data.convert.sources.av2 import av2_logs

                for log in av2_logs(path):
                    taken.add(log.log_id)
                    plans.append(
                        InputPlan(len(plans), str(log.path), kind, log.log_id, split=split)
                    )
                continue
            sensor = find_sensor_file(path, sensor_file) if kind == "pcd" else None
            plans.append(
                InputPlan(
                    index, str(path), kind, _log_id(path, taken), split=split, sensor_file=sensor
                )
            )
            continue
        if not path.exists():
            raise ConversionError(f"{path}: no such file or folder")
        topics: list[TopicInfo] = open_source(path, kind).topics()
        if topic_map is not None:  # its topics checked against the log's before converting
            check_topic_map(topic_map, topics, str(path))
        chosen = topic_map if topic_map is not None else default_topic_map(topics, str(path))
        used = chosen.topics()
        skipped = tuple(
            (t.topic, t.msgtype)
            for t in sorted(topics, key=lambda t: t.topic)
            if t.topic not in used
        )
        plans.append(
            InputPlan(
                index,
                str(path),
                kind,
                _log_id(path, taken),
                chosen,
                skipped,
                topic_map is None,
                None if labels is None else str(labels),
                chosen_splits[given],
            )
        )
    if labels is not None:
        check_labels(labels, [p.log_id for p in plans])
    av2_paths = [Path(p.path) for p in plans if p.kind == "av2"]
    if av2_paths:
        from gsf_data.convert.sources.av2 import check_labelled_alike

        check_labelled_alike(av2_paths)
    if sensor_file is not None and not any(p.kind == "pcd" for p in plans):
        raise ConversionError(
            f"{sensor_file}: a sensor file describes PCD/.bin scans; none of the inputs is one "
            f"(they are {sorted({p.kind for p in plans})})",
            field="sensor_file",
        )
    return plans


def split_of_inputs(
    paths: Sequence[Path], splits: Sequence[tuple[str | None, str]]
) -> list[str | None]:
    """Each input's split from (input, split) pairs: input None sets every input's split, an
    input names one path as given on the command line (later pairs win); inputs not named
    keep their source's split (None). ConversionError for a pair naming no input, or a split
    name that is not one."""
    given = [str(p) for p in paths]
    chosen: list[str | None] = [None] * len(given)
    for target, split in splits:
        try:
            check_split_name(split, f"split of {target or 'every input'}")
        except ValueError as e:
            raise ConversionError(str(e), field="split") from None
        if target is None:
            chosen = [split] * len(given)
        elif target in given:
            chosen[given.index(target)] = split
        else:
            raise ConversionError(
                f"split {target}={split}: {target} is not one of the inputs; expected one "
                f"of {given} as given on the command line",
                field="split",
            )
    return chosen


def fingerprint(plans: Sequence[InputPlan]) -> list[dict[str, Any]]:
    """What determines the output, input by input: its identity (path, size, mtime, content
    fingerprint: `jobs.input_identity`), kind and topic map, and its labels file's identity
    where it has one. ConversionError naming an input that cannot be read."""
    out = []
    for p in plans:
        entry = _identity(Path(p.path))
        entry |= {
            "kind": p.kind,
            "topic_map": None if p.topic_map is None else p.topic_map.to_toml(),
        }
        if p.split is not None:
            entry["split"] = p.split
        if p.labels is not None:
            entry["labels"] = _identity(Path(p.labels))
        if p.sensor_file is not None:
            entry["sensor_file"] = p.sensor_file.fingerprint()
        out.append(entry)
    return out


def check_distinct(plans: Sequence[InputPlan], prints: Sequence[dict[str, Any]]) -> None:
    """ConversionError, before anything is written, when two inputs are the same log: the same
    resolved path (a symlink, a path given twice) or the same content fingerprint (a copy),
    by their identities in `prints` (`fingerprint(plans)`). Converted twice, a log's frames
    would be in the dataset twice, and, given different splits, in train and test alike."""
    seen: dict[str, InputPlan] = {}
    for plan, identity in zip(plans, prints, strict=True):
        for key, reason in (("path", "same file"), ("content", "same content")):
            earlier = seen.get(f"{key}\0{identity[key]}")
            if earlier is not None:
                raise ConversionError(
                    f"{plan.path}: the same log as {earlier.path} ({reason}); expected each "
                    "log once"
                )
        for key in ("path", "content"):
            seen[f"{key}\0{identity[key]}"] = plan


def _identity(path: Path) -> dict[str, Any]:
    try:
        return file_identity(path)
    except OSError as e:
        raise ConversionError(f"{path}: cannot read ({e.strerror or e})") from None


SensorSet = tuple[tuple[str, ...], tuple[str, ...]]
"""An input's (LiDAR names, camera names), each sorted."""


def input_sensors(plan: InputPlan) -> SensorSet | None:
    """The sensors `plan`'s frames will have, known before reading them: a log's from its
    topic map, a KITTI root's from its folders; None for devkit tables, whose sensors are
    known only once their tables are joined."""
    if plan.topic_map is not None:
        return (
            tuple(sorted(lidar.name for lidar in plan.topic_map.lidars)),
            tuple(sorted(camera.name for camera in plan.topic_map.cameras)),
        )
    if plan.kind == "kitti":
        from gsf_data.convert.detect import kitti_root
        from gsf_data.convert.sources.kitti import CAMERAS, LIDAR

        root = kitti_root(Path(plan.path))
        return (LIDAR,), tuple(sorted(c for c in CAMERAS if (root / c).is_dir()))
    if plan.kind == "av2":
        from gsf_data.convert.sources import av2

        logs = av2.av2_logs(Path(plan.path))
        cameras = {name for log in logs for name in av2.camera_names(log.path)}
        return tuple(sorted(av2.LIDARS)), tuple(sorted(cameras))
    if plan.sensor_file is not None:
        return (plan.sensor_file.name,), ()
    return None


def check_same_sensors(plans: Sequence[InputPlan]) -> None:
    """ConversionError, before anything is converted, when the inputs' sensors differ: every
    shard of a dataset holds the same components, so logs of different sensor sets cannot
    share one. The message names each group of inputs and the sensors that differ."""
    groups: dict[SensorSet, list[str]] = {}
    for plan in plans:
        sensors = input_sensors(plan)
        if sensors is not None:
            groups.setdefault(sensors, []).append(plan.path)
    if len(groups) <= 1:
        return
    differing: list[str] = []
    for kind in (0, 1):  # LiDARs, then cameras: the names not every group has
        names = [set(sensors[kind]) for sensors in groups]
        differing += sorted(set().union(*names) - set(names[0]).intersection(*names[1:]))
    described = "; ".join(
        f"{', '.join(paths)}: LiDAR {list(sensors[0])}, cameras {list(sensors[1])}"
        for sensors, paths in groups.items()
    )
    raise ConversionError(
        f"the inputs have different sensors ({described}); expected every input to have the "
        f"same LiDARs and cameras, as every shard of a dataset holds the same components "
        f"(differing: {differing}; convert them into separate datasets, or give a topic map of "
        "the sensors they share)"
    )

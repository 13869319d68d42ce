"""Component names and where each component's files live under a dataset root.

Components are named as in the manifest: "frames", "calibration", "boxes", "visibility",
"lidar/<sensor>" and "camera/<sensor>". Per-frame components (frames, lidar/*, camera/*) hold one
row per frame and are aligned shard by shard; per-object components (boxes: one row per box;
visibility: one row per (box, sensor)) hold rows for a subset of their shard's frames, grouped
by frame in frame order; calibration is one file, one row per (log_id, sensor).
"""

from __future__ import annotations

import re
from typing import Literal, get_args

from gsf_data.errors import DatasetError

CALIBRATION = "calibration"
FRAMES = "frames"
BOXES = "boxes"
VISIBILITY = "visibility"
# Components with any number of rows per frame, stored grouped by frame in frame order.
PER_OBJECT = (BOXES, VISIBILITY)
# the kinds of sensor a dataset holds, each a component family (lidar/<name>, camera/<name>)
SensorKind = Literal["lidar", "camera"]
SENSOR_KINDS: tuple[SensorKind, ...] = get_args(SensorKind)
CALIBRATION_FILE = "calibration.parquet"

# Names become directory and file names, and a leading "." or "_" would hide them from the
# directory scans of pandas/pyarrow/Spark, so both are restricted to a portable alphabet.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def check_name(name: str, what: str) -> str:
    """Return `name` if it is a usable sensor or shard name, else raise DatasetError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise DatasetError(
            f"{what} {name!r} is not a valid name: expected letters, digits, '.', '_' or '-', "
            "starting with a letter or digit"
        )
    return name


def check_component(name: str) -> str:
    """Return `name` if it is a valid component name, else raise DatasetError."""
    if name in (FRAMES, CALIBRATION, *PER_OBJECT):
        return name
    kind, _, sensor = name.partition("/")
    if kind in SENSOR_KINDS and sensor:
        check_name(sensor, f"{kind} sensor")
        return name
    raise DatasetError(
        f"unknown component {name!r}: expected frames, calibration, boxes, visibility, "
        "lidar/<sensor> or camera/<sensor>"
    )


def is_per_frame(name: str) -> bool:
    """Whether a component holds exactly one row per frame (frames, lidar/*, camera/*)."""
    return name == FRAMES or name.partition("/")[0] in SENSOR_KINDS


def is_per_object(name: str) -> bool:
    """Whether a component holds rows per object, grouped by frame (boxes, visibility)."""
    return name in PER_OBJECT


def has_small_rows(name: str) -> bool:
    """Whether a component's rows are small (~100 bytes: frames, boxes, visibility), so its
    row groups span many frames (a reader pays per row group and page, not per byte)."""
    return name == FRAMES or is_per_object(name)


def is_sharded(name: str) -> bool:
    """Whether a component is stored as one file per shard (all but calibration)."""
    return name != CALIBRATION


def sensor_kind(name: str) -> str | None:
    """ "lidar" or "camera" for a sensor component, None for the others."""
    kind = name.partition("/")[0]
    return kind if kind in SENSOR_KINDS else None


def sensor_name(name: str) -> str:
    """The sensor of "lidar/<sensor>" or "camera/<sensor>"."""
    if sensor_kind(name) is None:
        raise DatasetError(f"component {name!r} is not a sensor component")
    return name.partition("/")[2]


def shard_file(component: str, shard: str) -> str:
    """Path of a component's shard file relative to the dataset root (POSIX separators)."""
    return f"{component}/{shard}.parquet"

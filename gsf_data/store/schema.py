"""Arrow schemas of every dataset component: the one place the on-disk columns are defined.

`docs/format.md` documents each column; change both together. Matrices are stored row-major as
fixed-size lists of float64 (16 values for a 4x4 pose, 9 for a 3x3 intrinsic matrix).
"""

from __future__ import annotations

import pyarrow as pa

FORMAT_NAME = "gsf-dataset"
FORMAT_VERSION = 1

POSE = pa.list_(pa.float64(), 16)
MATRIX3 = pa.list_(pa.float64(), 9)

# The key every per-frame component carries, so readers can zip shards and check alignment.
FRAME_KEY = ("log_id", "frame_id")

FRAMES = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("timestamp_ns", pa.int64(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("world_from_ego", POSE, nullable=False),
        # the source's own name for the frame (nuScenes sample token, KITTI frame name ...),
        # so that exports name the original samples; null where the source has none
        pa.field("source_id", pa.string()),
    ]
)

# Nullable columns a later revision of the format added at the end of a component: files
# written before lack them, and read as all-null columns.
ADDED_COLUMNS = frozenset({"source_id", "intensity_units", "intensity_scale", "time_offset_ns"})

CALIBRATION = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("sensor", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),  # "lidar" | "camera"
        pa.field("model", pa.string()),  # sensor preset or product name
        pa.field("ego_from_sensor", POSE, nullable=False),
        # cameras
        pa.field("K", MATRIX3),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("distortion_model", pa.string()),
        pa.field("distortion", pa.list_(pa.float64())),
        # lidars
        pa.field("beam_elevations", pa.list_(pa.float64())),  # radians, ring 0 first (lowest)
        pa.field("azimuth_step", pa.float64()),  # radians per azimuth column
        pa.field("min_range", pa.float64()),
        pa.field("max_range", pa.float64()),
        # how the LiDAR's intensity is scaled (sensor_calibration.INTENSITY_UNITS) and the
        # factor to reflectance in [0, 1]; null for cameras and where unknown
        pa.field("intensity_units", pa.string()),
        pa.field("intensity_scale", pa.float64()),
    ]
)

LIDAR = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("timestamp_ns", pa.int64(), nullable=False),
        pa.field("x", pa.list_(pa.float32()), nullable=False),
        pa.field("y", pa.list_(pa.float32()), nullable=False),
        pa.field("z", pa.list_(pa.float32()), nullable=False),
        pa.field("intensity", pa.list_(pa.float32()), nullable=False),
        # null where the source had no ring / azimuth column information
        pa.field("ring", pa.list_(pa.int16())),
        pa.field("azimuth_idx", pa.list_(pa.int32())),
        pa.field("num_invalid_dropped", pa.int32(), nullable=False),
        # when each point was measured, after the scan's timestamp_ns (null: not recorded)
        pa.field("time_offset_ns", pa.list_(pa.int32())),
    ]
)

CAMERA = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("timestamp_ns", pa.int64(), nullable=False),
        pa.field("image", pa.binary(), nullable=False),
        pa.field("encoding", pa.string(), nullable=False),  # "png" | "jpeg"
        pa.field("width", pa.int32(), nullable=False),
        pa.field("height", pa.int32(), nullable=False),
    ]
)

BOXES = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("x", pa.float64(), nullable=False),
        pa.field("y", pa.float64(), nullable=False),
        pa.field("z", pa.float64(), nullable=False),
        pa.field("length", pa.float64(), nullable=False),
        pa.field("width", pa.float64(), nullable=False),
        pa.field("height", pa.float64(), nullable=False),
        pa.field("yaw", pa.float64(), nullable=False),
        # points of all LiDARs inside the box, and the same count per LiDAR sensor
        pa.field("num_lidar_points", pa.int32(), nullable=False),
        pa.field("num_lidar_points_by_sensor", pa.map_(pa.string(), pa.int32()), nullable=False),
        # fraction of the box visible, null until `gsf-data visibility` computes it
        pa.field("visibility", pa.float32()),
        pa.field("valid", pa.bool_(), nullable=False),
    ]
)

# One row per (box, sensor): how much of the box each camera and the LiDAR can see, grouped by
# frame like boxes. `visible_fraction` is NaN (not null) where the fraction is undefined, so the
# column reads back as one float array without a validity mask.
VISIBILITY = pa.schema(
    [
        pa.field("log_id", pa.string(), nullable=False),
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("track_id", pa.string(), nullable=False),
        pa.field("sensor", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),  # "camera" | "lidar"
        pa.field("visible_fraction", pa.float32(), nullable=False),
        pa.field("num_samples", pa.int32(), nullable=False),
    ]
)


# What each column measures, written into its Arrow field's metadata ("unit", "frame") so that
# one shard explains itself to any Parquet reader; every file also carries the format's name
# and version and the writing gsf's version in its schema metadata (docs/format.md).
_SENSOR_M = {"unit": "m", "frame": "sensor"}
_EGO_M = {"unit": "m", "frame": "ego"}
_MEANING: dict[str, dict[str, dict[str, str]]] = {
    "frames": {
        "timestamp_ns": {"unit": "ns"},
        "world_from_ego": {"unit": "m", "frame": "world_from_ego, 4x4 row-major"},
    },
    "calibration": {
        "ego_from_sensor": {"unit": "m", "frame": "ego_from_sensor, 4x4 row-major"},
        "K": {"unit": "px", "frame": "camera (OpenCV), 3x3 row-major"},
        "width": {"unit": "px"},
        "height": {"unit": "px"},
        "beam_elevations": {"unit": "rad", "frame": "sensor, ring 0 lowest"},
        "azimuth_step": {"unit": "rad"},
        "min_range": {"unit": "m"},
        "max_range": {"unit": "m"},
        "intensity_scale": {"unit": "reflectance per sensor unit"},
    },
    "lidar": {
        "timestamp_ns": {"unit": "ns"},
        "x": _SENSOR_M,
        "y": _SENSOR_M,
        "z": _SENSOR_M,
        "intensity": {"unit": "sensor units"},
        "ring": {"unit": "beam index, 0 lowest"},
        "azimuth_idx": {"unit": "azimuth column"},
        "time_offset_ns": {"unit": "ns after the scan's timestamp_ns"},
    },
    "camera": {"timestamp_ns": {"unit": "ns"}, "width": {"unit": "px"}, "height": {"unit": "px"}},
    "boxes": {
        **{name: _EGO_M for name in ("x", "y", "z")},
        **{name: {"unit": "m"} for name in ("length", "width", "height")},
        "yaw": {"unit": "rad", "frame": "ego, about +z from +x"},
        "visibility": {"unit": "fraction"},
    },
    "visibility": {"visible_fraction": {"unit": "fraction"}},
}


def _described(name: str, schema: pa.Schema) -> pa.Schema:
    """`schema` with each column's meaning in its field metadata and the format in its own."""
    from gsf import __version__

    meanings = _MEANING.get(name, {})
    fields = [f.with_metadata(meanings[f.name]) if f.name in meanings else f for f in schema]
    return pa.schema(
        fields,
        metadata={
            "gsf.format": FORMAT_NAME,
            "gsf.format_version": str(FORMAT_VERSION),
            "gsf.version": __version__,
            "gsf.component": name,
        },
    )


FRAMES = _described("frames", FRAMES)
CALIBRATION = _described("calibration", CALIBRATION)
LIDAR = _described("lidar", LIDAR)
CAMERA = _described("camera", CAMERA)
BOXES = _described("boxes", BOXES)
VISIBILITY = _described("visibility", VISIBILITY)


def component_schema(component: str) -> pa.Schema:
    """The schema of a component named as in the manifest: "frames", "lidar/<sensor>", ..."""
    head = component.split("/", 1)[0]
    try:
        return {
            "frames": FRAMES,
            "calibration": CALIBRATION,
            "lidar": LIDAR,
            "camera": CAMERA,
            "boxes": BOXES,
            "visibility": VISIBILITY,
        }[head]
    except KeyError:
        raise ValueError(
            f"unknown component {component!r}: expected frames, calibration, boxes, "
            "visibility, lidar/<sensor> or camera/<sensor>"
        ) from None

"""One .pcd or KITTI-style .bin scan file's valid points, in the sensor frame.

Fields are found by name, in any case, as in PointCloud2: x, y, z, intensity (intensity,
reflectivity, reflectance, i), laser (ring, channel, laser_id, beam) and per-point time
(time, t, timestamp, time_offset); `pcd_file` checks that each holds one value a point. A PCD's
VIEWPOINT is the sensor's pose in the cloud's frame, so points are moved into the sensor
frame by its inverse, and the pose is kept (`ScanPoints.cloud_from_sensor`): a folder of
clouds registered into one map frame gives its frames their poses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsf_data.convert.bin_file import read_bin
from gsf_data.convert.errors import ConversionError
from gsf_data.convert.pcd_file import read_pcd
from gsf_data.convert.pointcloud2 import (
    INTENSITY_NAMES,
    RING_NAMES,
    TIME_NAMES,
    first_field,
    intensity_units_of,
)
from gsf_data.convert.sensor_file import SensorFile
from gsf_data.geometry.quaternion import quaternion_to_matrix
from gsf_data.geometry.se3 import inverse, transform_points
from gsf_data.store.lidar_scan import no_return

_IDENTITY_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class ScanPoints:
    """One file's valid points in the sensor frame.

    xyz: (N, 3) float64 metres; intensity: (N,) float32 (zeros without a field); laser: (N,)
    int64 or None; row, column: (N,) int64 of an organised cloud or None (row only without a
    laser field); height: the cloud's rows (1 when not organised); times: (N,) the time field
    or None; dropped: points left out as NaN/inf or no return (x = y = z = 0);
    intensity_units: by the field's type; intensity_field: its name or None;
    cloud_from_sensor: (4, 4) the VIEWPOINT's pose of the sensor in the cloud's frame (the
    identity by default), None where the file gives none (a .bin).
    """

    xyz: np.ndarray
    intensity: np.ndarray
    laser: np.ndarray | None
    row: np.ndarray | None
    column: np.ndarray | None
    height: int
    times: np.ndarray | None
    dropped: int
    intensity_units: str
    intensity_field: str | None
    cloud_from_sensor: np.ndarray | None = None


def read_scan_file(path: Path, sensor: SensorFile) -> ScanPoints:
    """The valid points of one .pcd or .bin file (finite, not the no-return mark), in the
    sensor frame. ConversionError naming the file and field for a field gsf cannot read."""
    if path.suffix.lower() == ".bin":
        names = sensor.fields_of_bin(path)
        records = read_bin(path, names)
        fields = {name: records[:, i].copy() for i, name in enumerate(names)}
        viewpoint, width, height = None, 0, 1
    else:
        cloud = read_pcd(path)
        fields, width, height = cloud.fields, cloud.width, cloud.height
        viewpoint = cloud.viewpoint
    available = list(fields)
    axes = [first_field((axis,), available) for axis in "xyz"]
    if None in axes:
        raise ConversionError(f"{path}: fields {available}; expected x, y and z")
    intensity_name = first_field(INTENSITY_NAMES, available)
    laser_name = first_field(RING_NAMES, available)
    time_name = first_field(TIME_NAMES, available)
    xyz = np.column_stack([fields[a].astype(np.float64) for a in axes if a is not None])
    intensity = (
        fields[intensity_name].astype(np.float32)
        if intensity_name
        else np.zeros(len(xyz), np.float32)
    )
    # as read, before VIEWPOINT: a driver marks a beam without a return x = y = z = 0
    finite = np.isfinite(xyz).all(axis=1) & np.isfinite(intensity) & ~no_return(xyz)
    organised = height > 1
    index = np.flatnonzero(finite)
    pose = _cloud_from_sensor(viewpoint)
    if pose is not None and not np.array_equal(pose, np.eye(4)):
        xyz[index] = transform_points(inverse(pose), xyz[index])
    laser = None
    if laser_name is not None:
        values = fields[laser_name]
        if not np.array_equal(values[index], np.round(values[index])):
            raise ConversionError(f"{path}: field {laser_name!r}: expected whole laser numbers")
        laser = values[index].astype(np.int64)
    units = (
        intensity_units_of(
            np.dtype([(intensity_name, fields[intensity_name].dtype)]), intensity_name
        )
        if intensity_name
        else "unknown"
    )
    return ScanPoints(
        xyz=xyz[index],
        intensity=intensity[index],
        laser=laser,
        row=index // width if organised and laser_name is None else None,
        column=index % width if organised else None,
        height=height,
        times=None if time_name is None else fields[time_name][index],
        dropped=int(len(xyz) - len(index)),
        intensity_units=units,
        intensity_field=intensity_name,
        cloud_from_sensor=pose,
    )


def _cloud_from_sensor(viewpoint: np.ndarray | None) -> np.ndarray | None:
    """(4, 4) the sensor's pose in the cloud's frame from a PCD VIEWPOINT (tx ty tz qw qx qy
    qz, a unit quaternion: `pcd_header` checks it), None for none (a .bin)."""
    if viewpoint is None:
        return None
    pose = np.eye(4)
    if not np.allclose(viewpoint, _IDENTITY_VIEWPOINT):
        pose[:3, :3] = quaternion_to_matrix(np.roll(np.asarray(viewpoint[3:], np.float64), -1))
        pose[:3, 3] = viewpoint[:3]
    return pose

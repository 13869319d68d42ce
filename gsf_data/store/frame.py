"""The in-memory data model of one frame: its LiDAR scans, camera images, boxes, visibility
and calibration.

Frozen dataclasses over numpy arrays, one module each (`lidar_scan`, `camera_image`, `boxes`,
`visibility`, `sensor_calibration`); `Frame` holds them, and this module re-exports them so
`from gsf_data.store.frame import Boxes` keeps working. Arrays read from a dataset may be
read-only views on Arrow buffers (zero-copy); copy before modifying. Conversions to and from
Arrow tables live in `gsf_data.store.tables`. Conventions (docs/format.md): metres, radians,
int64 ns timestamps; ego frame x forward, y left, z up; poses 4x4 float64 `a_from_b`; camera
frame OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.visibility import Visibility

__all__ = ["Boxes", "CameraImage", "Frame", "LidarScan", "SensorCalibration", "Visibility"]


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of one log, with the components that were asked for.

    world_from_ego: (4, 4) float64. lidar/camera: by sensor name; boxes, visibility: None when
    not read; calibration: every sensor of the frame's log, by sensor name; source_id: the
    source's own name for the frame (a nuScenes sample token, a KITTI frame name), None
    where it has none.
    """

    log_id: str
    frame_id: int
    timestamp_ns: int
    split: str
    world_from_ego: np.ndarray
    lidar: dict[str, LidarScan] = field(default_factory=dict)
    camera: dict[str, CameraImage] = field(default_factory=dict)
    boxes: Boxes | None = None
    calibration: dict[str, SensorCalibration] = field(default_factory=dict)
    visibility: Visibility | None = None
    source_id: str | None = None

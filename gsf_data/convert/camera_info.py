"""sensor_msgs/CameraInfo -> the intrinsics of a gsf camera calibration.

ROS 1 spells the matrices `K, D, R, P`, ROS 2 `k, d, r, p`. Two cases:

- rectified images (all distortion coefficients zero, or a rectification rotation R other
  than identity, as in KITTI and most stereo rigs): the image is described by the projection
  matrix P = K' [R' | t'] of the rectified camera; K is P's left 3x3, the distortion "none",
  and the rectified camera sits at `camera_from_rectified` = [R^T | -R^T t] from the
  CameraInfo's optical frame, with t = K'^-1 P[:, 3];
- raw images with distortion: K and D as recorded, the frame is the optical frame itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.messages import field


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """K: (3, 3) pixels; width, height: pixels; distortion_model and (D,) coefficients;
    frame_from_camera: (4, 4) the stored camera's pose in the CameraInfo's frame_id (identity
    for raw images; the rectification for rectified ones)."""

    K: np.ndarray
    width: int
    height: int
    distortion_model: str
    distortion: np.ndarray
    frame_from_camera: np.ndarray


def intrinsics_from_camera_info(message: object, where: str) -> CameraIntrinsics:
    """Intrinsics of a decoded CameraInfo (either spelling); where names file and topic."""
    k = np.asarray(field(message, "k", "K"), dtype=np.float64).reshape(-1)
    d = np.asarray(field(message, "d", "D"), dtype=np.float64).reshape(-1)
    r = np.asarray(field(message, "r", "R"), dtype=np.float64).reshape(-1)
    p = np.asarray(field(message, "p", "P"), dtype=np.float64).reshape(-1)
    width, height = int(message.width), int(message.height)  # type: ignore[attr-defined]
    if k.size != 9 or width <= 0 or height <= 0:
        raise ConversionError(
            f"{where}: CameraInfo has K of {k.size} values and size {width}x{height}; expected 9 "
            "values and a positive size"
        )
    model = str(message.distortion_model) or "none"  # type: ignore[attr-defined]
    R = r.reshape(3, 3) if r.size == 9 and np.any(r) else np.eye(3)
    P = p.reshape(3, 4) if p.size == 12 and np.any(p) else None
    rectified = P is not None and (not np.any(d) or not np.allclose(R, np.eye(3), atol=1e-9))
    if not rectified:
        if not np.isfinite(k).all() or k[0] == 0:
            raise ConversionError(f"{where}: CameraInfo K is {k.tolist()}; expected a calibrated K")
        return CameraIntrinsics(k.reshape(3, 3), width, height, model, d, np.eye(4))
    assert P is not None
    K = P[:, :3]
    translation = np.linalg.solve(K, P[:, 3])
    rectified_from_frame = np.eye(4)
    rectified_from_frame[:3, :3] = R
    rectified_from_frame[:3, 3] = translation
    return CameraIntrinsics(
        K.copy(), width, height, "none", np.zeros(0), np.linalg.inv(rectified_from_frame)
    )

"""Rigid transforms as 4x4 float64 `a_from_b` matrices (numpy), the dataset's pose convention."""

from __future__ import annotations

import numpy as np


def pose_from_rotation_translation(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4, 4) `a_from_b` from a (3, 3) rotation and a (3,) translation (metres, frame a)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def rotation_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about +z, counter-clockwise seen from above."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_from_xyz_yaw(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """(4, 4) pose of a frame at (x, y, z) metres whose +x points along `yaw` radians."""
    return pose_from_rotation_translation(rotation_z(yaw), np.array([x, y, z]))


def inverse(pose: np.ndarray) -> np.ndarray:
    """(4, 4) `b_from_a` for an `a_from_b` rigid transform, without a general matrix inverse."""
    rotation = pose[:3, :3]
    out = np.eye(4)
    out[:3, :3] = rotation.T
    out[:3, 3] = -rotation.T @ pose[:3, 3]
    return out


def transform_points(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame a from (N, 3) points in frame b; keeps the input dtype."""
    rotation = a_from_b[:3, :3].astype(points_b.dtype, copy=False)
    translation = a_from_b[:3, 3].astype(points_b.dtype, copy=False)
    moved: np.ndarray = points_b @ rotation.T + translation
    return moved


def transform_points_each(a_from_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points in frame a from (N, 3) points in frame b, each point through its
    own (N, 4, 4) `a_from_b` (e.g. the camera pose of each point's log)."""
    rotation = a_from_b[:, :3, :3]
    translation = a_from_b[:, :3, 3]
    moved: np.ndarray = np.einsum("nij,nj->ni", rotation, points_b) + translation
    return moved


def yaw_of(pose: np.ndarray) -> float:
    """Heading (radians) of the pose's +x axis in the ground plane of its parent frame."""
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles (radians, any shape) wrapped to [-pi, pi)."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    # mod can round up to exactly 2*pi for inputs just below a multiple of it
    return np.where(wrapped >= np.pi, wrapped - 2.0 * np.pi, wrapped)

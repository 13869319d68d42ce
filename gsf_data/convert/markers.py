"""3D labels as visualization_msgs/MarkerArray cubes, in both directions.

A cube marker is one box: pose.position its geometric centre, pose.orientation its heading
(only the yaw is kept: gsf boxes rotate about z), scale (x, y, z) = (length, width, height),
`ns` the category and `text` the track id (the export writes them so; other producers'
markers get track ids "<ns>/<id>").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.tf_tree import MIN_QUATERNION_NORM
from gsf_data.geometry.quaternion import quaternions_to_matrices

CUBE, DELETEALL = 1, 3


@dataclass(frozen=True, eq=False)
class MarkerBoxes:
    """Boxes of one MarkerArray in one marker frame.

    frame: the markers' header.frame_id; stamp_ns: their stamp; centres: (N, 3) metres and
    rotations: (N, 3, 3) in that frame; dims: (N, 3) length, width, height metres;
    category, track_id: (N,) str; score: (N,) float (marker colour alpha).
    """

    frame: str
    stamp_ns: int
    centres: np.ndarray
    rotations: np.ndarray
    dims: np.ndarray
    category: np.ndarray
    track_id: np.ndarray
    score: np.ndarray


def _cube_values(m: Any) -> tuple[float, ...]:
    """position x y z, orientation x y z w, scale x y z, colour alpha of one marker."""
    p, q, s = m.pose.position, m.pose.orientation, m.scale
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w, s.x, s.y, s.z, m.color.a)


def boxes_from_marker_array(message: Any, stamp_ns: int, where: str = "MarkerArray") -> MarkerBoxes:
    """The cube markers of a decoded MarkerArray (other marker types are ignored).

    where: the file and topic, for errors. Raises ConversionError naming the marker (ns, id)
    and its values when a cube's position, orientation, scale or colour alpha is NaN or inf,
    its scale is not positive, or its orientation is no rotation (a zero quaternion is the
    unset orientation: no rotation).
    """
    from gsf_data.convert.messages import frame_id

    cubes = [m for m in message.markers if int(m.type) == CUBE and int(m.action) != DELETEALL]
    frame = frame_id(cubes[0]) if cubes else ""
    # one (N, 11) float64 array, then whole-column arithmetic: no per-box numpy calls
    values = np.array([_cube_values(m) for m in cubes], dtype=np.float64).reshape(-1, 11)
    quats = values[:, 3:7]
    unset = ~(quats != 0).any(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        rotations = quaternions_to_matrices(quats)
    rotations[unset] = np.eye(3)  # an unset orientation is no rotation
    bad = ~np.isfinite(values).all(axis=1) | (values[:, 7:10] <= 0).any(axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        short = np.sqrt((quats * quats).sum(axis=1)) < MIN_QUATERNION_NORM
    bad |= (short & ~unset) | ~np.isfinite(rotations).all(axis=(1, 2))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ConversionError(
            f"{where}: cube marker {str(cubes[i].ns)!r}/{int(cubes[i].id)} has position, "
            f"orientation (x y z w), scale and colour alpha {values[i].tolist()}; expected "
            f"finite numbers, a positive scale and a rotation ({int(bad.sum())} such markers)"
        )
    return MarkerBoxes(
        frame=frame,
        stamp_ns=stamp_ns,
        centres=values[:, 0:3].copy(),
        rotations=rotations,
        dims=values[:, 7:10].copy(),
        category=np.array([str(m.ns) or "unknown" for m in cubes], dtype=object),
        track_id=np.array([str(m.text) or f"{m.ns}/{m.id}" for m in cubes], dtype=object),
        score=values[:, 10].copy(),
    )

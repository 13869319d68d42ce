"""The tf tree: static and dynamic edges chained, poses interpolated between samples."""

from __future__ import annotations

import numpy as np
import pytest

from gsf_data.convert.tf_tree import TfTree
from gsf_data.geometry.se3 import inverse, pose_from_xyz_yaw


def _tree() -> TfTree:
    tree = TfTree()
    # map -> base_link moves 10 m along x and turns 90 degrees between t = 0 and t = 100 ns
    tree.add("map", "base_link", pose_from_xyz_yaw(0.0, 0.0, 0.0, 0.0), 0, static=False)
    tree.add("map", "base_link", pose_from_xyz_yaw(10.0, 0.0, 0.0, np.pi / 2), 100, static=False)
    tree.add("base_link", "lidar", pose_from_xyz_yaw(1.0, 0.0, 2.0, 0.0), 0, static=True)
    tree.add("base_link", "camera", pose_from_xyz_yaw(0.5, 0.2, 1.5, 0.3), 0, static=True)
    return tree


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 1.0])
def test_dynamic_edges_are_interpolated_translation_linear_rotation_slerp(fraction) -> None:
    pose = _tree().lookup("map", "base_link", int(100 * fraction))
    # slerp of a rotation about z: the yaw advances uniformly with time
    np.testing.assert_allclose(
        pose, pose_from_xyz_yaw(10.0 * fraction, 0.0, 0.0, np.pi / 2 * fraction), atol=1e-12
    )


def test_chains_combine_static_and_dynamic_edges_and_invert() -> None:
    tree = _tree()
    map_from_lidar = tree.lookup("map", "lidar", 50)
    expected = pose_from_xyz_yaw(5.0, 0.0, 0.0, np.pi / 4) @ pose_from_xyz_yaw(1.0, 0.0, 2.0, 0.0)
    np.testing.assert_allclose(map_from_lidar, expected, atol=1e-12)
    # sensor to sensor through their common parent, static only
    camera_from_lidar = tree.lookup("camera", "lidar")
    np.testing.assert_allclose(
        camera_from_lidar,
        inverse(pose_from_xyz_yaw(0.5, 0.2, 1.5, 0.3)) @ pose_from_xyz_yaw(1.0, 0.0, 2.0, 0.0),
        atol=1e-12,
    )
    assert tree.is_static_path("camera", "lidar") and tree.has_dynamic_above("lidar")


def test_lookups_outside_the_samples_are_clamped_and_counted() -> None:
    tree = _tree()
    np.testing.assert_allclose(
        tree.lookup("map", "base_link", 500), tree.lookup("map", "base_link", 100)
    )
    assert tree.num_clamped == 1
    with pytest.raises(LookupError, match="dynamic"):
        tree.lookup("map", "base_link")


def test_unconnected_frames_are_named() -> None:
    tree = _tree()
    tree.add("odom", "wheel", np.eye(4), 0, static=True)
    with pytest.raises(LookupError, match="no tf path between 'map' and 'wheel'"):
        tree.lookup("map", "wheel", 0)


def test_a_translation_beyond_any_vehicle_is_refused_naming_it() -> None:
    """Found by the fuzzing of tf messages: two finite translations of 1e300 m composed to
    inf; such a message is corrupt, and refused where it enters."""
    from types import SimpleNamespace as NS

    from gsf_data.convert.errors import ConversionError
    from gsf_data.convert.tf_tree import pose_matrix

    with pytest.raises(ConversionError, match=r"log.mcap /tf map -> f0.*within 1e\+12 m"):
        pose_matrix(
            NS(x=1e300, y=0.0, z=0.0), NS(x=0.0, y=0.0, z=0.0, w=1.0), "log.mcap /tf map -> f0"
        )
    # a vehicle a million km from its map origin is not
    pose = pose_matrix(NS(x=1e9, y=0.0, z=0.0), NS(x=0.0, y=0.0, z=0.0, w=1.0), "ok")
    assert pose[0, 3] == 1e9

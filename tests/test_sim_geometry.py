"""The synthetic world's sensors against geometry they must agree with."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gsf_data.geometry.points_in_boxes import count_points_in_boxes
from gsf_data.geometry.projection import project_points
from gsf_data.geometry.se3 import inverse, transform_points
from gsf_data.sim import meshes
from gsf_data.sim.camera import render
from gsf_data.sim.lidar_rig import load_lidar_rig
from gsf_data.sim.scene import SIZE_RANGES
from gsf_data.sim.synth_job import SyntheticLog, SynthSpec

ROOF = load_lidar_rig("hd64").units[0]  # the paper's HD LiDAR on the roof
HD64, EGO_FROM_ROOF_LIDAR = ROOF.model, ROOF.ego_from_sensor


@pytest.fixture(scope="module")
def log() -> SyntheticLog:
    return SyntheticLog(SynthSpec(logs=1, frames=3, rig="panoramic", seed=7), 0)


@pytest.fixture(scope="module")
def frame(log: SyntheticLog):
    return log.frame(1)


def test_every_ring_at_its_table_elevation(frame, log: SyntheticLog) -> None:
    scan = frame.lidar["lidar_top"]
    elevation = np.arctan2(scan.z, np.hypot(scan.x, scan.y))
    table = log.calibration()[0].beam_elevations
    assert np.max(np.abs(np.rad2deg(elevation - table[scan.ring]))) < 0.01
    assert set(np.unique(scan.ring)) == set(range(64))


def test_columns_and_point_budget(frame) -> None:
    scan = frame.lidar["lidar_top"]
    assert 0 < len(scan) <= 64 * 1800
    assert scan.azimuth_idx.min() >= 0 and scan.azimuth_idx.max() < 1800
    azimuth = np.arctan2(scan.y, scan.x)
    centre = -np.pi + (scan.azimuth_idx + 0.5) * np.deg2rad(0.2)
    assert np.max(np.abs((azimuth - centre + np.pi) % (2 * np.pi) - np.pi)) < 1e-4
    pairs = scan.ring.astype(np.int64) * 1800 + scan.azimuth_idx
    assert len(np.unique(pairs)) == len(pairs)  # one return per beam and column


def test_noise_free_ranges_equal_distance_to_the_surface_hit(log: SyntheticLog) -> None:
    from gsf_data.counter_rng import stream_key
    from gsf_data.sim.lidar import simulate_scan

    exact = dataclasses.replace(HD64, range_noise_std=0.0)
    world = log.world(2)
    world_from_sensor = log.scene.world_from_ego(log.time(2)) @ EGO_FROM_ROOF_LIDAR
    scan = simulate_scan(exact, world, world_from_sensor, stream_key(1), 0)
    points_world = transform_points(world_from_sensor, scan.xyz.astype(np.float64))
    # each point lies on a surface of the world...
    assert np.percentile(world.distance_to_surface(points_world), 99.9) < 2e-3
    # ...and its range is the first hit along its beam, cast independently here
    directions = points_world - world_from_sensor[:3, 3]
    ranges = np.linalg.norm(directions, axis=1)
    hits = world.cast(world_from_sensor[:3, 3], (directions / ranges[:, None]).astype(np.float32))
    np.testing.assert_allclose(hits.distance, ranges, atol=2e-3)


def test_noise_is_centimetre_level(log: SyntheticLog, frame) -> None:
    scan = frame.lidar["lidar_top"]
    world = log.world(1)
    world_from_sensor = frame.world_from_ego @ EGO_FROM_ROOF_LIDAR
    error = world.distance_to_surface(transform_points(world_from_sensor, scan.xyz.astype(float)))
    # distance to the surface is at most the range error; 2 cm sigma
    assert 0.005 < np.median(error) < 0.03


def test_num_lidar_points_is_a_direct_count(frame) -> None:
    boxes = frame.boxes
    points = transform_points(EGO_FROM_ROOF_LIDAR, frame.lidar["lidar_top"].xyz.astype(float))
    for i in range(len(boxes)):
        local = points - boxes.centres[i]
        c, s = np.cos(boxes.yaw[i]), np.sin(boxes.yaw[i])
        along, across = c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]
        inside = (
            (np.abs(along) <= boxes.length[i] / 2)
            & (np.abs(across) <= boxes.width[i] / 2)
            & (np.abs(local[:, 2]) <= boxes.height[i] / 2)
        )
        assert boxes.num_lidar_points[i] == inside.sum()
        assert boxes.num_lidar_points_by_sensor["lidar_top"][i] == inside.sum()
    assert (boxes.num_lidar_points > 0).sum() >= 5


def test_count_points_in_boxes_handles_empty_input() -> None:
    assert count_points_in_boxes(
        np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    ).shape == (0,)
    counts = count_points_in_boxes(np.zeros((0, 3)), np.zeros((2, 3)), np.ones((2, 3)), np.zeros(2))
    assert counts.tolist() == [0, 0]


def test_boxes_are_exact_and_in_range(frame, log: SyntheticLog) -> None:
    boxes = frame.boxes
    assert set(boxes.category) <= {"car", "truck", "pedestrian"}
    assert np.all(np.hypot(boxes.x, boxes.y) <= 120.0)
    np.testing.assert_allclose(boxes.z, boxes.height / 2)
    cars = boxes.category == "car"
    assert np.all((boxes.length[cars] >= 3.8) & (boxes.length[cars] <= 5.2))
    assert np.all((boxes.width[cars] >= 1.6) & (boxes.width[cars] <= 2.0))
    assert np.all((boxes.height[cars] >= 1.4) & (boxes.height[cars] <= 1.9))
    assert len(set(boxes.track_id)) == len(boxes)


@pytest.mark.parametrize("category", sorted(SIZE_RANGES))
def test_meshes_fill_their_boxes_exactly(category: str) -> None:
    build = {"car": meshes.car, "truck": meshes.truck, "pedestrian": meshes.pedestrian}[category]
    rng = np.random.default_rng(3)
    for _ in range(5):
        size = np.array([rng.uniform(*r) for r in SIZE_RANGES[category]])
        mesh = build(*size)
        np.testing.assert_allclose(mesh.extent, size, atol=1e-5)
        np.testing.assert_allclose(mesh.vertices.min(axis=0)[2], 0.0, atol=1e-6)
        np.testing.assert_allclose(
            (mesh.vertices.max(0) + mesh.vertices.min(0))[:2], 0.0, atol=1e-5
        )


def test_car_is_not_a_box() -> None:
    car = meshes.car(4.5, 1.8, 1.5)
    top = car.vertices[:, 2] > 1.45
    # the roof is much shorter than the body: hood and trunk sit below the cabin
    assert np.ptp(car.vertices[top, 0]) < 0.5 * 4.5


def test_lidar_points_on_cars_project_onto_their_pixels(log: SyntheticLog, frame) -> None:
    boxes = frame.boxes
    index_of = {a.track_id: i for i, a in enumerate(log.scene.actors)}
    calibration = {c.sensor: c for c in log.calibration()}
    rendered = dict(
        zip(
            [c.name for c in log.cameras],
            render(log.cameras, log.world(1), frame.world_from_ego),
            strict=True,
        )
    )
    points = transform_points(EGO_FROM_ROOF_LIDAR, frame.lidar["lidar_top"].xyz.astype(float))
    agree = total = 0
    for b in np.flatnonzero((boxes.category == "car") & (boxes.num_lidar_points >= 20)):
        local = points - boxes.centres[b]
        c, s = np.cos(boxes.yaw[b]), np.sin(boxes.yaw[b])
        inside = (
            (np.abs(c * local[:, 0] + s * local[:, 1]) <= boxes.length[b] / 2)
            & (np.abs(-s * local[:, 0] + c * local[:, 1]) <= boxes.width[b] / 2)
            & (np.abs(local[:, 2]) <= boxes.height[b] / 2)
        )
        for name, calib in calibration.items():
            if calib.kind != "camera":
                continue
            cam_points = transform_points(inverse(calib.ego_from_sensor), points[inside])
            uv, front = project_points(cam_points, calib.K, min_depth=0.5)
            uv = uv[front]
            # OpenCV convention: pixel centres at integer coordinates
            u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
            ok = (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
            owner = rendered[name].owner[v[ok], u[ok]]
            agree += int((owner == index_of[boxes.track_id[b]]).sum())
            total += int(ok.sum())
    assert total > 200
    assert agree / total > 0.9


def test_images_have_texture_and_sky(frame) -> None:
    image = frame.camera["cam_front"].image
    assert image.shape == (180, 320, 3)
    sky, ground = image[:10].astype(float), image[-20:].astype(float)
    assert sky[..., 2].mean() > sky[..., 0].mean()  # blue above
    assert ground.std() > 3.0  # textured road, not a flat colour

"""Procedural scenes: a street, its parked and moving traffic, pedestrians and roadside clutter.

All positions are in a log's world frame (see `road.py`); actors move on straight lines at
constant speed, so an actor's pose at any time is exact and its track is consistent across frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from gsf_data.geometry.se3 import pose_from_xyz_yaw
from gsf_data.sim import meshes
from gsf_data.sim.materials import ALBEDO, REFLECTIVITY, TINTED
from gsf_data.sim.road import (
    LANE_WIDTH,
    LANES_PER_DIRECTION,
    PARKING_WIDTH,
    SIDEWALK_WIDTH,
    RoadLayout,
)

# Actor size ranges (length, width, height) in metres, drawn uniformly.
SIZE_RANGES = {
    "car": ((3.8, 5.2), (1.6, 2.0), (1.4, 1.9)),
    "truck": ((6.5, 10.0), (2.3, 2.55), (2.8, 3.6)),
    "pedestrian": ((0.5, 0.9), (0.5, 0.8), (1.5, 1.9)),
}
CAR_PAINTS = np.array(
    [
        [0.75, 0.75, 0.78],
        [0.10, 0.10, 0.12],
        [0.55, 0.05, 0.05],
        [0.10, 0.20, 0.50],
        [0.45, 0.46, 0.48],
        [0.85, 0.85, 0.85],
        [0.15, 0.35, 0.20],
        [0.70, 0.55, 0.20],
    ],
    dtype=np.float32,
)
TRUCK_SHARE = 0.08
SCENE_MARGIN = 140.0  # metres of street before the ego's start and past its end


@dataclass(frozen=True)
class SceneParams:
    """The street statistics a user sets (`gsf-data synth --lanes ...`); the defaults are the
    world every result in docs/results.md was made in.

    lanes_per_direction: driving lanes each way (3.5 m each, plus a 2.5 m parking lane and a
    3.5 m sidewalk per side); parked_share: the share of curb slots (one every 6.5-10 m per
    side) holding a parked vehicle; traffic_gap_m: the gap range (metres, uniform) between
    moving vehicles in a lane; pedestrians: their count range per log (uniform, inclusive
    low, exclusive high); car_height_m: the height range of cars (metres, uniform).
    """

    lanes_per_direction: int = LANES_PER_DIRECTION
    parked_share: float = 0.7
    traffic_gap_m: tuple[float, float] = (12.0, 45.0)
    pedestrians: tuple[int, int] = (8, 25)
    car_height_m: tuple[float, float] = SIZE_RANGES["car"][2]

    def __post_init__(self) -> None:
        low_gap, high_gap = self.traffic_gap_m
        low_height, high_height = self.car_height_m
        if (
            not 1 <= self.lanes_per_direction <= 6
            or not 0.0 <= self.parked_share <= 1.0
            or not 6.0 <= low_gap <= high_gap <= 1000.0
            or not 0 <= self.pedestrians[0] < self.pedestrians[1] <= 1000
            or not 0.8 <= low_height <= high_height <= 3.0
        ):
            raise ValueError(
                f"synth: scene {self}: expected 1-6 lanes, a parked share in [0, 1], traffic "
                "gaps 6 m <= low <= high, pedestrians 0 <= low < high and car heights within "
                "0.8-3 m"
            )


@dataclass(frozen=True)
class Actor:
    """An object with a box: straight-line motion at `speed` m/s along `yaw` from (x, y)."""

    track_id: str
    category: str
    size: tuple[float, float, float]  # length, width, height (metres)
    x: float
    y: float
    yaw: float
    speed: float
    colour: tuple[float, float, float]  # albedo of its tinted materials

    def world_from_object(self, t: float) -> np.ndarray:
        """(4, 4) pose at `t` seconds after the log start; object frame as in `meshes.py`."""
        d = self.speed * t
        return pose_from_xyz_yaw(
            self.x + d * np.cos(self.yaw), self.y + d * np.sin(self.yaw), 0.0, self.yaw
        )

    def mesh(self) -> meshes.Mesh:
        build = {"car": meshes.car, "truck": meshes.truck, "pedestrian": meshes.pedestrian}
        return build[self.category](*self.size)


@dataclass(frozen=True)
class SurfaceSet:
    """Triangles with their appearance: (V, 3) float32 vertices, (T, 3) int32 triangles,
    (T, 3) float32 albedo, (T,) float32 LiDAR reflectivity."""

    vertices: np.ndarray
    triangles: np.ndarray
    albedo: np.ndarray
    reflectivity: np.ndarray

    @staticmethod
    def from_mesh(mesh: meshes.Mesh, colour: np.ndarray) -> SurfaceSet:
        albedo = ALBEDO[mesh.material].copy()
        albedo[TINTED[mesh.material]] = colour
        return SurfaceSet(mesh.vertices, mesh.triangles, albedo, REFLECTIVITY[mesh.material])

    @staticmethod
    def concatenate(parts: list[SurfaceSet]) -> SurfaceSet:
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return SurfaceSet(
            np.concatenate([p.vertices for p in parts]).astype(np.float32),
            np.concatenate([p.triangles + o for p, o in zip(parts, offsets, strict=True)]),
            np.concatenate([p.albedo for p in parts]),
            np.concatenate([p.reflectivity for p in parts]),
        )


@dataclass(frozen=True)
class Scene:
    """One log's world: layout, static structures (world frame), actors and the ego's motion."""

    layout: RoadLayout
    structures: SurfaceSet
    actors: tuple[Actor, ...]
    ego: Actor

    def world_from_ego(self, t: float) -> np.ndarray:
        """(4, 4) ego pose at `t` seconds; ego frame origin on the ground under the roof sensor."""
        return self.ego.world_from_object(t)


def _triple(values: Iterable[float]) -> tuple[float, float, float]:
    """Three values (a size, a colour) as a tuple of floats."""
    a, b, c = values
    return (float(a), float(b), float(c))


def generate_scene(
    rng: np.random.Generator, duration: float, log_name: str, params: SceneParams | None = None
) -> Scene:
    """A random street scene for a log of `duration` seconds with the statistics `params`
    (default SceneParams()); all randomness comes from `rng`."""
    params = params or SceneParams()
    ego_speed = float(rng.uniform(5.0, 12.0))
    ego_lane = -(float(rng.integers(params.lanes_per_direction)) + 0.5) * LANE_WIDTH
    travel = ego_speed * duration
    x_lo, x_hi = -SCENE_MARGIN, travel + SCENE_MARGIN
    crossing = float(rng.uniform(15.0, travel + 60.0)) if rng.random() < 0.6 else None
    layout = RoadLayout(crossing, params.lanes_per_direction)
    half = layout.half_width
    sizes = dict(SIZE_RANGES, car=(*SIZE_RANGES["car"][:2], params.car_height_m))
    ego = Actor("ego", "car", (4.7, 1.9, 1.6), 0.0, ego_lane, 0.0, ego_speed, (0.5, 0.5, 0.5))

    actors: list[Actor] = []

    def add(category: str, x: float, y: float, yaw: float, speed: float) -> None:
        size = _triple(rng.uniform(*r) for r in sizes[category])
        colour = (
            CAR_PAINTS[rng.integers(len(CAR_PAINTS))]
            if category != "pedestrian"
            else (rng.uniform(0.1, 0.8, 3).astype(np.float32))
        )
        track_id = f"{log_name}/{len(actors):04d}"
        actors.append(Actor(track_id, category, size, x, y, yaw, speed, _triple(colour)))

    def vehicle_category() -> str:
        return "truck" if rng.random() < TRUCK_SHARE else "car"

    # moving traffic: each lane flows at one speed, so vehicles never run into each other
    for lane_y in layout.lane_centres():
        heading = 0.0 if lane_y < 0 else np.pi
        speed = ego_speed if np.isclose(lane_y, ego_lane) else float(rng.uniform(4.0, 14.0))
        x = x_lo + float(rng.uniform(0, 20))
        while x < x_hi:
            clear_of_ego = abs(x - 0.0) > 12.0 or not np.isclose(lane_y, ego_lane)
            if clear_of_ego:
                add(vehicle_category(), x, float(lane_y), heading, speed)
            x += float(rng.uniform(*params.traffic_gap_m))

    # parked vehicles along both curbs, none inside the junction
    for side in (-1.0, 1.0):
        x = x_lo
        while x < x_hi:
            if rng.random() < params.parked_share and not layout.in_crossing(
                np.array(x), margin=4.0
            ):
                yaw = (0.0 if side < 0 else np.pi) + float(rng.normal(0.0, 0.04))
                add(vehicle_category(), x, side * (half - PARKING_WIDTH / 2), yaw, 0.0)
            x += float(rng.uniform(6.5, 10.0))

    # queues waiting at the cross road's stop lines
    if crossing is not None:
        for side in (-1.0, 1.0):
            y = side * (half + 2.5)
            for _ in range(int(rng.integers(0, 4))):
                lane_x = crossing + side * LANE_WIDTH / 2
                add("car", lane_x, y, -side * np.pi / 2, 0.0)
                y += side * float(rng.uniform(6.0, 8.0))

    # pedestrians on the sidewalks, walking or standing
    for _ in range(int(rng.integers(*params.pedestrians))):
        side = rng.choice([-1.0, 1.0])
        y = side * float(rng.uniform(half + 0.8, half + SIDEWALK_WIDTH - 0.6))
        walking = rng.random() < 0.7
        yaw = float(rng.choice([0.0, np.pi])) if walking else float(rng.uniform(-np.pi, np.pi))
        add(
            "pedestrian",
            float(rng.uniform(x_lo, x_hi)),
            y,
            yaw,
            float(rng.uniform(0.9, 1.7)) if walking else 0.0,
        )

    structures = _structures(rng, layout, x_lo, x_hi)
    return Scene(layout, structures, tuple(actors), ego)


def _structures(
    rng: np.random.Generator, layout: RoadLayout, x_lo: float, x_hi: float
) -> SurfaceSet:
    """Ground plane, buildings, poles and trees, in the world frame."""
    parts: list[SurfaceSet] = []
    grey = np.array([0.5, 0.5, 0.5], np.float32)
    for side in (-1.0, 1.0):
        x = x_lo - 40.0
        while x < x_hi + 40.0:
            length = float(rng.uniform(10.0, 35.0))
            if not layout.in_crossing(np.array([x, x + length])).any():
                depth, height = float(rng.uniform(8.0, 20.0)), float(rng.uniform(4.0, 25.0))
                facade = rng.uniform(0.3, 0.85, 3).astype(np.float32)
                mesh = meshes.building(length, depth, height).translated(
                    (x + length / 2, side * (layout.building_line + depth / 2), 0.0)
                )
                parts.append(SurfaceSet.from_mesh(mesh, facade))
            x += length + float(rng.uniform(1.0, 10.0))
        x = x_lo
        while x < x_hi:
            if not layout.in_crossing(np.array(x)):
                y = side * (layout.half_width + 0.5)
                if rng.random() < 0.5:
                    mesh = meshes.pole(float(rng.uniform(5.0, 8.0)), arm_side=-side)
                else:
                    mesh = meshes.tree(float(rng.uniform(4.0, 8.0)), float(rng.uniform(1.2, 2.5)))
                    y = side * (layout.half_width + SIDEWALK_WIDTH - 0.3)
                parts.append(SurfaceSet.from_mesh(mesh.translated((x, y, 0.0)), grey))
            x += float(rng.uniform(15.0, 35.0))
    # the ground: one large quad; its material and texture come from the layout at the hit point
    g = 2000.0
    ground = meshes.Mesh(
        np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], np.float32),
        np.array([[0, 1, 2], [0, 2, 3]], np.int32),
        np.zeros(2, np.int8),
    )
    parts.insert(0, SurfaceSet.from_mesh(ground, grey))
    return SurfaceSet.concatenate(parts)


GROUND_TRIANGLES = 2  # the first triangles of `Scene.structures` are the ground plane

"""Spinning multi-beam LiDAR models and their simulated scans.

A scan fires every beam at every azimuth column once (a 360 degree sweep, all at the frame's
timestamp; motion during the sweep is not modelled). Column j points at azimuth
-pi + (j + 0.5) * azimuth_step in the sensor frame (x forward, y left, z up), ring 0 is the
lowest beam, and points are stored in the sensor frame, column by column as a spinning sensor
reports them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np
import numpy.typing as npt

from gsf_data.counter_rng import fill_normals, uniform
from gsf_data.sim.world import FrameWorld
from gsf_data.store.lidar_scan import LidarScan


@dataclass(frozen=True)
class LidarModel:
    """A spinning LiDAR's model (a unit of a preset rig, `sim.lidar_rig`).

    beam_elevations_deg: per ring, ascending (ring 0 lowest). azimuth_step_deg: column spacing.
    Ranges in metres. range_noise_std: Gaussian range noise (metres). dropout: probability
    that a return is lost at random. min_return: weakest detectable echo, as
    reflectivity * cos(incidence) * (reference_range / range)^2.
    """

    name: str
    beam_elevations_deg: tuple[float, ...]
    azimuth_step_deg: float
    min_range: float
    max_range: float
    range_noise_std: float
    dropout: float
    min_return: float
    reference_range: float = 40.0
    intensity_noise_std: float = 0.02

    @property
    def num_beams(self) -> int:
        return len(self.beam_elevations_deg)

    @property
    def num_columns(self) -> int:
        return round(360.0 / self.azimuth_step_deg)

    @property
    def beam_elevations(self) -> np.ndarray:
        """(B,) radians, ring 0 first."""
        elevations: np.ndarray = np.deg2rad(np.asarray(self.beam_elevations_deg))
        return elevations

    @property
    def azimuth_step(self) -> float:
        return float(np.deg2rad(self.azimuth_step_deg))

    @cached_property
    def ray_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit directions (B * C, 3) float32 in the sensor frame, ring (B * C,) int16 and
        azimuth_idx (B * C,) int32, ordered column-major (all rings of column 0 first)."""
        column = np.arange(self.num_columns)
        azimuth = -np.pi + (column + 0.5) * self.azimuth_step
        elevation = self.beam_elevations
        az, el = np.meshgrid(azimuth, elevation, indexing="ij")  # (C, B)
        directions = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1
        ).reshape(-1, 3)
        ring = np.tile(np.arange(self.num_beams, dtype=np.int16), self.num_columns)
        azimuth_idx = np.repeat(column.astype(np.int32), self.num_beams)
        return directions.astype(np.float32), ring, azimuth_idx


def simulate_scan(
    model: LidarModel,
    world: FrameWorld,
    world_from_sensor: np.ndarray,
    key: np.uint64,
    timestamp_ns: int,
) -> LidarScan:
    """One sweep of `model` mounted at `world_from_sensor` (4, 4) in `world`.

    Random dropout and noise come from the counter-based stream `key` indexed by ray, so a scan
    is a pure function of the world, the pose and the key.
    """
    directions, ring, azimuth_idx = model.ray_table
    rotation = world_from_sensor[:3, :3].astype(np.float32)
    origin = world_from_sensor[:3, 3].astype(np.float32)
    rays = _sensor_rays(directions, rotation, origin)
    distance, triangle, normals = world.cast_rays(rays)
    x, y, z, intensity, kept_ring, kept_azimuth = _returns_kernel(
        rays,
        directions,
        ring,
        azimuth_idx,
        distance,
        triangle,
        normals,
        world.surfaces.reflectivity,
        key,
        model.min_range,
        model.max_range,
        model.range_noise_std,
        model.dropout,
        model.min_return,
        model.reference_range,
        model.intensity_noise_std,
    )
    return LidarScan(
        x=x,
        y=y,
        z=z,
        intensity=intensity,
        ring=kept_ring,
        azimuth_idx=kept_azimuth,
        timestamp_ns=timestamp_ns,
        num_invalid_dropped=0,
    )


@numba.njit(cache=True)
def _sensor_rays(directions: np.ndarray, rotation: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(R, 6) float32 world rays from (R, 3) sensor-frame unit directions."""
    rays = np.empty((directions.shape[0], 6), np.float32)
    for i in range(directions.shape[0]):
        for a in range(3):
            rays[i, a] = origin[a]
            rays[i, 3 + a] = (
                rotation[a, 0] * directions[i, 0]
                + rotation[a, 1] * directions[i, 1]
                + rotation[a, 2] * directions[i, 2]
            )
    return rays


@numba.njit(cache=True)
def _returns_kernel(
    rays: npt.NDArray[np.float32],
    directions: npt.NDArray[np.float32],
    ring: npt.NDArray[np.int16],
    azimuth_idx: npt.NDArray[np.int32],
    distance: npt.NDArray[np.float32],
    triangle: npt.NDArray[np.uint32],
    normals: npt.NDArray[np.float32],
    reflectivity: npt.NDArray[np.float32],
    key: np.uint64,
    min_range: float,
    max_range: float,
    range_noise_std: float,
    dropout: float,
    min_return: float,
    reference_range: float,
    intensity_noise_std: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The returns' sensor-frame x, y, z (K,) float32 metres, intensities (K,) and the rays'
    ring and azimuth_idx (K,), in ray order: each written once into its own contiguous array
    (a LidarScan's columns), rather than an (K, 3) block and boolean selections after.

    A return needs a hit within range, an echo (reflectivity * cos(incidence) scaled by
    (reference_range / range)^2) above min_return, and to survive random dropout. Draws per
    ray i: uniform(key, i) for dropout, normal(key, 2i) and normal(key, 2i + 1) for range and
    intensity noise.
    """
    n = distance.shape[0]
    keep = np.zeros(n, np.bool_)
    strength = np.empty(n, np.float32)
    count = 0
    for i in range(n):
        d = distance[i]
        if not (d >= min_range and d <= max_range):
            continue
        cos_inc = abs(
            normals[i, 0] * rays[i, 3] + normals[i, 1] * rays[i, 4] + normals[i, 2] * rays[i, 5]
        )
        s = reflectivity[triangle[i]] * cos_inc
        if s * (reference_range / d) ** 2 < min_return or uniform(key, np.uint64(i)) < dropout:
            continue
        keep[i] = True
        strength[i] = s
        count += 1
    # every ray's two draws in bulk (fill_normals: the values normal() gives, vectorised),
    # though only the kept rays use theirs: most rays are kept, and drawn one at a time here
    # (normal()'s branch keeps a loop scalar) the draws cost ~3x as much
    range_noise = np.empty(n)
    intensity_noise = np.empty(n)
    fill_normals(key, np.uint64(0), np.uint64(2), range_noise)
    fill_normals(key, np.uint64(1), np.uint64(2), intensity_noise)
    x = np.empty(count, np.float32)
    y = np.empty(count, np.float32)
    z = np.empty(count, np.float32)
    intensity = np.empty(count, np.float32)
    kept_ring = np.empty(count, ring.dtype)
    kept_azimuth = np.empty(count, azimuth_idx.dtype)
    k = 0
    for i in range(n):
        if keep[i]:
            r = distance[i] + range_noise_std * range_noise[i]
            x[k] = directions[i, 0] * r
            y[k] = directions[i, 1] * r
            z[k] = directions[i, 2] * r
            v = strength[i] + intensity_noise_std * intensity_noise[i]
            intensity[k] = min(max(v, 0.0), 1.0)
            kept_ring[k] = ring[i]
            kept_azimuth[k] = azimuth_idx[i]
            k += 1
    return x, y, z, intensity, kept_ring, kept_azimuth

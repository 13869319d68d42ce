"""One LiDAR sweep, stored in its sensor frame (docs/format.md, "lidar/<sensor>")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.store.array_fields import checked_array, same_length


def no_return(xyz: np.ndarray) -> np.ndarray:
    """(N,) bool: the points of (N, 3) sensor-frame xyz at exactly the origin, which is no
    measurement (a LiDAR has a minimum range) but the drivers' mark of a beam without a return
    in organised clouds (Ouster's, Velodyne's with organize_cloud, many PCD exporters)."""
    marked: np.ndarray = (xyz[:, 0] == 0) & (xyz[:, 1] == 0) & (xyz[:, 2] == 0)
    return marked


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One LiDAR sweep in the sensor frame.

    x, y, z: (N,) float32 metres, sensor frame; intensity: (N,) float32 (sensor units).
    ring: (N,) int16 beam index, 0 = lowest elevation, or None where unknown.
    azimuth_idx: (N,) int32 azimuth column index, or None where unknown.
    timestamp_ns: int64 ns; num_invalid_dropped: points dropped by the source as invalid (a NaN
    or inf coordinate or intensity, or the no-return mark x = y = z = 0).
    time_offset_ns: (N,) int32 ns at which each point was measured after timestamp_ns (a
    spinning LiDAR's sweep takes ~100 ms), or None where the source does not say.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray | None
    azimuth_idx: np.ndarray | None
    timestamp_ns: int
    num_invalid_dropped: int = 0
    time_offset_ns: np.ndarray | None = None

    def __post_init__(self) -> None:
        arrays: dict[str, np.ndarray] = {}
        for name in ("x", "y", "z", "intensity"):
            arrays[name] = checked_array(getattr(self, name), np.float32, f"LidarScan.{name}")
        if self.ring is not None:
            arrays["ring"] = checked_array(self.ring, np.int16, "LidarScan.ring")
        if self.azimuth_idx is not None:
            arrays["azimuth_idx"] = checked_array(
                self.azimuth_idx, np.int32, "LidarScan.azimuth_idx"
            )
        if self.time_offset_ns is not None:
            arrays["time_offset_ns"] = checked_array(
                self.time_offset_ns, np.int32, "LidarScan.time_offset_ns"
            )
        same_length(arrays, "LidarScan")
        for name, array in arrays.items():
            # asarray keeps the caller's array (or Arrow view) when the dtype already matches
            object.__setattr__(self, name, array)
        object.__setattr__(self, "timestamp_ns", int(self.timestamp_ns))
        if self.num_invalid_dropped < 0:
            raise ValueError(
                f"LidarScan.num_invalid_dropped: expected >= 0, got {self.num_invalid_dropped}"
            )
        object.__setattr__(self, "num_invalid_dropped", int(self.num_invalid_dropped))

    @staticmethod
    def from_points(
        xyz: np.ndarray,
        intensity: np.ndarray,
        *,
        timestamp_ns: int,
        ring: np.ndarray | None = None,
        azimuth_idx: np.ndarray | None = None,
        time_offset_ns: np.ndarray | None = None,
    ) -> LidarScan:
        """Build a scan from (N, 3) sensor-frame points, dropping and counting invalid ones.

        xyz: (N, 3) metres in the sensor frame; intensity: (N,); ring, azimuth_idx,
        time_offset_ns: (N,) or None.
        A point is dropped when any of x, y, z or intensity is NaN or inf, or when x, y and z
        are all 0 (`no_return`).
        """
        xyz = np.asarray(xyz)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"LidarScan.from_points: xyz must be (N, 3), got {xyz.shape}")
        intensity = checked_array(intensity, np.float32, "LidarScan.from_points intensity")
        finite = np.isfinite(xyz).all(axis=1) & np.isfinite(intensity) & ~no_return(xyz)
        dropped = int(len(finite) - np.count_nonzero(finite))
        # a slice keeps views on the caller's arrays where nothing is dropped
        keep: np.ndarray | slice = finite if dropped else slice(None)
        return LidarScan(
            x=xyz[keep, 0],
            y=xyz[keep, 1],
            z=xyz[keep, 2],
            intensity=intensity[keep],
            ring=None if ring is None else np.asarray(ring)[keep],
            azimuth_idx=None if azimuth_idx is None else np.asarray(azimuth_idx)[keep],
            timestamp_ns=timestamp_ns,
            num_invalid_dropped=dropped,
            time_offset_ns=None if time_offset_ns is None else np.asarray(time_offset_ns)[keep],
        )

    def __len__(self) -> int:
        return len(self.x)

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) float32 metres in the sensor frame (a new array)."""
        return np.stack([self.x, self.y, self.z], axis=1)

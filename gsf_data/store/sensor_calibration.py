"""The calibration of one sensor of one log (docs/format.md, "calibration.parquet")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gsf_data.store.array_fields import checked_array, checked_matrix
from gsf_data.store.component import SENSOR_KINDS, SensorKind

INTENSITY_UNITS = ("reflectance", "uint8", "uint16", "unknown")
"""How a LiDAR's intensity is scaled: reflectance in [0, 1] (KITTI, the synthetic world), a
byte 0-255 (nuScenes, Argoverse 2, most drivers' uint8 fields), a 16-bit count, or unknown."""
_UNIT_FACTORS = {"reflectance": 1.0, "uint8": 1.0 / 255.0, "uint16": 1.0 / 65535.0}


@dataclass(frozen=True, eq=False)
class SensorCalibration:
    """Calibration of one sensor of one log.

    sensor: name ("lidar_top", "front"); kind: "lidar" | "camera"; model: preset or product name.
    ego_from_sensor: (4, 4) float64, maps sensor-frame points to the ego frame.
    Cameras (OpenCV frame): K (3, 3) float64 intrinsics in pixels, width/height pixels,
    distortion_model (e.g. "none", "plumb_bob") and distortion (D,) float64 coefficients.
    LiDARs: beam_elevations (B,) float64 radians, ring 0 first (lowest); azimuth_step radians
    per azimuth column; min_range/max_range metres; intensity_units: how the intensity is
    scaled, one of INTENSITY_UNITS (None: unknown), and intensity_scale the factor that takes
    it to reflectance in [0, 1] (None: the units' own, `reflectance_factor`). Fields not
    applying to a kind are None.
    """

    sensor: str
    kind: SensorKind
    ego_from_sensor: np.ndarray
    model: str | None = None
    K: np.ndarray | None = None
    width: int | None = None
    height: int | None = None
    distortion_model: str | None = None
    distortion: np.ndarray | None = None
    beam_elevations: np.ndarray | None = None
    azimuth_step: float | None = None
    min_range: float | None = None
    max_range: float | None = None
    intensity_units: str | None = None
    intensity_scale: float | None = None

    @property
    def reflectance_factor(self) -> float | None:
        """What the LiDAR's intensities are multiplied by to give reflectance in [0, 1]: the
        recorded scale, else the units' own (reflectance 1, uint8 1/255, uint16 1/65535);
        None where the units are unknown and no scale is recorded."""
        if self.intensity_scale is not None:
            return self.intensity_scale
        return _UNIT_FACTORS.get(self.intensity_units or "unknown")

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ValueError(
                f"SensorCalibration({self.sensor!r}).kind: expected one of {SENSOR_KINDS}, "
                f"got {self.kind!r}"
            )
        where = f"SensorCalibration({self.sensor!r})"
        object.__setattr__(
            self,
            "ego_from_sensor",
            checked_matrix(self.ego_from_sensor, (4, 4), f"{where}.ego_from_sensor"),
        )
        if self.K is not None:
            object.__setattr__(self, "K", checked_matrix(self.K, (3, 3), f"{where}.K"))
        for name in ("distortion", "beam_elevations"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, checked_array(value, np.float64, f"{where}.{name}"))
        if self.beam_elevations is not None and np.any(np.diff(self.beam_elevations) < 0):
            raise ValueError(
                f"{where}.beam_elevations: expected ascending (ring 0 = lowest), got "
                f"{self.beam_elevations.tolist()}"
            )
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None:
                if int(value) <= 0:
                    raise ValueError(f"{where}.{name}: expected a positive size, got {value}")
                object.__setattr__(self, name, int(value))
        if self.intensity_units is not None and self.intensity_units not in INTENSITY_UNITS:
            raise ValueError(
                f"{where}.intensity_units: expected one of {INTENSITY_UNITS}, got "
                f"{self.intensity_units!r}"
            )
        if self.intensity_scale is not None and not (
            math.isfinite(float(self.intensity_scale)) and float(self.intensity_scale) > 0
        ):
            raise ValueError(
                f"{where}.intensity_scale: expected a finite factor > 0, got {self.intensity_scale}"
            )
        for name in ("azimuth_step", "min_range", "max_range", "intensity_scale"):
            value = getattr(self, name)
            if value is not None:
                if not math.isfinite(float(value)):
                    raise ValueError(f"{where}.{name}: expected a finite number, got {value}")
                object.__setattr__(self, name, float(value))

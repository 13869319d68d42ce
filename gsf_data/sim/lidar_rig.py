"""The synthetic world's LiDAR rigs: presets of real sensors, as data.

A rig is one TOML file (`gsf_data/sim/lidar_presets/<name>.toml`, or any path) of one or more
`[[lidar]]` units, each a spinning LiDAR with its mount on the ego and its model: beam table
(degrees, any order), azimuth step, range, noise, dropout and weakest detectable echo. The
shipped presets: `hd64` (the paper's HD LiDAR, the default), `kitti_hdl64e`,
`nuscenes_hdl32e` and `av2_vlp32c` (Argoverse 2's two stacked VLP-32C, one inverted); each
file says where its numbers come from. `gsf-data synth --lidar PRESET` picks one.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.errors import GsfError
from gsf_data.sim.lidar import LidarModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DEFAULT_RIG = "hd64"
_UNIT_KEYS = {
    "name",
    "model",
    "translation",
    "rpy_deg",
    "azimuth_step_deg",
    "min_range",
    "max_range",
    "range_noise_std",
    "dropout",
    "min_return",
    "beam_elevations_deg",
    "reference_range",
    "intensity_noise_std",
}
_REQUIRED = ("name", "azimuth_step_deg", "max_range", "beam_elevations_deg")


@dataclass(frozen=True, eq=False)
class LidarUnit:
    """One LiDAR of a rig: its dataset name, model and ego_from_sensor (4, 4) mount."""

    name: str
    model: LidarModel
    ego_from_sensor: np.ndarray


@dataclass(frozen=True, eq=False)
class LidarRig:
    """A preset: name, one line of description, and its units (names distinct)."""

    name: str
    description: str
    units: tuple[LidarUnit, ...]

    def unit(self, name: str) -> LidarUnit:
        return next(u for u in self.units if u.name == name)


def preset_names() -> list[str]:
    """The shipped presets, sorted."""
    folder = resources.files("gsf_data.sim") / "lidar_presets"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def load_lidar_rig(name: str) -> LidarRig:
    """A shipped preset by name, or a rig TOML file by path; GsfError naming the preset or
    file and the key that is wrong."""
    if name in preset_names():
        source = resources.files("gsf_data.sim") / "lidar_presets" / f"{name}.toml"
        text, where = source.read_text(), f"LiDAR preset {name!r}"
    elif name.endswith(".toml") and Path(name).is_file():
        text, where = Path(name).read_text(), name
    else:
        raise GsfError(
            f"unknown LiDAR preset {name!r}: expected one of {preset_names()} or a rig .toml file",
            field="lidar_model",
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise GsfError(f"{where}: not valid TOML ({e})") from None
    units = data.get("lidar")
    if not isinstance(units, list) or not units:
        raise GsfError(f"{where}: no [[lidar]] unit; expected at least one")
    built = tuple(_unit(u, f"{where}: [[lidar]] {i}") for i, u in enumerate(units))
    names = [u.name for u in built]
    if len(set(names)) != len(names):
        raise GsfError(f"{where}: unit names {names} repeat; expected distinct names")
    return LidarRig(Path(name).stem, str(data.get("description", "")), built)


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation by roll, pitch and yaw (radians) about the ego's fixed x, y and z axes,
    in that order: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    # + 0.0: no negative zeros, so a level mount's calibration is the identity bit for bit
    rotation: np.ndarray = rz @ ry @ rx + 0.0
    return rotation


def _unit(table: Any, where: str) -> LidarUnit:
    if not isinstance(table, dict):
        raise GsfError(f"{where}: expected a table")
    unknown = sorted(set(table) - _UNIT_KEYS)
    missing = [k for k in _REQUIRED if k not in table]
    if unknown or missing:
        raise GsfError(f"{where}: unknown keys {unknown}, missing keys {missing}")
    elevations = np.sort(np.asarray(table["beam_elevations_deg"], np.float64))
    translation = np.asarray(table.get("translation", [0.0, 0.0, 0.0]), np.float64)
    rpy = np.asarray(table.get("rpy_deg", [0.0, 0.0, 0.0]), np.float64)
    numbers = [
        table.get(k, 0.0)
        for k in ("azimuth_step_deg", "max_range", "range_noise_std", "dropout", "min_return")
    ]
    if (
        elevations.ndim != 1
        or not len(elevations)
        or not np.isfinite(elevations).all()
        or np.abs(elevations).max() > 90
        or translation.shape != (3,)
        or rpy.shape != (3,)
        or not np.isfinite([*translation, *rpy, *numbers]).all()
        or not 0 < float(table["azimuth_step_deg"]) <= 180
        or not 0 <= float(table.get("dropout", 0.0)) < 1
    ):
        raise GsfError(
            f"{where}: expected beam_elevations_deg in +-90, translation and rpy_deg of 3 "
            "finite numbers, 0 < azimuth_step_deg <= 180 and 0 <= dropout < 1"
        )
    pose = np.eye(4)
    pose[:3, :3] = rotation_from_rpy(*np.deg2rad(rpy))
    pose[:3, 3] = translation
    model = LidarModel(
        name=str(table.get("model", table["name"])),
        beam_elevations_deg=tuple(float(e) for e in elevations),
        azimuth_step_deg=float(table["azimuth_step_deg"]),
        min_range=float(table.get("min_range", 1.0)),
        max_range=float(table["max_range"]),
        range_noise_std=float(table.get("range_noise_std", 0.02)),
        dropout=float(table.get("dropout", 0.0)),
        min_return=float(table.get("min_return", 0.004)),
        reference_range=float(table.get("reference_range", 40.0)),
        intensity_noise_std=float(table.get("intensity_noise_std", 0.02)),
    )
    return LidarUnit(str(table["name"]), model, pose)

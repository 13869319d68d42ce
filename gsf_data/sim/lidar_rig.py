"""The synthetic world's LiDAR rigs: presets of real sensors, as data.

A rig is one TOML file (`gsf_data/sim/lidar_presets/<name>.toml`, or any path) of one or more
`[[lidar]]` units, each a spinning LiDAR with its mount on the ego and its model: beam table
(degrees, any order), azimuth step, range, noise, dropout and weakest detectable echo. The
shipped presets: `hd64` (the paper's HD LiDAR, the default), `kitti_hdl64e`,
`nuscenes_hdl32e` and `av2_vlp32c` (Argoverse 2's two stacked VLP-32C, one inverted); each
file says where its numbers come from. `gsf-data synth --lidar PRESET` picks one.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import sys
from collections.abc import Callable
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
MAX_POINTS_PER_SCAN = 2_000_000  # beams x columns of one scan: a step finer is refused
MAX_RANGE_M = 1000.0
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # a sensor name (store.component)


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
    file, the key and its value, and what was expected."""
    if name in preset_names():
        source = resources.files("gsf_data.sim") / "lidar_presets" / f"{name}.toml"
        text, where = source.read_text(), f"LiDAR preset {name!r}"
    elif name.endswith(".toml"):
        if not Path(name).is_file():
            raise GsfError(f"{name}: no such LiDAR rig file", field="lidar_model")
        try:
            text, where = Path(name).read_text(encoding="utf-8"), name
        except (OSError, UnicodeDecodeError) as e:
            raise GsfError(f"{name}: cannot read the LiDAR rig file ({e})") from None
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
    built = tuple(
        _unit(u, where if len(units) == 1 else f"{where}: [[lidar]] {i}")
        for i, u in enumerate(units)
    )
    names = [u.name for u in built]
    if len(set(names)) != len(names):
        raise GsfError(f"{where}: unit names {names} repeat; expected distinct names")
    return LidarRig(Path(name).stem, str(data.get("description", "")), built)


def rig_file_path(name: str) -> Path | None:
    """The resolved path of a rig file `name` (None for a shipped preset's name)."""
    return None if name in preset_names() else Path(name).resolve()


def rig_values(rig: LidarRig) -> list[dict[str, Any]]:
    """Every unit's validated settings (all defaults filled in), as JSON: what a rig file
    contributes to a dataset, so a changed file is a changed spec."""
    out = []
    for unit in rig.units:
        values = dataclasses.asdict(unit.model)
        values["model"] = values.pop("name")
        values["beam_elevations_deg"] = list(values["beam_elevations_deg"])
        out.append({"name": unit.name, "ego_from_sensor": unit.ego_from_sensor.tolist(), **values})
    return out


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
    """One [[lidar]] table, each key checked on its own: GsfError "where: key 'k': expected
    ..., got v" for the first that is wrong."""
    if not isinstance(table, dict):
        raise GsfError(f"{where}: expected a table")
    unknown = sorted(set(table) - _UNIT_KEYS)
    missing = [k for k in _REQUIRED if k not in table]
    if unknown or missing:
        raise GsfError(
            f"{where}: unknown keys {unknown}, missing keys {missing}; expected the keys "
            f"{sorted(_UNIT_KEYS)} with {list(_REQUIRED)} among them"
        )
    check = _Checker(table, where)
    name = check.string("name")
    model_name = check.string("model", name)
    translation = check.vector("translation", "a list of 3 finite numbers (m)", 1e4)
    rpy = check.vector("rpy_deg", "a list of 3 finite numbers in [-360, 360] (deg)", 360.0)
    elevations = check.elevations()
    step = check.number("azimuth_step_deg", "a number > 0 and <= 180 (deg)", lambda v: 0 < v <= 180)
    columns = 360.0 / step  # float: may be inf for a denormal step
    points = columns * len(elevations)
    if not points <= MAX_POINTS_PER_SCAN:
        shown = f"{round(points)}" if np.isfinite(points) else "inf"
        raise check.bad(
            "azimuth_step_deg",
            f"a step that keeps a scan to <= {MAX_POINTS_PER_SCAN} points (360 / step columns "
            f"x {len(elevations)} beams; here {shown} points)",
        )
    min_range = check.number(
        "min_range",
        f"a finite number >= 0 and < {MAX_RANGE_M:g} m",
        lambda v: 0 <= v < MAX_RANGE_M,
        1.0,
    )
    max_range = check.number(
        "max_range",
        f"a number > min_range ({min_range}) and <= {MAX_RANGE_M:g} m",
        lambda v: min_range < v <= MAX_RANGE_M,
    )
    model = LidarModel(
        name=model_name,
        beam_elevations_deg=elevations,
        azimuth_step_deg=step,
        min_range=min_range,
        max_range=max_range,
        range_noise_std=check.number(
            "range_noise_std", "a finite number >= 0 and <= 10 m", lambda v: 0 <= v <= 10, 0.02
        ),
        dropout=check.number("dropout", "a number >= 0 and < 1", lambda v: 0 <= v < 1, 0.0),
        min_return=check.number(
            "min_return", "a finite number >= 0", lambda v: 0 <= v < np.inf, 0.004
        ),
        reference_range=check.number(
            "reference_range",
            f"a number > 0 and <= {MAX_RANGE_M:g} m",
            lambda v: 0 < v <= MAX_RANGE_M,
            40.0,
        ),
        intensity_noise_std=check.number(
            "intensity_noise_std", "a number >= 0 and <= 1", lambda v: 0 <= v <= 1, 0.02
        ),
    )
    pose = np.eye(4)
    pose[:3, :3] = rotation_from_rpy(*np.deg2rad(rpy))
    pose[:3, 3] = translation
    return LidarUnit(name, model, pose)


class _Checker:
    """The keys of one [[lidar]] table, each read and checked on its own."""

    def __init__(self, table: dict[str, Any], where: str) -> None:
        self.table = table
        self.where = where

    def bad(self, key: str, expected: str) -> GsfError:
        return GsfError(f"{self.where}: key {key!r}: expected {expected}, got {self.table[key]!r}")

    def string(self, key: str, default: str | None = None) -> str:
        value = self.table.get(key, default)
        if key == "name":
            if not isinstance(value, str) or not _NAME.fullmatch(value):
                raise self.bad(
                    key,
                    "a sensor name: letters, digits, '.', '_' or '-', starting with a letter or "
                    "digit",
                )
        elif not isinstance(value, str) or not value.strip():
            raise self.bad(key, "a non-empty string")
        return value

    def number(
        self, key: str, expected: str, ok: Callable[[float], bool], default: float | None = None
    ) -> float:
        if key not in self.table:
            assert default is not None
            return default
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.bad(key, expected)
        number = float(value)
        if not ok(number):
            raise self.bad(key, expected)
        return number

    def vector(self, key: str, expected: str, limit: float) -> np.ndarray:
        value = self.table.get(key, [0.0, 0.0, 0.0])
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)
            or not all(abs(float(v)) <= limit for v in value)  # False for NaN
        ):
            raise self.bad(key, expected)
        return np.asarray(value, np.float64)

    def elevations(self) -> tuple[float, ...]:
        key = "beam_elevations_deg"
        value = self.table[key]
        expected = "a non-empty list of distinct numbers in [-90, 90] (deg)"
        if (
            not isinstance(value, list)
            or not value
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)
            or not all(abs(float(v)) <= 90 for v in value)  # False for NaN
        ):
            raise self.bad(key, expected)
        elevations = sorted(float(v) for v in value)
        repeats = sorted({a for a, b in itertools.pairwise(elevations) if a == b})
        if repeats:
            twice = ", ".join(f"{r:g}" for r in repeats)
            raise self.bad(key, f"{expected} (here {twice} more than once)")
        return tuple(elevations)

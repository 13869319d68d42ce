"""Probability-of-detection maps: P(detect | range, intensity[, incidence]) as a table.

A map is a grid of probabilities over range bins x intensity bins, read at bin centres and
bilinearly interpolated between them (clamped beyond the outermost centres), optionally times
a factor interpolated over incidence-angle bins. Files:

- JSON: {"range_edges": [...], "intensity_edges": [...], "probability": [[...] per range bin],
  "incidence_edges_deg": [...], "incidence_factor": [...]}  (the incidence keys are optional);
- CSV: a header `range_min,range_max,intensity_min,intensity_max,probability` and one row per
  cell, the cells covering a full grid: each cell spans one range bin and one intensity bin
  (between consecutive edges of all the cells), once.

The intensity axis is reflectance in [0, 1] (`intensity_units = "reflectance"`, the only
units a map declares; a JSON map may say so with that key): `simulate-lidar` takes each scan's
intensities to reflectance by its calibration's factor (uint8 0-255 / 255 ...) before the
lookup, and refuses a scan whose units are unknown unless given the factor.

A bad table is a GsfError naming the file and the cell: the JSON path
(`probability[2][3] = 'abc'`) or the CSV line and column, and the value; cells missing from
a CSV grid are listed. Edges must be finite and increasing, probabilities and incidence
factors finite and in [0, 1].
"""

from __future__ import annotations

import csv
import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from gsf_data.errors import GsfError

JSON_KEYS = ("range_edges", "intensity_edges", "probability")
JSON_OPTIONAL_KEYS = ("name", "incidence_edges_deg", "incidence_factor", "intensity_units")
MAP_INTENSITY_UNITS = "reflectance"
CSV_COLUMNS = ("range_min", "range_max", "intensity_min", "intensity_max", "probability")
# missing CSV cells listed by name in an error, before "and N more"
_LISTED_CELLS = 6


@dataclass(frozen=True)
class DetectionProbabilityMap:
    """range_edges: (R + 1,) metres; intensity_edges: (I + 1,); probability: (R, I) in [0, 1];
    incidence_edges_deg: (A + 1,) degrees and incidence_factor: (A,) in [0, 1], or both None."""

    name: str
    range_edges: np.ndarray
    intensity_edges: np.ndarray
    probability: np.ndarray
    incidence_edges_deg: np.ndarray | None = None
    incidence_factor: np.ndarray | None = None

    def __post_init__(self) -> None:
        where = f"detection map {self.name}"
        _check_edges(self.range_edges, f"{where}: range_edges")
        _check_edges(self.intensity_edges, f"{where}: intensity_edges")
        shape = (len(self.range_edges) - 1, len(self.intensity_edges) - 1)
        if self.probability.shape != shape:
            raise GsfError(
                f"{where}: probability has shape {self.probability.shape}; expected "
                f"{shape} (range bins x intensity bins)"
            )
        _check_probabilities(self.probability, f"{where}: probability")
        edges_deg, factor = self.incidence_edges_deg, self.incidence_factor
        if (edges_deg is None) != (factor is None):
            raise GsfError(
                f"{where}: give both incidence_edges_deg and incidence_factor, or neither"
            )
        if edges_deg is not None and factor is not None:
            _check_edges(edges_deg, f"{where}: incidence_edges_deg")
            if factor.shape != (len(edges_deg) - 1,):
                raise GsfError(
                    f"{where}: incidence_factor has {factor.size} values; expected "
                    f"{len(edges_deg) - 1}, one per incidence bin"
                )
            _check_probabilities(factor, f"{where}: incidence_factor")

    @property
    def uses_incidence(self) -> bool:
        return self.incidence_factor is not None

    # frozen dataclasses allow cached_property: it writes the instance __dict__ directly
    @functools.cached_property
    def range_centres(self) -> np.ndarray:
        """(R,) metres: where the table's range bins are read."""
        return _centres(self.range_edges)

    @functools.cached_property
    def intensity_centres(self) -> np.ndarray:
        """(I,): where the table's intensity bins are read."""
        return _centres(self.intensity_edges)

    def __call__(
        self, distance: np.ndarray, intensity: np.ndarray, incidence_deg: np.ndarray | None = None
    ) -> np.ndarray:
        """(N,) detection probability for (N,) ranges (m), intensities and incidence angles."""
        p = _bilinear(
            self.range_centres,
            self.intensity_centres,
            self.probability,
            np.asarray(distance, np.float64),
            np.asarray(intensity, np.float64),
        )
        # both or neither are set (__post_init__)
        edges_deg, factor = self.incidence_edges_deg, self.incidence_factor
        if edges_deg is not None and factor is not None:
            if incidence_deg is None:
                raise ValueError(f"detection map {self.name!r} needs incidence angles")
            p = p * np.interp(incidence_deg, _centres(edges_deg), factor)
        return p

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "range_edges": self.range_edges.tolist(),
            "intensity_edges": self.intensity_edges.tolist(),
            "probability": self.probability.tolist(),
        }
        if self.incidence_edges_deg is not None and self.incidence_factor is not None:
            out["incidence_edges_deg"] = self.incidence_edges_deg.tolist()
            out["incidence_factor"] = self.incidence_factor.tolist()
        return out


def _check_edges(edges: np.ndarray, where: str) -> None:
    """(E,) bin edges: at least 2, finite, strictly increasing; else a GsfError naming the
    first bad entry as where[i]."""
    if edges.ndim != 1 or len(edges) < 2:
        raise GsfError(f"{where}: expected at least 2 increasing values, got {edges.tolist()}")
    for i, value in enumerate(edges.tolist()):
        if not np.isfinite(value):
            raise GsfError(f"{where}[{i}] = {value}; expected a finite number")
        if i and value <= edges[i - 1]:
            raise GsfError(
                f"{where}[{i}] = {value} after {edges[i - 1]}; expected increasing values"
            )


def _check_probabilities(values: np.ndarray, where: str) -> None:
    """Every entry finite and in [0, 1]; else a GsfError naming the first bad one as
    where[i][j] (the JSON path) and its value."""
    bad = np.argwhere(~((values >= 0) & (values <= 1)))  # NaN fails both comparisons
    if len(bad):
        index = tuple(int(k) for k in bad[0])
        path = "".join(f"[{k}]" for k in index)
        raise GsfError(f"{where}{path} = {values[index]}; expected a probability in [0, 1]")


def _centres(edges: np.ndarray) -> np.ndarray:
    centres: np.ndarray = 0.5 * (edges[:-1] + edges[1:])
    return centres


@numba.njit(cache=True)
def _bilinear(
    xc: np.ndarray, yc: np.ndarray, table: np.ndarray, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    out = np.empty(x.shape[0])
    for n in range(x.shape[0]):
        out[n] = bilinear_at(xc, yc, table, x[n], y[n])
    return out


@numba.njit(cache=True, inline="always")
def bilinear_at(xc: np.ndarray, yc: np.ndarray, table: np.ndarray, x: float, y: float) -> float:
    """The table read at (x, y): bilinear between bin centres xc (rows) and yc (columns),
    clamped beyond the outermost centres. For numba kernels that evaluate a map per point."""
    i, fx = locate_centre(xc, x)
    j, fy = locate_centre(yc, y)
    return blend(table, i, fx, j, fy)


@numba.njit(cache=True, inline="always")
def blend(table: np.ndarray, i: int, fx: float, j: int, fy: float) -> float:
    """The (R, C) table between rows i, i + 1 (fraction fx towards i + 1) and columns j, j + 1
    (fraction fy), the next row or column clamped to the last: `bilinear_at` once the centres
    are located, for kernels that locate them themselves."""
    i1, j1 = min(i + 1, table.shape[0] - 1), min(j + 1, table.shape[1] - 1)
    value: float = (table[i, j] * (1 - fy) + table[i, j1] * fy) * (1 - fx) + (
        table[i1, j] * (1 - fy) + table[i1, j1] * fy
    ) * fx
    return value


@numba.njit(cache=True, inline="always")
def locate_centre(centres: np.ndarray, v: float) -> tuple[int, float]:
    """Lower centre index and fraction towards the next, clamped to the table."""
    if v <= centres[0] or centres.shape[0] == 1:
        return 0, 0.0
    if v >= centres[-1]:
        return centres.shape[0] - 1, 0.0
    i = np.searchsorted(centres, v) - 1
    return i, (v - centres[i]) / (centres[i + 1] - centres[i])


def builtin_ld() -> DetectionProbabilityMap:
    """The builtin low-density profile (reflectance in [0, 1]).

    A cheap sensor's echo fades with range and with target darkness: the range at which half
    the returns survive grows with reflectance, r50 = 30 m + 90 m * min(intensity / 0.5, 1), and
    P = 1 / (1 + (range / r50)^4), read at bin centres. Dark asphalt (0.05) keeps half its
    returns at ~39 m, car paint (0.3) at ~84 m, retro-reflectors (>= 0.5) at 120 m.
    """
    range_edges = np.array([0, 5, 10, 20, 30, 40, 50, 60, 70, 80, 100, 120, 150, 250.0])
    intensity_edges = np.array([0, 0.025, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0])
    r, i = np.meshgrid(_centres(range_edges), _centres(intensity_edges), indexing="ij")
    r50 = 30.0 + 90.0 * np.minimum(i / 0.5, 1.0)
    return DetectionProbabilityMap(
        "builtin:ld", range_edges, intensity_edges, 1.0 / (1.0 + (r / r50) ** 4)
    )


BUILTIN_MAPS = {"builtin:ld": builtin_ld}


def load_pd_map(spec: str) -> DetectionProbabilityMap | None:
    """The map named by `spec`: "none" (no drops), "builtin:<name>", or a .json / .csv path.

    Raises GsfError (field "pd_map") naming the file and the bad key, cell or value."""
    if spec == "none":
        return None
    if spec.startswith("builtin:"):
        if spec not in BUILTIN_MAPS:
            raise GsfError(
                f"unknown builtin detection map {spec!r}; available: {sorted(BUILTIN_MAPS)}",
                field="pd_map",
            )
        return BUILTIN_MAPS[spec]()
    path = Path(spec)
    if not path.exists():
        raise GsfError(
            f"{path}: detection map file not found (expected none, "
            f"{', '.join(sorted(BUILTIN_MAPS))}, or a .json/.csv file)",
            field="pd_map",
        )
    readers = {".json": _from_json, ".csv": _from_csv}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise GsfError(f"{path}: expected a .json or .csv detection map", field="pd_map")
    try:
        return reader(path)
    except UnicodeDecodeError as e:
        raise GsfError(
            f"{path}: not UTF-8 text ({e.reason} at byte {e.start})", field="pd_map"
        ) from None
    except GsfError as e:
        if e.field is not None:
            raise
        # the map's own checks name it by its path already
        message = str(e) if str(path) in str(e) else f"{path}: {e}"
        raise GsfError(message, field="pd_map") from None


def _from_json(path: Path) -> DetectionProbabilityMap:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise GsfError(f"not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise GsfError(f"expected a JSON object with the keys {', '.join(JSON_KEYS)}")
    missing = [k for k in JSON_KEYS if k not in data]
    unknown = sorted(set(data) - set(JSON_KEYS) - set(JSON_OPTIONAL_KEYS))
    if missing or unknown:
        raise GsfError(
            f"{'missing keys ' + str(missing) if missing else 'unknown keys ' + str(unknown)}; "
            f"expected {list(JSON_KEYS)} and optionally {list(JSON_OPTIONAL_KEYS[1:])}"
        )

    if data.get("intensity_units", MAP_INTENSITY_UNITS) != MAP_INTENSITY_UNITS:
        raise GsfError(
            f"intensity_units is {data['intensity_units']!r}; expected {MAP_INTENSITY_UNITS!r} "
            "(a map's intensity axis is reflectance in [0, 1])"
        )

    def optional(key: str) -> np.ndarray | None:
        return None if key not in data else _json_numbers(data[key], key, 1)

    return DetectionProbabilityMap(
        str(path),
        _json_numbers(data["range_edges"], "range_edges", 1),
        _json_numbers(data["intensity_edges"], "intensity_edges", 1),
        _json_numbers(data["probability"], "probability", 2),
        optional("incidence_edges_deg"),
        optional("incidence_factor"),
    )


def _json_numbers(value: Any, where: str, depth: int) -> np.ndarray:
    """(N,) float64 of a JSON list of numbers (depth 1) or (R, C) of a list of equally long
    lists (depth 2); a GsfError names the JSON path of the first entry that is not a number."""
    kind = "a list of numbers" if depth == 1 else "a list of lists of numbers"
    if not isinstance(value, list):
        raise GsfError(f"{where} = {value!r}; expected {kind}")
    if depth == 2:
        rows = [_json_numbers(v, f"{where}[{i}]", 1) for i, v in enumerate(value)]
        for i, row in enumerate(rows):
            if len(row) != len(rows[0]):
                raise GsfError(
                    f"{where}[{i}] has {len(row)} values; expected {len(rows[0])}, as "
                    f"{where}[0] (one per intensity bin)"
                )
        return np.array(rows, np.float64).reshape(len(rows), len(rows[0]) if rows else 0)
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise GsfError(f"{where}[{i}] = {v!r}; expected a number")
    return np.asarray(value, np.float64)


def _from_csv(path: Path) -> DetectionProbabilityMap:
    """The grid of a CSV of cells (module docstring), every value, cell and gap checked."""
    cells: list[list[float]] = []
    lines: list[int] = []
    with path.open(newline="", encoding="utf-8-sig") as f:  # -sig: a spreadsheet's BOM
        reader = csv.DictReader(f)
        if reader.fieldnames is None or any(c not in reader.fieldnames for c in CSV_COLUMNS):
            raise GsfError(
                f"expected CSV columns {', '.join(CSV_COLUMNS)}, got {reader.fieldnames}"
            )
        for row in reader:
            cells.append([_csv_number(row, c, reader.line_num) for c in CSV_COLUMNS])
            lines.append(reader.line_num)
    if not cells:
        raise GsfError("no cells; expected one row per (range bin, intensity bin) cell")
    table = np.asarray(cells)
    for line, (r0, r1, i0, i1, p) in zip(lines, cells, strict=True):
        for low, high, axis in ((r0, r1, "range"), (i0, i1, "intensity")):
            if not low < high:
                raise GsfError(
                    f"line {line}: {axis}_min {low:g} >= {axis}_max {high:g}; expected "
                    f"{axis}_min < {axis}_max"
                )
        if not 0 <= p <= 1:
            raise GsfError(f"line {line}, column probability: {p:g}; expected a value in [0, 1]")
    range_edges = np.unique(table[:, :2])
    intensity_edges = np.unique(table[:, 2:4])
    i = np.searchsorted(range_edges, table[:, 0])
    j = np.searchsorted(intensity_edges, table[:, 2])
    _check_one_bin(range_edges, i, table[:, 1], lines, "range")
    _check_one_bin(intensity_edges, j, table[:, 3], lines, "intensity")
    grid = np.full((len(range_edges) - 1, len(intensity_edges) - 1), np.nan)
    first_line = np.zeros(grid.shape, np.int64)
    for k, line in enumerate(lines):
        if first_line[i[k], j[k]]:
            raise GsfError(
                f"line {line}: the cell {_cell(range_edges, intensity_edges, i[k], j[k])} is "
                f"also at line {first_line[i[k], j[k]]}; expected each cell once"
            )
        grid[i[k], j[k]], first_line[i[k], j[k]] = table[k, 4], line
    missing = np.argwhere(np.isnan(grid))
    if len(missing):
        named = [_cell(range_edges, intensity_edges, a, b) for a, b in missing[:_LISTED_CELLS]]
        more = len(missing) - len(named)
        raise GsfError(
            f"the cells do not cover the full range x intensity grid "
            f"({grid.shape[0]} x {grid.shape[1]} bins); missing {len(missing)}: "
            + ", ".join(named)
            + (f" and {more} more" if more else "")
        )
    return DetectionProbabilityMap(str(path), range_edges, intensity_edges, grid)


def _csv_number(row: dict[str, Any], column: str, line: int) -> float:
    """The finite number in `column` of a CSV row (read at `line`), or a GsfError naming the
    line, column and value."""
    text = row.get(column)
    if text is None or not str(text).strip():
        raise GsfError(f"line {line}, column {column}: missing value; expected a number")
    try:
        value = float(text)
    except ValueError:
        raise GsfError(f"line {line}, column {column}: {text!r} is not a number") from None
    if not np.isfinite(value):
        raise GsfError(f"line {line}, column {column}: {text!r}; expected a finite number")
    return value


def _check_one_bin(
    edges: np.ndarray, start: np.ndarray, stop: np.ndarray, lines: list[int], axis: str
) -> None:
    """Each cell [edges[start], stop) must end at the next edge: a cell spanning several bins
    would fill only its first."""
    wrong = np.flatnonzero(edges[np.minimum(start + 1, len(edges) - 1)] != stop)
    if len(wrong):
        k = int(wrong[0])
        inside = edges[(edges > edges[start[k]]) & (edges < stop[k])]
        raise GsfError(
            f"line {lines[k]}: {axis} [{edges[start[k]]:g}, {stop[k]:g}) spans the edges "
            f"{', '.join(f'{e:g}' for e in inside)} of other cells; expected each cell to "
            f"span one {axis} bin"
        )


def _cell(range_edges: np.ndarray, intensity_edges: np.ndarray, i: int, j: int) -> str:
    """'range [0, 5) x intensity [0.1, 0.2)'."""
    r0, r1, i0, i1 = range_edges[i], range_edges[i + 1], intensity_edges[j], intensity_edges[j + 1]
    return f"range [{r0:g}, {r1:g}) x intensity [{i0:g}, {i1:g})"


# a share of a scan's returns above this reflectance means the factor is not the sensor's
OVER_REFLECTANCE = 1.5
MAX_OVER_SHARE = 0.05


def check_reflectance(reflectance: np.ndarray, sensor: str, given: str) -> None:
    """GsfError (field intensity_scale) where more than MAX_OVER_SHARE of a scan's (N,)
    intensities, as reflectance by the factor `given` (for the message), lie above
    OVER_REFLECTANCE: a map would read every return as a perfect reflector (a 0-255 sensor
    given a factor of 1, say)."""
    over = float(np.mean(reflectance > OVER_REFLECTANCE)) if len(reflectance) else 0.0
    if over > MAX_OVER_SHARE:
        raise GsfError(
            f"LiDAR {sensor!r}: with {given}, {over:.0%} of the first scan's intensities read "
            f"as reflectance above {OVER_REFLECTANCE:g} (up to {float(reflectance.max()):.4g});"
            " expected reflectance in [0, 1] (a 0-255 sensor takes a factor of 0.00392)",
            field="intensity_scale",
        )

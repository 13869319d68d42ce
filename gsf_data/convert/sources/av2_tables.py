"""Argoverse 2's feather tables read against an explicit schema, and their values checked.

Every file the AV2 source reads (sweeps, poses, calibration, intrinsics, annotations) names
its columns with the Arrow types it accepts (`Column`); `read_feather` refuses a missing
column, another type or a null, and `Av2Table`'s checks refuse non-finite or out-of-range
values and quaternions that are not unit ones. Each fault is one ConversionError naming the
file, the row (and what the row is: a cuboid's track, a pose's timestamp, a sensor), the
column and what was expected:

    PATH/annotations.feather: row 12 (track 5e3f...): column 'length_m' is nan; expected a
    finite size > 0 m
    PATH/annotations.feather: column 'timestamp_ns' has type double; expected an integer (ns)
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.geometry.quaternion import quaternions_to_matrices

# a stored quaternion further than this from unit norm is not a rotation (zeroed, scaled or
# another convention); nearer ones are normalised
QUATERNION_NORM_TOLERANCE = 1e-3


def _is_string(t: pa.DataType) -> bool:
    if pa.types.is_dictionary(t):
        return _is_string(t.value_type)
    return bool(pa.types.is_string(t) or pa.types.is_large_string(t))


def _is_number(t: pa.DataType) -> bool:
    return bool(pa.types.is_integer(t) or pa.types.is_floating(t))


# kind -> (accepts an Arrow type, how messages name it)
KINDS: dict[str, tuple[Callable[[pa.DataType], bool], str]] = {
    "integer": (pa.types.is_integer, "an integer"),
    "number": (_is_number, "a number"),
    "string": (_is_string, "a string"),
}
# the column whose value says what a row is, and how messages call it
ROW_NAMES = {"track_uuid": "track", "sensor_name": "sensor", "timestamp_ns": "timestamp"}


def first_duplicate(keys: Iterable[Hashable]) -> tuple[int, int] | None:
    """(row, the earlier row with the same key) of the first repeated key, else None."""
    seen: dict[Hashable, int] = {}
    for row, key in enumerate(keys):
        if key in seen:
            return row, seen[key]
        seen[key] = row
    return None


@dataclass(frozen=True)
class Column:
    """One column a file must hold: its kind ("integer", "number", "string"), what it is (for
    messages), whether a file may lack it, and whether nulls are allowed (read as NaN)."""

    kind: str
    what: str
    optional: bool = False
    nulls: bool = False


@dataclass(frozen=True)
class Av2Table:
    """A feather file's table, checked against its schema; `label` is the column naming a row
    in messages (track_uuid, sensor_name, timestamp_ns)."""

    path: Path
    table: pa.Table
    label: str | None = None

    @property
    def num_rows(self) -> int:
        return int(self.table.num_rows)

    @property
    def column_names(self) -> list[str]:
        return list(self.table.column_names)

    def column(self, name: str) -> pa.ChunkedArray:
        return self.table.column(name)

    def error(self, row: int, detail: str) -> ConversionError:
        """`PATH: row R (track T): detail`."""
        where = f"row {row}"
        if self.label is not None and self.label in self.table.column_names:
            where += (
                f" ({ROW_NAMES.get(self.label, self.label)} {self.column(self.label)[row].as_py()})"
            )
        return ConversionError(f"{self.path}: {where}: {detail}")

    def unique(self, key: str, what: str) -> None:
        """Refused at the first row repeating an earlier row's `key` (one row per `what`)."""
        duplicate = first_duplicate(self.column(key).to_pylist())
        if duplicate is not None:
            row, first = duplicate
            raise self.error(
                row,
                f"a second row for this {what} (row {first} is the first); expected one per {what}",
            )

    def numbers(self, names: Sequence[str]) -> np.ndarray:
        """(R, len(names)) float64 of number columns (nulls as NaN)."""
        if not names:
            return np.empty((self.num_rows, 0))
        return np.column_stack(
            [self.column(c).to_numpy().astype(np.float64) for c in names]
        ).reshape(self.num_rows, len(names))

    def finite(self, names: Sequence[str], expected: str, positive: bool = False) -> np.ndarray:
        """numbers(names), refused at the first row and column that is not finite (or, with
        `positive`, not > 0): `column 'length_m' is nan; expected {expected}`."""
        values = self.numbers(names)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(values) | (values <= 0 if positive else False)
        if bad.any():
            row, col = (int(i) for i in np.argwhere(bad)[0])
            raise self.error(
                row, f"column {names[col]!r} is {values[row, col] + 0.0:.6g}; expected {expected}"
            )
        return values

    def unit_quaternions(self, names: Sequence[str] = ("qw", "qx", "qy", "qz")) -> np.ndarray:
        """(R, 4) the (w, x, y, z) quaternions, normalised; refused where one is not finite or
        its norm is further than QUATERNION_NORM_TOLERANCE from 1 (zero, or scaled)."""
        q = self.finite(names, "a finite quaternion component")
        norm = np.linalg.norm(q, axis=1)
        bad = np.abs(norm - 1) > QUATERNION_NORM_TOLERANCE
        if bad.any():
            row = int(np.argmax(bad))
            shown = ", ".join(f"{v + 0.0:.6g}" for v in q[row])  # no "-0"
            raise self.error(
                row,
                f"quaternion ({', '.join(names)}) = ({shown}) has norm {norm[row]:.6g}; expected "
                f"a unit quaternion (norm within {QUATERNION_NORM_TOLERANCE:g} of 1)",
            )
        unit: np.ndarray = q / norm[:, None]
        return unit

    def poses(self) -> np.ndarray:
        """(R, 4, 4) a_from_b of the rows' qw qx qy qz and tx_m ty_m tz_m."""
        q = self.unit_quaternions()
        translation = self.finite(("tx_m", "ty_m", "tz_m"), "a finite translation in metres")
        out = np.zeros((self.num_rows, 4, 4))
        out[:, :3, :3] = quaternions_to_matrices(q[:, [1, 2, 3, 0]])
        out[:, :3, 3] = translation
        out[:, 3, 3] = 1.0
        return out


POSE_COLUMNS = {
    **{c: Column("number", "rotation quaternion") for c in ("qw", "qx", "qy", "qz")},
    **{c: Column("number", "translation, metres") for c in ("tx_m", "ty_m", "tz_m")},
}


def read_feather(path: Path, columns: dict[str, Column], label: str | None = None) -> Av2Table:
    """The feather file at `path`, checked to hold `columns` with their types and no nulls
    where none are allowed; ConversionError naming the file and the column otherwise."""
    if not path.is_file():
        raise ConversionError(f"{path}: missing; expected an Argoverse 2 feather file")
    try:
        table = feather.read_table(path)
    except (OSError, pa.ArrowInvalid) as e:
        raise CorruptInputError(str(path), None, f"not a readable feather file ({e})") from None
    names = table.column_names
    missing = [
        f"{name} ({c.what})" for name, c in columns.items() if name not in names and not c.optional
    ]
    if missing:
        raise ConversionError(f"{path}: no column {', '.join(missing)}; found {names}")
    checked = Av2Table(path, table, label if label in names else None)
    for name, c in columns.items():
        if name not in names:
            continue
        accepts, expected = KINDS[c.kind]
        values = table.column(name)
        if not accepts(values.type):
            raise ConversionError(
                f"{path}: column {name!r} has type {values.type}; expected {expected} ({c.what})"
            )
        if values.null_count and not c.nulls:
            row = int(pc.index(pc.is_null(values), True).as_py())
            raise checked.error(row, f"column {name!r} is null; expected {expected} ({c.what})")
    return checked

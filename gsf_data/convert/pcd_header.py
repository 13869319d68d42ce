"""The text header of a PCD file: its fields, shape, VIEWPOINT and DATA encoding.

A PCD header is lines VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS,
then DATA last. Keywords may come in any order before DATA, as PCL allows, with v0.5/0.6's
defaults (SIZE 4, TYPE F, COUNT 1; WIDTH = POINTS and HEIGHT 1). Field names are matched
case-insensitively (`PcdField.key`: `X` and `x` are the same field, named twice if both are
given). A VIEWPOINT must be a finite translation and a unit quaternion (one within
QUATERNION_TOLERANCE of unit norm is normalised). Every fault raises ConversionError naming
the file, the line or keyword, and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gsf_data.convert.errors import ConversionError

# (TYPE, SIZE) -> numpy type code, little-endian as PCL writes on every platform it supports
PCD_TYPES: dict[tuple[str, int], str] = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
}
DATA_KINDS = ("ascii", "binary", "binary_compressed")
KEYWORDS: tuple[str, ...] = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT")
KEYWORDS += ("VIEWPOINT", "POINTS", "DATA")
PADDING = "_"
DEFAULT_VIEWPOINT: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
# a VIEWPOINT quaternion whose norm is this close to 1 is normalised (writers round to a few
# digits: "0.7071 0 0 0.7071" is 0.99999); one farther off is refused, as no rotation (the
# tolerance the AV2 reader and the sensor file's rotation_wxyz use too)
QUATERNION_TOLERANCE = 1e-3
EXCERPT_CHARS = 40  # the longest excerpt of a bad header line a message quotes


@dataclass(frozen=True)
class PcdField:
    """One FIELDS entry: name (as written), SIZE (bytes of one value), TYPE ("F", "U" or "I"),
    COUNT."""

    name: str
    size: int
    type: str
    count: int

    @property
    def key(self) -> str:
        """The name in lower case: what the field is found by (field names are matched
        case-insensitively) and its key in `PcdCloud.fields`."""
        return self.name.lower()

    @property
    def padding(self) -> bool:
        """Whether this is a "_" padding field (bytes to skip, no values)."""
        return self.name == PADDING

    @property
    def nbytes(self) -> int:
        """Bytes the field takes in one point (size * count)."""
        return self.size * self.count

    @property
    def dtype(self) -> np.dtype:
        """The numpy dtype of one value (little-endian); not defined for padding fields."""
        return np.dtype(PCD_TYPES[(self.type, self.size)])


@dataclass(frozen=True)
class PcdHeader:
    """A parsed PCD header.

    fields: every FIELDS entry in file order, padding included; width, height: the header's
    (height > 1: organised); points: POINTS (= width * height); viewpoint: tx ty tz qw qx qy
    qz, the quaternion of unit norm; data: "ascii" | "binary" | "binary_compressed";
    data_offset: byte offset in the file of the first byte after the DATA line.
    """

    path: str
    version: str
    fields: tuple[PcdField, ...]
    width: int
    height: int
    points: int
    viewpoint: tuple[float, ...]
    data: str
    data_offset: int

    @property
    def names(self) -> tuple[str, ...]:
        """The keys (lower-case names) of the fields that carry values (padding left out)."""
        return tuple(f.key for f in self.fields if not f.padding)

    @property
    def record_size(self) -> int:
        """Bytes of one point in DATA binary, padding included."""
        return sum(f.nbytes for f in self.fields)

    def record_dtype(self) -> np.dtype:
        """The structured dtype of one DATA binary record (itemsize = record_size), its
        fields named by their keys."""
        names, formats, offsets, offset = [], [], [], 0
        for f in self.fields:
            if not f.padding:
                names.append(f.key)
                formats.append(f.dtype if f.count == 1 else (f.dtype, (f.count,)))
                offsets.append(offset)
            offset += f.nbytes
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": offset}
        )


def parse_header(path: str, raw: bytes, whole: bool) -> PcdHeader:
    """The PcdHeader of the PCD bytes `raw` (the whole file, or a prefix when not `whole`)."""
    if whole and not raw:
        raise ConversionError(f"{path}: is empty (0 bytes); expected a PCD header")
    values, offset = _header_lines(path, raw, whole)
    fields = _parse_fields(path, values)
    width, height, points = _shape(path, values)
    viewpoint = _viewpoint(path, values)
    kind = values["DATA"][0].lower() if len(values["DATA"]) == 1 else " ".join(values["DATA"])
    if kind not in DATA_KINDS:
        raise ConversionError(f"{path}: DATA {kind!r}; expected one of {', '.join(DATA_KINDS)}")
    version = (values.get("VERSION") or [""])[0]
    if version.startswith("."):
        version = "0" + version  # old writers put "VERSION .7"
    return PcdHeader(path, version, fields, width, height, points, viewpoint, kind, offset)


def excerpt(text: str) -> str:
    """`text` quoted as printable ASCII (escapes for the rest), at most EXCERPT_CHARS long."""
    quoted = ascii(text)
    return quoted if len(quoted) <= EXCERPT_CHARS else quoted[: EXCERPT_CHARS - 3] + "..."


def _is_text(line: bytes) -> bool:
    """Whether a header line is text: UTF-8 without control characters (tabs aside)."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return not any((ord(c) < 32 and c != "\t") or ord(c) == 127 for c in text)


def _header_lines(path: str, raw: bytes, whole: bool) -> tuple[dict[str, list[str]], int]:
    """(keyword -> values, byte offset after DATA's line); raw: the file or (not whole) a prefix."""
    values: dict[str, list[str]] = {}
    pos, number = 0, 0
    while pos < len(raw) and "DATA" not in values:
        end = raw.find(b"\n", pos)
        if end < 0 and not whole:
            break
        stop = len(raw) if end < 0 else end + 1
        line_bytes = raw[pos:stop].strip()
        line = line_bytes.decode("latin-1")
        pos, number = stop, number + 1
        if not line or line.startswith("#"):
            continue
        keyword, *rest = line.split()
        if keyword == "COLUMNS":  # the v0.5 name of FIELDS, still read by PCL
            keyword = "FIELDS"
        if keyword not in KEYWORDS:
            if not _is_text(line_bytes):
                raise ConversionError(
                    f"{path}: header line {number} is binary data before a DATA line "
                    f"({excerpt(line)}); expected a text header ending in a DATA line"
                )
            raise ConversionError(
                f"{path}: header line {number} {excerpt(line)} is not a PCD header line; "
                f"expected one of {', '.join(KEYWORDS)} (DATA last)"
            )
        if keyword in values:
            raise ConversionError(f"{path}: line {number}: {keyword} repeated; expected it once")
        values[keyword] = rest
    if "DATA" not in values:
        raise ConversionError(f"{path}: no DATA line; expected a PCD header ending in DATA")
    return values, pos


def _integers(
    path: str, keyword: str, words: list[str], low: int, expect: int | None = None
) -> list[int]:
    """The integer values of a header line, each at least `low` (and `expect` of them)."""
    try:
        out = [int(w) for w in words]
    except ValueError:
        out = []
    if len(out) != len(words) or any(v < low for v in out) or expect not in (None, len(out)):
        many = "integers" if expect is None else f"{expect} integer{'s' * (expect != 1)}"
        raise ConversionError(f"{path}: {keyword} {' '.join(words)}: expected {many} >= {low}")
    return out


def _parse_fields(path: str, values: dict[str, list[str]]) -> tuple[PcdField, ...]:
    """The FIELDS entries with their SIZE, TYPE and COUNT (defaults 4, F, 1 when absent)."""
    names = values.get("FIELDS")
    if not names:
        raise ConversionError(f"{path}: no FIELDS line; expected FIELDS naming the point fields")
    n = len(names)
    sizes = _integers(path, "SIZE", values.get("SIZE", ["4"] * n), 1)
    types = [t.upper() for t in values.get("TYPE", ["F"] * n)]
    counts = _integers(path, "COUNT", values.get("COUNT", ["1"] * n), 1)
    for keyword, given in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(given) != n:
            raise ConversionError(
                f"{path}: {keyword} has {len(given)} values but FIELDS names {n} fields "
                f"({' '.join(names)}); expected one per field"
            )
    fields = tuple(PcdField(*entry) for entry in zip(names, sizes, types, counts, strict=True))
    seen: dict[str, PcdField] = {}
    for f in fields:
        if f.padding:
            continue  # padding is bytes to skip: its TYPE does not matter
        if (f.type, f.size) not in PCD_TYPES:
            raise ConversionError(
                f"{path}: field {f.name!r} has TYPE {f.type} SIZE {f.size}; expected F 4/8, "
                "U 1/2/4/8 or I 1/2/4/8"
            )
        if f.key in seen:
            first = seen[f.key].name
            spelled = "" if first == f.name else f" (as {first!r}: names match in any case)"
            raise ConversionError(
                f"{path}: field {f.name!r} named twice in FIELDS{spelled}; expected each name once"
            )
        seen[f.key] = f
    return fields


def _shape(path: str, values: dict[str, list[str]]) -> tuple[int, int, int]:
    """(width, height, points) of the header, with the v0.5 defaults for absent lines."""
    width, height, points = (
        _integers(path, k, values[k], 0, 1)[0] if k in values else None
        for k in ("WIDTH", "HEIGHT", "POINTS")
    )
    if width is None:
        if points is None:
            raise ConversionError(f"{path}: neither POINTS nor WIDTH given; expected POINTS")
        if height not in (None, 1):
            raise ConversionError(f"{path}: HEIGHT {height} given without WIDTH; expected both")
        return points, 1, points  # a v0.5 header: POINTS only
    height = 1 if height is None else height
    points = width * height if points is None else points
    if width * height != points:
        raise ConversionError(
            f"{path}: WIDTH {width} x HEIGHT {height} = {width * height} but POINTS is "
            f"{points}; expected them equal"
        )
    return width, height, points


def _viewpoint(path: str, values: dict[str, list[str]]) -> tuple[float, ...]:
    """VIEWPOINT tx ty tz qw qx qy qz with its quaternion normalised, or the identity pose
    when the header has none."""
    words = values.get("VIEWPOINT")
    if words is None:
        return DEFAULT_VIEWPOINT
    shown = f"VIEWPOINT {' '.join(words)!r}"
    try:
        numbers = np.array([float(v) for v in words], dtype=np.float64)
    except ValueError:
        numbers = np.empty(0)
    if len(numbers) != 7:
        raise ConversionError(f"{path}: {shown}: expected 7 numbers (tx ty tz qw qx qy qz)")
    quaternion = numbers[3:]
    norm = math.hypot(*quaternion) if np.isfinite(numbers).all() else 0.0
    if not 0 < norm < np.inf:
        raise ConversionError(
            f"{path}: {shown}: expected a finite translation and a non-zero quaternion "
            "(tx ty tz qw qx qy qz)"
        )
    if abs(norm - 1) > QUATERNION_TOLERANCE:
        raise ConversionError(
            f"{path}: {shown}: expected a unit quaternion qw qx qy qz (norm within "
            f"{QUATERNION_TOLERANCE} of 1), got norm {norm:.6g}"
        )
    return (*(float(v) for v in numbers[:3]), *(float(v) for v in quaternion / norm))

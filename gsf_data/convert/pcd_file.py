"""Reading PCD files (the Point Cloud Library's format) into per-field numpy arrays.

A PCD file is a text header (VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT,
POINTS, then DATA last) followed by the points in one of three encodings:

- ascii: one point per line, the values whitespace separated in FIELDS order;
- binary: packed little-endian records, fields interleaved, read as one structured dtype;
- binary_compressed: uint32 compressed size, uint32 uncompressed size, then an LZF stream
  whose decompressed form is column-major (every value of field 1, then of field 2, ...).
  PCL leaves the "_" padding fields out of those columns. The LZF decoder is a numba kernel.

Header keywords may come in any order before DATA, as PCL allows, with v0.5/0.6's defaults
(SIZE 4, TYPE F, COUNT 1; WIDTH = POINTS and HEIGHT 1). A bad header raises ConversionError;
a cut or corrupt data section raises CorruptInputError at the byte where it goes wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from gsf_data.convert.errors import ConversionError, CorruptInputError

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
LZF_ERRORS = {  # _lzf_decompress's codes
    -1: "LZF data decompresses to more bytes than it says",
    -2: "LZF data ends inside a literal run or back-reference",
    -3: "LZF back-reference points before the start of the output",
}
HEADER_PROBE = 1 << 16  # bytes read_pcd_header reads first: headers are a few hundred bytes


@dataclass(frozen=True)
class PcdField:
    """One FIELDS entry: name, SIZE (bytes of one value), TYPE ("F", "U" or "I"), COUNT."""

    name: str
    size: int
    type: str
    count: int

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
    qz; data: "ascii" | "binary" | "binary_compressed"; data_offset: byte offset in the file
    of the first byte after the DATA line.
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
        """The names of the fields that carry values (padding left out)."""
        return tuple(f.name for f in self.fields if not f.padding)

    @property
    def record_size(self) -> int:
        """Bytes of one point in DATA binary, padding included."""
        return sum(f.nbytes for f in self.fields)

    def record_dtype(self) -> np.dtype:
        """The structured dtype of one DATA binary record (itemsize = record_size)."""
        names, formats, offsets, offset = [], [], [], 0
        for f in self.fields:
            if not f.padding:
                names.append(f.name)
                formats.append(f.dtype if f.count == 1 else (f.dtype, (f.count,)))
                offsets.append(offset)
            offset += f.nbytes
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": offset}
        )


@dataclass(frozen=True, eq=False)
class PcdCloud:
    """One PCD file's points.

    fields: each FIELDS name -> an (N,) array of the file's TYPE/SIZE (numpy dtype: F4 ->
    float32, F8 -> float64, U1/U2/U4/U8 -> uint8..uint64, I1/I2/I4/I8 -> int8..int64); a field
    with COUNT k > 1 maps to an (N, k) array; padding fields named "_" are left out.
    width, height: the header's (height > 1: an organised cloud, points row-major);
    viewpoint: (7,) float64 tx ty tz qw qx qy qz (default 0 0 0 1 0 0 0);
    data: "ascii" | "binary" | "binary_compressed"; version: e.g. "0.7".
    """

    path: str
    fields: dict[str, np.ndarray]
    width: int
    height: int
    viewpoint: np.ndarray
    data: str
    version: str

    def __len__(self) -> int:
        return self.width * self.height


def read_pcd_header(path: Path | str) -> PcdHeader:
    """The header of the PCD file at `path`, without reading or decoding its points."""
    try:
        with open(path, "rb") as f:
            probe = f.read(HEADER_PROBE)
            whole = len(probe) < HEADER_PROBE
            if not whole and b"\nDATA" not in probe:
                probe += f.read()  # an unusually long header (many comment lines)
                whole = True
    except OSError as e:
        raise ConversionError(f"{path}: cannot read the PCD file ({e})") from None
    return parse_header(str(path), probe, whole)


def read_pcd(path: Path | str) -> PcdCloud:
    """All points of the PCD file at `path` (ascii, binary or binary_compressed)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise ConversionError(f"{path}: cannot read the PCD file ({e})") from None
    header = parse_header(str(path), raw, True)
    decode = {"ascii": _read_ascii, "binary": _read_binary}.get(header.data, _read_compressed)
    return PcdCloud(
        path=str(path),
        fields=decode(header, raw),
        width=header.width,
        height=header.height,
        viewpoint=np.array(header.viewpoint, dtype=np.float64),
        data=header.data,
        version=header.version,
    )


def _header_lines(path: str, raw: bytes, whole: bool) -> tuple[dict[str, list[str]], int]:
    """(keyword -> values, byte offset after DATA's line); raw: the file or (not whole) a prefix."""
    values: dict[str, list[str]] = {}
    pos, number = 0, 0
    while pos < len(raw) and "DATA" not in values:
        end = raw.find(b"\n", pos)
        if end < 0 and not whole:
            break
        stop = len(raw) if end < 0 else end + 1
        line = raw[pos:stop].decode("latin-1").strip()
        pos, number = stop, number + 1
        if not line or line.startswith("#"):
            continue
        keyword, *rest = line.split()
        if keyword == "COLUMNS":  # the v0.5 name of FIELDS, still read by PCL
            keyword = "FIELDS"
        if keyword not in KEYWORDS:
            raise ConversionError(
                f"{path}: header line {number} {line[:60]!r} is not a PCD header line; "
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
    seen: set[str] = set()
    for f in fields:
        if f.padding:
            continue  # padding is bytes to skip: its TYPE does not matter
        if (f.type, f.size) not in PCD_TYPES:
            raise ConversionError(
                f"{path}: field {f.name!r} has TYPE {f.type} SIZE {f.size}; expected F 4/8, "
                "U 1/2/4/8 or I 1/2/4/8"
            )
        if f.name in seen:
            raise ConversionError(
                f"{path}: field {f.name!r} named twice in FIELDS; expected each name once"
            )
        seen.add(f.name)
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
    """VIEWPOINT tx ty tz qw qx qy qz, or the identity pose when the header has none."""
    words = values.get("VIEWPOINT")
    if words is None:
        return DEFAULT_VIEWPOINT
    try:
        viewpoint = tuple(float(v) for v in words)
    except ValueError:
        viewpoint = ()
    if len(viewpoint) != 7:
        raise ConversionError(
            f"{path}: VIEWPOINT {' '.join(words)}: expected 7 numbers tx ty tz qw qx qy qz"
        )
    return viewpoint


def parse_header(path: str, raw: bytes, whole: bool) -> PcdHeader:
    """The PcdHeader of the PCD bytes `raw` (the whole file, or a prefix when not `whole`)."""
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


def _read_binary(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA binary section: one structured view, then contiguous copies."""
    dtype = header.record_dtype()
    size = header.points * dtype.itemsize
    found = len(raw) - header.data_offset
    if found < size:
        raise CorruptInputError(
            header.path,
            header.data_offset,
            f"expected {header.points} points of {dtype.itemsize} bytes ({size} bytes) after "
            f"the header, found {found} bytes",
        )
    records = np.frombuffer(raw, dtype=dtype, count=header.points, offset=header.data_offset)
    fields = {}
    for f in header.fields:
        if not f.padding:
            # a copy in native byte order: contiguous, and it does not keep the file's bytes
            fields[f.name] = np.array(records[f.name], dtype=f.dtype.newbyteorder("="))
    return fields


def _read_compressed(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA binary_compressed section (LZF, column-major)."""
    start, n = header.data_offset, header.points
    available = len(raw) - start
    if available < 8:
        raise CorruptInputError(
            header.path,
            start,
            "expected the uint32 compressed and uncompressed sizes of binary_compressed data "
            f"after the header (8 bytes), found {available} bytes",
        )
    compressed, uncompressed = (int(v) for v in np.frombuffer(raw, "<u4", 2, start))
    packed = n * sum(f.nbytes for f in header.fields if not f.padding)
    # PCL leaves padding out of the columns; a writer that kept it is read all the same
    columns = [f for f in header.fields if not f.padding]
    if uncompressed == n * header.record_size and uncompressed != packed:
        columns = list(header.fields)
    elif uncompressed != packed:
        raise ConversionError(
            f"{header.path}: binary_compressed data says it decompresses to {uncompressed} "
            f"bytes but the header's {n} points of fields {' '.join(header.names)} take "
            f"{packed} bytes; expected them equal"
        )
    if n == 0:
        return _read_binary(header, raw[:start])  # no LZF stream to read: the empty arrays
    if available - 8 < compressed:
        raise CorruptInputError(
            header.path,
            start + 8,
            f"expected {compressed} bytes of LZF data, found {available - 8} bytes",
        )
    source = np.frombuffer(raw, np.uint8, compressed, start + 8)
    out = np.empty(uncompressed, np.uint8)
    written, at = _lzf_decompress(source, out)
    if written != uncompressed:
        reason = LZF_ERRORS.get(written, f"LZF data decompresses to {written} bytes")
        raise CorruptInputError(
            header.path, start + 8 + at, f"{reason}; expected {uncompressed} bytes of column data"
        )
    fields, offset = {}, 0
    for f in columns:
        if not f.padding:
            values = np.frombuffer(out, f.dtype, n * f.count, offset)
            shape = (n, f.count) if f.count > 1 else (n,)
            fields[f.name] = values.reshape(shape).astype(f.dtype.newbyteorder("="))
        offset += n * f.nbytes
    return fields


@numba.njit(cache=True)
def _lzf_decompress(source: np.ndarray, out: np.ndarray) -> tuple[int, int]:
    """Decompress the LZF stream `source` (uint8) into `out` (uint8, its expected size).

    Returns (bytes written, bytes of source read); bytes written is -1 when the stream would
    overrun `out`, -2 when it ends inside a run, -3 for a back-reference before the start.
    """
    ip, op = 0, 0
    n_in, n_out = source.size, out.size
    while ip < n_in:
        ctrl = np.int64(source[ip])
        ip += 1
        if ctrl < 32:  # a literal run of ctrl + 1 bytes
            run = ctrl + 1
            if ip + run > n_in:
                return -2, ip - 1
            if op + run > n_out:
                return -1, ip - 1
            out[op : op + run] = source[ip : ip + run]
            ip += run
            op += run
            continue
        at = ip - 1
        length = ctrl >> 5  # a back-reference of length + 2 bytes
        if length == 7:
            if ip >= n_in:
                return -2, at
            length += np.int64(source[ip])
            ip += 1
        if ip >= n_in:
            return -2, at
        ref = op - ((ctrl & 0x1F) << 8) - np.int64(source[ip]) - 1
        ip += 1
        length += 2
        if ref < 0:
            return -3, at
        if op + length > n_out:
            return -1, at
        # byte by byte: the reference may overlap the bytes it produces (a repeating pattern)
        for k in range(length):
            out[op + k] = out[ref + k]
        op += length
    return op, ip


def _read_ascii(header: PcdHeader, raw: bytes) -> dict[str, np.ndarray]:
    """Field arrays of a DATA ascii section: one point per line, values in FIELDS order."""
    n, width = header.points, sum(f.count for f in header.fields)
    rows = [line.split() for line in raw[header.data_offset :].splitlines()]
    rows = [r for r in rows if r][:n]  # PCL skips blank lines and reads no more than POINTS
    if len(rows) < n:
        raise CorruptInputError(
            header.path,
            len(raw),
            f"expected {n} points (lines) of ascii data after the header, found {len(rows)}",
        )
    bad = next((i for i, r in enumerate(rows) if len(r) != width), None)
    if bad is not None:
        raise CorruptInputError(
            header.path,
            _line_offset(header, raw, bad),
            f"ascii point {bad}: {len(rows[bad])} values; expected {width} "
            f"({' '.join(f.name for f in header.fields)} with COUNT)",
        )
    table = np.array(rows, dtype=np.bytes_).reshape(n, width)
    fields, column = {}, 0
    for f in header.fields:
        if not f.padding:
            cells = table[:, column : column + f.count]
            values = _parse_column(header, raw, f, cells, column)
            fields[f.name] = values.reshape(n) if f.count == 1 else values
        column += f.count
    return fields


def _cast(cells: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Ascii cells (bytes) as `dtype`; ValueError or OverflowError when one does not fit."""
    if dtype.kind == "f":
        return cells.astype(dtype)
    wide = cells.astype(np.uint64 if dtype.kind == "u" else np.int64)  # exact for 64-bit ints
    info = np.iinfo(dtype)
    if wide.size and (wide.min() < info.min or wide.max() > info.max):
        raise OverflowError(f"values outside {info.min}..{info.max}")
    return wide.astype(dtype)


def _parse_column(
    header: PcdHeader, raw: bytes, field: PcdField, cells: np.ndarray, column: int
) -> np.ndarray:
    """(N, count) values of one field from its ascii cells (bytes), in the field's dtype."""
    dtype = field.dtype.newbyteorder("=")
    try:
        return _cast(cells, dtype)
    except (ValueError, OverflowError):
        pass
    for (i, k), cell in np.ndenumerate(cells):  # one cell at a time, to say which is wrong
        try:
            _cast(np.array([cell]), dtype)
        except (ValueError, OverflowError):
            raise CorruptInputError(
                header.path,
                _line_offset(header, raw, i),
                f"ascii point {i}: value {column + k + 1} of the line ({field.name}) is "
                f"{cell.decode('latin-1')!r}; expected a {field.type}{field.size} value",
            ) from None
    raise AssertionError(f"{header.path}: a column of {field.name} failed but no cell did")


def _line_offset(header: PcdHeader, raw: bytes, point: int) -> int:
    """Byte offset in the file of the line of ascii point `point` (blank lines skipped)."""
    offset, seen = header.data_offset, -1
    for line in raw[header.data_offset :].splitlines(keepends=True):
        if line.strip():
            seen += 1
            if seen == point:
                return offset
        offset += len(line)
    return offset

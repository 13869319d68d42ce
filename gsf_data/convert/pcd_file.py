"""Reading PCD files (the Point Cloud Library's format) into per-field numpy arrays.

A PCD file is a text header (`pcd_header`: VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT,
VIEWPOINT, POINTS, then DATA last) followed by the points in one of three encodings
(`pcd_data`: ascii, binary, binary_compressed). Field names are matched case-insensitively:
`PcdCloud.fields` is keyed by the lower-case names.

The fields gsf reads must hold what it reads them as (`check_point_fields`): x, y and z
floats (metres; integer coordinates such as millimetres are refused), and x, y, z and the
intensity, laser and time fields (the first of the names PointCloud2 decoding looks for:
`pointcloud2.INTENSITY_NAMES`, `RING_NAMES`, `TIME_NAMES`) one value a point (COUNT 1).
Other fields may have any COUNT. A bad header raises ConversionError; a cut or corrupt data
section raises CorruptInputError at the byte where it goes wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.pcd_data import decode_data
from gsf_data.convert.pcd_header import PcdHeader, parse_header
from gsf_data.convert.pointcloud2 import INTENSITY_NAMES, RING_NAMES, TIME_NAMES, first_field

HEADER_PROBE = 1 << 16  # bytes read_pcd_header reads first: headers are a few hundred bytes
COORDINATES = ("x", "y", "z")
# each group: the names one field gsf reads is found by, the first present taken
READ_FIELDS: tuple[tuple[str, ...], ...] = (
    *((axis,) for axis in COORDINATES),
    INTENSITY_NAMES,
    RING_NAMES,
    TIME_NAMES,
)


@dataclass(frozen=True, eq=False)
class PcdCloud:
    """One PCD file's points.

    fields: each FIELDS name in lower case -> an (N,) array of the file's TYPE/SIZE (numpy
    dtype: F4 -> float32, F8 -> float64, U1/U2/U4/U8 -> uint8..uint64, I1/I2/I4/I8 ->
    int8..int64), in FIELDS order; a field with COUNT k > 1 maps to an (N, k) array; padding
    fields named "_" are left out. width, height: the header's (height > 1: an organised
    cloud, points row-major); viewpoint: (7,) float64 tx ty tz qw qx qy qz, the quaternion
    of unit norm (default 0 0 0 1 0 0 0); data: "ascii" | "binary" | "binary_compressed";
    version: e.g. "0.7".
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
    """The header of the PCD file at `path`, without reading or decoding its points;
    ConversionError for a bad header or fields gsf cannot read (`check_point_fields`)."""
    try:
        with open(path, "rb") as f:
            probe = f.read(HEADER_PROBE)
            whole = len(probe) < HEADER_PROBE
            if not whole and b"\nDATA" not in probe:
                probe += f.read()  # an unusually long header (many comment lines)
                whole = True
    except OSError as e:
        raise ConversionError(f"{path}: cannot read the PCD file ({e})") from None
    header = parse_header(str(path), probe, whole)
    check_point_fields(header)
    return header


def read_pcd(path: Path | str) -> PcdCloud:
    """All points of the PCD file at `path` (ascii, binary or binary_compressed)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise ConversionError(f"{path}: cannot read the PCD file ({e})") from None
    header = parse_header(str(path), raw, True)
    check_point_fields(header)
    return PcdCloud(
        path=str(path),
        fields=decode_data(header, raw),
        width=header.width,
        height=header.height,
        viewpoint=np.array(header.viewpoint, dtype=np.float64),
        data=header.data,
        version=header.version,
    )


def check_point_fields(header: PcdHeader) -> None:
    """ConversionError naming the file and field where a field gsf reads (READ_FIELDS) has
    COUNT > 1, or x, y or z is not a float (TYPE F: metres)."""
    by_key = {f.key: f for f in header.fields if not f.padding}
    for names in READ_FIELDS:
        key = first_field(names, list(by_key))
        if key is None:
            continue
        field = by_key[key]
        if names[0] in COORDINATES and field.type != "F":
            raise ConversionError(
                f"{header.path}: field {field.name!r} has TYPE {field.type} SIZE {field.size} "
                "(integers); expected float x, y, z (TYPE F, metres)"
            )
        if field.count != 1:
            raise ConversionError(
                f"{header.path}: field {field.name!r} has COUNT {field.count}; expected 1"
            )

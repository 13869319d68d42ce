"""KITTI-style `.bin` LiDAR scans: packed little-endian float32 records, one per point, of
fields the caller names (KITTI: x, y, z, reflectance; nuScenes: x, y, z, intensity, ring)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gsf_data.convert.errors import CorruptInputError


def read_bin(path: Path, names: tuple[str, ...]) -> np.ndarray:
    """(N, len(names)) float32 records of the scan at `path` (a view on the file's bytes).

    Raises CorruptInputError for an empty scan, or one cut inside a record (at the byte
    where the cut record starts).
    """
    raw = np.fromfile(path, dtype=np.uint8)
    record = 4 * len(names)
    what = f"{record}-byte records of float32 {', '.join(names)}"
    if raw.size == 0:
        raise CorruptInputError(str(path), 0, f"scan is empty; expected {what}")
    whole = raw.size - raw.size % record
    if whole != raw.size:
        raise CorruptInputError(
            str(path),
            whole,
            f"file is truncated ({raw.size} bytes, not a whole number of {what}: the record "
            "starting here is cut off)",
        )
    return raw.view("<f4").reshape(-1, len(names))

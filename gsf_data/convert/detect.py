"""Recognising inputs by content: MCAP magic, ROS 1 bag header, ROS 2 bag folder metadata,
KITTI object-benchmark root, nuScenes/Lyft devkit tables, Argoverse 2 logs, PCD scans.

`detect` says what an input is; `check_input` checks that an input is what its kind (given
or detected) says, by the same marks, so a file of another kind is reported as such ("not an
MCAP file (magic bytes b'\\x89PNG\\r\\n\\x1a\\n', a PNG image)") before any reader makes a
downstream symptom of it (an MCAP reader finds no topics in a PNG).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

from gsf_data.convert.errors import ConversionError, CorruptInputError

MCAP_MAGIC = b"\x89MCAP"
MCAP_FULL_MAGIC = b"\x89MCAP0\r\n"  # the magic bytes at both ends of an MCAP file (version 0)
ROS1_MAGIC = b"#ROSBAG V2.0"
ROS1_FULL_MAGIC = ROS1_MAGIC + b"\n"
SQLITE_MAGIC = b"SQLite format 3\x00"  # a ROS 2 bag's .db3 storage file
InputKind = Literal["mcap", "ros1", "ros2", "kitti", "nuscenes", "av2", "pcd"]
"""What an input is: an MCAP file, a ROS 1 bag, a ROS 2 bag folder, a KITTI root, devkit
tables, Argoverse 2 sensor-dataset logs, a PCD (or .bin) scan or a folder of them."""
KINDS: tuple[InputKind, ...] = get_args(InputKind)

# leading bytes of the files most often given by mistake, to say what a file is instead
_KNOWN_HEADS: tuple[tuple[bytes, str], ...] = (
    (MCAP_MAGIC, "an MCAP file"),
    (ROS1_MAGIC, "a ROS 1 bag"),
    (b"#ROSBAG V", "a ROS 1 bag of another format version than 2.0"),
    (SQLITE_MAGIC, "an SQLite database (a ROS 2 bag's storage file: give the bag's folder)"),
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"PAR1", "a Parquet file"),
    (b"PK\x03\x04", "a zip archive"),
    (b"\x1f\x8b", "a gzip file"),
    (b"\x28\xb5\x2f\xfd", "a zstd-compressed file"),
    (b"BZh", "a bzip2 file"),
    (b"\xfd7zXZ\x00", "an xz-compressed file"),
    (b"# .PCD", "a PCD point cloud"),
    (b"VERSION", "a PCD point cloud"),
    (b"rosbag2_bagfile_information", "a ROS 2 bag's metadata.yaml (give the bag's folder)"),
)
_HEAD_BYTES = 32


def read_head(path: Path, size: int = _HEAD_BYTES) -> bytes:
    """The first `size` bytes of a file (fewer if it is shorter); ConversionError if unreadable."""
    try:
        with open(path, "rb") as f:
            return f.read(size)
    except OSError as e:
        raise ConversionError(f"{path}: cannot read ({e.strerror or e})") from None


def describe_head(head: bytes) -> str:
    """What a file starting with `head` looks like: "a PNG image", "an empty file", "text" ...
    for messages that say what was found instead of what was expected."""
    if not head:
        return "an empty file"
    for magic, what in _KNOWN_HEADS:
        if head.startswith(magic):
            return what
    if head.lstrip().startswith((b"{", b"[")):
        return "JSON or other text"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "unrecognised content"
    printable = all(c.isprintable() or c in "\r\n\t" for c in text)
    return "text" if printable else "unrecognised content"


def _kitti_root(path: Path) -> Path | None:
    for root in (path, path / "training", path / "testing"):
        if (root / "velodyne").is_dir() and (root / "calib").is_dir():
            return root
    return None


def devkit_table_dir(path: Path) -> Path | None:
    """The folder holding sample_data.json (or a one-sample summary sample.json) under path."""
    path = Path(path)
    if not path.is_dir():
        return None
    if (path / "sample_data.json").is_file():
        return path
    for candidate in sorted(path.glob("*/sample_data.json")) + sorted(
        path.glob("*/*/sample_data.json")
    ):
        return candidate.parent
    if (path / "sample.json").is_file():
        return path
    return None


def detect(path: Path) -> InputKind:
    """The kind of input at `path`: one of KINDS; ConversionError saying what was looked for."""
    path = Path(path)
    if not path.exists():
        raise ConversionError(f"{path}: no such file or folder")
    if path.is_file():
        head = read_head(path)
        if head.startswith(MCAP_MAGIC):
            return "mcap"
        if head.startswith(ROS1_MAGIC):
            return "ros1"
        if head.startswith((b"# .PCD", b"VERSION")) or path.suffix.lower() == ".pcd":
            return "pcd"  # by its name too: the PCD reader then says what is wrong with it
        if not head:
            raise ConversionError(
                f"{path}: file is empty (0 bytes); expected an MCAP file (magic \\x89MCAP), a "
                "ROS 1 bag ('#ROSBAG V2.0' header), a PCD file or a folder"
            )
        # a .bin has no mark of its own: a LiDAR scan of float32 records is converted only
        # when asked, so that any other binary file is not read as points
        hint = "; a .bin LiDAR scan converts with --from pcd" if path.suffix == ".bin" else ""
        raise ConversionError(
            f"{path}: not a recognised log: expected an MCAP file (magic \\x89MCAP), a ROS 1 bag "
            f"('#ROSBAG V2.0' header), a PCD file or a folder; the file starts with "
            f"{head[:12]!r} ({describe_head(head)}){hint}"
        )
    if (path / "metadata.yaml").is_file():
        return "ros2"
    if _kitti_root(path) is not None:
        return "kitti"
    if devkit_table_dir(path) is not None:
        return "nuscenes"
    if _has_av2_log(path):
        return "av2"
    if any(p.suffix.lower() in (".pcd", ".bin") for p in path.iterdir() if p.is_file()):
        return "pcd"
    raise ConversionError(
        f"{path}: folder is not a ROS 2 bag (metadata.yaml), a KITTI root (velodyne/, calib/), "
        "nuScenes/Lyft tables (sample_data.json), Argoverse 2 logs (sensors/lidar/, "
        "city_SE3_egovehicle.feather) or a folder of .pcd/.bin scans"
    )


def _has_av2_log(path: Path) -> bool:
    from gsf_data.convert.sources.av2 import is_av2_log

    return any(is_av2_log(p) for p in (path, *path.glob("*"), *path.glob("*/*")) if p.is_dir())


def kitti_root(path: Path) -> Path:
    """The folder holding velodyne/ and calib/ at or under `path` (training/ or testing/)."""
    path = Path(path)
    if path.is_file():
        raise ConversionError(
            f"{path}: is a file ({describe_head(read_head(path))}); expected a KITTI "
            "object-benchmark root folder with velodyne/ and calib/"
        )
    root = _kitti_root(path)
    if root is None:
        raise ConversionError(
            f"{path}: not a KITTI object-benchmark root: expected velodyne/ and calib/ "
            "(optionally under training/)"
        )
    return root


def check_magic(path: Path, magic: bytes, what: str) -> None:
    """Check that the file at `path` starts with `magic`, the mark of `what` ("an MCAP file").

    A folder, an empty file, a file of another kind (named by its own magic) are
    ConversionErrors; a file holding only the start of `magic` is a CorruptInputError (cut
    off inside the magic bytes).
    """
    path = Path(path)
    if not path.exists():
        raise ConversionError(f"{path}: no such file; expected {what}")
    if path.is_dir():
        found = "a ROS 2 bag folder" if (path / "metadata.yaml").is_file() else "a folder"
        raise ConversionError(f"{path}: is {found}; expected {what} (magic bytes {magic!r})")
    head = read_head(path, max(len(magic), _HEAD_BYTES))
    if head.startswith(magic):
        return
    if not head:
        raise ConversionError(
            f"{path}: file is empty (0 bytes); expected {what} (magic bytes {magic!r})"
        )
    if magic.startswith(head):
        raise CorruptInputError(
            str(path), len(head), f"file is truncated inside the magic bytes {magic!r} of {what}"
        )
    raise ConversionError(
        f"{path}: not {what} (magic bytes {head[: len(magic)]!r}, {describe_head(head)}); "
        f"expected {magic!r}"
    )


def check_ros2_folder(path: Path) -> Path:
    """The metadata.yaml of the ROS 2 bag folder `path`; ConversionError naming what it is."""
    path = Path(path)
    if not path.exists():
        raise ConversionError(f"{path}: no such folder; expected a ROS 2 bag folder")
    if path.is_file():
        head = read_head(path)
        hint = (
            f"; give its folder {path.parent}" if (path.parent / "metadata.yaml").is_file() else ""
        )
        raise ConversionError(
            f"{path}: is a file ({describe_head(head)}); expected a ROS 2 bag folder holding "
            f"metadata.yaml{hint}"
        )
    metadata = path / "metadata.yaml"
    if not metadata.is_file():
        raise ConversionError(
            f"{path}: folder has no metadata.yaml; expected a ROS 2 bag folder (metadata.yaml "
            "and its .db3 or .mcap storage files)"
        )
    return metadata


def check_input(path: Path, kind: str) -> None:
    """Check that `path` is an input of `kind` (one of KINDS) by its magic bytes or layout.

    Raises ConversionError naming the file and what it is instead (a folder for a file, a
    file for a folder, a PNG for an MCAP ...), CorruptInputError for a file cut off inside
    its magic bytes. Truncation and damage after the magic are found by the readers.
    """
    path = Path(path)
    if kind == "mcap":
        check_magic(path, MCAP_FULL_MAGIC, "an MCAP file")
    elif kind == "ros1":
        check_magic(path, ROS1_FULL_MAGIC, "a ROS 1 bag (format 2.0)")
    elif kind == "ros2":
        check_ros2_folder(path)
    elif kind == "kitti":
        kitti_root(path)
    elif kind == "nuscenes":
        if path.is_file():
            raise ConversionError(
                f"{path}: is a file ({describe_head(read_head(path))}); expected a folder of "
                "nuScenes/Lyft tables (sample_data.json) or a one-sample sample.json"
            )
        if devkit_table_dir(path) is None:
            raise ConversionError(
                f"{path}: no nuScenes/Lyft tables (sample_data.json) or sample.json found"
            )
    elif kind == "av2":
        if path.is_file():
            raise ConversionError(
                f"{path}: is a file ({describe_head(read_head(path))}); expected an Argoverse 2 "
                "log folder or a folder of logs"
            )
        from gsf_data.convert.sources.av2 import av2_logs

        av2_logs(path)
    elif kind == "pcd":
        from gsf_data.convert.sources.pcd import scan_files

        scan_files(path)
    else:
        raise ConversionError(f"{path}: unknown input kind {kind!r}; expected one of {KINDS}")

"""Arrow tables of each component from the data model, and back: the one way to build them.

Builders (`frames_table`, `lidar_table`, `camera_table`, `boxes_table`, `visibility_table`,
`calibration_table`) return tables with exactly the schemas of `gsf_data.store.schema`, ready for
`shard.write_shard`; several logs' tables of one component concatenate with
`pyarrow.concat_tables` (`frame_tables.frame_tables` builds every component of a list of
Frames). Readers turn rows back into the data model's objects (`gsf_data.store.frame`); list
columns become numpy views on the Arrow buffers through their offsets (no per-point Python
work).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pyarrow as pa

from gsf_data.store import arrow as arrays
from gsf_data.store import schema
from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.lidar_points import OPTIONAL_POINT_COLUMNS
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.visibility import Visibility

# ---------------------------------------------------------------------------------------------
# building tables


def frames_table(
    log_id: str,
    frame_ids: Sequence[int] | np.ndarray,
    timestamps_ns: Sequence[int] | np.ndarray,
    split: str | Sequence[str],
    world_from_ego: np.ndarray,
    source_ids: Sequence[str | None] | None = None,
) -> pa.Table:
    """The "frames" rows of one log.

    frame_ids, timestamps_ns: (F,) int64 (ns); split: one split for the whole log or (F,);
    world_from_ego: (F, 4, 4) float64 poses of the ego frame in the world frame; source_ids:
    (F,) the source's names of the frames (None where it has none; all None by default).
    """
    frame_ids = _int64(frame_ids, "frames_table frame_ids")
    n = len(frame_ids)
    timestamps = _int64(timestamps_ns, "frames_table timestamps_ns")
    splits = [split] * n if isinstance(split, str) else list(split)
    poses = np.asarray(world_from_ego, dtype=np.float64)
    if poses.shape != (n, 4, 4):
        raise ValueError(f"frames_table: world_from_ego must be ({n}, 4, 4), got {poses.shape}")
    sources = [None] * n if source_ids is None else list(source_ids)
    _check_lengths(
        "frames_table",
        frame_ids=n,
        timestamps_ns=len(timestamps),
        split=len(splits),
        source_ids=len(sources),
    )
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, n),
            arrays.numeric(frame_ids, pa.int64()),
            arrays.numeric(timestamps, pa.int64()),
            arrays.strings(splits),
            _matrices(poses, schema.POSE),
            arrays.strings(sources),
        ],
        schema=schema.FRAMES,
    )


def lidar_table(
    log_id: str, frame_ids: Sequence[int] | np.ndarray, scans: Sequence[LidarScan]
) -> pa.Table:
    """The "lidar/<sensor>" rows of one log: one scan per frame, points in the sensor frame.

    Points are taken as they are: the writer drops and counts those with NaN or inf
    (`lidar_points.drop_invalid_points`, on every table a shard is written from), as
    `LidarScan.from_points` does for the scans built with it.
    """
    frame_ids = _int64(frame_ids, "lidar_table frame_ids")
    _check_lengths("lidar_table", frame_ids=len(frame_ids), scans=len(scans))
    n = len(scans)
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, n),
            arrays.numeric(frame_ids, pa.int64()),
            arrays.numeric([s.timestamp_ns for s in scans], pa.int64()),
            *(
                _lists([getattr(s, name) for s in scans], pa.float32())
                for name in ("x", "y", "z", "intensity")
            ),
            _lists([s.ring for s in scans], pa.int16()),
            _lists([s.azimuth_idx for s in scans], pa.int32()),
            arrays.numeric([s.num_invalid_dropped for s in scans], pa.int32()),
            _lists([s.time_offset_ns for s in scans], pa.int32()),
        ],
        schema=schema.LIDAR,
    )


def camera_table(
    log_id: str, frame_ids: Sequence[int] | np.ndarray, images: Sequence[CameraImage]
) -> pa.Table:
    """The "camera/<sensor>" rows of one log: one encoded image per frame."""
    frame_ids = _int64(frame_ids, "camera_table frame_ids")
    _check_lengths("camera_table", frame_ids=len(frame_ids), images=len(images))
    n = len(images)
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, n),
            arrays.numeric(frame_ids, pa.int64()),
            arrays.numeric([im.timestamp_ns for im in images], pa.int64()),
            arrays.binaries([im.data for im in images]),
            arrays.strings([im.encoding for im in images]),
            arrays.numeric([im.width for im in images], pa.int32()),
            arrays.numeric([im.height for im in images], pa.int32()),
        ],
        schema=schema.CAMERA,
    )


def boxes_table(
    log_id: str, frame_ids: Sequence[int] | np.ndarray, boxes: Sequence[Boxes]
) -> pa.Table:
    """The "boxes" rows of one log: `boxes[i]` are the boxes of frame `frame_ids[i]`.

    Rows come grouped by frame in the given order, as the format requires.
    """
    frame_ids = _int64(frame_ids, "boxes_table frame_ids")
    _check_lengths("boxes_table", frame_ids=len(frame_ids), boxes=len(boxes))
    parts = list(boxes) or [Boxes.empty()]
    counts = np.array([len(b) for b in boxes], dtype=np.int64)
    n = int(counts.sum())

    def cat(name: str, dtype: type) -> np.ndarray:
        return np.concatenate([np.asarray(getattr(b, name), dtype=dtype) for b in parts])

    sensors = sorted({s for b in boxes for s in b.num_lidar_points_by_sensor})
    # Every box carries every sensor's count, 0 for a frame whose Boxes do not name the sensor,
    # so the map column reads back as one dense array per sensor.
    by_sensor = np.zeros((n, len(sensors)), dtype=np.int32)
    start = 0
    for b in boxes:
        for j, sensor in enumerate(sensors):
            if sensor in b.num_lidar_points_by_sensor:
                by_sensor[start : start + len(b), j] = b.num_lidar_points_by_sensor[sensor]
        start += len(b)
    # built with the schema's own type: a cast afterwards would load pyarrow.compute (~0.07 s)
    sensor_map = pa.MapArray.from_arrays(
        arrays.numeric(np.arange(n + 1, dtype=np.int32) * len(sensors), pa.int32()),
        arrays.strings(sensors * n),
        arrays.numeric(by_sensor.ravel(), pa.int32()),
        type=schema.BOXES.field("num_lidar_points_by_sensor").type,
    )
    visibility = cat("visibility", np.float32)
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, n),
            arrays.numeric(np.repeat(frame_ids, counts), pa.int64()),
            arrays.strings(cat("track_id", object)),
            arrays.strings(cat("category", object)),
            *(
                arrays.numeric(cat(name, np.float64), pa.float64())
                for name in ("x", "y", "z", "length", "width", "height", "yaw")
            ),
            arrays.numeric(cat("num_lidar_points", np.int32), pa.int32()),
            sensor_map,
            arrays.numeric(visibility, pa.float32(), valid=~np.isnan(visibility)),
            arrays.booleans(cat("valid", bool)),
        ],
        schema=schema.BOXES,
    )


def visibility_table(
    log_id: str, frame_ids: Sequence[int] | np.ndarray, visibilities: Sequence[Visibility]
) -> pa.Table:
    """The "visibility" rows of one log: `visibilities[i]` are the rows of frame `frame_ids[i]`.

    Rows come grouped by frame in the given order, as the format requires.
    """
    frame_ids = _int64(frame_ids, "visibility_table frame_ids")
    _check_lengths("visibility_table", frame_ids=len(frame_ids), visibilities=len(visibilities))
    counts = np.array([len(v) for v in visibilities], dtype=np.int64)
    rows = Visibility.concatenate(list(visibilities))
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, len(rows)),
            arrays.numeric(np.repeat(frame_ids, counts), pa.int64()),
            arrays.strings(rows.track_id),
            arrays.strings(rows.sensor),
            arrays.strings(rows.kind),
            arrays.numeric(rows.visible_fraction, pa.float32()),
            arrays.numeric(rows.num_samples, pa.int32()),
        ],
        schema=schema.VISIBILITY,
    )


def calibration_table(log_id: str, calibrations: Iterable[SensorCalibration]) -> pa.Table:
    """The "calibration" rows of one log, one per sensor."""
    cals = list(calibrations)
    sensors = [c.sensor for c in cals]
    if len(set(sensors)) != len(sensors):
        raise ValueError(f"calibration_table: sensor names repeat in {sensors}")

    n = len(cals)
    return pa.Table.from_arrays(
        [
            arrays.repeated_string(log_id, n),
            arrays.strings(sensors),
            arrays.strings([c.kind for c in cals]),
            arrays.strings([c.model for c in cals]),
            _matrices(np.array([c.ego_from_sensor for c in cals]).reshape(n, 4, 4), schema.POSE),
            arrays.fixed_size_lists([c.K for c in cals], schema.MATRIX3),
            arrays.optional_numbers([c.width for c in cals], pa.int32()),
            arrays.optional_numbers([c.height for c in cals], pa.int32()),
            arrays.strings([c.distortion_model for c in cals]),
            arrays.optional_lists([c.distortion for c in cals], pa.float64()),
            arrays.optional_lists([c.beam_elevations for c in cals], pa.float64()),
            arrays.optional_numbers([c.azimuth_step for c in cals], pa.float64()),
            arrays.optional_numbers([c.min_range for c in cals], pa.float64()),
            arrays.optional_numbers([c.max_range for c in cals], pa.float64()),
            arrays.strings([c.intensity_units for c in cals]),
            arrays.optional_numbers([c.intensity_scale for c in cals], pa.float64()),
        ],
        schema=schema.CALIBRATION,
    )


# ---------------------------------------------------------------------------------------------
# reading tables


def poses(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """(R, 4, 4) float64 matrices of a fixed_size_list<double>[16] column (row-major)."""
    array = _single_chunk(column)
    # the child values sliced by hand: `flatten` and `to_numpy` import pyarrow.compute and
    # pandas, a tenth of a second in a command that only reads poses
    values = array.values.slice(16 * array.offset, 16 * len(array))
    return arrays.to_numpy(values).reshape(len(array), 4, 4)


def lidar_scan_from_row(table: pa.Table, row: int) -> LidarScan:
    """The scan in row `row` of a "lidar/<sensor>" table; arrays are views on Arrow memory."""
    return LidarScan(
        x=_required_list_row(table, "x", row),
        y=_required_list_row(table, "y", row),
        z=_required_list_row(table, "z", row),
        intensity=_required_list_row(table, "intensity", row),
        ring=_list_row(table.column("ring"), row),
        azimuth_idx=_list_row(table.column("azimuth_idx"), row),
        timestamp_ns=table.column("timestamp_ns")[row].as_py(),
        num_invalid_dropped=table.column("num_invalid_dropped")[row].as_py(),
        time_offset_ns=_list_row(table.column("time_offset_ns"), row),
    )


def lidar_scans_from_table(table: pa.Table) -> list[LidarScan]:
    """Every scan of a "lidar/<sensor>" table, in row order."""
    points = {name: _required_list_rows(table, name) for name in ("x", "y", "z", "intensity")}
    per_beam = {name: _list_rows(table.column(name)) for name in OPTIONAL_POINT_COLUMNS}
    timestamps = arrays.to_numpy(table.column("timestamp_ns"))
    dropped = arrays.to_numpy(table.column("num_invalid_dropped"))
    return [
        LidarScan(
            x=points["x"][i],
            y=points["y"][i],
            z=points["z"][i],
            intensity=points["intensity"][i],
            ring=per_beam["ring"][i],
            azimuth_idx=per_beam["azimuth_idx"][i],
            timestamp_ns=int(timestamps[i]),
            num_invalid_dropped=int(dropped[i]),
            time_offset_ns=per_beam["time_offset_ns"][i],
        )
        for i in range(table.num_rows)
    ]


def camera_image_from_row(table: pa.Table, row: int) -> CameraImage:
    """The image in row `row` of a "camera/<sensor>" table (still encoded)."""
    return CameraImage(
        data=table.column("image")[row].as_py(),
        encoding=table.column("encoding")[row].as_py(),
        width=table.column("width")[row].as_py(),
        height=table.column("height")[row].as_py(),
        timestamp_ns=table.column("timestamp_ns")[row].as_py(),
    )


def boxes_from_table(table: pa.Table) -> Boxes:
    """All rows of a "boxes" table as one Boxes (the key columns are not kept)."""
    n = table.num_rows

    def floats(name: str) -> np.ndarray:
        return arrays.to_floats(table.column(name))

    visibility = arrays.to_floats(table.column("visibility"))
    sensor_map = _single_chunk(table.column("num_lidar_points_by_sensor"))
    offsets = arrays.to_numpy(sensor_map.offsets)
    keys = arrays.to_objects(sensor_map.keys)
    items = arrays.to_numpy(sensor_map.items)
    # Sliced map arrays keep the parent's key/item buffers: offsets index into them.
    owner = np.repeat(np.arange(n), np.diff(offsets))
    keys = keys[offsets[0] : offsets[-1]] if n else keys[:0]
    items = items[offsets[0] : offsets[-1]] if n else items[:0]
    by_sensor: dict[str, np.ndarray] = {}
    for sensor in sorted(set(keys.tolist())):
        counts = np.zeros(n, dtype=np.int32)
        mine = keys == sensor
        counts[owner[mine]] = items[mine]
        by_sensor[str(sensor)] = counts
    return Boxes(
        track_id=arrays.to_objects(table.column("track_id")),
        category=arrays.to_objects(table.column("category")),
        x=floats("x"),
        y=floats("y"),
        z=floats("z"),
        length=floats("length"),
        width=floats("width"),
        height=floats("height"),
        yaw=floats("yaw"),
        num_lidar_points=arrays.to_numpy(table.column("num_lidar_points")).astype(
            np.int32, copy=False
        ),
        num_lidar_points_by_sensor=by_sensor,
        visibility=np.asarray(visibility, dtype=np.float32),
        valid=arrays.to_booleans(table.column("valid")),
    )


def visibility_from_table(table: pa.Table) -> Visibility:
    """All rows of a "visibility" table as one Visibility (the key columns are not kept)."""

    def strings(name: str) -> np.ndarray:
        return arrays.to_objects(table.column(name))

    return Visibility(
        track_id=strings("track_id"),
        sensor=strings("sensor"),
        kind=strings("kind"),
        visible_fraction=arrays.to_floats(table.column("visible_fraction")).astype(np.float32),
        num_samples=arrays.to_numpy(table.column("num_samples")).astype(np.int32, copy=False),
    )


def calibrations_from_table(table: pa.Table) -> dict[str, dict[str, SensorCalibration]]:
    """Calibration rows by log_id, then sensor name."""
    rows = table.to_pylist()
    result: dict[str, dict[str, SensorCalibration]] = {}
    for row in rows:
        k = row["K"]
        result.setdefault(row["log_id"], {})[row["sensor"]] = SensorCalibration(
            sensor=row["sensor"],
            kind=row["kind"],
            model=row["model"],
            ego_from_sensor=np.array(row["ego_from_sensor"], dtype=np.float64).reshape(4, 4),
            K=None if k is None else np.array(k, dtype=np.float64).reshape(3, 3),
            width=row["width"],
            height=row["height"],
            distortion_model=row["distortion_model"],
            distortion=None if row["distortion"] is None else np.array(row["distortion"]),
            beam_elevations=(
                None if row["beam_elevations"] is None else np.array(row["beam_elevations"])
            ),
            azimuth_step=row["azimuth_step"],
            min_range=row["min_range"],
            max_range=row["max_range"],
            intensity_units=row.get("intensity_units"),
            intensity_scale=row.get("intensity_scale"),
        )
    return result


# ---------------------------------------------------------------------------------------------
# helpers


def _int64(values: Sequence[int] | np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 1 or (array.size and not np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"{name}: expected a 1-D integer array, got {array.dtype} {array.shape}")
    return array.astype(np.int64, copy=False)


def _check_lengths(what: str, **lengths: int) -> None:
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{what}: lengths differ: {lengths}")


def _matrices(values: np.ndarray, kind: pa.DataType) -> pa.Array:
    size = kind.list_size
    flat = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(arrays.numeric(flat, pa.float64()), size)


def _lists(rows: Sequence[np.ndarray | None], value_type: pa.DataType) -> pa.ChunkedArray:
    """A list<value_type> column with one list per row, null where the row is None.

    Each row is its own chunk, wrapping the row's array where it is contiguous and of
    `value_type` already: a scan's points are not copied until Parquet encodes them.
    """
    kind = pa.list_(value_type)
    empty = np.zeros(0, dtype=arrays.numpy_dtype(value_type))
    chunks = [
        arrays.list_of(empty if row is None else row, value_type, null=row is None) for row in rows
    ]
    return pa.chunked_array(chunks, type=kind)


def _single_chunk(column: pa.ChunkedArray | pa.Array) -> pa.Array:
    if isinstance(column, pa.ChunkedArray):
        return column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
    return column


def _list_row(column: pa.ChunkedArray, row: int) -> np.ndarray | None:
    values = column[row].values
    return None if values is None else arrays.to_numpy(values)


def _required_list_row(table: pa.Table, name: str, row: int) -> np.ndarray:
    """Row `row` of the non-nullable list column `name` (a view on Arrow memory)."""
    values = _list_row(table.column(name), row)
    if values is None:
        raise ValueError(f"column {name!r}: row {row} is null; expected a list (not nullable)")
    return values


def _list_slices(array: pa.Array) -> list[np.ndarray]:
    """Each row's values of a list array, views on Arrow memory (whatever a null row spans)."""
    # offsets index the whole values buffer, also for a sliced array
    offsets = arrays.to_numpy(array.offsets)
    values = arrays.to_numpy(array.values)
    return [values[offsets[i] : offsets[i + 1]] for i in range(len(array))]


def _list_rows(column: pa.ChunkedArray) -> list[np.ndarray | None]:
    """Each row's values of a list column, None for a null row."""
    array = _single_chunk(column)
    nulls = arrays.is_null(array)
    return [None if null else v for null, v in zip(nulls, _list_slices(array), strict=True)]


def _required_list_rows(table: pa.Table, name: str) -> list[np.ndarray]:
    """Each row's values of the non-nullable list column `name`."""
    array = _single_chunk(table.column(name))
    if array.null_count:
        raise ValueError(
            f"column {name!r}: {array.null_count} null rows; expected lists (not nullable)"
        )
    return _list_slices(array)

"""`gsf-data simulate-lidar`: a derived dataset whose LiDAR is the LD simulation of its parent's.

Only what the simulation changes is written: the simulated sensor's component (same sensor
name, so model configs work on both datasets), its calibration rows (kept beams, wider
azimuth step) and the boxes, whose num_lidar_points are recounted in the new cloud. Frames,
cameras and other sensors resolve from the parent. Shards are committed one by one, so an
interrupted run resumes; the manifest's ring-source counts add up every shard's recorded
counts, whichever run simulated it.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.geometry.points_in_boxes import count_points_in_boxes
from gsf_data.geometry.se3 import transform_points
from gsf_data.jobs.job_output import as_json
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs
from gsf_data.jobs.shard_jobs import Executor
from gsf_data.jobs.writing_job import OutputClaim, OutputDescription, run_writing_job
from gsf_data.lidar.ld_simulation import LdScanSimulator, LdSpec, scan_key
from gsf_data.lidar.pd_map import load_pd_map
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.manifest import Manifest
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import write_shard
from gsf_data.store.tables import boxes_table, calibration_table, lidar_table

COMMAND = "gsf-data simulate-lidar"


def resolve_sensor(ds: Dataset, sensor: str | None) -> str:
    """The LiDAR to simulate: `sensor`, or the dataset's only LiDAR."""
    if sensor is None:
        if len(ds.lidar_sensors) != 1:
            raise DatasetError(
                f"{ds.root} has LiDARs {list(ds.lidar_sensors)}; expected the one to simulate",
                field="sensor",
            )
        return ds.lidar_sensors[0]
    if sensor not in ds.lidar_sensors:
        raise DatasetError(f"{ds.root}: no LiDAR {sensor!r}; available: {list(ds.lidar_sensors)}")
    return sensor


def simulate_shard(src: Path, dst: Path, spec: LdSpec, sensor: str, shard: int) -> dict[str, int]:
    """Simulate every scan of shard `shard` and commit the child's shard; returns how many scans
    took their rings from each source (the ring field or a recovery method)."""
    ds = Dataset.open(src)
    pd_map = load_pd_map(spec.pd_map)
    start = int(sum(s.rows for s in ds.manifest.shards[:shard]))
    stop = start + int(ds.manifest.shards[shard].rows)
    has_boxes = "boxes" in ds.components
    wanted = [f"lidar/{sensor}", *(["boxes"] if has_boxes else [])]
    per_log: dict[str, dict[str, list[Any]]] = {}
    simulators: dict[str, LdScanSimulator] = {}
    ring_sources: Counter[str] = Counter()
    for index in range(start, stop):
        frame = ds.frame(index, wanted)
        calibration = frame.calibration[sensor]
        if frame.log_id not in simulators:
            simulators[frame.log_id] = LdScanSimulator(spec, calibration, pd_map)
        result = simulators[frame.log_id](
            frame.lidar[sensor], scan_key(spec.seed, frame.log_id, frame.frame_id, sensor)
        )
        ring_sources[result.ring_source] += 1
        log = per_log.setdefault(frame.log_id, {"ids": [], "scans": [], "boxes": [], "beams": []})
        log["ids"].append(frame.frame_id)
        log["scans"].append(result.scan)
        log["beams"].append(result.kept_elevations)
        if has_boxes:
            assert frame.boxes is not None  # read, as "boxes" is in `wanted`
            log["boxes"].append(_recount(frame.boxes, result.scan, calibration, sensor))
    components: dict[str, pa.Table] = {
        f"lidar/{sensor}": pa.concat_tables(
            [lidar_table(log_id, v["ids"], v["scans"]) for log_id, v in per_log.items()]
        ),
        "calibration": pa.concat_tables(
            [
                calibration_table(log_id, [_ld_calibration(simulators[log_id], v)])
                for log_id, v in per_log.items()
            ]
        ),
    }
    if has_boxes:
        components["boxes"] = pa.concat_tables(
            [boxes_table(log_id, v["ids"], v["boxes"]) for log_id, v in per_log.items()]
        )
    write_shard(dst, ds.shard_names[shard], components)
    return dict(ring_sources)


def _recount(boxes: Boxes, scan: LidarScan, calibration: SensorCalibration, sensor: str) -> Boxes:
    """The boxes with `sensor`'s point count taken from the LD scan."""
    points = transform_points(calibration.ego_from_sensor, scan.xyz.astype(np.float64))
    counts = count_points_in_boxes(points, boxes.centres, boxes.dims, boxes.yaw)
    by_sensor = {**boxes.num_lidar_points_by_sensor, sensor: counts}
    return Boxes.create(
        boxes.track_id,
        boxes.category,
        boxes.centres,
        boxes.dims,
        boxes.yaw,
        num_lidar_points_by_sensor=by_sensor,
        visibility=boxes.visibility,
        valid=boxes.valid,
    )


def _ld_calibration(simulator: LdScanSimulator, log: dict[str, list[Any]]) -> SensorCalibration:
    """The simulated sensor's calibration: kept beams, k times wider azimuth columns (or the
    target step's), and the intensity scale the simulation read the intensities with where
    --intensity-scale gave one (the LD scans keep the sensor's units, so the factor to
    reflectance travels with them: lidar-stats and a further simulation need it).

    The kept beams are those of the log's first scan that has any: an empty scan of a LiDAR
    without a beam table shows none, and a log that starts with one still has beams.
    """
    source = simulator.calibration
    beams = next((b for b in log["beams"] if len(b)), np.zeros(0))
    step = simulator.source_step  # calibrated, or estimated from the log's first source scan
    return dataclasses.replace(
        source,
        model=f"ld-sim({source.model or 'unknown'})",
        beam_elevations=np.sort(beams),
        azimuth_step=simulator.spec.ld_step(step),
        intensity_scale=simulator.spec.intensity_scale or source.intensity_scale,
    )


def simulate_lidar(
    src: Path | str,
    dst: Path | str,
    spec: LdSpec,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
) -> Manifest:
    """Write the LD simulation of `src` as a derived dataset at `dst` (resumable)."""
    src, dst = Path(src), Path(dst)
    ds = Dataset.open(src)
    check_outside_inputs(dst, dataset_inputs(ds))
    sensor = resolve_sensor(ds, spec.sensor)
    spec = dataclasses.replace(spec, sensor=sensor)
    pd_map = load_pd_map(spec.pd_map)  # a bad map fails here, before any work
    # so do a bad beam choice (on the first log's calibration) and a map over intensities of
    # unknown units (on every log's)
    LdScanSimulator(spec, ds.calibration(ds.log_ids[0])[sensor], None)
    for log_id in ds.log_ids:
        LdScanSimulator(spec, ds.calibration(log_id)[sensor], pd_map)
    return run_writing_job(
        dst,
        OutputClaim(COMMAND, as_json(dataclasses.asdict(spec)), parent=src),
        ds.shard_names,
        partial(simulate_shard, src, dst, spec, sensor),
        partial(_describe, ds, spec, sensor),
        executor=executor,
        workers=workers,
        desc="simulate-lidar",
        names=lambda i: f"shard {ds.shard_names[i]} of {src}",
        progress=progress,
    )


def _describe(
    ds: Dataset, spec: LdSpec, sensor: str, results: dict[int, dict[str, int]]
) -> OutputDescription:
    """The simulated sensor's manifest entry (the source's, with the LD model, beams and
    azimuth step), the seed and the ring sources of every shard: `results` holds each
    shard's counts as its job recorded them, so a resumed run counts the shards an earlier
    run simulated too."""
    ring_sources: Counter[str] = Counter()
    for counts in results.values():
        ring_sources.update(counts)
    source_info = dict(ds.manifest.sensors.get("lidar", {}).get(sensor, {}))
    info: dict[str, Any] = {
        **source_info,
        "model": f"ld-sim({source_info.get('model', '?')})",
        "simulated_from": sensor,
    }
    if spec.keep_beams is None and spec.target_elevations_deg is None:
        info["beams"] = spec.beams
    if spec.azimuth_step_deg is not None:
        info["azimuth_step_deg"] = spec.azimuth_step_deg
    elif "azimuth_step_deg" in source_info:
        info["azimuth_step_deg"] = source_info["azimuth_step_deg"] * spec.azimuth_subsample
    return OutputDescription(
        sensors={"lidar": {sensor: info}},
        provenance={
            "seed": spec.seed,
            # scans per ring source ("field" or a recovery method), over all shards
            "ring_sources": dict(sorted(ring_sources.items())),
        },
    )

"""`gsf-data synth`: whole synthetic logs (LiDAR, cameras, boxes, poses) written as a dataset.

Each log is generated from its own seed, SeedSequence([seed, log_index]), and written as its
own shard, so the output is identical whatever the worker count and an interrupted run resumes
from the logs already committed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.counter_rng import stream_key
from gsf_data.geometry.points_in_boxes import count_points_in_boxes
from gsf_data.geometry.se3 import inverse, transform_points, yaw_of
from gsf_data.jobs.job_output import as_json
from gsf_data.jobs.shard_jobs import Executor, Tick
from gsf_data.jobs.writing_job import OutputClaim, OutputDescription, run_writing_job
from gsf_data.sim.camera import CameraModel, camera_rig, render
from gsf_data.sim.lidar import simulate_scan
from gsf_data.sim.lidar_rig import (
    DEFAULT_RIG,
    LidarRig,
    load_lidar_rig,
    rig_file_path,
    rig_values,
)
from gsf_data.sim.scene import Scene, SceneParams, SurfaceSet, generate_scene
from gsf_data.sim.world import FrameWorld
from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.frame import Frame
from gsf_data.store.frame_tables import frame_tables
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.manifest import Manifest
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.shard import ShardRecord, shard_name, write_shard
from gsf_data.store.splits import (
    DEFAULT_SPLIT_RATIOS,
    SplitRatios,
    assign_log_splits,
    check_split_name,
)
from gsf_data.store.tables import calibration_table

COMMAND = "gsf-data synth"
DEFAULT_IMAGE_SIZE = {"panoramic": (320, 180), "stereo": (384, 180), "none": (0, 0)}
LOG_EPOCH_NS = 1_700_000_000 * 10**9  # first log's start; later logs start an hour apart


@dataclass(frozen=True)
class SynthSpec:
    """Everything that determines a synthetic dataset's content (recorded in its manifest)."""

    logs: int
    frames: int
    rig: str = "panoramic"
    seed: int = 0
    image_width: int | None = None  # None: the rig's default
    image_height: int | None = None
    image_encoding: str = "jpeg"
    # a LiDAR preset's name (sim.lidar_rig) or a rig .toml file (made its resolved path)
    lidar_model: str = DEFAULT_RIG
    frame_interval_s: float = 0.1
    splits: SplitRatios = DEFAULT_SPLIT_RATIOS  # whole logs dealt by `assign_log_splits`
    box_range: float = 120.0  # boxes for actors within this ground distance of the ego (m)
    scene: SceneParams = field(default_factory=SceneParams)  # the streets' statistics

    def __post_init__(self) -> None:
        if self.logs < 1 or self.frames < 1:
            raise ValueError(
                f"synth: need at least 1 log and 1 frame, got {self.logs} x {self.frames}"
            )
        if self.rig not in DEFAULT_IMAGE_SIZE:
            raise ValueError(f"synth: unknown rig {self.rig!r}: expected panoramic, stereo or none")
        # a GsfError naming the preset, or the file, key and value; a file is read once, here,
        # so every log is made from the content the spec records (`recorded_spec`)
        rig = load_lidar_rig(self.lidar_model)
        path = rig_file_path(self.lidar_model)
        if path is not None:  # the same file, whatever the working directory of a rerun
            object.__setattr__(self, "lidar_model", str(path))
        object.__setattr__(self, "_lidar_rig", rig)
        if self.image_encoding not in ("png", "jpeg"):
            raise ValueError(
                f"synth: image encoding must be png or jpeg, got {self.image_encoding!r}"
            )
        if not self.splits or any(not ratio > 0 for _, ratio in self.splits):
            raise ValueError(f"synth: splits {self.splits!r}; expected (name, ratio > 0) pairs")
        for name, _ in self.splits:
            check_split_name(name, "synth: splits")

    @property
    def image_size(self) -> tuple[int, int]:
        width, height = DEFAULT_IMAGE_SIZE[self.rig]
        return (self.image_width or width, self.image_height or height)

    @property
    def lidar_rig(self) -> LidarRig:
        """The rig `lidar_model` names, as read when the spec was made."""
        rig: LidarRig = self.__dict__["_lidar_rig"]
        return rig

    @property
    def cameras(self) -> list[CameraModel]:
        return camera_rig(self.rig, *self.image_size)

    def log_id(self, index: int) -> str:
        return f"synth-s{self.seed}-{index:04d}"

    def split(self, index: int) -> str:
        """The split of log `index`: whole logs dealt to `splits` from the seed."""
        return assign_log_splits(self.logs, self.splits, self.seed)[index]


class SyntheticLog:
    """One log of a spec: its scene, calibration and frames, generated on demand."""

    def __init__(self, spec: SynthSpec, index: int) -> None:
        self.spec = spec
        self.index = index
        self.log_id = spec.log_id(index)
        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, index]))
        self.scene: Scene = generate_scene(
            rng, spec.frames * spec.frame_interval_s, self.log_id, spec.scene
        )
        self.actor_surfaces = [
            SurfaceSet.from_mesh(a.mesh(), np.asarray(a.colour, np.float32))
            for a in self.scene.actors
        ]
        self.cameras = spec.cameras
        self.rig = spec.lidar_rig

    def calibration(self) -> list[SensorCalibration]:
        calibrations = [
            SensorCalibration(
                sensor=unit.name,
                kind="lidar",
                model=unit.model.name,
                ego_from_sensor=unit.ego_from_sensor,
                beam_elevations=unit.model.beam_elevations,
                azimuth_step=unit.model.azimuth_step,
                min_range=unit.model.min_range,
                max_range=unit.model.max_range,
                intensity_units="reflectance",  # the world's materials are reflectances
            )
            for unit in self.rig.units
        ]
        for cam in self.cameras:
            calibrations.append(
                SensorCalibration(
                    sensor=cam.name,
                    kind="camera",
                    model=f"pinhole-hfov{cam.hfov_deg:g}",
                    ego_from_sensor=cam.ego_from_camera,
                    K=cam.K,
                    width=cam.width,
                    height=cam.height,
                    distortion_model="none",
                    distortion=np.zeros(0),
                )
            )
        return calibrations

    def time(self, frame_id: int) -> float:
        return frame_id * self.spec.frame_interval_s

    def timestamp_ns(self, frame_id: int) -> int:
        return LOG_EPOCH_NS + self.index * 3600 * 10**9 + round(self.time(frame_id) * 1e9)

    def world(self, frame_id: int) -> FrameWorld:
        """The ray-casting world at this frame's instant."""
        return FrameWorld(self.scene, self.time(frame_id), self.actor_surfaces)

    def frame(self, frame_id: int) -> Frame:
        spec = self.spec
        t, stamp = self.time(frame_id), self.timestamp_ns(frame_id)
        world = self.world(frame_id)
        world_from_ego = self.scene.world_from_ego(t)
        scans = {
            unit.name: simulate_scan(
                unit.model,
                world,
                world_from_ego @ unit.ego_from_sensor,
                stream_key(spec.seed, self.log_id, frame_id, unit.name),
                stamp,
            )
            for unit in self.rig.units
        }
        images = {
            cam.name: CameraImage.from_array(
                r.image, timestamp_ns=stamp, encoding=spec.image_encoding
            )
            for cam, r in zip(
                self.cameras, render(self.cameras, world, world_from_ego), strict=True
            )
        }
        return Frame(
            log_id=self.log_id,
            frame_id=frame_id,
            timestamp_ns=stamp,
            split=spec.split(self.index),
            world_from_ego=world_from_ego,
            lidar=scans,
            camera=images,
            boxes=self.boxes(frame_id, scans),
        )

    def boxes(self, frame_id: int, scans: dict[str, LidarScan]) -> Boxes:
        """Exact boxes (ego frame) of the actors within box_range, with their point counts
        per LiDAR of the rig."""
        t = self.time(frame_id)
        ego_from_world = inverse(self.scene.world_from_ego(t))
        poses = [ego_from_world @ a.world_from_object(t) for a in self.scene.actors]
        sizes = np.array([a.size for a in self.scene.actors]).reshape(-1, 3)
        centres = (
            np.array([p[:3, 3] for p in poses]).reshape(-1, 3) + np.c_[0, 0, 1] * sizes[:, 2:] / 2
        )
        near = np.hypot(centres[:, 0], centres[:, 1]) <= self.spec.box_range
        actors = [a for a, n in zip(self.scene.actors, near, strict=True) if n]
        yaw = np.array([yaw_of(p) for p, n in zip(poses, near, strict=True) if n])
        counts = {
            unit.name: count_points_in_boxes(
                transform_points(unit.ego_from_sensor, scans[unit.name].xyz.astype(np.float64)),
                centres[near],
                sizes[near],
                yaw,
            )
            for unit in self.rig.units
        }
        return Boxes.create(
            track_id=np.array([a.track_id for a in actors], dtype=object),
            category=np.array([a.category for a in actors], dtype=object),
            centres=centres[near],
            dims=sizes[near],
            yaw=yaw,
            num_lidar_points_by_sensor=counts,
        )

    def frames(self) -> Iterator[Frame]:
        for frame_id in range(self.spec.frames):
            yield self.frame(frame_id)


def write_log(root: Path, spec: SynthSpec, index: int, tick: Tick | None = None) -> ShardRecord:
    """Generate log `index` of `spec` and commit it as shard `index` of the dataset at `root`;
    `tick(1)` is called after each frame is rendered."""
    log = SyntheticLog(spec, index)
    frames = []
    for frame in log.frames():
        frames.append(frame)
        if tick is not None:
            tick(1)
    components = frame_tables(frames)
    components["calibration"] = calibration_table(log.log_id, log.calibration())
    return write_shard(root, shard_name(index), components)


def synth_shard(root: Path, spec: SynthSpec, index: int, tick: Tick | None = None) -> None:
    """`write_log` as the job of shard `index`: its result (None) is what the job records."""
    write_log(root, spec, index, tick)


def sensor_info(spec: SynthSpec) -> dict[str, dict[str, dict[str, Any]]]:
    """The manifest's sensor summary of a synthetic dataset."""
    return {
        "lidar": {
            unit.name: {
                "model": unit.model.name,
                "preset": spec.lidar_model,
                "beams": unit.model.num_beams,
                "azimuth_step_deg": unit.model.azimuth_step_deg,
                "max_range": unit.model.max_range,
            }
            for unit in spec.lidar_rig.units
        },
        "camera": {
            cam.name: {
                "width": cam.width,
                "height": cam.height,
                "hfov_deg": cam.hfov_deg,
                "encoding": spec.image_encoding,
            }
            for cam in spec.cameras
        },
    }


def recorded_spec(spec: SynthSpec) -> dict[str, Any]:
    """The spec as the output's claim and provenance record it: the default scene is left
    out, so datasets made before the scene could be set (the same world) still match. A rig
    file's content is recorded beside its path (`lidar_rig`: each unit's validated settings by
    name), so a rerun after the file changed is refused like any other change of settings."""
    recorded: dict[str, Any] = as_json(dataclasses.asdict(spec))
    if rig_file_path(spec.lidar_model) is not None:
        recorded["lidar_rig"] = {v.pop("name"): v for v in rig_values(spec.lidar_rig)}
    if spec.scene == SceneParams():
        del recorded["scene"]
    return recorded


def synthesize(
    out: Path | str,
    spec: SynthSpec,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = True,
) -> Manifest:
    """Write the synthetic dataset `spec` to `out`, resuming whatever is already committed.

    A finished dataset with the same spec is left as it is; one made with another spec is an
    error (choose another output). The job holds the output's lock while it runs (a second
    job on `out` is a DatasetError naming this one's process). Logs are generated by
    `workers` processes, each log from its own seed, so the bytes do not depend on `workers`.
    """
    root = Path(out)
    return run_writing_job(
        root,
        OutputClaim(COMMAND, recorded_spec(spec)),
        [shard_name(i) for i in range(spec.logs)],
        partial(synth_shard, root, spec),
        lambda _: OutputDescription(sensor_info(spec), {"seed": spec.seed}),
        executor=executor,
        workers=workers,
        desc="synth",
        names=spec.log_id,
        progress=progress,
        items=lambda _: spec.frames,
    )

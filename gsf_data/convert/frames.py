"""Frame assembly: one frame per sweep of the reference LiDAR, streamed with bounded memory.

Messages arrive roughly in log-time order. A sweep waits in `pending` until the stream has
moved `horizon` past it, so images, other LiDARs, labels and tf samples recorded just after it
have arrived; then each camera's (LiDAR's) nearest message within its tolerance joins it, the
ego pose is interpolated from the tf tree at the sweep's stamp, and older buffered messages
are dropped. A sweep for which some sensor has nothing within tolerance is not a frame: the
miss is counted per sensor and reported.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gsf_data.convert.camera_info import CameraIntrinsics, intrinsics_from_camera_info
from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.images import EncodedImage, compressed_image, raw_image
from gsf_data.convert.markers import MarkerBoxes, boxes_from_marker_array
from gsf_data.convert.messages import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    MARKER_ARRAY,
    ODOMETRY,
    POINTCLOUD2,
    TF_MESSAGE,
    LogMessage,
    frame_id,
    stamp_ns,
)
from gsf_data.convert.pointcloud2 import DecodedCloud, decode_cloud
from gsf_data.convert.tf_tree import TfTree, pose_matrix
from gsf_data.convert.topic_map import TopicMap
from gsf_data.geometry.points_in_boxes import count_points_in_boxes_xyz
from gsf_data.geometry.se3 import transform_points
from gsf_data.lidar.point_times import sweep_time_offsets
from gsf_data.store.boxes import Boxes
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.frame import Frame
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

HORIZON_MARGIN_NS = 500_000_000  # wait this long past a sweep (beyond tolerances) for late data


@dataclass
class _Sample:
    stamp: int
    log_time: int
    frame: str
    payload: Any
    position: int | None = None  # byte offset of the message in its file, where known


@dataclass
class AssemblyStats:
    """Counts for the summary: sweeps seen, frames made, misses by sensor, messages by topic."""

    sweeps: int = 0
    frames: int = 0
    misses: collections.Counter[str] = field(default_factory=collections.Counter)
    messages: collections.Counter[str] = field(default_factory=collections.Counter)
    invalid_points: int = 0
    identity_poses: bool = False
    labels_without_frame: int = 0


class FrameAssembler:
    """Turns a log's message stream into gsf Frames (see the module docstring).

    labels: {frame_id: boxes} from a labels file (`convert.labels`), which then replace the
    MarkerArray boxes: every frame gets its labelled boxes (none where it has no rows).
    """

    def __init__(
        self,
        topic_map: TopicMap,
        log_id: str,
        where: str,
        labels: dict[int, Boxes] | None = None,
    ) -> None:
        self.map = topic_map
        self.log_id = log_id
        self.where = where
        self.labels = labels
        self.tf = TfTree()
        self.stats = AssemblyStats()
        self._lidar_of = {lidar.topic: lidar for lidar in topic_map.lidars}
        self._camera_of = {cam.topic: cam for cam in topic_map.cameras}
        self._info_of = {cam.info_topic: cam for cam in topic_map.cameras}
        self._buffers: dict[str, collections.deque[_Sample]] = collections.defaultdict(
            collections.deque
        )
        self._pending: collections.deque[_Sample] = collections.deque()
        self._intrinsics: dict[str, tuple[str, CameraIntrinsics]] = {}
        self._frames_of_sensor: dict[str, str] = {}
        self._ring_flip: dict[str, bool] = {}
        # each LiDAR's intensity units, from the type of its first cloud's intensity field
        self._intensity_units: dict[str, str] = {}
        self._calibration: list[SensorCalibration] | None = None
        self._ego: str | None = None
        self._next_frame_id = 0
        self._damaged = False
        tolerances = [lidar.tolerance_ms for lidar in topic_map.lidars[1:]]
        tolerances += [cam.tolerance_ms for cam in topic_map.cameras]
        self.horizon_ns = int(max(tolerances, default=0.0) * 1e6) + HORIZON_MARGIN_NS

    # ---- input -------------------------------------------------------------------------

    def feed(self, message: LogMessage) -> Iterator[Frame]:
        """Take one message; yield the frames it completes.

        A message whose content gsf cannot use (a cloud shorter than its layout says, a NaN
        transform, bytes that do not decode) is a CorruptInputError at the message's byte
        position (its log time where the reader gives none): the frames before it are good.
        """
        try:
            taken = self._take(message)
        except CorruptInputError:
            raise
        except ConversionError as e:
            raise self._damage(message.position, message.log_time_ns, e) from None
        if not taken:
            return
        self.stats.messages[message.topic] += 1
        while self._pending and message.log_time_ns - self._pending[0].log_time > self.horizon_ns:
            frame = self._assemble(self._pending.popleft())
            if frame is not None:
                yield frame

    def _damage(
        self, position: int | None, log_time_ns: int, error: ConversionError
    ) -> CorruptInputError:
        """The CorruptInputError of a message whose content raised `error` (which names the
        file first: the CorruptInputError names it once)."""
        reason = str(error).removeprefix(f"{self.where}: ")
        if position is None:
            reason += f" (the message logged at {log_time_ns} ns)"
        return CorruptInputError(self.where, position, reason)

    def _take(self, message: LogMessage) -> bool:
        """Decode and keep one message; False for a topic or type the map does not use."""
        topic, kind = message.topic, message.msgtype
        where = f"{self.where}: topic {topic}"
        if kind == TF_MESSAGE and topic in ("/tf", "/tf_static"):
            self.tf.add_message(message.decode(), static=topic == "/tf_static", where=where)
        elif topic in self._lidar_of and kind == POINTCLOUD2:
            msg = message.decode()
            cloud = decode_cloud(msg, where)
            sample = _Sample(
                stamp_ns(msg, message.log_time_ns), message.log_time_ns, frame_id(msg), cloud
            )
            if topic == self.map.reference.topic:
                self.stats.sweeps += 1
                self._pending.append(sample)
            else:
                self._buffers[topic].append(sample)
        elif topic in self._camera_of and kind in (IMAGE, COMPRESSED_IMAGE):
            msg = message.decode()
            stamp = stamp_ns(msg, message.log_time_ns)
            self._buffers[topic].append(
                _Sample(stamp, message.log_time_ns, frame_id(msg), (kind, msg), message.position)
            )
        elif topic in self._info_of and kind == CAMERA_INFO:
            cam = self._info_of[topic]
            if cam.name not in self._intrinsics:
                msg = message.decode()
                self._intrinsics[cam.name] = (
                    frame_id(msg),
                    intrinsics_from_camera_info(msg, where),
                )
        elif topic == self.map.odometry_topic and kind == ODOMETRY:
            msg = message.decode()
            self._add_odometry(msg, stamp_ns(msg, message.log_time_ns), where)
        elif topic == self.map.boxes_topic and kind == MARKER_ARRAY:
            msg = message.decode()
            boxes = boxes_from_marker_array(msg, message.log_time_ns, where)
            if len(boxes.centres) or msg.markers:
                stamp = (
                    stamp_ns(msg.markers[0], message.log_time_ns)
                    if msg.markers
                    else message.log_time_ns
                )
                self._buffers[topic].append(_Sample(stamp, message.log_time_ns, boxes.frame, boxes))
        else:
            return False
        return True

    def finish(self) -> Iterator[Frame]:
        """The frames of every sweep still waiting (end of the log, or a corrupt record;
        none after an image that could not be decoded, which ended the log)."""
        while self._pending and not self._damaged:
            frame = self._assemble(self._pending.popleft())
            if frame is not None:
                yield frame
        if self.labels is not None:
            self.stats.labels_without_frame = sum(f >= self._next_frame_id for f in self.labels)

    def _add_odometry(self, msg: Any, stamp: int, where: str) -> None:
        pose = msg.pose.pose
        parent, child = frame_id(msg), str(msg.child_frame_id).lstrip("/")
        what = f"{where}: odometry pose {parent!r} -> {child!r} at {stamp} ns"
        matrix = pose_matrix(pose.position, pose.orientation, what)
        self.tf.add(parent, child, matrix, stamp, static=False)

    # ---- assembly ----------------------------------------------------------------------

    def _nearest(self, topic: str, stamp: int, tolerance_ms: float) -> _Sample | None:
        buffer = self._buffers.get(topic)
        if not buffer:
            return None
        best = min(buffer, key=lambda s: abs(s.stamp - stamp))
        return best if abs(best.stamp - stamp) <= tolerance_ms * 1e6 else None

    def _prune(self, stamp: int) -> None:
        for buffer in self._buffers.values():
            while buffer and buffer[0].stamp < stamp - self.horizon_ns:
                buffer.popleft()

    def ego_frame(self, reference_frame: str) -> str:
        if self._ego is None:
            if self.map.ego_frame:
                self._ego = self.map.ego_frame
            elif "base_link" in self.tf.frames:
                self._ego = "base_link"
            else:
                self._ego = reference_frame
        return self._ego

    def _assemble(self, sweep: _Sample) -> Frame | None:
        self._prune(sweep.stamp)
        ego = self.ego_frame(sweep.frame)
        scans = {self.map.reference.name: self._scan(self.map.reference.name, sweep)}
        self._frames_of_sensor.setdefault(self.map.reference.name, sweep.frame)
        missed = []
        for lidar in self.map.lidars[1:]:
            sample = self._nearest(lidar.topic, sweep.stamp, lidar.tolerance_ms)
            if sample is None:
                missed.append(lidar.name)
            else:
                self._frames_of_sensor.setdefault(lidar.name, sample.frame)
                scans[lidar.name] = self._scan(lidar.name, sample)
        images = {}
        for cam in self.map.cameras:
            sample = self._nearest(cam.topic, sweep.stamp, cam.tolerance_ms)
            if sample is None:
                missed.append(cam.name)
                continue
            self._frames_of_sensor.setdefault(cam.name, sample.frame)
            kind, msg = sample.payload
            where = f"{self.where}: topic {cam.topic}"
            try:
                encoded: EncodedImage = (
                    compressed_image(msg, where)
                    if kind == COMPRESSED_IMAGE
                    else raw_image(msg, where)
                )
            except ConversionError as e:
                self._damaged = True  # the log ends here: no later sweep is assembled
                raise self._damage(sample.position, sample.log_time, e) from None
            images[cam.name] = CameraImage(
                encoded.data, encoded.encoding, encoded.width, encoded.height, sample.stamp
            )
        if missed:
            self.stats.misses.update(missed)
            return None
        if self._calibration is None:
            self._calibration = self._calibrate(ego, sweep.stamp)
        world_from_ego = self._pose(ego, sweep.stamp)
        boxes: Boxes | None
        if self.labels is not None:
            boxes = self._labelled(self._next_frame_id, scans)
        else:
            boxes = self._boxes(ego, sweep.stamp, scans) if self.map.boxes_topic else None
        frame = Frame(
            log_id=self.log_id,
            frame_id=self._next_frame_id,
            timestamp_ns=sweep.stamp,
            split=self.map.split,
            world_from_ego=world_from_ego,
            lidar=scans,
            camera=images,
            boxes=boxes,
        )
        self._next_frame_id += 1
        self.stats.frames += 1
        return frame

    def _scan(self, name: str, sample: _Sample) -> LidarScan:
        cloud: DecodedCloud = sample.payload
        ring = cloud.ring
        if ring is not None and len(ring):
            if name not in self._ring_flip:
                self._ring_flip[name] = _ring_descends(cloud)
            if self._ring_flip[name]:
                ring = (int(ring.max()) - ring).astype(np.int16)
        intensity = (
            cloud.intensity if cloud.intensity is not None else np.zeros(len(cloud), np.float32)
        )
        self._intensity_units.setdefault(name, cloud.intensity_units)
        axes = cloud.xyz.T
        # the cloud holds only finite points already (decode_cloud drops and counts the rest)
        scan = LidarScan(
            x=axes[0],
            y=axes[1],
            z=axes[2],
            intensity=intensity,
            ring=ring,
            azimuth_idx=cloud.azimuth_idx,
            timestamp_ns=sample.stamp,
            num_invalid_dropped=cloud.dropped,
            time_offset_ns=sweep_time_offsets(cloud.time, sample.stamp, axes[0], axes[1]),
        )
        self.stats.invalid_points += scan.num_invalid_dropped
        return scan

    def _pose(self, ego: str, stamp: int) -> np.ndarray:
        world = self.map.world_frame
        if world is None and not self.tf.has_dynamic_above(ego):
            self.stats.identity_poses = True
            return np.eye(4)
        world = world or self.tf.root(ego)
        try:
            return self.tf.lookup(world, ego, stamp)
        except LookupError as e:
            raise ConversionError(f"{self.where}: cannot find the ego pose ({e})") from None

    def _calibrate(self, ego: str, stamp: int) -> list[SensorCalibration]:
        calibrations = []

        def ego_from(frame: str, sensor: str) -> np.ndarray:
            try:
                return self.tf.lookup(ego, frame, stamp)
            except LookupError as e:
                raise ConversionError(
                    f"{self.where}: missing calibration of sensor {sensor!r}: no transform from "
                    f"its frame {frame!r} to the ego frame {ego!r} in /tf_static or /tf ({e})"
                ) from None

        for lidar in self.map.lidars:
            frame = self._frames_of_sensor[lidar.name]
            calibrations.append(
                SensorCalibration(
                    sensor=lidar.name,
                    kind="lidar",
                    ego_from_sensor=ego_from(frame, lidar.name),
                    model=lidar.topic,
                    intensity_units=self._intensity_units.get(lidar.name, "unknown"),
                )
            )
        for cam in self.map.cameras:
            if cam.name not in self._intrinsics:
                raise ConversionError(
                    f"{self.where}: missing calibration of camera {cam.name!r} ({cam.topic}): no "
                    f"sensor_msgs/CameraInfo on {cam.info_topic}; expected one before the first "
                    "frame (or name the right info_topic in the topic map, or drop the camera)"
                )
            info_frame, intr = self._intrinsics[cam.name]
            frame = info_frame or self._frames_of_sensor[cam.name]
            calibrations.append(
                SensorCalibration(
                    sensor=cam.name,
                    kind="camera",
                    ego_from_sensor=ego_from(frame, cam.name) @ intr.frame_from_camera,
                    model=cam.topic,
                    K=intr.K,
                    width=intr.width,
                    height=intr.height,
                    distortion_model=intr.distortion_model,
                    distortion=intr.distortion,
                )
            )
        return calibrations

    @property
    def calibration(self) -> list[SensorCalibration] | None:
        """Every sensor's calibration, known once the first frame is assembled."""
        return self._calibration

    def _boxes(self, ego: str, stamp: int, scans: dict[str, LidarScan]) -> Boxes:
        assert self.map.boxes_topic is not None
        sample = self._nearest(self.map.boxes_topic, stamp, self.map.reference.tolerance_ms)
        if sample is None:
            return Boxes.empty()
        marker: MarkerBoxes = sample.payload
        if len(marker.centres) == 0:
            return Boxes.empty()
        try:
            ego_from_marker = self.tf.lookup(ego, marker.frame, stamp)
        except LookupError as e:
            raise ConversionError(f"{self.where}: topic {self.map.boxes_topic}: {e}") from None
        centres = transform_points(ego_from_marker, marker.centres)
        rotations = ego_from_marker[:3, :3] @ marker.rotations  # (N, 3, 3), ego frame
        yaw = np.arctan2(rotations[:, 1, 0], rotations[:, 0, 0])
        return self._counted(marker.track_id, marker.category, centres, marker.dims, yaw, scans)

    def _labelled(self, frame: int, scans: dict[str, LidarScan]) -> Boxes:
        assert self.labels is not None
        boxes = self.labels.get(frame)
        if boxes is None or len(boxes) == 0:
            return Boxes.empty()
        return self._counted(
            boxes.track_id, boxes.category, boxes.centres, boxes.dims, boxes.yaw, scans
        )

    def _counted(
        self,
        track_id: np.ndarray,
        category: np.ndarray,
        centres: np.ndarray,
        dims: np.ndarray,
        yaw: np.ndarray,
        scans: dict[str, LidarScan],
    ) -> Boxes:
        """Boxes (ego frame: (N, 3) centres, (N, 3) length/width/height, (N,) yaw) with their
        points counted in each sweep."""
        assert self._calibration is not None
        ego_from_sensor = {c.sensor: c.ego_from_sensor for c in self._calibration}
        # each point is mapped to the ego frame inside the counter: no float64 copy of sweeps
        counts = {
            name: count_points_in_boxes_xyz(
                scan.x,
                scan.y,
                scan.z,
                centres,
                dims,
                yaw,
                boxes_from_points=ego_from_sensor[name],
            )
            for name, scan in scans.items()
        }
        return Boxes.create(
            track_id, category, centres, dims, yaw, num_lidar_points_by_sensor=counts
        )


def _ring_descends(cloud: DecodedCloud) -> bool:
    """Whether the driver numbered rings from the top beam down (Ouster) rather than up."""
    assert cloud.ring is not None
    elevation = np.arctan2(cloud.xyz[:, 2], np.hypot(cloud.xyz[:, 0], cloud.xyz[:, 1]))
    lo, hi = int(cloud.ring.min()), int(cloud.ring.max())
    if lo == hi:
        return False
    low = np.nanmedian(elevation[cloud.ring == lo])
    high = np.nanmedian(elevation[cloud.ring == hi])
    return bool(low > high)

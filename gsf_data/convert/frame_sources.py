"""Which reader gives the frames of a planned input: the frame assembler over a message log's
messages (MCAP, ROS 1/2 bags), or a dataset reader of its own layout (KITTI, nuScenes/Lyft
devkit tables, Argoverse 2, PCD/.bin scans). Each reader yields (frame, calibration) in
order and raises CorruptInputError after the frames it could assemble before the damage."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.frames import FrameAssembler
from gsf_data.convert.input_plan import InputPlan, open_source
from gsf_data.convert.labels import labels_by_frame
from gsf_data.store.frame import Frame
from gsf_data.store.sensor_calibration import SensorCalibration


def _log_frames(
    plan: InputPlan, stats_out: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, its log's calibration) of a message log, in order; raises CorruptInputError
    after yielding the frames assembled from the messages before the bad record."""
    assert plan.topic_map is not None
    source = open_source(Path(plan.path), plan.kind)
    labels = None if plan.labels is None else labels_by_frame(plan.labels, plan.log_id)
    assembler = FrameAssembler(plan.topic_map, plan.log_id, plan.path, labels)
    stats_out["assembler"] = assembler
    wanted = plan.topic_map.topics()
    try:
        for message in source.messages(wanted):
            for frame in assembler.feed(message):
                assert assembler.calibration is not None
                yield frame, assembler.calibration
    except CorruptInputError:
        for frame in assembler.finish():
            assert assembler.calibration is not None
            yield frame, assembler.calibration
        raise
    for frame in assembler.finish():
        assert assembler.calibration is not None
        yield frame, assembler.calibration


def frames_of(
    plan: InputPlan, stats: dict[str, Any]
) -> Iterator[tuple[Frame, list[SensorCalibration]]]:
    """(frame, its log's calibration) of every frame of `plan`'s input, in order, from the
    reader of its kind; `stats` collects what the reader reports (the assembler of a message
    log, missing files, notes)."""
    if plan.kind == "kitti":
        from gsf_data.convert.sources.kitti import kitti_frames

        return kitti_frames(Path(plan.path))
    if plan.kind == "nuscenes":
        from gsf_data.convert.sources.devkit import devkit_frames

        return devkit_frames(Path(plan.path), stats)
    if plan.kind == "av2":
        from gsf_data.convert.sources.av2 import av2_frames

        return av2_frames(Path(plan.path), stats)
    if plan.kind == "pcd":
        from gsf_data.convert.sources.pcd import pcd_frames

        assert plan.sensor_file is not None
        return pcd_frames(Path(plan.path), plan.log_id, plan.sensor_file, stats)
    return _log_frames(plan, stats)

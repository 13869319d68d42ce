"""`gsf-data render`: frames of a dataset as pictures, optionally with a run's detections.

Boxes are styled by what they are (`styles`): ground truth green (grey where `valid` is
false), a run's detections orange; when the run has been scored (`gsf-eval report` writes
RUN/eval/matches.parquet), true positives, false positives, misses and ignored boxes are told
apart instead. Writes OUT/<log>_<frame_id>.png per frame, and with `gif` one animated
OUT/<log>_<first>-<last>.gif of them all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from gsf_data.errors import DatasetError
from gsf_data.jobs.output_paths import check_outside_inputs, dataset_inputs, output_directory
from gsf_data.progress import progress_bar
from gsf_data.render.animation import write_gif
from gsf_data.render.bev import BevGrid, BoxLayer
from gsf_data.render.frame_render import ColourBy, View, render_frame
from gsf_data.render.styles import Role
from gsf_data.store.atomic import atomic_path
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.frame import Frame
from gsf_data.store.frame_lookup import frame_positions, log_frame_indices
from gsf_data.store.manifest import file_sha256

MATCHES = Path("eval") / "matches.parquet"
# its schema metadata key: the sha256 of the predictions.parquet it scored (gsf_eval.outcomes
# writes it; gsf_data does not import gsf_eval)
PREDICTIONS_SHA256 = b"gsf.predictions_sha256"
PREDICTION_COLUMNS = [
    "log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw", "score",
]  # fmt: skip


@dataclass(eq=False)
class RunBoxes:
    """A run's detections (a pandas frame of predictions.parquet, indexed by row) and, where it
    was scored, RUN/eval/matches.parquet (columns log_id, frame_id, kind, index, status: a
    ground-truth box by its position among its frame's boxes, a detection by its row), None
    otherwise."""

    detections: pd.DataFrame
    matches: pd.DataFrame | None

    def __post_init__(self) -> None:
        # each frame's rows, found once: a frame's lookup must not scan the whole run
        self._rows = _rows_by_frame(self.detections)
        self._match_rows = None if self.matches is None else _rows_by_frame(self.matches)

    def check_covers(self, log_id: str, where: Path) -> None:
        """DatasetError naming the run's logs where it has detections but none of `log_id`
        (a run of another dataset or split would draw nothing, silently)."""
        if len(self.detections) and not any(key[0] == log_id for key in self._rows):
            logs = sorted({key[0] for key in self._rows})
            raise DatasetError(
                f"{where}: no detections of log {log_id!r} (it has detections of "
                f"{logs[:4]}{' ...' if len(logs) > 4 else ''}); expected the run of this "
                "dataset's log",
                field="run_dir",
            )

    def detections_of(self, key: tuple[str, int]) -> pd.DataFrame:
        rows: pd.DataFrame = self.detections.iloc[self._rows.get(key, [])]
        return rows

    def matches_of(self, key: tuple[str, int]) -> pd.DataFrame | None:
        if self.matches is None or self._match_rows is None:
            return None
        rows: pd.DataFrame = self.matches.iloc[self._match_rows.get(key, [])]
        return rows


def _rows_by_frame(table: pd.DataFrame) -> dict[tuple[str, int], list[int]]:
    rows: dict[tuple[str, int], list[int]] = {}
    logs = table["log_id"].astype(str).tolist()
    for i, (log, frame) in enumerate(zip(logs, table["frame_id"].tolist(), strict=True)):
        rows.setdefault((log, int(frame)), []).append(i)
    return rows


def render_dataset(
    dataset: Path | str,
    out: Path | str,
    *,
    log_id: str | None = None,
    frames: tuple[int, int] | None = None,
    predictions: Path | str | None = None,
    compare: Path | str | None = None,
    colour_by: ColourBy = "height",
    lidar: str | None = None,
    extent_m: float = 60.0,
    gif: bool = False,
    progress: bool = True,
) -> list[Path]:
    """Render frames [start, stop) by frame id of one log (the first log, frame 0, by
    default); returns the files written."""
    ds = Dataset.open(dataset)
    log = log_id if log_id is not None else ds.log_ids[0]
    if log not in ds.log_ids:
        raise DatasetError(f"{dataset}: no log {log!r}; logs: {list(ds.log_ids)}", field="log_id")
    span = frames or (0, 1)
    indices = log_frame_indices(ds, log, span)
    if not indices:
        have = [f for lg, f in frame_positions(ds) if lg == log]
        raise DatasetError(
            f"{dataset}: log {log!r} has no frames with ids in [{span[0]}, {span[1]}); it has "
            f"{min(have)} to {max(have)}",
            field="frames",
        )
    if lidar is not None and lidar not in ds.lidar_sensors:
        raise DatasetError(
            f"{dataset}: no LiDAR {lidar!r}; it has {list(ds.lidar_sensors)}", field="lidar"
        )
    other = Dataset.open(compare) if compare is not None else None
    check_outside_inputs(
        out, [*dataset_inputs(ds), *dataset_inputs(other), ("run directory", predictions)]
    )
    twins = frame_positions(other) if other is not None else {}
    run = run_boxes(Path(predictions)) if predictions is not None else None
    if run is not None and predictions is not None:
        run.check_covers(log, Path(predictions) / "predictions.parquet")
    grid = BevGrid(extent_m=extent_m)
    written, pictures = [], []
    with output_directory(out) as folder:
        for index in progress_bar(indices, desc="render", unit="frame", enabled=progress):
            frame = ds.frame(index)
            views = [View(frame, frame_layers(frame, run), str(dataset), lidar)]
            if other is not None:
                views.insert(0, _twin_view(other, twins, frame, str(compare), lidar))
            title = f"{dataset}  log {log}  frame {frame.frame_id}"
            picture = render_frame(views, title=title, colour_by=colour_by, grid=grid)
            path = folder / f"{log}_{frame.frame_id:06d}.png"
            with atomic_path(path) as tmp:
                picture.save(tmp, format="png")
            written.append(path)
            pictures.append(picture)
        if gif and pictures:
            first = ds.frame(indices[0], components=[])
            last = ds.frame(indices[-1], components=[])
            gif_path = folder / f"{log}_{first.frame_id}-{last.frame_id}.gif"
            written.append(write_gif(pictures, gif_path))
    return written


def _twin_view(
    other: Dataset, twins: dict[tuple[str, int], int], frame: Frame, name: str, lidar: str | None
) -> View:
    """The view of `frame`'s twin in the compared dataset `other` (named `name`)."""
    if (frame.log_id, frame.frame_id) not in twins:
        raise DatasetError(
            f"{name}: no frame ({frame.log_id!r}, {frame.frame_id}) to compare with; "
            "expected the dataset the rendered one was derived from (or one with the "
            "same frames)",
            field="compare",
        )
    twin = other.frame(twins[(frame.log_id, frame.frame_id)])
    return View(twin, frame_layers(twin, None), name, lidar)


def frame_layers(frame: Frame, run: RunBoxes | None) -> list[BoxLayer]:
    """The frame's ground truth and the run's detections of it, in their roles."""
    boxes = frame.boxes if frame.boxes is not None else Boxes.empty()
    valid = boxes.valid if boxes.valid is not None else np.ones(len(boxes), dtype=bool)
    gt_roles = np.where(valid, "ground_truth", "ignored").astype(object)
    gt_labels = np.array(
        [f"{c} {t}" for c, t in zip(boxes.category, boxes.track_id, strict=True)], dtype=object
    )
    layers: list[BoxLayer] = []
    if run is None:
        return _layers(boxes, gt_roles, gt_labels)
    key = (frame.log_id, frame.frame_id)
    mine = run.detections_of(key)
    predicted = Boxes.create(
        np.array([f"pred-{r}" for r in mine.index], dtype=object),
        mine["category"].astype(str).to_numpy(dtype=object),
        mine[["x", "y", "z"]].to_numpy(np.float64),
        mine[["length", "width", "height"]].to_numpy(np.float64),
        mine["yaw"].to_numpy(np.float64),
    )
    pred_roles = np.full(len(mine), "prediction", dtype=object)
    here = run.matches_of(key)
    if here is not None:
        scored = here[here["kind"] == "detection"]
        by_row = dict(zip(scored["index"], scored["status"].astype(str), strict=True))
        pred_roles = np.array([by_row.get(r, "prediction") for r in mine.index], dtype=object)
        truth = here[here["kind"] == "ground_truth"]
        by_index = dict(zip(truth["index"], truth["status"].astype(str), strict=True))
        gt_roles = np.array(
            [by_index.get(i, role) for i, role in enumerate(gt_roles)], dtype=object
        )
    pred_labels = np.array(
        [f"{c} {v:.2f}" for c, v in zip(mine["category"], mine["score"], strict=True)], dtype=object
    )
    layers += _layers(boxes, gt_roles, gt_labels)
    layers += _layers(predicted, pred_roles, pred_labels)
    return layers


def _layers(boxes: Boxes, roles: np.ndarray, labels: np.ndarray) -> list[BoxLayer]:
    out = []
    for role in dict.fromkeys(roles.tolist()):
        role_: Role = role
        chosen = roles == role
        out.append(BoxLayer(boxes.select(chosen), role_, tuple(labels[chosen].tolist())))
    return out


def run_boxes(run_dir: Path) -> RunBoxes:
    path = run_dir / "predictions.parquet"
    if not path.is_file():
        problem = "is a directory" if path.is_dir() else "not found"
        raise DatasetError(
            f"{path}: {problem}; expected the run's detections, a Parquet file", field="run_dir"
        )
    try:
        table = pq.read_table(path, columns=PREDICTION_COLUMNS, page_checksum_verification=True)
    except (OSError, ValueError) as e:
        raise DatasetError(
            f"{path}: cannot read the detections ({e}); expected columns {PREDICTION_COLUMNS}"
        ) from None
    matches = None
    if (run_dir / MATCHES).is_file():
        scored = pq.read_table(run_dir / MATCHES, page_checksum_verification=True)
        recorded = (scored.schema.metadata or {}).get(PREDICTIONS_SHA256)
        if recorded is not None and recorded.decode() != file_sha256(path):
            raise DatasetError(
                f"{run_dir / MATCHES}: scored another {path.name} than {path} holds now (the "
                "run was predicted again since); expected the report of these detections "
                f"(run gsf-eval report {run_dir} again, or remove {run_dir / 'eval'})",
                field="run_dir",
            )
        matches = scored.to_pandas()
    return RunBoxes(detections=table.to_pandas(), matches=matches)

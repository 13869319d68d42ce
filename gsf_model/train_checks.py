"""What `gsf-model train` checks before its first step and at each step, and what run.json
says when a run ends early.

A run that would fail only after training (no eval split to predict on, a split smaller than
one batch) is refused up front with an error naming the dataset and the split, so no
checkpoint is written and run.json is never left claiming a training that cannot finish. A
run that fails or is interrupted once it has started leaves run.json at status "stopped" with
the step it reached and the reason in "error" (`stopped_record`), never at "training". A
step whose loss is NaN or infinite ends the run there (`check_finite_loss`): a diverged run
would otherwise go on writing NaN weights into its checkpoints and predictions. An encoder
that enlarges a dataset's camera images to its image_size trains on detail that is not there
(and, for stereo, on disparities no finer than the native images'): `upsampling_warnings`
names each such camera once, before the first step.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch

from gsf_data.errors import GsfError
from gsf_data.store.dataset import Dataset
from gsf_eval.run_dir import RunStatus
from gsf_model.config import TrainSettings
from gsf_model.encoders.base import EncoderInput
from gsf_model.encoders.camera_input import CameraImagesInput


def _splits(dataset: Dataset) -> str:
    """'train: 2 frames, val: 2 frames' (or 'none')."""
    found = dataset.splits
    return ", ".join(f"{k}: {v} frames" for k, v in sorted(found.items())) or "none"


def check_training_inputs(
    settings: TrainSettings, dataset: Dataset, *, world: int, predict: bool
) -> None:
    """Refuse, before anything is written, a run that cannot finish on `dataset`.

    The train split must hold at least one batch (settings.batch_size) per rank of `world`;
    the selection split must hold frames when validation (val_every > 0) needs it, and the
    eval split when the final predictions (`predict`) do. Raises GsfError naming the dataset,
    the split and its field.
    """
    splits = dataset.splits
    frames = splits.get(settings.train_split, 0)
    if frames == 0:
        raise GsfError(
            f"{dataset.root}: no frames in split {settings.train_split!r} to train on "
            f"(splits: {_splits(dataset)}); expected a dataset with that split, or the "
            "config's train.train_split naming one it has",
            field="train_split",
        )
    per_rank = frames // world if world > 1 else frames
    if per_rank < settings.batch_size:
        raise GsfError(
            f"{dataset.root}: split {settings.train_split!r} has {frames} frames, fewer than "
            f"one batch of {settings.batch_size} per rank ({world} ranks); expected a smaller "
            "batch size or more frames",
            field="batch_size",
        )
    wanted = (
        (
            "selection_split",
            settings.selection_split,
            settings.val_every > 0,
            "validation (train.val_every > 0), which chooses best.pt,",
            "a run without validation (train.val_every = 0)",
        ),
        (
            "eval_split",
            settings.eval_split,
            predict,
            "the final predictions",
            "a run without final predictions",
        ),
    )
    for field, split, needed, what, instead in wanted:
        if needed and splits.get(split, 0) == 0:
            raise GsfError(
                f"{dataset.root}: no frames in split {split!r} (splits: {_splits(dataset)}), "
                f"which {what} need; expected a dataset with that split (gsf-data synth deals "
                f"3 or more logs to train, val and test), another train.{field}, or {instead}",
                field=field,
            )


def upsampling_warnings(inputs: Mapping[str, EncoderInput], dataset: Dataset) -> Iterator[str]:
    """One `warning:` line per (encoder, camera) whose images, in some log of `dataset` (its
    calibration's width and height), are smaller than the encoder's image_size in either
    dimension. inputs: the model's encoder inputs by encoder name."""
    for name, encoder_input in inputs.items():
        if not isinstance(encoder_input, CameraImagesInput) or encoder_input.image_size is None:
            continue
        width, height = encoder_input.image_size
        smaller: dict[str, tuple[int, int]] = {}
        for log_id in dataset.log_ids:
            calibration = dataset.calibration(log_id)
            for camera in encoder_input.cameras:
                known = calibration.get(camera)
                if known is None or known.width is None or known.height is None:
                    continue
                if known.width < width or known.height < height:
                    smaller.setdefault(camera, (known.width, known.height))
        for camera, (w, h) in smaller.items():
            yield (
                f"warning: {dataset.root}: encoder {name!r} enlarges the {w}x{h} images of "
                f"camera {camera!r} to {width}x{height}, which adds no detail (nor finer stereo "
                f"disparity); expected images at least that large (e.g. gsf-data synth "
                f"--image-size {width}x{height}) or a smaller image_size"
            )


def describe_stop(error: BaseException) -> str:
    """Why a run ended early, for run.json's "error": "interrupted", a user error's own
    message, or the unexpected exception's type and message."""
    if isinstance(error, KeyboardInterrupt):
        return "interrupted"
    if isinstance(error, GsfError):
        return str(error)
    return f"{type(error).__name__}: {error}"


def stopped_record(
    content: Mapping[str, Any], run: Path, step: int, total_steps: int, error: BaseException
) -> dict[str, Any]:
    """run.json's fields of a run that ended early on `error` after `step` steps: `content`
    (the run's fields) at status "stopped" when interrupted, "failed" for any other error
    (either resumes with the same settings from checkpoints/last.pt), with step, total_steps
    and the reason; its "checkpoint" only when that file exists (a run stopped before its
    first checkpoint has no weights to name)."""
    status: RunStatus = "stopped" if isinstance(error, KeyboardInterrupt) else "failed"
    record = {**content, "status": status, "step": step, "total_steps": total_steps}
    if not (run / str(record.get("checkpoint", ""))).is_file():
        record.pop("checkpoint", None)
    return {**record, "error": describe_stop(error)}


def check_finite_loss(losses: Mapping[str, torch.Tensor], step: int) -> None:
    """Raise GsfError naming `step` and every loss term unless the total loss is finite."""
    if bool(torch.isfinite(losses["total"])):
        return
    terms = ", ".join(f"{name} {float(value.detach()):.4g}" for name, value in losses.items())
    raise GsfError(
        f"step {step}: the loss is not finite ({terms}); expected finite losses (lower "
        "train.lr, set train.grad_clip, or check the data's boxes and points)"
    )

"""`gsf-model train`: Adam + OneCycle, seeded, resumable, optionally distributed (torchrun).

Checkpoints (checkpoints/last.pt every `checkpoint_every` steps and at each epoch end,
best.pt at the lowest validation loss) hold everything the next step depends on: weights and
batch-norm statistics, Adam moments, the LR schedule and the step. Batches are a pure function
of (seed, epoch, step), so a resumed run computes the same next-step loss as one that never
stopped. Under torchrun (WORLD_SIZE > 1) the network is wrapped in DistributedDataParallel
(gloo on CPU, nccl on GPU); rank 0 alone writes the run directory.

The steps of `train`, in order: `start_distributed` (distributed.py), then, holding the run
directory's writer lock (`output_lock`, as dataset jobs hold theirs: a second writer fails at
once naming the first), `check_training_inputs` (train_checks.py: the splits a run needs,
before anything is written), `_prepare` (network, batches, optimizer), `_resume`,
`_open_run_dir`, `_train_until` (`_run_epoch`, each step `_train_step`, and at checkpoints
`_validate_and_save`), `_final_predictions`, the final run.json, and `end_distributed`. The
settings come from the config's [train] table (`TrainSettings`). A run that fails or is
interrupted after `_open_run_dir` leaves run.json at status "stopped" with the step reached and
the reason (`train_checks.stopped_record`).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from gsf_data.errors import GsfError
from gsf_data.jobs.output_lock import output_lock
from gsf_data.progress import labelled, progress_bar
from gsf_data.store.dataset import Dataset
from gsf_eval.run_dir import (
    BEST_CHECKPOINT,
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT,
    METRICS,
    RunJson,
    RunStatus,
)
from gsf_model.config import ModelConfig, TrainSettings
from gsf_model.data import EpochSampler, FrameSamples, make_loader, to_device
from gsf_model.distributed import Distributed, end_distributed, start_distributed
from gsf_model.model import GSFModel
from gsf_model.predict import run_inference
from gsf_model.run_dir import (
    DATASET_SHA256,
    atomic_torch_save,
    check_same_run,
    check_train_output,
    dataset_sha256,
    write_predictions,
    write_run_json,
)
from gsf_model.train_checks import (
    check_finite_loss,
    check_training_inputs,
    stopped_record,
    upsampling_warnings,
)
from gsf_model.training_log import TENSORBOARD_DIR, TrainingLog

__all__ = ["TrainResult", "TrainSettings", "train", "validate"]


@dataclass
class TrainResult:
    """run: the run directory; step: steps done; losses: total loss of each step this call ran
    (this rank's); parameters: the final flattened parameters (for cross-rank checks)."""

    run: Path
    step: int
    losses: list[float] = field(default_factory=list)
    parameters: torch.Tensor | None = None
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class TrainState:
    """Where training stands, saved in every checkpoint. step: global steps done; best_val:
    the lowest validation loss so far; train_s: seconds spent in training steps before
    `since` (checkpoints and validation excluded); since: perf_counter of the last resume."""

    step: int = 0
    best_val: float = math.inf
    train_s: float = 0.0
    since: float = field(default_factory=time.perf_counter)

    def elapsed(self) -> float:
        """Training seconds up to now."""
        return self.train_s + time.perf_counter() - self.since

    def pause(self) -> None:
        """Stop the clock (before checkpoints and validation)."""
        self.train_s, self.since = self.elapsed(), time.perf_counter()

    def resume(self) -> None:
        """Restart the clock."""
        self.since = time.perf_counter()


@dataclass
class _Job:
    """Everything one `train` call works with.

    network: the GSFModel itself (losses, state dicts, parameters, inference); trainable:
    what training forward passes go through, the network or its DDP wrapper; dataset_sha256:
    the dataset's identity at the start (`run_dir.dataset_sha256`), saved in every checkpoint.
    """

    config: ModelConfig
    settings: TrainSettings
    run: Path
    dataset: Dataset
    place: Distributed
    network: GSFModel
    trainable: nn.Module
    samples: FrameSamples
    sampler: EpochSampler
    val_samples: FrameSamples | None
    steps_per_epoch: int
    total_steps: int
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.OneCycleLR
    dataset_sha256: str
    state: TrainState = field(default_factory=TrainState)
    log: TrainingLog = field(init=False)

    def __post_init__(self) -> None:
        board = self.run / TENSORBOARD_DIR if self.settings.tensorboard else None
        self.log = TrainingLog(self.run / METRICS, board)

    @property
    def checkpoints(self) -> Path:
        return self.run / CHECKPOINTS_DIR


def train(
    config: ModelConfig,
    data: Path | str,
    out: Path | str,
    *,
    epochs: int | None = None,
    batch_size: int | None = None,
    resume: bool = False,
    max_steps: int | None = None,
    num_workers: int | None = None,
    progress: bool = True,
    predict: bool = True,
) -> TrainResult:
    """Train `config` on `data`'s train split into run directory `out`.

    epochs, batch_size, num_workers: override the config's [train] settings (None: keep).
    max_steps: stop after this global step (the schedule still spans all epochs), e.g. to
    split a run over sessions. progress: show a progress bar. predict: at the end, write
    predictions on the eval split.
    """
    config = config.with_train(epochs=epochs, batch_size=batch_size, num_workers=num_workers)
    if config.train.threads > 0:
        torch.set_num_threads(config.train.threads)
    place = start_distributed()
    dataset = Dataset.open(data)
    check_train_output(Path(out), dataset)
    # one writer per run directory, as per dataset: a second train into `out` fails at once
    with output_lock(out) if place.writes else contextlib.nullcontext():
        return _train(config, dataset, Path(out), place, resume, max_steps, progress, predict)


def _train(
    config: ModelConfig, dataset: Dataset, out: Path, place: Distributed, resume: bool,
    max_steps: int | None, progress: bool, predict: bool,
) -> TrainResult:  # fmt: skip
    """`train`'s work, under the run directory's lock."""
    check_training_inputs(config.train, dataset, world=place.world, predict=predict)
    job = _prepare(config, dataset, out, place)
    if place.writes:
        for warning in upsampling_warnings(job.network.encoder_inputs(), dataset):
            print(labelled(warning), file=sys.stderr)
    _resume(job, resume)
    _open_run_dir(job)
    stop = job.total_steps if max_steps is None else min(job.total_steps, max_steps)
    try:
        losses = _train_until(job, stop, progress)
        job.log.close()
        timings = {"train_s": job.state.train_s}
        if place.writes and predict:
            timings.update(_final_predictions(job, progress))
    except BaseException as error:
        # run.json must not stay at "training" (nor name weights that were never written)
        if place.writes:
            content = _run_content(job, "stopped", {"train_s": job.state.elapsed()})
            write_run_json(
                job.run, stopped_record(content, job.run, job.state.step, job.total_steps, error)
            )
        raise
    if place.writes:
        status: RunStatus = "done" if job.state.step >= job.total_steps else "stopped"
        content = _run_content(job, status, timings)
        write_run_json(job.run, {**content, "step": job.state.step, "total_steps": job.total_steps})
    parameters = torch.cat([p.detach().reshape(-1).cpu() for p in job.network.parameters()])
    end_distributed(place)
    return TrainResult(job.run, job.state.step, losses, parameters, timings)


def _prepare(config: ModelConfig, dataset: Dataset, run: Path, place: Distributed) -> _Job:
    """The seeded network (DDP-wrapped when world > 1), the training batches, the optimizer
    and its OneCycle schedule, and the validation samples (None when not validating)."""
    settings = config.train
    torch.manual_seed(settings.seed)
    network = GSFModel.from_config(config).to(place.device)
    trainable: nn.Module = DistributedDataParallel(network) if place.world > 1 else network
    samples = _samples(network, dataset, settings.train_split)
    sampler = EpochSampler(len(samples), settings.seed, True, place.rank, place.world)
    # at least 1: check_training_inputs refused splits smaller than a batch per rank
    steps_per_epoch = len(sampler) // settings.batch_size
    total_steps = settings.epochs * steps_per_epoch
    optimizer = torch.optim.Adam(
        network.parameters(), lr=settings.lr, weight_decay=settings.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=settings.lr, total_steps=total_steps, pct_start=settings.pct_start
    )
    # check_training_inputs made sure the selection split has frames when validating
    validating = settings.val_every > 0
    return _Job(
        config=config,
        settings=settings,
        run=run,
        dataset=dataset,
        place=place,
        network=network,
        trainable=trainable,
        samples=samples,
        sampler=sampler,
        val_samples=(_samples(network, dataset, settings.selection_split) if validating else None),
        steps_per_epoch=steps_per_epoch,
        total_steps=total_steps,
        optimizer=optimizer,
        scheduler=scheduler,
        dataset_sha256=dataset_sha256(dataset.root),
    )


def _samples(network: GSFModel, dataset: Dataset, split: str) -> FrameSamples:
    """The network's inputs and targets of every frame of `split`."""
    indices = dataset.frame_indices(split)
    return FrameSamples(dataset, indices, network.encoder_inputs(), network.head_targets())


def _resume(job: _Job, resume: bool) -> None:
    """Continue from checkpoints/last.pt when asked to (and it exists); refuse to start over
    a run directory that holds another run's checkpoints."""
    last = job.checkpoints / LAST_CHECKPOINT
    if resume and last.exists():
        _load_checkpoint(job, last)
    elif resume and job.place.writes:
        print(labelled(f"no checkpoint in {job.checkpoints}; starting from scratch"))
    elif any(job.checkpoints.glob("*.pt")):
        raise GsfError(
            f"{job.checkpoints}: holds checkpoints of an earlier run; expected a new run "
            "directory, or to resume that run (train.resume)"
        )


def _load_checkpoint(job: _Job, path: Path) -> None:
    """Weights, optimizer, schedule and TrainState from a checkpoint of the same schedule."""
    saved = torch.load(path, map_location=job.place.device, weights_only=True)
    check_same_run(saved, job.config.raw, job.dataset.root, path, job.dataset_sha256)
    if saved["total_steps"] != job.total_steps:
        raise GsfError(
            f"{path}: trained for a {saved['total_steps']}-step schedule; this run asks for "
            f"{job.total_steps} ({job.settings.epochs} epochs x {job.steps_per_epoch} steps); "
            "resume with the same epochs and batch size"
        )
    job.network.load_state_dict(saved["model"])
    job.optimizer.load_state_dict(saved["optimizer"])
    job.scheduler.load_state_dict(saved["scheduler"])
    job.state = TrainState(saved["step"], saved["best_val"], saved["train_s"])


def _save_checkpoint(job: _Job, name: str) -> None:
    """checkpoints/<name> (LAST_CHECKPOINT or BEST_CHECKPOINT), written by rank 0."""
    if not job.place.writes:
        return
    checkpoint = {
        "model": job.network.state_dict(),
        "optimizer": job.optimizer.state_dict(),
        "scheduler": job.scheduler.state_dict(),
        "step": job.state.step,
        "best_val": job.state.best_val,
        "train_s": job.state.train_s,
        "total_steps": job.total_steps,
        "config": job.config.raw,
        "dataset": str(job.dataset.root),
        DATASET_SHA256: job.dataset_sha256,
    }
    atomic_torch_save(checkpoint, job.checkpoints / name)


def _open_run_dir(job: _Job) -> None:
    """The run directory with metrics.jsonl cut back to the resumed step and run.json saying
    "training" (rank 0)."""
    if job.place.writes:
        job.run.mkdir(parents=True, exist_ok=True)
        job.log.truncate(job.state.step)
        write_run_json(job.run, _run_content(job, "training", {}))


def _train_until(job: _Job, stop: int, progress: bool) -> list[float]:
    """Train from the current step to global step `stop`; the total loss of every step."""
    losses: list[float] = []
    bar = progress_bar(
        total=stop,
        initial=job.state.step,
        desc="train",
        unit="step",
        enabled=progress and job.place.writes,
    )
    job.state.resume()
    while job.state.step < stop:
        losses += _run_epoch(job, stop, bar)
    bar.close()
    job.state.pause()
    return losses


def _run_epoch(job: _Job, stop: int, bar: Any) -> list[float]:
    """The rest of the current epoch (or up to step `stop`): a step per batch, logged to
    metrics.jsonl, and a checkpoint where one is due. The total loss of every step."""
    epoch, done = divmod(job.state.step, job.steps_per_epoch)
    settings = job.settings
    job.sampler.set_epoch(epoch, skip=done * settings.batch_size)
    loader = make_loader(job.samples, settings.batch_size, job.sampler, settings.num_workers, True)
    job.trainable.train()
    losses: list[float] = []
    for batch in loader:
        loss, lr = _train_step(job, to_device(batch, job.place.device))
        total = float(loss["total"].detach())
        losses.append(total)
        bar.update(1)
        bar.set_postfix(loss=f"{total:.3f}", epoch=epoch)
        if job.place.writes:
            terms = {k: float(v.detach()) for k, v in loss.items() if k != "total"}
            record = {"step": job.state.step, "epoch": epoch, "lr": lr, "loss": total}
            job.log.append({**record, "losses": terms, "time_s": job.state.elapsed()})
        step = job.state.step
        if step % settings.checkpoint_every == 0 or step % job.steps_per_epoch == 0 or step == stop:
            _validate_and_save(job, epoch)
        if step >= stop:
            break
    return losses


def _train_step(job: _Job, batch: dict[str, Any]) -> tuple[dict[str, torch.Tensor], float]:
    """One optimizer and schedule step on `batch`: the named losses and the learning rate the
    step used."""
    outputs = job.trainable(batch["inputs"])
    loss = job.network.losses(outputs, batch["targets"])
    check_finite_loss(loss, job.state.step + 1)
    job.optimizer.zero_grad(set_to_none=True)
    torch.autograd.backward(loss["total"])
    if job.settings.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(job.network.parameters(), job.settings.grad_clip)
    lr = float(job.scheduler.get_last_lr()[0])
    job.optimizer.step()
    job.scheduler.step()
    job.state.step += 1
    return loss, lr


def _validate_and_save(job: _Job, epoch: int) -> None:
    """A checkpoint, off the training clock: at the end of every val_every-th epoch (and of
    the schedule) a validation pass first, logged, with best.pt when it is the best yet; then
    last.pt. Rank 0 alone validates and saves."""
    state, settings = job.state, job.settings
    state.pause()
    validating = (
        job.val_samples is not None
        and job.place.writes
        and state.step % job.steps_per_epoch == 0
        and ((epoch + 1) % settings.val_every == 0 or state.step == job.total_steps)
    )
    if validating and job.val_samples is not None:
        val = validate(
            job.network,
            job.val_samples,
            settings.batch_size,
            settings.num_workers,
            job.place.device,
        )
        job.log.append({"step": state.step, "epoch": epoch, **val})
        if val["val_loss"] < state.best_val:
            state.best_val = val["val_loss"]
            _save_checkpoint(job, BEST_CHECKPOINT)
    _save_checkpoint(job, LAST_CHECKPOINT)
    state.resume()


def _final_predictions(job: _Job, progress: bool) -> dict[str, Any]:
    """predictions.parquet on the eval split with the best checkpoint's weights (the final
    ones when no validation ran); the inference timings."""
    best = job.checkpoints / BEST_CHECKPOINT
    if best.exists():
        saved = torch.load(best, map_location=job.place.device, weights_only=True)
        job.network.load_state_dict(saved["model"])
    table, timings = run_inference(
        job.network,
        job.dataset,
        job.settings.eval_split,
        job.place.device,
        job.settings.num_workers,
        progress,
    )
    write_predictions(job.run, table)
    return timings


@torch.no_grad()
def validate(
    model: GSFModel,
    samples: FrameSamples,
    batch_size: int,
    num_workers: int,
    device: torch.device,
) -> dict[str, Any]:
    """Mean losses over `samples` in eval mode: {"val_loss", "val_losses": {term: mean}}."""
    was_training = model.training
    model.eval()
    loader = make_loader(
        samples, batch_size, EpochSampler(len(samples), 0, False), num_workers, False
    )
    sums: dict[str, float] = {}
    count = 0
    for batch in loader:
        batch = to_device(batch, device)
        loss = model.losses(model(batch["inputs"]), batch["targets"])
        n = len(batch["keys"])
        for k, v in loss.items():
            sums[k] = sums.get(k, 0.0) + float(v) * n
        count += n
    model.train(was_training)
    means = {k: v / max(count, 1) for k, v in sums.items()}
    return {"val_loss": means.pop("total"), "val_losses": means}


def _run_content(job: _Job, status: RunStatus, timings: dict[str, Any]) -> RunJson:
    """run.json's fields of a training run (write_run_json adds the header and versions)."""
    settings, config = job.settings, job.config
    return {
        "kind": "train",
        "name": config.name,
        "status": status,
        "config": config.raw,
        "config_name": config.name,
        "config_source": config.source,
        "train_settings": settings.as_table(),
        "dataset": str(job.dataset.root),
        "split": settings.eval_split,
        "train_split": settings.train_split,
        "selection_split": settings.selection_split if job.val_samples is not None else None,
        "seed": settings.seed,
        "classes": list(config.classes),
        "checkpoint": f"{CHECKPOINTS_DIR}/{_weights_checkpoint(job, status)}",
        "timings": timings,
    }


def _weights_checkpoint(job: _Job, status: RunStatus) -> str:
    """The checkpoint whose weights the run's predictions use: best.pt once validation wrote
    it (while training: when validation is due to), else last.pt (the final weights)."""
    if (job.checkpoints / BEST_CHECKPOINT).exists():
        return BEST_CHECKPOINT
    due = status == "training" and job.val_samples is not None
    return BEST_CHECKPOINT if due else LAST_CHECKPOINT

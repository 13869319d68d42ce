"""Training/inference batches from a gsf dataset: per-frame preparation in DataLoader workers,
collation of variable-size point clouds (voxels concatenated with a sample index).

The sample order of an epoch is a pure function of (seed, epoch), split across ranks, so a run
resumed mid-epoch or run on several processes sees exactly the batches it would have seen.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from gsf_data.errors import GsfError
from gsf_data.jobs.worker_threads import single_threaded
from gsf_data.store.dataset import Dataset
from gsf_model.encoders import EncoderInput
from gsf_model.heads import HeadTargets


@dataclass(frozen=True)
class SampleError:
    """A user error (a damaged shard, a bad value) met while preparing a sample, carried to
    the main process as data: raised in a DataLoader worker it would arrive as torch's
    wrapper, whose message is the worker's whole traceback. `FrameLoader` raises it."""

    error: GsfError


class FrameSamples(torch.utils.data.Dataset[Any]):
    """Prepared encoder inputs (and head targets, when given) of some frames of a dataset.

    indices: (K,) global frame indices. Item k is {"key": (log_id, frame_id), "inputs":
    {encoder: arrays}, "targets": {head: arrays}}.
    """

    def __init__(
        self,
        dataset: Dataset,
        indices: np.ndarray,
        inputs: Mapping[str, EncoderInput],
        targets: Mapping[str, HeadTargets] | None = None,
    ) -> None:
        self.dataset = dataset
        self.indices = np.asarray(indices, dtype=np.int64)
        self.inputs = dict(inputs)
        self.targets = dict(targets or {})
        parts: list[EncoderInput | HeadTargets] = [*self.inputs.values(), *self.targets.values()]
        wanted = {c for p in parts for c in p.components}
        missing = sorted(wanted - set(dataset.components))
        if missing:
            raise ValueError(
                f"{dataset.root}: the model needs components {missing}, which the dataset lacks "
                f"(it has {list(dataset.components)}); pick a config whose sensors it has"
            )
        self.components = sorted(wanted)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> dict[str, Any] | SampleError:
        try:
            frame = self.dataset.frame(int(self.indices[k]), components=self.components)
            return {
                "key": (frame.log_id, frame.frame_id),
                "inputs": {name: p.prepare(frame) for name, p in self.inputs.items()},
                "targets": {name: t.prepare(frame) for name, t in self.targets.items()},
            }
        except GsfError as e:
            return SampleError(e)


class Collate:
    """Batches FrameSamples items: {"keys": [(log_id, frame_id)], "inputs": {encoder: tensors},
    "targets": {head: tensors}}."""

    def __init__(
        self, inputs: Mapping[str, EncoderInput], targets: Mapping[str, HeadTargets] | None = None
    ) -> None:
        self.inputs = dict(inputs)
        self.targets = dict(targets or {})

    def __call__(self, samples: Sequence[Mapping[str, Any] | SampleError]) -> Any:
        failed = [s for s in samples if isinstance(s, SampleError)]
        if failed:
            return failed[0]
        prepared = [s for s in samples if not isinstance(s, SampleError)]
        return self._batch(prepared)

    def _batch(self, samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        return {
            "keys": [s["key"] for s in samples],
            "inputs": {
                n: p.collate([s["inputs"][n] for s in samples]) for n, p in self.inputs.items()
            },
            "targets": {
                n: t.collate([s["targets"][n] for s in samples]) for n, t in self.targets.items()
            },
        }


class EpochSampler(Sampler[int]):
    """Shuffled (or ordered) sample positions of one epoch for one rank.

    The permutation comes from (seed, epoch); rank r of W takes every W-th position of the
    first W * floor(K / W), so every rank has as many samples. skip: positions of this rank
    already consumed (a resumed epoch).
    """

    def __init__(self, size: int, seed: int, shuffle: bool, rank: int = 0, world: int = 1) -> None:
        self.size = size
        self.seed = seed
        self.shuffle = shuffle
        self.rank = rank
        self.world = world
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch = epoch
        self.skip = skip

    def positions(self) -> np.ndarray:
        order = (
            np.random.default_rng([self.seed, self.epoch]).permutation(self.size)
            if self.shuffle
            else np.arange(self.size)
        )
        per_rank = self.size // self.world if self.world > 1 else self.size
        return order[self.rank : per_rank * self.world : self.world][self.skip :]

    def __iter__(self) -> Iterator[int]:
        return iter(int(i) for i in self.positions())

    def __len__(self) -> int:
        return len(self.positions())


def worker_init(worker_id: int) -> None:
    # two busy cores: a worker using more than one thread only fights the training process
    torch.set_num_threads(1)
    single_threaded()  # numba's and numpy's BLAS pools


class FrameLoader(DataLoader[Any]):
    """A DataLoader of `Collate` batches that raises a sample's `SampleError` as the user
    error it carries, in the main process, whichever worker met it."""

    def __iter__(self) -> Iterator[dict[str, Any]]:  # type: ignore[override]
        for batch in super().__iter__():
            if isinstance(batch, SampleError):
                raise batch.error
            yield batch


def make_loader(
    samples: FrameSamples,
    batch_size: int,
    sampler: Sampler[int],
    num_workers: int,
    drop_last: bool,
) -> FrameLoader:
    return FrameLoader(
        samples,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=Collate(samples.inputs, samples.targets),
        worker_init_fn=worker_init,
        drop_last=drop_last,
        persistent_workers=False,
        prefetch_factor=4 if num_workers > 0 else None,
    )


def to_device(batch: Any, device: torch.device) -> Any:
    """The batch with every tensor moved to `device` (other values unchanged)."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, Mapping):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, list):
        return [to_device(v, device) for v in batch]
    return batch


def open_dataset(path: Path | str) -> Dataset:
    return Dataset.open(path)

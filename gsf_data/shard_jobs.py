"""Running one job per shard, serially or in worker processes, with a progress bar.

Every dataset-writing command (synth, simulate-lidar, visibility, convert) commits its output
shard by shard; this module is the one place that decides how those shard jobs are scheduled.
Jobs must be deterministic functions of their shard, so the output never depends on `workers`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import TypeVar

import numba
from tqdm import tqdm

T = TypeVar("T")


def _single_threaded() -> None:
    # shard jobs already run side by side; nested numba threads would only contend for cores
    numba.set_num_threads(1)


def run_shard_jobs(
    job: Callable[[int], object],
    shards: Sequence[int],
    *,
    workers: int = 1,
    desc: str = "shards",
    progress: bool = True,
) -> None:
    """Call `job(shard)` for every shard index; with workers > 1 in spawned processes.

    `job` must be picklable (a module-level function or a functools.partial of one). The first
    job that raises stops the run and its exception propagates; shards already committed stay.
    """
    bar = tqdm(total=len(shards), unit="shard", desc=desc, disable=not progress)
    with bar:
        results: dict[int, T] = {}
        if workers <= 1 or len(shards) <= 1:
            for shard in shards:
                results[shard] = job(shard)
                bar.update(1)
            return results
        # open3d and numba hold threads and native state that must not be forked
        context = get_context("spawn")
        with ProcessPoolExecutor(
            min(workers, len(shards)), mp_context=context, initializer=_single_threaded
        ) as pool:
            futures = {pool.submit(job, shard): shard for shard in shards}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                bar.update(1)
    return results

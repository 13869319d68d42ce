"""Running one job per shard (or per log): serially, in local worker processes, or on Ray.

Every dataset-writing command (synth, convert, simulate-lidar, visibility) commits its output
unit by unit, and this module is the one place that decides how those jobs are scheduled. A
job writes its own shard files (atomic renames, then a commit record) and returns a small
summary; the driver writes the manifest last. Jobs must be deterministic functions of their
unit, so the bytes never depend on the executor or the worker count.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, TypeVar

import numba
from tqdm import tqdm

from gsf_data.errors import DatasetError

T = TypeVar("T")
EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Executor:
    """How shard jobs run.

    kind: "local" (workers processes on this machine; 1 = in this process) or "ray" (one Ray
    task per unit on the cluster at ray_address, or a local Ray instance when None).
    retries: how many times Ray retries a task that raised (local jobs are not retried: a
    failure on one machine is not transient).
    """

    kind: str = "local"
    workers: int = 1
    ray_address: str | None = None
    retries: int = 2

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f"unknown executor {self.kind!r}: expected one of {EXECUTORS}")
        if self.workers < 1 or self.retries < 0:
            raise ValueError(
                f"executor: workers must be >= 1 and retries >= 0, got "
                f"{self.workers} and {self.retries}"
            )

    def provenance(self) -> dict[str, Any]:
        """How the job ran, for the manifest (the only provenance that names the executor)."""
        if self.kind == "ray":
            return {"kind": "ray", "ray_address": self.ray_address, "retries": self.retries}
        return {"kind": "local", "workers": self.workers}


class ShardJobError(DatasetError):
    """A job failed (after its retries); nothing of its unit was published."""


def _single_threaded() -> None:
    # jobs already run side by side; nested numba threads would only contend for cores
    numba.set_num_threads(1)


def run_shard_jobs(
    job: Callable[[int], T],
    units: Sequence[int],
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    names: Callable[[int], str] = str,
    desc: str = "shards",
    progress: bool = True,
) -> dict[int, T]:
    """Call `job(unit)` for every unit index and return each unit's result.

    `job` must be picklable (a module-level function or a functools.partial of one).
    executor: where to run (default: local); `workers` is shorthand for a local executor.
    names: a unit's name for messages (e.g. its log). The first unit that fails stops the run;
    locally its own exception propagates, on Ray a ShardJobError naming the unit and the
    task's error once its retries are spent. Units already committed stay committed.
    """
    if executor is None:
        executor = Executor(workers=workers or 1)
    bar = tqdm(total=len(units), unit="shard", desc=desc, disable=not progress)
    with bar:
        if executor.kind == "ray":
            return _run_on_ray(job, units, executor, names, bar)
        results: dict[int, T] = {}
        if executor.workers <= 1 or len(units) <= 1:
            for unit in units:
                results[unit] = job(unit)
                bar.update(1)
            return results
        # open3d and numba hold threads and native state that must not be forked
        context = get_context("spawn")
        with ProcessPoolExecutor(
            min(executor.workers, len(units)), mp_context=context, initializer=_single_threaded
        ) as pool:
            futures = {pool.submit(job, unit): unit for unit in units}
            for future in as_completed(futures):
                # a job's own error (naming its file) comes back as it was raised
                results[futures[future]] = future.result()
                bar.update(1)
        return results


def _run_on_ray(
    job: Callable[[int], T],
    units: Sequence[int],
    executor: Executor,
    names: Callable[[int], str],
    bar: tqdm,
) -> dict[int, T]:
    try:
        import ray
    except ImportError:
        raise DatasetError(
            "--executor ray needs Ray, which is not installed: pip install 'gsf[ray]'"
        ) from None
    if not ray.is_initialized():
        ray.init(address=executor.ray_address, log_to_driver=False, include_dashboard=False)
    task = ray.remote(num_cpus=1, max_retries=executor.retries, retry_exceptions=True)(_ray_task)
    pending = {task.remote(job, unit): unit for unit in units}
    results: dict[int, T] = {}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        unit = pending.pop(done[0])
        try:
            results[unit] = ray.get(done[0])
        except Exception as e:
            for ref in pending:
                ray.cancel(ref)
            cause = getattr(e, "cause", None) or e
            raise ShardJobError(
                f"{names(unit)}: failed after {executor.retries} retries: {cause}"
            ) from None
        bar.update(1)
    return results


def _ray_task(job: Callable[[int], T], unit: int) -> T:
    _single_threaded()
    return job(unit)

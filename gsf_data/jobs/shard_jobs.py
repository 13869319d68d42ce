"""Running one job per shard (or per log): serially, in local worker processes, or on Ray.

Every dataset-writing command (synth, convert, simulate-lidar, visibility) commits its output
unit by unit, and this module is the one place that decides how those jobs are scheduled. A
job writes its own shard files (atomic renames, then a commit record) and returns a small
summary; the driver writes the manifest last. Jobs must be deterministic functions of their
unit, so the bytes never depend on the executor or the worker count.
"""

from __future__ import annotations

import contextlib
import gc
import queue as queue_module
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from functools import partial
from multiprocessing import get_context
from typing import Any, TypeVar

from gsf_data.errors import DatasetError
from gsf_data.jobs.numba_startup import skip_blas_probe
from gsf_data.jobs.worker_threads import single_threaded
from gsf_data.progress import progress_bar

T = TypeVar("T")
EXECUTORS = ("local", "ray")
# reports that a job has finished this many more items (frames) of its unit
Tick = Callable[[int], None]
# how often the driver looks for item reports while worker processes run (seconds)
_POLL_S = 0.2
# Objects allocated between young-generation collections while a job runs (Python's default
# is 700). A conversion allocates ~1,500 short-lived objects a frame (decoded messages), so
# the default collected every frame or two: ~5% of a conversion's time. Reference counting
# still frees nearly everything at once; only cycles wait a little longer.
_JOB_GC_THRESHOLD = 20_000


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


_worker_reports: Any = None  # a worker process's queue of (unit, items) reports


@contextlib.contextmanager
def _job_gc() -> Iterator[None]:
    """The cyclic collector's young-generation threshold raised for a job, restored after."""
    before = gc.get_threshold()
    gc.set_threshold(_JOB_GC_THRESHOLD, *before[1:])
    try:
        yield
    finally:
        gc.set_threshold(*before)


def _init_worker(reports: Any = None) -> None:
    skip_blas_probe()  # a worker runs only gsf's jobs: see numba_startup
    single_threaded()  # jobs already run side by side
    gc.set_threshold(_JOB_GC_THRESHOLD, *gc.get_threshold()[1:])  # a worker only runs jobs
    global _worker_reports
    _worker_reports = reports


def _report(unit: int, items: int) -> None:
    """A worker's Tick: the queue was handed over when its process started (pool
    initializer), since a multiprocessing queue cannot travel with each submitted job."""
    _worker_reports.put((unit, items))


def _no_report(items: int) -> None:
    """Tick of a Ray task: its bar moves when the task returns."""


def run_shard_jobs(
    job: Callable[..., T],
    units: Sequence[int],
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    names: Callable[[int], str] = str,
    desc: str = "shards",
    progress: bool = True,
    items: Callable[[int], int] | None = None,
    item_unit: str = "frame",
) -> dict[int, T]:
    """Call `job(unit)` for every unit index and return each unit's result.

    `job` must be picklable (a module-level function or a functools.partial of one).
    executor: where to run (default: local); `workers` is shorthand for a local executor.
    names: a unit's name for messages (e.g. its log). The first unit that fails stops the run;
    locally its own exception propagates, on Ray a ShardJobError naming the unit and the
    task's error once its retries are spent. Units already committed stay committed.
    items: when given, the progress bar counts items (`item_unit`, e.g. frames) instead of
    units, `items(unit)` being a unit's total, and `job` is called as `job(unit, tick)`:
    `tick(n)` reports n more items done, so one long unit still shows progress (in this
    process and in local workers; on Ray the bar moves as tasks finish).
    """
    if executor is None:
        executor = Executor(workers=workers or 1)
    sizes = {unit: items(unit) for unit in units} if items is not None else None
    total = sum(sizes.values()) if sizes is not None else len(units)
    bar = progress_bar(
        total=total, unit=item_unit if sizes else "shard", desc=desc, enabled=progress
    )
    shown = dict.fromkeys(units, 0)

    def advance(unit: int, n: int) -> None:
        # clamped: a worker's last reports may arrive after its result
        size = 1 if sizes is None else sizes[unit]
        step = min(n, size - shown[unit])
        shown[unit] += step
        bar.update(step)

    def finished(unit: int) -> None:
        # top up whatever the job did not report (all of it for jobs that do not tick)
        advance(unit, (1 if sizes is None else sizes[unit]) - shown[unit])

    with bar:
        if executor.kind == "ray":
            ray_job = job if sizes is None else partial(_call_with_tick, job)
            return _run_on_ray(ray_job, units, executor, names, finished)
        results: dict[int, T] = {}
        if executor.workers <= 1 or len(units) <= 1:
            for unit in units:
                with _job_gc():
                    results[unit] = (
                        job(unit) if sizes is None else job(unit, partial(advance, unit))
                    )
                finished(unit)
            return results
        # open3d and numba hold threads and native state that must not be forked
        context = get_context("spawn")
        reports = context.Queue() if sizes is not None else None
        with ProcessPoolExecutor(
            min(executor.workers, len(units)),
            mp_context=context,
            initializer=_init_worker,
            initargs=(reports,),
        ) as pool:
            futures = {
                (
                    pool.submit(job, unit)
                    if sizes is None
                    else pool.submit(job, unit, partial(_report, unit))
                ): unit
                for unit in units
            }
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=_POLL_S, return_when=FIRST_COMPLETED)
                _drain(reports, advance)
                for future in done:
                    # a job's own error (naming its file) comes back as it was raised
                    results[futures[future]] = future.result()
                    finished(futures[future])
        return results


def _drain(reports: Any, advance: Callable[[int, int], None]) -> None:
    """Apply every item report waiting in the workers' queue (None: no queue)."""
    if reports is None:
        return
    while True:
        try:
            unit, n = reports.get_nowait()
        except queue_module.Empty:
            return
        advance(unit, n)


def _call_with_tick(job: Callable[..., T], unit: int) -> T:
    return job(unit, _no_report)


def _run_on_ray(
    job: Callable[[int], T],
    units: Sequence[int],
    executor: Executor,
    names: Callable[[int], str],
    finished: Callable[[int], None],
) -> dict[int, T]:
    try:
        import ray
    except ImportError:
        raise DatasetError(
            "the ray executor needs Ray, which is not installed: pip install 'gsf[ray]'",
            field="executor",
        ) from None
    if not ray.is_initialized():
        try:
            with warnings.catch_warnings():  # its client's own retries warn; the error says it
                warnings.simplefilter("ignore")
                ray.init(address=executor.ray_address, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, TimeoutError, ValueError) as e:
            where = executor.ray_address or "a local cluster"
            raise DatasetError(
                f"{where}: cannot start or reach the Ray cluster ({e}); expected a running "
                "cluster at that address (`ray start` on its head node), or none for a local one",
                field="ray_address",
            ) from None
    # Any: ray.remote of a generic function leaves its type variable unsolved
    task: Any = ray.remote(num_cpus=1, max_retries=executor.retries, retry_exceptions=True)(
        _ray_task
    )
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
        finished(unit)
    return results


def _ray_task(job: Callable[[int], T], unit: int) -> T:
    single_threaded()  # jobs already run side by side
    with _job_gc():
        return job(unit)

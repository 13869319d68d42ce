"""Training a sweep's unfinished runs: one after another in this process, or several at once,
each in a process of its own (`gsf-model ablate --jobs N`).

Each run is one `gsf_model.train.train` into its own run directory, which holds its writer
lock, so concurrent runs share nothing but the datasets they read. A run's result does not
depend on what trains beside it: it is seeded, and torch runs it on `train.threads` threads
whatever the parallelism. The processes are spawned, not forked (a forked torch, numba or
OpenMP runtime may hang in the child), and are not daemons, so that each run's DataLoader
can start its own workers. The first run that fails stops the others (they resume from
their last checkpoint on a rerun) and its error is raised here, as it would be in serial.
"""

from __future__ import annotations

import multiprocessing
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path

from gsf_data.progress import is_quiet, set_label, set_quiet
from gsf_eval.run_dir import CHECKPOINTS_DIR
from gsf_model.config import ModelConfig
from gsf_model.train import train


@dataclass(frozen=True)
class TrainTask:
    """One run of a sweep at one seed. config: the run's, with that seed; data: its dataset;
    run_dir: where it trains (resumed when it holds a checkpoint); max_steps: as `train`'s."""

    name: str
    seed: int
    config_name: str
    config: ModelConfig
    data: Path
    run_dir: Path
    max_steps: int | None = None

    def label(self) -> str:
        return f"{self.name} (seed {self.seed})"


def train_task(task: TrainTask, progress: bool = True) -> None:
    """Train `task` in this process, predictions included."""
    train(
        task.config,
        task.data,
        task.run_dir,
        # resume only what an earlier sweep started; train refuses stray ones
        resume=any((task.run_dir / CHECKPOINTS_DIR).glob("*.pt")),
        max_steps=task.max_steps,
        progress=progress,
        predict=True,
    )


def train_tasks(
    tasks: Sequence[TrainTask],
    jobs: int,
    *,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> None:
    """Train every task, `jobs` at a time in the order given (1: here, one after another).

    With jobs > 1 each task trains in a spawned process of its own, its progress as plain
    lines labelled with the run and seed; the first failure terminates the running ones and
    is raised (a GsfError as it was raised, so that the program shows its one line).
    """
    if jobs <= 1:
        for task in tasks:
            log(f"{task.label()}: training {task.config_name} on {task.data}")
            train_task(task, progress)
        return
    context = multiprocessing.get_context("spawn")
    waiting = list(tasks)
    running: dict[int, tuple[BaseProcess, Connection, TrainTask]] = {}
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                task = waiting.pop(0)
                receive, send = context.Pipe(duplex=False)
                process: BaseProcess = context.Process(
                    target=_train_in_process,
                    args=(task, progress and not is_quiet(), send),
                    name=task.label(),
                )
                process.start()
                send.close()
                running[process.sentinel] = (process, receive, task)
                log(
                    f"{task.label()}: training {task.config_name} on {task.data} (process "
                    f"{process.pid}, {len(running)} of {jobs} at once)"
                )
            for sentinel in wait(list(running)):
                ended, receive, task = running.pop(int(sentinel))  # type: ignore[arg-type]
                ended.join()
                error = _outcome(ended, receive)
                if error is not None:
                    raise error
                log(f"{task.label()}: trained")
    finally:
        for left, receive, _ in running.values():
            left.terminate()
            left.join()
            receive.close()


def _outcome(process: BaseProcess, receive: Connection) -> BaseException | None:
    """The error a finished process reported (None when it trained), or one saying how it
    ended when it reported nothing (killed by a signal, out of memory)."""
    try:
        reported = receive.recv() if receive.poll() else "nothing"
    except (EOFError, OSError):
        reported = "nothing"
    finally:
        receive.close()
    if reported is None and process.exitcode == 0:
        return None
    if isinstance(reported, BaseException):
        return reported
    return RuntimeError(
        f"{process.name}: its training process ended with exit code {process.exitcode} and "
        "no result (killed, or out of memory?); rerun to resume it from its last checkpoint"
    )


def _train_in_process(task: TrainTask, progress: bool, send: Connection) -> None:
    """A spawned process's whole job: train `task`, then send None, or the error raised."""
    set_quiet(not progress)
    set_label(task.label())
    try:
        train_task(task, progress)
    except BaseException as e:  # the parent raises it, whatever it was
        send.send(_picklable(e))
        raise SystemExit(1) from None
    else:
        send.send(None)
    finally:
        send.close()


def _picklable(error: BaseException) -> BaseException:
    """`error`, or a RuntimeError with its type and message where it does not pickle."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:  # any failure to round-trip means: send its text
        return RuntimeError(f"{type(error).__name__}: {error}")
    return error

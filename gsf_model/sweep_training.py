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

import contextlib
import multiprocessing
import os
import pickle
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from gsf_data.errors import GsfError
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

    With jobs > 1 each task trains in a spawned process of its own, its progress bars as
    plain lines labelled with the run and seed; the first failure stops the running ones (as
    an interrupt would: their run.json says "stopped", their checkpoints stay) and is raised
    (a GsfError as it was raised, so that the program shows its one line; the process's
    traceback as its cause, for --debug).
    """
    if jobs <= 1:
        for task in tasks:
            log(f"{task.label()}: training {task.config_name} on {task.data}")
            train_task(task, progress)
        return
    context = multiprocessing.get_context("spawn")
    waiting = list(tasks)
    running: dict[int, _Running] = {}
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                entry = _start(context, waiting.pop(0), progress and not is_quiet())
                running[entry.process.sentinel] = entry
                log(
                    f"{entry.task.label()}: training {entry.task.config_name} on "
                    f"{entry.task.data} (process {entry.process.pid}, {len(running)} of {jobs} "
                    "at once)"
                )
            # the results as they come, so that no process blocks on a full pipe, then the
            # processes that ended
            unread = [e.receive for e in running.values() if e.result is _PENDING]
            ready = wait([*unread, *running])
            for entry in running.values():
                if entry.result is _PENDING and entry.receive in ready:
                    entry.result = _receive(entry.receive)
            for sentinel in [r for r in ready if isinstance(r, int)]:
                ended = running.pop(sentinel)
                ended.process.join()
                if ended.result is _PENDING:
                    ended.result = _receive(ended.receive)
                ended.receive.close()
                error = _outcome(ended)
                if error is not None:
                    raise error
                log(f"{ended.task.label()}: trained")
    finally:
        _stop(list(running.values()))


_PENDING, _NOTHING = "pending", "nothing"
# how long a stopped run may take to write its run.json before it is killed
_STOP_GRACE_S = 30.0
# how often a run's process checks that its sweep is still there
_PARENT_POLL_S = 2.0


@dataclass
class _Running:
    """A task training in a process: what it sent back so far (_PENDING until it sends, then
    None for done, the (error, traceback) it raised, or _NOTHING when it ended silently)."""

    task: TrainTask
    process: BaseProcess
    receive: Connection
    result: object = _PENDING


def _start(context: Any, task: TrainTask, progress: bool) -> _Running:
    receive, send = context.Pipe(duplex=False)
    try:
        process: BaseProcess = context.Process(
            target=_train_in_process,
            args=(task, progress, send, os.getpid()),
            name=task.label(),
        )
        process.start()
    except BaseException:
        receive.close()
        raise
    finally:
        send.close()  # the child holds its own end: EOF here when it ends
    return _Running(task, process, receive)


def _receive(receive: Connection) -> object:
    try:
        return receive.recv() if receive.poll() else _NOTHING
    except (EOFError, OSError):
        return _NOTHING


def _stop(entries: list[_Running]) -> None:
    """Stop the processes still training as an interrupt would (SIGTERM, which they turn into
    KeyboardInterrupt), and kill any that has not ended after the grace period."""
    for entry in entries:
        entry.process.terminate()
    for entry in entries:
        entry.process.join(_STOP_GRACE_S)
        if entry.process.is_alive():
            entry.process.kill()
            entry.process.join()
        entry.receive.close()


class RemoteTraceback(Exception):
    """The traceback of an error raised in a training process, attached as its cause."""

    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return self.text


def _outcome(entry: _Running) -> BaseException | None:
    """The error a finished process reported (None when it trained), or one saying how it
    ended when it reported nothing (killed by a signal, out of memory)."""
    code = entry.process.exitcode
    if entry.result is None and code == 0:
        return None
    if isinstance(entry.result, tuple):
        error, text = entry.result
        error.__cause__ = RemoteTraceback(text)
        return error  # type: ignore[no-any-return]
    how = f"exit code {code}"
    if code is not None and code < 0:
        how = f"signal {signal.Signals(-code).name}"
    return GsfError(
        f"{entry.task.label()}: its training process ended by {how} without a result "
        "(killed, or out of memory?); rerun to resume it from its last checkpoint"
    )


def _train_in_process(task: TrainTask, progress: bool, send: Connection, parent: int) -> None:
    """A spawned process's whole job: train `task`, then send None, or the error raised and
    its traceback. SIGTERM (the parent stopping it, or its own watch seeing the parent gone)
    or SIGINT interrupts training once, as Ctrl-C would, so the run directory says it stopped."""
    for stop in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop, _interrupt)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    set_quiet(not progress)
    set_label(task.label())
    try:
        train_task(task, progress)
    except BaseException as e:  # the parent raises it, whatever it was
        _report(send, (_picklable(e), traceback.format_exc()))
        raise SystemExit(1) from None
    else:
        _report(send, None)
    finally:
        send.close()


def _report(send: Connection, result: tuple[BaseException, str] | None) -> None:
    """Send the result to the sweep; none is left to read it when the sweep has gone (killed
    with its process group), and the run directory already says how the run ended."""
    with contextlib.suppress(BrokenPipeError, ConnectionResetError):
        send.send(result)


def _interrupt(signum: int, frame: object) -> None:
    # once: a second signal (Ctrl-C reaches the whole process group, then the parent's own
    # stop) must not interrupt the run's cleanup that the first one started
    for other in (signal.SIGINT, signal.SIGTERM):
        signal.signal(other, signal.SIG_IGN)
    raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")


def _watch_parent(parent: int) -> None:
    """Stop this process when the sweep that started it is gone (killed without its cleanup),
    rather than train on for hours holding the run's lock."""
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)


def _picklable(error: BaseException) -> BaseException:
    """`error`, or a RuntimeError with its type and message where it does not pickle."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:  # any failure to round-trip means: send its text
        return RuntimeError(f"{type(error).__name__}: {error}")
    return error

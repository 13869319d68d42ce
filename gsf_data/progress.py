"""Progress of long work: a tqdm bar on a terminal, plain lines in a log, nothing when quiet.

Every long loop in gsf (shard jobs, validation, export, training, prediction) makes its bar
with `progress_bar`, so one switch (`--quiet` on any program, or `GSF_QUIET=1`) silences them
all, and output redirected to a file gets readable lines instead of carriage-return frames.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable
from typing import Any, TextIO, TypeVar

from tqdm import tqdm

QUIET_ENV = "GSF_QUIET"
# a log gets at most one line per this many seconds (and always the last one)
LOG_INTERVAL_S = 5.0

T = TypeVar("T")

_quiet = False


def set_quiet(quiet: bool) -> bool:
    """Silence (or not) every progress bar this process makes from now on; the programs call
    this for `--quiet`. Returns the previous setting, to restore."""
    global _quiet
    previous, _quiet = _quiet, quiet
    return previous


def is_quiet() -> bool:
    return _quiet or os.environ.get(QUIET_ENV, "") not in ("", "0")


_label: str | None = None


def set_label(label: str | None) -> None:
    """Begin every bar this process makes with `label` (None: no label) and write it as plain
    lines even on a terminal: for a process that is one of several jobs sharing a terminal
    (`gsf-model ablate --jobs`), where tqdm's bars would overwrite each other's line."""
    global _label
    _label = label


def labelled(message: str) -> str:
    """`message` begun with this process's label (`set_label`), for the lines a job prints
    beside its bars (warnings, notes), so that several jobs' lines on one terminal say whose
    they are."""
    return message if _label is None else f"{_label}: {message}"


class _LogLines(tqdm):  # type: ignore[misc]  # tqdm has no type information
    """A tqdm that writes whole lines (for a file or a pipe, not a terminal): at most one every
    LOG_INTERVAL_S seconds, however often the work updates or sets its postfix, and the last."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._logged_n = kwargs.get("initial", 0)
        self._logged_at = time.monotonic()
        self._closing = False
        super().__init__(*args, **kwargs)

    def display(self, msg: str | None = None, pos: int | None = None) -> bool:
        if msg == "":
            return False  # tqdm clearing its line: a log has nothing to clear
        due = time.monotonic() - self._logged_at >= LOG_INTERVAL_S
        if self.n != self._logged_n and (due or self._closing):
            self._logged_n = self.n
            self._logged_at = time.monotonic()
            self.fp.write(self.format_meter(**self.format_dict).strip() + "\n")
            self.fp.flush()
        return True

    def close(self) -> None:
        if not self.disable:
            self._closing = True
            self.display()  # the last step, whenever the previous line was written
        # not tqdm's leave=True, which ends a terminal bar with one more newline
        self.leave = False
        super().close()


def progress_bar(
    iterable: Iterable[T] | None = None,
    *,
    desc: str,
    unit: str,
    total: int | None = None,
    initial: int = 0,
    enabled: bool = True,
    file: TextIO | None = None,
) -> tqdm:
    """A bar over `iterable` (or `total` steps fed with `.update(n)`, `initial` of them done
    already, e.g. by the run a resume continues) on stderr.

    enabled: the caller's own switch (e.g. a library call with progress=False); the bar is
    also off when gsf is quiet. On a terminal it is tqdm's bar; otherwise one line at most
    every LOG_INTERVAL_S seconds and one when the work ends.
    """
    stream = sys.stderr if file is None else file
    disable = not enabled or is_quiet()
    desc = labelled(desc)
    if disable or (stream.isatty() and _label is None):
        return tqdm(
            iterable,
            desc=desc,
            unit=unit,
            total=total,
            initial=initial,
            disable=disable,
            file=stream,
        )
    return _LogLines(
        iterable,
        desc=desc,
        unit=unit,
        total=total,
        initial=initial,
        file=stream,
        mininterval=LOG_INTERVAL_S,
        maxinterval=LOG_INTERVAL_S,
        bar_format="{desc}: {n_fmt}/{total_fmt} {unit} [{elapsed} elapsed{postfix}]",
    )

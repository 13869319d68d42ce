"""Where a command may write: outside everything it reads, and no empty folder left behind.

Every command that writes a file or a folder (convert, simulate-lidar, visibility, views,
export-mcap, export-rerun, render, gsf-eval export, compare and report (whose default RUN/eval
lies in its run: only its ground truth counts), gsf-model train and predict) calls
`check_outside_inputs` before it writes anything: an output equal to an input would replace
it, one inside an input would become part of it (a dataset whose manifest then no longer
lists its files, a run directory whose run.json is another's), and one holding an input would
be written over it. Paths are compared resolved (symlinks followed), so a second name of an
input is the input. A dataset's inputs are the dataset and its parents (`dataset_inputs`):
a derived dataset is read through its parents' files.

`output_directory` creates a command's output folder for a block and removes it again,
with the parents it created, when the block fails and leaves them empty.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Protocol

from gsf_data.errors import GsfError

# (what the input is, for the message: "dataset", "run directory", "" for a plain input;
# its path, or None where the command has none)
InputPath = tuple[str, Path | str | None]


class _Chained(Protocol):
    """What `dataset_inputs` needs of a `gsf_data.store.dataset.Dataset`."""

    @property
    def root(self) -> Path: ...

    @property
    def parent(self) -> _Chained | None: ...


def check_outside_inputs(out: Path | str, inputs: Iterable[InputPath]) -> None:
    """GsfError unless `out` lies outside every input and holds none, naming both:
    "OUT: inside the input dataset DS; expected an output outside every input" (or "is the
    input ...", "holds the input ...")."""
    target = Path(out).resolve()
    for what, path in inputs:
        if path is None:
            continue
        source = Path(path).resolve()
        if target == source:
            relation = "is"
        elif target.is_relative_to(source):
            relation = "inside"
        elif source.is_relative_to(target):
            relation = "holds"
        else:
            continue
        name = f"the input {what} {path}" if what else f"the input {path}"
        raise GsfError(f"{out}: {relation} {name}; expected an output outside every input")


def dataset_inputs(dataset: _Chained | None) -> list[InputPath]:
    """("dataset", root) of an opened dataset and of each of its parents (none for None)."""
    found: list[InputPath] = []
    level = dataset
    while level is not None:
        found.append(("dataset", level.root))
        level = level.parent
    return found


@contextlib.contextmanager
def output_directory(path: Path | str) -> Iterator[Path]:
    """Create the folder `path` (and its missing parents) for the block; when the block
    raises, remove again those of them it created that are left empty."""
    path = Path(path)
    created = []  # deepest first
    for level in (path, *path.parents):
        if level.exists():
            break
        created.append(level)
    path.mkdir(parents=True, exist_ok=True)
    try:
        yield path
    except BaseException:
        for level in created:
            with contextlib.suppress(OSError):
                level.rmdir()  # only succeeds when nothing was written there
        raise

"""Benchmark figures as data: what each bench_*.py measured, against what, and whether its
target holds, so that run_all.py can collect every benchmark's figures into one table.

A script opens a Record, adds Figures as it prints its own lines and notes what it skipped (an
optional library, the shared data or a GPU that is absent); with --json PATH they are written
there when the Record closes.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import json
import math
import operator
import os
import platform
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import import_module, metadata
from pathlib import Path
from typing import Any

# a target is a bound on the ratio: "<= 3", ">= 0.8", "< 1"
_TARGET = re.compile(r"^\s*(<=|>=|<|>)\s*([0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?)\s*$")
_COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}
VERSIONS = ("numpy", "pyarrow", "torch", "numba", "open3d-cpu", "spconv")


def parse_target(target: str) -> tuple[str, float]:
    """("<=", 3.0) from "<= 3"; a ValueError names the accepted form."""
    match = _TARGET.match(target)
    if match is None:
        raise ValueError(f"target {target!r}: expected an operator and a number, e.g. '<= 3'")
    return match.group(1), float(match.group(2))


def target_met(ratio: float, target: str | None) -> bool | None:
    """Whether `ratio` meets `target`; None where there is no target."""
    if target is None:
        return None
    op, bound = parse_target(target)
    return _COMPARE[op](ratio, bound)


def ratio_of(value: float, baseline_value: float, ratio_means: str) -> float:
    """value / baseline_value for "ours / X", baseline_value / value for "X / ours"."""
    sides = [side.strip() for side in ratio_means.split("/")]
    if len(sides) != 2 or sides.count("ours") != 1:
        raise ValueError(f"ratio_means {ratio_means!r}: expected 'ours / X' or 'X / ours'")
    return value / baseline_value if sides[0] == "ours" else baseline_value / value


@dataclass(frozen=True)
class Figure:
    """One measured figure of ours beside its baseline. `ratio` and `met` follow from the
    other fields (never typed in by hand), so a table cannot claim a target it misses."""

    benchmark: str
    name: str
    value: float
    unit: str
    baseline: str
    baseline_value: float
    ratio: float = field(init=False)
    ratio_means: str
    target: str | None = None
    met: bool | None = field(init=False)
    peak_mib: float | None = None

    def __post_init__(self) -> None:
        numbers = [self.value, self.baseline_value]
        if self.peak_mib is not None:
            numbers.append(self.peak_mib)
        if not all(math.isfinite(n) and n >= 0 for n in numbers) or not (
            self.value > 0 and self.baseline_value > 0
        ):
            raise ValueError(f"{self.benchmark}: {self.name}: figures must be finite and > 0")
        ratio = ratio_of(self.value, self.baseline_value, self.ratio_means)
        # frozen: the derived fields are set once, here
        object.__setattr__(self, "ratio", ratio)
        object.__setattr__(self, "met", target_met(ratio, self.target))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Figure:
        """The Figure of a JSON record; its ratio and met are computed again, not read."""
        given = {f.name for f in dataclasses.fields(cls) if f.init}
        return cls(**{k: v for k, v in data.items() if k in given})


def machine() -> dict[str, Any]:
    """CPU model, logical cores, the versions of Python and the libraries that time, date."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions: dict[str, str] = {"python": platform.python_version()}
    for name in VERSIONS:
        with contextlib.suppress(metadata.PackageNotFoundError):
            versions[name] = metadata.version(name)
    return {
        "cpu": cpu,
        "logical_cores": os.cpu_count() or 0,
        "versions": versions,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def add_options(parser: argparse.ArgumentParser) -> None:
    """--quick and --json, the options run_all.py gives every benchmark."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes and few repeats: a smoke test whose figures mean nothing",
    )
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the figures here"
    )


def quick_defaults(parser: argparse.ArgumentParser, args: argparse.Namespace, **quick: Any) -> None:
    """With --quick, the given sizes replace the options left at their defaults (an option
    typed on the command line wins)."""
    if not args.quick:
        return
    for name, value in quick.items():
        if getattr(args, name) == parser.get_default(name):
            setattr(args, name, value)


class Record:
    """The figures and skips of one run of one benchmark script; as a context manager it
    writes them on the way out, a failure's included (what was measured before it stands)."""

    def __init__(self, script: str, args: argparse.Namespace) -> None:
        self.benchmark = Path(script).stem
        self.path: Path | None = args.json
        self.quick: bool = args.quick
        self.figures: list[Figure] = []
        self.skipped: list[dict[str, str]] = []

    def add(
        self,
        name: str,
        value: float,
        unit: str,
        baseline: str,
        baseline_value: float,
        ratio_means: str,
        target: str | None = None,
        peak_mib: float | None = None,
    ) -> Figure:
        figure = Figure(
            benchmark=self.benchmark,
            name=name,
            value=float(value),
            unit=unit,
            baseline=baseline,
            baseline_value=float(baseline_value),
            ratio_means=ratio_means,
            target=target,
            peak_mib=None if peak_mib is None else float(peak_mib),
        )
        self.figures.append(figure)
        return figure

    def skip(self, what: str, why: str) -> None:
        """Note (and say) a part not measured, and why."""
        print(f"skipped: {what}: {why}")
        self.skipped.append({"what": what, "why": why})

    def require(
        self, module: str, needed_by: str, install: str, what: str = "every figure"
    ) -> bool:
        """Whether `module` imports; otherwise the skip of `what` is noted."""
        try:
            import_module(module)
        except ImportError as error:  # open3d raises it for a missing system library too
            why = f"{module}, needed for {needed_by}, does not import ({error}); {install}"
            self.skip(what, why)
            return False
        return True

    def __enter__(self) -> Record:
        return self

    def __exit__(self, *exc: object) -> None:
        self.write()

    def write(self) -> None:
        if self.path is None:
            return
        data = {
            "benchmark": self.benchmark,
            "quick": self.quick,
            "argv": sys.argv[1:],
            "figures": [f.to_dict() for f in self.figures],
            "skipped": self.skipped,
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(data, indent=2) + "\n")

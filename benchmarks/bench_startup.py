"""Whole-process speed: commands timed as a user runs them, each a fresh process.

`gsf-data info` and `gsf-data validate` on a small synthetic dataset (1 log x 4 frames, LiDAR
only: the time is start-up, not data) against a 0.3 s budget, and `gsf-eval report
--bootstrap 0` on bench_eval.py's 9,000-frame test set against 1.2 s. Where the time goes is
printed beside them: the interpreter alone (`python -c pass`) and the import of each
command's module, so what is left is the command's own work.

Each command runs --repeats times after a warm-up (which also writes Python's bytecode
caches: the commands run with them, as an installed gsf does, even where the environment
sets PYTHONDONTWRITEBYTECODE); the medians are reported.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 7] [--frames 9000] [--quick]
        [--json PATH]

Targets (issue 23): info and validate under 0.3 s, report under 1.2 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from record import Record, add_options, quick_defaults

BIN = Path(sys.executable).parent
BUDGETS_S = {"info": 0.3, "validate": 0.3, "report": 1.2}


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def wall_s(command: list[str], repeats: int) -> float:
    """Median wall seconds of `command` as a process, after one warm-up run."""
    env = _environment()
    times = []
    for run in range(repeats + 1):
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True, env=env)
        if run:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def small_dataset(root: Path) -> Path:
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    path = root / "small"
    synthesize(path, SynthSpec(logs=1, frames=4, rig="none", seed=0), progress=False)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per command")
    parser.add_argument("--frames", type=int, default=9000, help="frames of the report's set")
    add_options(parser)
    args = parser.parse_args()
    quick_defaults(parser, args, repeats=2, frames=300)
    with Record(__file__, args) as record, tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        interpreter = wall_s([sys.executable, "-c", "pass"], args.repeats)
        print(f"interpreter alone (python -c pass): {interpreter:.3f} s")
        if not record.require("open3d", "the small synthetic dataset", "pip install 'gsf[sim]'"):
            return
        small = small_dataset(root)
        for name, module in (("info", "gsf_data.cli"), ("validate", "gsf_data.cli")):
            imports = wall_s([sys.executable, "-c", f"import {module}"], args.repeats)
            whole = wall_s([str(BIN / "gsf-data"), name, str(small)], args.repeats)
            print(
                f"gsf-data {name} (1 log x 4 frames): {whole:.3f} s = interpreter "
                f"{interpreter:.3f} + import of {module} {imports - interpreter:.3f} + the "
                f"command {whole - imports:.3f}"
            )
            what = f"gsf-data {name}, a 4-frame dataset, as a process"
            record.add(what, whole, "s", "budget", BUDGETS_S[name], "ours / budget", "< 1")
        report_figures(record, root, args.frames, args.repeats, interpreter)


def report_figures(
    record: Record, root: Path, frames: int, repeats: int, interpreter: float
) -> None:
    """`gsf-eval report` of bench_eval.py's seeded test set of `frames` frames."""
    from bench_eval import make_test_set

    start = time.perf_counter()
    make_test_set(root / "eval", frames, 0)
    print(f"generated {frames} frames in {time.perf_counter() - start:.1f} s")
    run_dir = root / "eval" / "run"
    imports = wall_s([sys.executable, "-c", "import gsf_eval.cli, gsf_eval.report"], repeats)
    whole = wall_s([str(BIN / "gsf-eval"), "report", str(run_dir), "--bootstrap", "0"], repeats)
    print(
        f"gsf-eval report --bootstrap 0 ({frames} frames): {whole:.3f} s = interpreter "
        f"{interpreter:.3f} + imports {imports - interpreter:.3f} + reading, matching, AP, "
        f"writing (figures drawn by a helper process beside it) {whole - imports:.3f}"
    )
    what = f"gsf-eval report --bootstrap 0, {frames:,} frames, as a process"
    record.add(what, whole, "s", "budget", BUDGETS_S["report"], "ours / budget", "< 1")


if __name__ == "__main__":
    main()

"""gsf-model ablate: a two-run sweep on 1 log x 3 frames (HD and its LD simulation), one
training step per run; rerunning skips the finished runs. The shipped sweep files and their
parity: test_model_sweep_files.py."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner
from test_faults_store import LIDAR_COMPONENT, _file, _flip, _page_byte
from test_notebooks import NOTEBOOKS, run_notebook

from gsf_data.jobs.output_lock import output_lock
from gsf_model.ablate import COMPARE_DIR
from gsf_model.cli import main
from gsf_model.sweep_report import SWEEP_TABLE, plot_label

# several intra-op threads on a small shared CPU spin against each other
torch.set_num_threads(1)

SWEEP = """
name = "test"
[datasets]
hd = "missing/hd"
ld = "missing/ld"
[train]
batch_size = 1
num_workers = 0
val_every = 0
[eval]
max_range = 60.0
[[runs]]
name = "hd"
dataset = "hd"
config = "hd_lidar_tiny"
[[runs]]
dataset = "ld"
config = "ld_lidar_tiny"
[[findings]]
text = "HD above LD"
paper = "93.4 vs 64.6"
relation = "above"
a = "hd"
b = "ld_lidar_tiny-ld"
"""


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from gsf_data.lidar.ld_job import simulate_lidar
    from gsf_data.lidar.ld_simulation import LdSpec
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    root = tmp_path_factory.mktemp("ablate_data")
    synthesize(root / "hd", SynthSpec(logs=1, frames=3, rig="none", seed=0), progress=False)
    simulate_lidar(root / "hd", root / "ld", LdSpec(), progress=False)
    return {"hd": root / "hd", "ld": root / "ld"}


def _sweep_file(tmp_path: Path) -> Path:
    """SWEEP written to a file in `tmp_path`."""
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP)
    return sweep


def _ablate(
    sweep: Path, out: Path, data: dict[str, Path], steps: int = 1, extra: tuple[str, ...] = ()
) -> str:
    args = ["ablate", str(sweep), "--out", str(out), "--eval-split", "train"]
    args += ["--max-steps", str(steps), *extra]
    for name, path in data.items():
        args += ["--data", f"{name}={path}"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return result.output


def test_sweep_trains_evaluates_compares_and_skips(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    sweep = _sweep_file(tmp_path)
    out = tmp_path / "runs"
    _ablate(sweep, out, datasets, extra=("--seeds", "0,1"))
    names = ["hd", "ld_lidar_tiny-ld"]
    for name in names:
        for seed in (0, 1):
            run = out / name / f"seed-{seed}"
            assert (run / "predictions.parquet").is_file()
            metrics = json.loads((run / "eval" / "metrics.json").read_text())
            assert "ap_by_distance" in metrics
            assert metrics["settings"]["max_range"] == 60.0  # the sweep's [eval]
            info = json.loads((run / "run.json").read_text())
            assert info["step"] == 1 and info["seed"] == seed and info["name"] == name
    assert Path(json.loads((out / "hd" / "seed-0" / "run.json").read_text())["dataset"]).samefile(
        datasets["hd"]
    )
    for seed in (0, 1):
        compared = (out / COMPARE_DIR / f"seed-{seed}" / "comparison.csv").read_text()
        assert all(name in compared for name in names)
    assert (out / COMPARE_DIR / "ap_vs_distance.png").is_file()
    table = (out / COMPARE_DIR / SWEEP_TABLE).read_text()
    assert "| hd | hd | - |" in table and "| ld_lidar_tiny-ld | ld | - |" in table
    assert "seed 0: AP [95 % interval] | seed 1: AP [95 % interval]" in table
    # the finding's verdict is computed from both seeds
    numbers = json.loads((out / COMPARE_DIR / "sweep.json").read_text())
    (finding,) = numbers["findings"]
    assert finding["verdict"] in ("reproduced", "not reproduced", "inconclusive")
    assert len(finding["per_seed"]) == 2 and f"**{finding['verdict']}**" in table

    # docs/results.md's sweep sections are this table, written in by a script
    doc = tmp_path / "docs" / "results.md"
    doc.parent.mkdir()
    doc.write_text("# Results\n<!-- sweep:test -->\nold, typed\n<!-- /sweep:test -->\nend\n")
    assert _sweep_results().main([str(doc), f"test={out}"]) == 0
    written = doc.read_text()
    assert "old, typed" not in written and table.strip() in written and written.endswith("end\n")
    assert (doc.parent / "img" / "test_ap_vs_distance.png").is_file()
    assert _sweep_results().main([str(doc), f"other={out}"]) == 1  # no such block

    # the notebook made for a sweep's folder draws this one
    run_notebook(NOTEBOOKS / "sensor_ablation.ipynb", tmp_path, {"SWEEP_DIR": str(out)})

    checkpoint = out / "hd" / "seed-0" / "checkpoints" / "last.pt"
    before = checkpoint.stat().st_mtime_ns
    again = _ablate(sweep, out, datasets, extra=("--max-range", "51.2", "--seeds", "0,1"))
    assert again.count("finished, skipped") == 4, again
    assert checkpoint.stat().st_mtime_ns == before
    # finished runs are re-scored with the new region, not retrained
    metrics = json.loads((out / "hd" / "seed-0" / "eval" / "metrics.json").read_text())
    assert metrics["settings"]["max_range"] == 51.2

    # a run short of its steps resumes from its checkpoint rather than starting over
    more = _ablate(sweep, out, datasets, steps=2)
    assert "skipped" not in more, more
    for name in names:
        run = out / name / "seed-0"
        assert json.loads((run / "run.json").read_text())["step"] == 2
        steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").open()]
        assert steps == [1, 2]


def test_finished_only_compares_what_is_finished_and_trains_nothing(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    sweep = _sweep_file(tmp_path)
    out = tmp_path / "runs"
    # nothing finished yet: one error line naming the option, and nothing trained
    result = CliRunner().invoke(main, ["ablate", str(sweep), "--out", str(out), "--finished-only"])
    assert result.exit_code == 1
    assert (
        "--finished-only: no run of" in result.output and "expected at least one" in result.output
    )
    assert not (out / "hd").exists()
    _ablate(sweep, out, datasets)  # seed 0 of both runs
    # seed 1 of the first run alone, from a part of the sweep (same name, config, data)
    part = tmp_path / "part.toml"
    part.write_text(SWEEP.split("[[runs]]\ndataset")[0])
    _ablate(part, out, datasets, extra=("--seeds", "1"))

    log = _ablate(sweep, out, datasets, extra=("--seeds", "0,1", "--finished-only"))
    assert "ld_lidar_tiny-ld (seed 1): not finished, left out" in log
    assert "training" not in log and not (out / "ld_lidar_tiny-ld" / "seed-1").exists()
    table = (out / COMPARE_DIR / SWEEP_TABLE).read_text()
    # the sweep table's row (the ring table below has one too)
    ld_row = next(line for line in table.splitlines() if line.startswith("| ld_lidar_tiny-ld |"))
    assert ld_row.split(" | ")[5] == "not finished"  # seed 1's column, aligned with its header
    assert "Not finished, left out: ld_lidar_tiny-ld (seed 1)." in table
    numbers = json.loads((out / COMPARE_DIR / "sweep.json").read_text())
    assert numbers["not_finished"] == {"ld_lidar_tiny-ld": [1]}
    assert set(numbers["runs"]["hd"]) == {"0", "1"} and set(
        numbers["runs"]["ld_lidar_tiny-ld"]
    ) == {"0"}
    (finding,) = numbers["findings"]
    assert len(finding["per_seed"]) == 1  # the only seed that measured both runs
    assert "over 1 seed " in table
    assert (out / COMPARE_DIR / "seed-1" / "comparison.csv").is_file()
    # beside another writer of the table or of a run's report (the live sweep), a
    # --finished-only table fails at once naming it, and leaves what is there alone
    before = table
    for busy in (out / COMPARE_DIR, out / "hd" / "seed-0"):
        args = ["ablate", str(sweep), "--out", str(out), "--eval-split", "train"]
        args += ["--max-steps", "1", "--seeds", "0,1", "--finished-only"]
        args += [f"--data={name}={path}" for name, path in datasets.items()]
        with output_lock(busy):
            result = CliRunner().invoke(main, args)
        assert result.exit_code == 1, result.output
        last = result.output.splitlines()[-1]
        assert last.startswith(f"error: {busy} is being written by ") and str(os.getpid()) in last
        assert (out / COMPARE_DIR / SWEEP_TABLE).read_text() == before
    # the plot's legend says which runs have fewer seeds than its title's mean
    assert plot_label("ld", [0], [0, 1]) == "ld (seed 0 of 0, 1)"
    assert plot_label("hd", [0, 1], [0, 1]) == "hd"


def test_jobs_train_runs_at_once_with_the_serial_results(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    import pyarrow.parquet as pq

    sweep = _sweep_file(tmp_path)
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    _ablate(sweep, serial, datasets)
    log = _ablate(sweep, parallel, datasets, extra=("--seeds", "0,1", "--jobs", "2"))
    # all four runs trained, two at a time, in processes of their own
    assert log.count(": trained") == 4 and "2 of 2 at once" in log, log
    assert "finished, skipped" not in log
    for seed in (0, 1):
        for name in ("hd", "ld_lidar_tiny-ld"):
            info = json.loads((parallel / name / f"seed-{seed}" / "run.json").read_text())
            assert info["step"] == 1 and info["seed"] == seed
        assert (parallel / COMPARE_DIR / f"seed-{seed}" / "comparison.csv").is_file()
    # what trains beside a run does not change it: seed 0 as trained alone
    for name in ("hd", "ld_lidar_tiny-ld"):
        alone = pq.read_table(serial / name / "seed-0" / "predictions.parquet")
        beside = pq.read_table(parallel / name / "seed-0" / "predictions.parquet")
        assert alone.equals(beside), name
    again = _ablate(sweep, parallel, datasets, extra=("--seeds", "0,1", "--jobs", "2"))
    assert again.count("finished, skipped") == 4 and "training" not in again


def test_a_run_failing_in_its_process_is_one_error_line(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    sweep = _sweep_file(tmp_path)
    out = tmp_path / "runs"

    def ablate(*extra: str) -> tuple[list[str], str]:
        args = ["ablate", str(sweep), "--out", str(out), "--max-steps", "1", "--jobs", "2"]
        result = CliRunner().invoke(main, [*args, "--data", f"hd={datasets['hd']}", *extra])
        assert result.exit_code == 1 and "Traceback" not in result.output, result.output
        return [x for x in result.output.splitlines() if x.startswith("error:")], result.output

    # an --out that holds a dataset the runs read fails before any run trains
    (line,), _ = ablate("--data", f"ld={datasets['ld']}", "--out", str(datasets["ld"].parent))
    assert "holds the input dataset" in line and "expected an output outside every input" in line
    # a dataset that is not there fails before any run trains
    missing = tmp_path / "no_such_dataset"
    (line,), _ = ablate("--data", f"ld={missing}", "--eval-split", "train")
    assert str(missing) in line and not out.exists()
    # so does a split a run needs (the one-log dataset has no test split to predict on)
    (line,), output = ablate("--data", f"ld={datasets['ld']}")
    assert line.startswith("error: --eval-split: ") and "no frames in split 'test'" in line
    assert "training" not in output and not out.exists()
    # a damaged shard is found by the run that reads it, in its own process: its error
    # reaches the user as the serial run would show it
    shutil.copytree(datasets["ld"].parent, tmp_path / "data")  # ld reads hd as its parent
    damaged = tmp_path / "data" / datasets["ld"].name
    shard = _file(damaged, LIDAR_COMPONENT)
    _flip(shard, _page_byte(shard, "x"))
    (line,), output = ablate("--data", f"ld={damaged}", "--eval-split", "train")
    assert "2 of 2 at once" in output
    assert line.startswith(f"error: {shard}") or str(shard) in line, line


def _training_at_once(
    datasets: dict[str, Path], tmp_path: Path
) -> tuple[subprocess.Popen[str], list[int], list[Path]]:
    """`gsf-model ablate --jobs 2` as a process, returned once both of its runs are training
    (far from done): the sweep, its two training processes' pids and their run folders."""
    sweep = _sweep_file(tmp_path)
    out = tmp_path / "runs"
    program = Path(sys.executable).parent / "gsf-model"
    args = [str(program), "ablate", str(sweep), "--out", str(out), "--eval-split", "train"]
    # 3,000 steps of the one-log dataset's 3 frames: far more than the test waits for
    args += ["--epochs", "1000", "--jobs", "2"]
    args += ["--data", f"hd={datasets['hd']}", "--data", f"ld={datasets['ld']}"]
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert process.stdout is not None
        pids: list[int] = []
        while len(pids) < 2:
            line = process.stdout.readline()
            assert line, "the sweep ended before starting its two runs"
            if "(process " in line:
                pids.append(int(line.split("(process ")[1].split(",")[0]))
        runs = [out / "hd" / "seed-0", out / "ld_lidar_tiny-ld" / "seed-0"]
        deadline = time.monotonic() + 120
        # training: a line of metrics.jsonl per step
        while not all(
            (r / "metrics.jsonl").is_file() and (r / "metrics.jsonl").stat().st_size for r in runs
        ):
            assert time.monotonic() < deadline, "the runs did not start training"
            time.sleep(0.2)
    except BaseException:
        process.kill()  # a failed check must not leave the sweep training
        process.wait()
        raise
    return process, pids, runs


def _ended(pid: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


def test_a_killed_run_process_is_named_and_stops_the_others(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    sweep, pids, runs = _training_at_once(datasets, tmp_path)
    os.kill(pids[0], signal.SIGKILL)  # as the out-of-memory killer would
    try:
        rest, _ = sweep.communicate(timeout=120)
    finally:
        sweep.kill()
    assert sweep.returncode == 1, rest
    (line,) = [x for x in rest.splitlines() if x.startswith("error:")]
    assert line.startswith("error: hd (seed 0): its training process ended by signal SIGKILL")
    assert "unexpected" not in line and "Traceback" not in rest
    # the other run was stopped as an interrupt stops it, well short of its steps
    other = json.loads((runs[1] / "run.json").read_text())
    assert other["status"] == "stopped" and other["step"] < 3000
    assert _ended(pids[1], 5)


def test_runs_stop_themselves_when_their_sweep_is_killed(
    datasets: dict[str, Path], tmp_path: Path
) -> None:
    sweep, pids, runs = _training_at_once(datasets, tmp_path)
    sweep.kill()  # SIGKILL: the sweep's own cleanup never runs
    sweep.wait()
    # each run sees its parent gone, stops as an interrupt would and leaves no process behind,
    # and says nothing of the result it could not send (no traceback of a broken pipe)
    assert all(_ended(pid, 60) for pid in pids)
    assert sweep.stdout is not None
    rest = sweep.stdout.read()
    assert "Traceback" not in rest and "BrokenPipe" not in rest, rest
    for run in runs:
        info = json.loads((run / "run.json").read_text())
        assert info["status"] == "stopped" and info["step"] < 3000


def _sweep_results() -> Any:
    """scripts/sweep_results.py as a module."""
    path = Path(__file__).parents[1] / "scripts" / "sweep_results.py"
    spec = importlib.util.spec_from_file_location("sweep_results", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

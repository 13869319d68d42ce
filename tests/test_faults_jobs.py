"""Nothing lost, nothing silently wrong (issue #16), for the writing jobs: one writer per
output (real processes), a dead writer's lock taken over, resume keyed by each input's
identity (never its position), up-front sensor checks, provenance that survives a resume, and
a rerun that reports what the first run reported."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.convert import convert_job
from gsf_data.convert.convert_job import convert
from gsf_data.convert.errors import ConversionError
from gsf_data.convert.export_mcap import export_mcap
from gsf_data.convert.input_plan import plan_inputs
from gsf_data.errors import DatasetError
from gsf_data.jobs.input_identity import file_identity
from gsf_data.jobs.output_lock import LOCK_FILE, TEMPORARY_NAME, LockHolder, output_lock
from gsf_data.lidar.ld_job import simulate_lidar
from gsf_data.lidar.ld_simulation import LdSpec
from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import Manifest
from gsf_data.store.validate import validate
from gsf_data.visibility.visibility_job import run_visibility

REPO = Path(__file__).resolve().parents[1]
SYNTH = SynthSpec(logs=2, frames=1, rig="none", seed=5)
SINCE = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ"


def _python(script: str, *args: object) -> subprocess.Popen[str]:
    """A separate Python process running `script` (argv[1:] = args), as a second user would."""
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script), *map(str, args)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(path: Path, process: subprocess.Popen[str], timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if process.poll() is not None:
            raise AssertionError(f"the process ended first: {process.communicate()}")
        assert time.monotonic() < deadline, f"{path} did not appear"
        time.sleep(0.05)


def _listing(root: Path) -> dict[str, int]:
    """Every file under `root` with its mtime: what a refused job must leave as it was."""
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def _leftovers(root: Path) -> list[str]:
    """What a finished job must not leave: temporary files, the lock, staging."""
    return [
        str(p.relative_to(root))
        for p in root.rglob("*")
        if TEMPORARY_NAME.match(p.name) or p.name in (LOCK_FILE, "_staging")
    ]


def _hashes(root: Path) -> dict[str, str]:
    return {f.path: f.sha256 for f in Manifest.load(root).files()}


@pytest.fixture(scope="module")
def hd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished two-shard dataset to derive from (simulate-lidar, visibility)."""
    out = tmp_path_factory.mktemp("faults") / "hd"
    synthesize(out, SynthSpec(logs=2, frames=2, rig="none", seed=21), progress=False)
    return out


@pytest.fixture(scope="module")
def logs(exported_log: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small MCAPs: a (stereo rig, 3 frames), b (LiDAR only, 3 frames), c (stereo, 2 frames),
    t (a truncated after its first frame)."""
    root = tmp_path_factory.mktemp("logs")
    small = 64 * 1024  # small chunks, so a truncation keeps the chunks of earlier frames
    export_mcap(exported_log / "synth", root / "a.mcap", chunk_size=small, progress=False)
    for name, spec in (
        ("b", SynthSpec(logs=1, frames=3, rig="none", seed=1)),
        ("c", SynthSpec(logs=1, frames=2, rig="stereo", seed=2, image_width=64, image_height=36)),
    ):
        synthesize(root / f"synth_{name}", spec, progress=False)
        export_mcap(root / f"synth_{name}", root / f"{name}.mcap", chunk_size=small, progress=False)
    data = (root / "a.mcap").read_bytes()
    (root / "t.mcap").write_bytes(data[: len(data) * 2 // 3])
    return {name: root / f"{name}.mcap" for name in "abct"}


HOLD_SYNTH = """
    import sys, time
    from pathlib import Path
    import gsf_data.sim.synth_job as synth_job
    out, started, go = map(Path, sys.argv[1:4])
    real = synth_job.write_log

    def held(root, spec, index, tick=None):
        started.touch()  # the lock is held and the first shard under way
        while not go.exists():
            time.sleep(0.05)
        return real(root, spec, index, tick)

    synth_job.write_log = held
    synth_job.synthesize(out, synth_job.SynthSpec(logs=2, frames=1, rig="none", seed=5),
                         progress=False)
"""


def test_a_second_writer_on_one_output_fails_at_once_naming_the_first(
    tmp_path: Path, hd: Path, logs: dict[str, Path]
) -> None:
    out, started, go = tmp_path / "out", tmp_path / "started", tmp_path / "go"
    first = _python(HOLD_SYNTH, out, started, go)
    try:
        _wait_for(started, first)
        before = _listing(out)
        expected = (
            rf"^{re.escape(str(out))} is being written by process {first.pid} on "
            rf"{re.escape(socket.gethostname())} since {SINCE}; expected one job at a time per "
            r"output directory \(wait for it to finish, or write elsewhere\)$"
        )
        seconds = [
            lambda: synthesize(out, SYNTH, progress=False),
            lambda: convert(plan_inputs([logs["a"]], None, None), out, progress=False),
            lambda: simulate_lidar(hd, out, LdSpec(seed=1), progress=False),
            lambda: run_visibility(hd, out, progress=False),
        ]
        for second in seconds:
            started_at = time.monotonic()
            with pytest.raises(DatasetError, match=expected):
                second()
            assert time.monotonic() - started_at < 10  # at once, not after the first is done
        cli = subprocess.run(
            [Path(sys.executable).parent / "gsf-data", "--quiet", "synth", "--out", str(out)],
            capture_output=True,
            text=True,
            cwd=REPO,
        )
        assert _listing(out) == before  # the refused jobs touched nothing
        assert cli.returncode == 1 and cli.stderr.count("error:") == 1
        assert f"is being written by process {first.pid}" in cli.stderr
    finally:
        go.touch()
        _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    assert validate(out, progress=False).ok
    assert not _leftovers(out)


def test_a_waiting_writer_takes_the_lock_once_the_holder_lets_it_go(tmp_path: Path) -> None:
    """`wait`: for short writes (a sweep's reports) that another writer's at once must not
    fail; the lock file the holder removes on leaving is not the one the waiter then holds."""
    out, held = tmp_path / "out", threading.Event()

    def hold() -> None:
        with output_lock(out):
            held.set()
            time.sleep(0.5)

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait(10)
    with pytest.raises(DatasetError, match="is being written by process"), output_lock(out):
        pass
    start = time.monotonic()
    with output_lock(out, wait=True) as lock:
        waited = time.monotonic() - start
        assert (out / LOCK_FILE).is_file() and lock.holder.pid == os.getpid()
    holder.join()
    assert 0.2 < waited < 10 and not (out / LOCK_FILE).exists()


DIE_IN_SYNTH = """
    import os, signal, sys
    from pathlib import Path
    import gsf_data.sim.synth_job as synth_job
    from gsf_data.store.atomic import temporary_sibling
    out, seed = Path(sys.argv[1]), int(sys.argv[2])
    real = synth_job.write_shard

    def dying(root, name, components):
        if name == "part-00001":  # half-way through its second shard's file...
            part = temporary_sibling(Path(root) / "frames" / "part-00001.parquet")
            part.write_bytes(b"PAR1 half a file")
            os.kill(os.getpid(), signal.SIGKILL)  # ...the writer dies, holding the lock
        return real(root, name, components)

    synth_job.write_shard = dying
    synth_job.synthesize(out, synth_job.SynthSpec(logs=2, frames=1, rig="none", seed=seed),
                         progress=False)
"""


def _killed_synth(out: Path, seed: int = 5) -> int:
    """Run a synth job on `out` that is killed half-way; the dead process's id."""
    process = _python(DIE_IN_SYNTH, out, seed)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == -signal.SIGKILL, stderr
    return process.pid


def test_a_lock_left_by_a_dead_writer_is_taken_over_and_its_half_files_removed(
    tmp_path: Path,
) -> None:
    out = tmp_path / "out"
    pid = _killed_synth(out)
    recorded = LockHolder.parse((out / LOCK_FILE).read_text())
    assert recorded is not None and recorded.pid == pid  # the lock file stayed behind
    half = [p for p in out.rglob("*") if TEMPORARY_NAME.match(p.name)]
    assert len(half) == 1
    kept = (out / "frames" / "part-00000.parquet").stat().st_mtime_ns

    with output_lock(out) as lock:  # no process holds it: taken over, half files removed
        assert lock.took_over is not None and lock.took_over.pid == pid
        assert not half[0].exists()
    synthesize(out, SYNTH, progress=False)

    # the committed shard of the same job was kept, the rest written: the same bytes as a
    # run that was never interrupted
    assert (out / "frames" / "part-00000.parquet").stat().st_mtime_ns == kept
    synthesize(tmp_path / "whole", SYNTH, progress=False)
    assert _hashes(out) == _hashes(tmp_path / "whole")
    assert not _leftovers(out)


def test_a_dead_writers_staging_is_not_resumed_by_another_job(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _killed_synth(out, seed=5)
    left = {
        name: stamp
        for name, stamp in _listing(out).items()
        if name != LOCK_FILE and not TEMPORARY_NAME.match(Path(name).name)
    }
    other = SynthSpec(logs=2, frames=1, rig="none", seed=6)
    with pytest.raises(DatasetError) as error:
        synthesize(out, other, progress=False)
    assert str(error.value) == (
        f"{out / '_staging' / 'job.json'}: an interrupted job ('gsf-data synth') is in {out}; "
        f"expected the same command, settings and input to resume it (or remove {out}); "
        "differs in: spec.seed 5, now 6"
    )
    # refused, its committed work kept for its own job; the dead writer's half-written file
    # and its lock are gone
    assert _listing(out) == left


DIE_IN_LD = """
    import os, signal, sys
    from pathlib import Path
    import gsf_data.lidar.ld_job as ld_job
    from gsf_data.lidar.ld_simulation import LdSpec
    src, out = Path(sys.argv[1]), Path(sys.argv[2])
    real = ld_job.write_shard

    def dying(root, name, components):
        if name == "part-00001":
            os.kill(os.getpid(), signal.SIGKILL)
        return real(root, name, components)

    ld_job.write_shard = dying
    ld_job.simulate_lidar(src, out, LdSpec(seed=1), progress=False)
"""


def test_ring_sources_count_every_shard_after_a_killed_simulate_lidar_resumes(
    hd: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ld"
    process = _python(DIE_IN_LD, hd, out)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == -signal.SIGKILL, stderr
    kept = next((out / "lidar").rglob("part-00000.parquet")).stat().st_mtime_ns

    resumed = simulate_lidar(hd, out, LdSpec(seed=1), progress=False)
    whole = simulate_lidar(hd, tmp_path / "whole", LdSpec(seed=1), progress=False)
    assert next((out / "lidar").rglob("part-00000.parquet")).stat().st_mtime_ns == kept
    rings = resumed.provenance["ring_sources"]
    assert rings == whole.provenance["ring_sources"]
    assert sum(rings.values()) == Dataset.open(hd).manifest.num_frames == 4
    assert not _leftovers(out)


def test_an_interrupted_derived_job_resumes_only_from_the_parent_it_read(
    hd: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gsf_data.lidar.ld_job as ld_job

    out, parent = tmp_path / "ld", tmp_path / "parent"
    shutil.copytree(hd, parent)
    real = ld_job.write_shard

    def power_cut(root: Path, name: str, components: dict) -> object:
        if name == "part-00001":
            raise KeyboardInterrupt("power cut")
        return real(root, name, components)

    with monkeypatch.context() as patch:
        patch.setattr(ld_job, "write_shard", power_cut)
        with pytest.raises(KeyboardInterrupt):
            simulate_lidar(parent, out, LdSpec(seed=1), progress=False)
    # the parent is made again in place, from other settings: the staged shard is not its
    shutil.rmtree(parent)
    synthesize(parent, SynthSpec(logs=2, frames=2, rig="none", seed=22), progress=False)
    staged = _listing(out)
    with pytest.raises(
        DatasetError,
        match=r"an interrupted job \('gsf-data simulate-lidar'\) is in .*; differs in: "
        r"parent\.manifest\.mtime_ns \d+, now \d+; parent\.manifest\.content 'sha256:",
    ):
        simulate_lidar(parent, out, LdSpec(seed=1), progress=False)
    assert _listing(out) == staged


def _interrupted_convert(
    monkeypatch: pytest.MonkeyPatch, inputs: list[Path], out: Path, **kwargs: int
) -> None:
    """A conversion that stages every input and dies before its manifest (a power cut)."""

    def power_cut(*args: object, **kw: object) -> None:
        raise KeyboardInterrupt("power cut")

    with monkeypatch.context() as patch:
        patch.setattr(convert_job, "finalize", power_cut)
        with pytest.raises(KeyboardInterrupt):
            convert(plan_inputs(inputs, None, None), out, progress=False, **kwargs)
    assert (out / "_staging").is_dir() and not (out / "manifest.json").exists()


def test_sensor_mismatch_is_one_error_before_any_shard_then_the_log_converts_alone(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "X"
    a, b = logs["a"], logs["b"]
    expected = (
        f"the inputs have different sensors ({a}: LiDAR ['lidar_top'], cameras ['stereo_left', "
        f"'stereo_right']; {b}: LiDAR ['lidar_top'], cameras []); expected every input to have "
        "the same LiDARs and cameras, as every shard of a dataset holds the same components "
        "(differing: ['stereo_left', 'stereo_right']; convert them into separate datasets, or "
        "give a topic map of the sensors they share)"
    )
    with pytest.raises(ConversionError) as error:
        convert(plan_inputs([a, b], None, None), out, progress=False)
    assert str(error.value) == expected
    assert not out.exists()  # nothing written, not even the folder

    # the case that once published a's log: `convert a b` failed, then `convert b`
    runner = CliRunner()
    failed = runner.invoke(main, ["--quiet", "convert", str(a), str(b), "--out", str(out)])
    assert failed.exit_code == 1 and failed.stderr == f"error: {expected}\n"
    assert not out.exists()
    alone = runner.invoke(main, ["--quiet", "convert", str(b), "--out", str(out)])
    assert alone.exit_code == 0, alone.output
    assert Dataset.open(out).log_ids == ("b",) and Dataset.open(out).camera_sensors == ()


def test_an_unfinished_output_of_another_input_list_is_refused_naming_the_difference(
    logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, a2 = tmp_path / "X", tmp_path / "a2.mcap"
    shutil.copy(logs["c"], a2)  # another log (a copy of a would be refused as a duplicate)
    _interrupted_convert(monkeypatch, [logs["a"], a2], out)
    staged = _listing(out)
    job = out / "_staging" / "job.json"
    with pytest.raises(DatasetError) as error:
        convert(plan_inputs([a2], None, None), out, progress=False)
    inputs = [str(logs["a"].resolve()), str(a2.resolve())]
    assert str(error.value) == (
        f"{job}: an interrupted job ('gsf-data convert') is in {out}; expected the same "
        f"command, settings and input to resume it (or remove {out}); differs in: "
        f"spec.inputs {inputs}, now without {inputs[:1]}"
    )
    assert _listing(out) == staged  # refused: the interrupted job's work is as it was

    resumed = convert(plan_inputs([logs["a"], a2], None, None), out, progress=False)
    assert resumed.manifest is not None and Dataset.open(out).log_ids == ("a", "a2")
    first_shard = "frames/part-00000-0000.parquet"
    assert _listing(out)[first_shard] == staged[first_shard]  # resumed, not converted again
    assert not _leftovers(out)


def test_an_input_replaced_between_runs_is_converted_again(
    logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    given, out = tmp_path / "in" / "x.mcap", tmp_path / "X"
    given.parent.mkdir()
    shutil.copy(logs["a"], given)  # 3 frames: shards part-00000-0000 and -0001
    _interrupted_convert(monkeypatch, [given], out, frames_per_shard=2)
    assert (out / "frames" / "part-00000-0001.parquet").exists()
    shutil.copy(logs["c"], given)  # another log (2 frames: one shard) at the same path

    report = convert(plan_inputs([given], None, None), out, frames_per_shard=2, progress=False)
    assert report.results[0].frames == 2
    fresh = convert(
        plan_inputs([given], None, None), tmp_path / "fresh", frames_per_shard=2, progress=False
    )
    assert _hashes(out) == _hashes(tmp_path / "fresh")  # what is at the path now, only
    assert fresh.manifest is not None
    assert not list(out.rglob("part-00000-0001*"))  # no shard of the old file survives
    assert not _leftovers(out)

    # a finished dataset whose input changed since is refused, naming the input and what
    shutil.copy(logs["a"], given)
    with pytest.raises(
        ConversionError,
        match=rf"^{re.escape(str(out))}: already holds a dataset made from other inputs; "
        rf"expected .*; differs in: {re.escape(str(given.resolve()))}: bytes \d+, now \d+, ",
    ):
        convert(plan_inputs([given], None, None), out, frames_per_shard=2, progress=False)


def test_identity_sees_content_that_size_and_mtime_do_not(tmp_path: Path) -> None:
    one, two = tmp_path / "one.mcap", tmp_path / "two.mcap"
    one.write_bytes(b"\x89MCAP0\r\n" + b"a" * 3_000_000)
    two.write_bytes(b"\x89MCAP0\r\n" + b"a" * 2_999_999 + b"b")  # the same size, the last byte
    stamp = one.stat().st_mtime_ns
    os.utime(two, ns=(stamp, stamp))
    first, second = file_identity(one), file_identity(two)
    assert (first["bytes"], first["mtime_ns"]) == (second["bytes"], second["mtime_ns"])
    assert first["content"] != second["content"]


def test_convert_refuses_a_non_empty_folder_that_is_no_gsf_output(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError) as error:
        convert(plan_inputs([logs["b"]], None, None), folder, progress=False)
    assert str(error.value) == (
        f"{folder}: exists and is not empty, and is no unfinished gsf job's output (no "
        "_staging/job.json); expected an empty output directory"
    )
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]  # left exactly as it was


def test_rerunning_a_conversion_that_reported_errors_reports_them_again(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "T"
    command = ["--quiet", "convert", str(logs["t"]), "--out", str(out)]
    first = CliRunner().invoke(main, command)
    again = CliRunner().invoke(main, command)
    assert first.exit_code == again.exit_code == 1
    (error,) = [line for line in first.stderr.splitlines() if line.startswith("error:")]
    assert re.fullmatch(
        rf"error: {re.escape(str(logs['t']))}: file is truncated.* at byte \d+; kept the 1 "
        "frames before it",
        error,
    )
    assert again.stderr == first.stderr and again.stdout == first.stdout
    manifest = Manifest.load(out)
    assert manifest.provenance["errors"] == [error.removeprefix("error: ")]
    assert not _leftovers(out)


def test_a_finished_conversion_with_other_settings_is_refused_naming_them(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "X"
    plans = plan_inputs([logs["b"]], None, None)
    convert(plans, out, frames_per_shard=2, progress=False)
    before = _listing(out)
    with pytest.raises(ConversionError) as error:
        convert(plans, out, frames_per_shard=3, progress=False)
    assert str(error.value) == (
        f"{out}: already holds a dataset converted from these inputs with other settings; "
        "expected an empty output directory or one converted with these; differs in: "
        "frames_per_shard 2, now 3"
    )
    assert _listing(out) == before

"""The three programs share one error convention (gsf_data/jobs/entry_point.py): a user error is
one `error:` line and exit 1, a bad option one `error:` line and exit 2, an unexpected error one
line that points to --debug, and --debug / GSF_DEBUG=1 show the traceback."""

from __future__ import annotations

import io
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import click
import pytest
from click.testing import CliRunner, Result
from model_fixtures import tiny_dataset  # noqa: F401 (fixture)

import gsf
import gsf_data.cli
import gsf_model.cli
from gsf_data import progress
from gsf_data.cli import main as data_main
from gsf_data.store.dataset import Dataset
from gsf_eval import report as eval_report
from gsf_eval.cli import main as eval_main
from gsf_model.cli import main as model_main

PROGRAMS: dict[str, click.Group] = {
    "gsf-data": data_main,
    "gsf-model": model_main,
    "gsf-eval": eval_main,
}


def invoke(program: str, *args: object, env: dict[str, str] | None = None) -> Result:
    return CliRunner().invoke(PROGRAMS[program], [str(a) for a in args], env=env)


def error_lines(result: Result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.strip()]


def assert_one_error_line(result: Result, status: int, *needles: str) -> str:
    lines = error_lines(result)
    assert result.exit_code == status, (result.exit_code, result.stderr)
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# one bad option value per program: click's usage error, exit 2
USAGE_ERRORS = {
    "gsf-data": ("simulate-lidar", "src", "--out", "dst", "--beams", "0"),
    "gsf-model": (
        "train",
        "--config",
        "hd_lidar_tiny",
        "--data",
        "d",
        "--out",
        "o",
        "--epochs",
        "x",
    ),
    "gsf-eval": ("report", "run", "--ap-style", "nonsense"),
}


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_a_bad_option_value_is_one_error_line_and_exit_2(program: str) -> None:
    line = assert_one_error_line(invoke(program, *USAGE_ERRORS[program]), 2)
    assert f"see '{program}" in line and "--help" in line


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_an_unknown_command_is_a_usage_error(program: str) -> None:
    assert_one_error_line(invoke(program, "no-such-command"), 2, "no-such-command")


def test_gsf_data_user_error_names_the_path(tmp_path: Path) -> None:
    assert_one_error_line(invoke("gsf-data", "info", tmp_path / "absent"), 1, "absent")


def test_gsf_model_user_error_names_the_config(tmp_path: Path) -> None:
    result = invoke(
        "gsf-model", "train", "--config", "no_such_config", "--data", tmp_path, "--out", tmp_path
    )
    assert_one_error_line(result, 1, "no_such_config")


def test_gsf_eval_user_error_names_the_run_directory(tmp_path: Path) -> None:
    assert_one_error_line(invoke("gsf-eval", "report", tmp_path / "no_run"), 1, "no_run")


def test_an_output_path_under_a_file_is_a_user_error(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory\n")
    result = invoke(
        "gsf-data", "synth", "--out", blocker / "dataset", "--logs", "1", "--frames", "1"
    )
    assert_one_error_line(result, 1, str(blocker))


def _raise(error: BaseException) -> Callable[..., object]:
    def fail(*args: object, **kwargs: object) -> object:
        raise error

    return fail


# a library function each program calls, replaced by one that fails unexpectedly
UNEXPECTED = {
    "gsf-data": (gsf_data.cli, "summarize", ("info", "somewhere")),
    "gsf-model": (gsf_model.cli, "shipped_configs", ("configs",)),
    "gsf-eval": (eval_report, "report_run", ("report", "somewhere")),
}


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_an_unexpected_error_is_one_line_pointing_to_debug(
    program: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    module, name, args = UNEXPECTED[program]
    monkeypatch.setattr(module, name, _raise(RuntimeError("boom")))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "somewhere").mkdir()
    line = assert_one_error_line(invoke(program, *args), 1, "RuntimeError", "boom")
    assert "run with --debug for the traceback" in line


@pytest.mark.parametrize("how", ["flag-first", "flag-last", "env"])
def test_debug_shows_the_traceback(how: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gsf_data.cli, "summarize", _raise(RuntimeError("boom")))
    args: list[str] = ["info", "somewhere"]
    env = None
    if how == "flag-first":
        args.insert(0, "--debug")
    elif how == "flag-last":
        args.append("--debug")
    else:
        env = {"GSF_DEBUG": "1"}
    result = invoke("gsf-data", *args, env=env)
    assert result.exit_code == 1
    assert "Traceback (most recent call last)" in result.stderr
    assert "RuntimeError: boom" in result.stderr
    assert result.stderr.rstrip().splitlines()[-1].startswith("error: unexpected RuntimeError")


def test_debug_also_shows_the_traceback_of_a_user_error(tmp_path: Path) -> None:
    result = invoke("gsf-data", "--debug", "info", tmp_path / "absent")
    assert result.exit_code == 1
    assert "Traceback" in result.stderr and "DatasetError" in result.stderr


def test_a_missing_optional_dependency_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        gsf_model.cli, "shipped_configs", _raise(ModuleNotFoundError("no torch", name="torch"))
    )
    line = assert_one_error_line(invoke("gsf-model", "configs"), 1, "torch")
    assert "pip install 'gsf[model]'" in line and "whl/cpu" in line


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_version_and_help_list_the_global_flags(program: str) -> None:
    version = invoke(program, "--version")
    assert version.exit_code == 0 and version.stdout.strip() == f"{program} {gsf.__version__}"
    text = invoke(program, "--help").stdout
    for flag in ("--version", "--debug", "--quiet"):
        assert flag in text


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_console_scripts_follow_the_convention(program: str) -> None:
    """The installed scripts, run as a user runs them: version, then a usage error."""
    script = Path(sys.executable).parent / program
    version = subprocess.run([script, "--version"], capture_output=True, text=True)
    assert version.returncode == 0 and version.stdout.strip() == f"{program} {gsf.__version__}"
    bad = subprocess.run([script, "no-such-command"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("error: ")


def test_progress_writes_lines_to_a_log_and_nothing_when_quiet() -> None:
    log = io.StringIO()
    for _ in progress.progress_bar(range(3), desc="hash", unit="file", file=log):
        pass
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines and lines[-1].startswith("hash: 3/3 file")
    # a training loop that updates and sets its postfix every step still writes one line
    # per interval, not one per step
    busy = io.StringIO()
    bar = progress.progress_bar(total=500, desc="train", unit="step", file=busy)
    for step in range(500):
        bar.update(1)
        bar.set_postfix(loss=step)
    bar.close()
    assert busy.getvalue() == "train: 500/500 step [00:00 elapsed, loss=499]\n"
    progress.set_quiet(True)
    try:
        quiet = io.StringIO()
        for _ in progress.progress_bar(range(3), desc="hash", unit="file", file=quiet):
            pass
        assert quiet.getvalue() == ""
    finally:
        progress.set_quiet(False)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_labelled_process_writes_labelled_lines_even_on_a_terminal() -> None:
    # one of several jobs sharing a terminal (ablate --jobs): lines that say whose they are
    progress.set_label("hd (seed 1)")
    try:
        terminal = _Terminal()
        for _ in progress.progress_bar(range(3), desc="train", unit="step", file=terminal):
            pass
        assert terminal.getvalue() == "hd (seed 1): train: 3/3 step [00:00 elapsed]\n"
    finally:
        progress.set_label(None)
    unlabelled = _Terminal()
    for _ in progress.progress_bar(range(3), desc="train", unit="step", file=unlabelled):
        pass
    assert "\r" in unlabelled.getvalue()  # tqdm's own bar again


def test_quiet_anywhere_on_the_command_line_silences_progress(dataset_path: Path) -> None:
    loud = invoke("gsf-data", "validate", dataset_path)
    assert loud.exit_code == 0 and "validate" in loud.stderr and "\r" not in loud.stderr
    quiet = invoke("gsf-data", "validate", dataset_path, "--quiet")
    assert quiet.exit_code == 0 and quiet.stderr == ""
    assert quiet.stdout.startswith("OK ")
    # the switch was this command's: a caller's later work (a notebook, a test) is not silenced
    assert not progress.is_quiet()


def test_a_bad_setting_is_named_by_its_flag_on_the_command_line(tmp_path: Path) -> None:
    """The library names the field (iou_threshold); the program names the option (--iou)."""
    from gsf_eval.errors import EvaluationError
    from gsf_eval.settings import EvalSettings

    with pytest.raises(EvaluationError, match=r"^iou_threshold: expected a value in \(0, 1\]"):
        EvalSettings(iou_threshold=2.0)
    (tmp_path / "run").mkdir()
    result = invoke("gsf-eval", "report", tmp_path / "run", "--iou", "2")
    line = assert_one_error_line(result, 1)
    assert line.startswith("error: --iou: expected a value in (0, 1]"), line


def test_a_job_setting_is_named_by_its_flag(dataset_path: Path, tmp_path: Path) -> None:
    result = invoke(
        "gsf-data",
        "simulate-lidar",
        dataset_path,
        "--out",
        tmp_path / "ld",
        "--azimuth-subsample",
        "4",
        "--azimuth-phase",
        "4",
    )
    line = assert_one_error_line(result, 1)
    assert line.startswith("error: --azimuth-phase: expected a value in [0, 4), got 4"), line
    assert not (tmp_path / "ld").exists()


@pytest.mark.parametrize(
    ("error", "expected"),
    [
        (PermissionError(13, "Permission denied", "/data/out"), "/data/out: Permission denied"),
        (OSError(28, "No space left on device", "/data/out/part.parquet"), "No space left"),
        (IsADirectoryError(21, "Is a directory", "/data/x"), "/data/x: Is a directory"),
    ],
)
def test_os_errors_on_user_paths_are_user_errors(
    error: OSError, expected: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Permission denied or a full disk while a command works: one line naming the path (root
    is never denied here, and no test fills a disk, so the library call raises them)."""
    monkeypatch.setattr(gsf_data.cli, "summarize", _raise(error))
    line = assert_one_error_line(invoke("gsf-data", "info", "somewhere"), 1, expected)
    assert "unexpected" not in line and "--debug" not in line


# every command that writes an output directory (or, for export-mcap, a file), as typed
WRITING_COMMANDS: dict[str, tuple[str, ...]] = {
    "synth": ("gsf-data", "synth", "--out", "{out}", "--logs", "1", "--frames", "1"),
    "convert": ("gsf-data", "convert", "{mcap}", "--out", "{out}"),
    "simulate-lidar": ("gsf-data", "simulate-lidar", "{src}", "--out", "{out}", "--beams", "4"),
    "visibility": ("gsf-data", "visibility", "{src}", "--out", "{out}"),
    "export-mcap": ("gsf-data", "export-mcap", "{src}", "--log", "{log}", "--out", "{out}"),
    "train": (
        "gsf-model",
        "train",
        "--config",
        "hd_lidar_tiny",
        "--data",
        "{train_src}",
        "--out",
        "{out}",
        "--max-steps",
        "1",
        "--batch-size",
        "1",
    ),
}


@pytest.mark.parametrize(
    ("command", "where"),
    [
        (command, where)
        for command in sorted(WRITING_COMMANDS)
        for where in ("an existing file", "below a file")
        # export-mcap's output is a file: an existing one is replaced, as cp and tar do
        if (command, where) != ("export-mcap", "an existing file")
    ],
)
def test_an_output_that_cannot_be_written_is_one_error_line(
    exported_log: Path,
    tiny_dataset: Path,  # noqa: F811 (the fixture imported above)
    tmp_path: Path,
    command: str,
    where: str,
) -> None:
    """--out naming a file, or a path under one (what a folder one may not write gives, as
    far as a test running as root can make one): one line naming the path, nothing written."""
    blocker = tmp_path / "taken"
    blocker.write_text("a user's file\n")
    out = blocker if where == "an existing file" else blocker / "out"
    src = exported_log / "synth"
    values = {"out": out, "mcap": exported_log / "log.mcap", "src": src, "train_src": tiny_dataset}
    values["log"] = Dataset.open(src).manifest.shards[0].log_ids[0]
    program, *args = WRITING_COMMANDS[command]
    result = invoke(program, *(a.format(**values) for a in args), "--quiet")
    line = assert_one_error_line(result, 1, str(blocker))
    assert "unexpected" not in line and "--debug" not in line, line
    assert blocker.read_text() == "a user's file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]

"""The programs' entry points: console scripts run their click group through entry_point.run."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points

import pytest


@pytest.mark.parametrize("program", ["gsf-data", "gsf-model", "gsf-eval"])
def test_console_scripts_run_through_the_entry_point(program: str) -> None:
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == program]
    assert script.value.endswith(".cli:run")
    code = f"""
import atexit, gc, sys
atexit.register(lambda: print("frozen", gc.get_freeze_count() > 0))
sys.argv = [{program!r}, "--help"]
from {script.module} import run
run()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "Usage:" in out.stdout and out.stdout.rstrip().endswith("frozen True")


def test_a_failing_command_keeps_its_exit_status(tmp_path) -> None:
    code = f"""
import sys
sys.argv = ["gsf-data", "info", {str(tmp_path / "absent")!r}]
from gsf_data.cli import run
run()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 1
    assert "error:" in out.stderr and "absent" in out.stderr


def test_a_full_disk_names_the_output_being_written() -> None:
    """pyarrow's and zlib's writers report a full disk without a file name: the error line
    names the command's --out instead of leaving the user to guess which write failed."""
    import errno

    from gsf_data.jobs.entry_point import describe_os_error

    pyarrows = OSError("Error writing bytes to file. Detail: [errno 28] No space left on device")
    line = describe_os_error(pyarrows, "out/ds")
    assert line.startswith("out/ds: no space left on its device while writing it")
    plain = OSError(errno.ENOSPC, "No space left on device")
    assert describe_os_error(plain, "x.mcap").startswith("x.mcap: no space left")
    # an error that names its file keeps naming it; without an --out the reason stands alone
    named = OSError(errno.ENOSPC, "No space left on device", "out/ds/_staging/a.parquet")
    assert describe_os_error(named, "out/ds").startswith("out/ds/_staging/a.parquet: ")
    assert describe_os_error(plain, None) == "No space left on device"

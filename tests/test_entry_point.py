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

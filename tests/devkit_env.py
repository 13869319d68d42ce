"""nuscenes-devkit, which pins numpy < 2, in its own environment beside gsf's.

`make test` builds it (scripts/nuscenes_env.sh: .venv-nuscenes with numpy < 2 and
nuscenes-devkit 1.2.0); tests that need the devkit run code there in a subprocess and skip,
saying how to build it, where it is absent.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON = Path(os.environ.get("GSF_NUSCENES_PYTHON", ROOT / ".venv-nuscenes" / "bin" / "python"))


def run_in_devkit(code: str, *args: str) -> str:
    """stdout of `code` run by the devkit's Python (skip where that environment is absent)."""
    if not PYTHON.is_file():
        pytest.skip(f"no nuscenes-devkit environment at {PYTHON} (bash scripts/nuscenes_env.sh)")
    done = subprocess.run(
        [str(PYTHON), "-c", code, *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def run_script_in_devkit(script: Path, *args: str) -> str:
    """stdout of a script run by the devkit's Python (skip where it is absent)."""
    return run_in_devkit(
        f"import runpy, sys; sys.argv = {[str(script), *args]!r}; "
        f"runpy.run_path({str(script)!r}, run_name='__main__')"
    )

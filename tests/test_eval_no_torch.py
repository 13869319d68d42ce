"""gsf_eval must not import torch: evaluation runs where no deep-learning stack is installed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gsf_eval

MODULES = sorted(
    p.stem for p in Path(gsf_eval.__file__).parent.glob("*.py") if p.stem != "__init__"
)


def test_no_module_of_gsf_eval_imports_torch() -> None:
    assert {"cli", "evaluate", "iou", "matching", "report", "compare", "plots"} <= set(MODULES)
    code = (
        "import sys\n"
        + "".join(f"import gsf_eval.{name}\n" for name in MODULES)
        + "from click.testing import CliRunner\n"
        + "from gsf_eval.cli import main\n"
        + "assert CliRunner().invoke(main, ['report', '--help']).exit_code == 0\n"
        + "loaded = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
        + "print(loaded)\n"
        + "sys.exit(1 if loaded else 0)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip() == "[]"

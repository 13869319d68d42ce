"""The programs' first numba kernel skips numba's scipy import, and only the programs do."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

PROBE = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    {setup}
    from gsf_data.geometry.points_in_boxes import count_points_in_boxes
    counts = count_points_in_boxes(
        np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1)
    )
    loaded_scipy = "scipy.linalg" in sys.modules
    import numba
    import numba.np.arraymath as arraymath

    @numba.njit
    def dot(a, b):
        return np.dot(a, b)

    import numba.np.linalg as linalg

    print(json.dumps({{
        "restored": arraymath.ensure_blas is linalg.ensure_blas,
        "counts": counts.tolist(),
        "scipy_before_dot": loaded_scipy,
        "have_blas": arraymath._HAVE_BLAS,
        "dot": float(dot(np.ones(3), np.arange(3.0))),
    }}))
    """
)


def _run(setup: str) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(setup=setup)], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_a_program_runs_numba_kernels_without_importing_scipy() -> None:
    result = _run("from gsf_data.jobs.numba_startup import skip_blas_probe; skip_blas_probe()")
    assert result["counts"] == [1]
    assert result["scipy_before_dot"] is False
    assert result["have_blas"] is False
    assert result["restored"] is True  # numba's own ensure_blas is back everywhere
    # np.dot still compiles: numba imports scipy itself when a kernel needs BLAS
    assert result["dot"] == 3.0


def test_the_library_keeps_numbas_default() -> None:
    result = _run("import gsf_data.cli, gsf_eval.cli  # importing gsf installs nothing")
    try:
        import scipy.linalg  # noqa: F401
    except ImportError:  # without scipy numba finds no BLAS either way
        assert result["have_blas"] is False
    else:
        assert result["have_blas"] is True
    assert result["counts"] == [1] and result["dot"] == 3.0


def test_the_programs_entry_point_skips_the_probe() -> None:
    """`entry_point.run`, as the console scripts call it, on a command that runs a kernel."""
    code = textwrap.dedent(
        """
        import sys
        import click
        import numpy as np
        from gsf_data.jobs import entry_point

        @click.group(cls=entry_point.Program)
        def program():
            pass

        @program.command()
        def count():
            from gsf_data.geometry.points_in_boxes import count_points_in_boxes

            counts = count_points_in_boxes(
                np.zeros((2, 3)), np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1)
            )
            print(int(counts[0]), "scipy.linalg" in sys.modules)

        sys.argv = ["prog", "count"]
        entry_point.run(program)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2", "False"]

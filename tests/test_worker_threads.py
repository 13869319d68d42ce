"""Worker processes run numba's and numpy's BLAS pools on one thread (worker_threads)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import json, sys
import numpy as np  # the BLAS loads with numpy
from threadpoolctl import threadpool_info
{setup}
blas = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
import numba
print(json.dumps({{"blas": blas, "numba": numba.get_num_threads()}}))
"""


def _threads(setup: str) -> dict[str, list[int] | int]:
    """The BLAS pools' and numba's thread counts in a fresh process after `setup`."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(setup=setup)],
        capture_output=True,
        text=True,
        check=True,
        env={"PATH": "", "NUMBA_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2"},
    )
    result: dict[str, list[int] | int] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.parametrize(
    "setup",
    [
        "from gsf_data.jobs.worker_threads import single_threaded; single_threaded()",
        "from gsf_data.jobs.shard_jobs import _init_worker; _init_worker()",
        "from gsf_model.data import worker_init; worker_init(0)",
    ],
    ids=["single_threaded", "shard_worker", "dataloader_worker"],
)
def test_a_worker_runs_one_blas_and_one_numba_thread(setup: str) -> None:
    before = _threads("")
    if not before["blas"] or max(before["blas"]) < 2:  # type: ignore[arg-type]
        pytest.skip(f"numpy's BLAS runs one thread here already ({before})")
    after = _threads(setup)
    assert after["blas"] and set(after["blas"]) == {1}, after  # type: ignore[arg-type]
    assert after["numba"] == 1, after

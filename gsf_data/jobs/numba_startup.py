"""A command's first numba kernel without scipy's linear algebra import.

The first numba kernel a process runs (or loads from numba's cache) imports numba's NumPy
support, and that import probes for a BLAS by importing `scipy.linalg` wherever scipy is
installed: 0.15-0.35 s on this project's 2-core machine, most of it scipy's array-API layer
touching every NumPy submodule (`numpy.f2py` included). The probe's answer only picks how
numba's `np.correlate` / `np.convolve` take inner products (BLAS or a loop); `np.dot`,
`np.linalg` and the other BLAS-backed functions import scipy themselves when a kernel using
them compiles, whatever the probe said. gsf's kernels use none of them.

`skip_blas_probe()` answers the probe "no BLAS" without importing scipy, for the rest of the
process: it wraps the import of `numba.np.arraymath` (the probing module) so that, while that
module runs, numba's `ensure_blas` raises ImportError as it does without scipy, and puts the
real one back (in numba's linalg and in the probing module) right after. It is called by the
programs' entry point (`entry_point.run`: the processes of `gsf-data`, `gsf-model` and
`gsf-eval`) and by gsf's local shard workers (`shard_jobs._init_worker`, which run only gsf's
jobs, also when a library call asks for workers); importing gsf never calls it, so a user's
own numba code in a Python session keeps numba's default. Ray workers and the figures' helper
process (no numba) do not.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from collections.abc import Sequence
from types import ModuleType

_PROBING_MODULE = "numba.np.arraymath"


def _no_blas() -> None:
    raise ImportError("gsf: numba's BLAS probe skipped (see gsf_data.jobs.numba_startup)")


class _ProbeWithoutScipy(importlib.abc.Loader):
    """Runs the probing module with numba's `ensure_blas` answering "no BLAS"."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        import numba.np.linalg as linalg

        ensure_blas = linalg.ensure_blas
        linalg.ensure_blas = _no_blas  # what the probing module imports by name
        try:
            self.loader.exec_module(module)
        finally:
            linalg.ensure_blas = ensure_blas
            if getattr(module, "ensure_blas", None) is _no_blas:
                module.ensure_blas = ensure_blas  # type: ignore[attr-defined]


class _ProbeFinder(importlib.abc.MetaPathFinder):
    """Finds the probing module as the path finder does, with `_ProbeWithoutScipy` as its
    loader, the first time it is looked for; then finds nothing (it stays in sys.meta_path,
    which imports on other threads may be walking)."""

    def __init__(self) -> None:
        self.used = False

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != _PROBING_MODULE or self.used:
            return None
        self.used = True
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is not None and spec.loader is not None:
            spec.loader = _ProbeWithoutScipy(spec.loader)
        return spec


def skip_blas_probe() -> None:
    """Have numba's BLAS probe answer "no BLAS" without importing scipy, whenever numba's
    NumPy support is first imported in this process. Nothing happens when it already was."""
    if _PROBING_MODULE in sys.modules or any(isinstance(f, _ProbeFinder) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _ProbeFinder())

"""Where `gsf-eval report` draws its figures: in this process, or in one helper process that
starts with the command, so that matplotlib's import (~0.25 s) and the drawing (~0.3 s for the
plots, ~0.2 s for the gallery at 9,000 frames) run on another core while this one reads the
data and evaluates.

A figure is named by "module:function" (a function of `gsf_eval.plots`, `gsf_eval.gallery`,
`gsf_eval.protocols.sections`), so the evaluating process never imports matplotlib when the
helper draws; the arguments travel by pickle (a few MB at the paper's test-set scale).
"""

from __future__ import annotations

import importlib
import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import Any

# imported by the helper as it starts, while the evaluation runs
_PRELOAD = ("gsf_eval.plots", "gsf_eval.gallery")


def _call(target: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)(*args, **kwargs)


def _preload() -> None:
    """Imports the drawing modules and draws one throwaway figure: a process's first figure
    pays for loading fonts and the text and PNG machinery (~0.15 s), paid here while the
    evaluation runs rather than after it."""
    for module in _PRELOAD:
        importlib.import_module(module)
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(2.0, 1.5), dpi=50)
    FigureCanvasAgg(figure)
    axis = figure.subplots(1, 1)
    axis.plot([0, 1], [0, 1], label="warm-up")
    axis.set_title("warm-up")
    axis.set_xlabel("x")
    axis.legend()
    figure.savefig(io.BytesIO(), format="png")


class FigurePool:
    """Draws figures here (`background=False`) or in one helper process started now.

    Use as a context manager; leaving it waits for the figures still being drawn, or, when
    leaving on an exception, cancels them and ends the helper.
    """

    def __init__(self, background: bool) -> None:
        self._executor: ProcessPoolExecutor | None = None
        self._submitted: list[Future[Any]] = []
        if background:
            # spawn, not fork: the evaluating process holds pyarrow's and numba's threads
            context = multiprocessing.get_context("spawn")
            self._executor = ProcessPoolExecutor(1, mp_context=context, initializer=_preload)
            self._submitted.append(self._executor.submit(int))  # starts the helper now

    def submit(self, target: str, /, *args: Any, **kwargs: Any) -> Future[Any]:
        """`target(*args, **kwargs)` ("module:function"), drawn now or in the helper."""
        if self._executor is not None:
            submitted = self._executor.submit(_call, target, args, kwargs)
            self._submitted.append(submitted)
            return submitted
        future: Future[Any] = Future()
        try:
            future.set_result(_call(target, args, kwargs))
        except Exception as e:  # raised where the caller asks for the result, as the helper's
            future.set_exception(e)
        return future

    def close(self, cancel: bool = False) -> None:
        """Wait for the figures being drawn, then end the helper; with `cancel` (leaving on an
        error), end it at once instead: it may still be importing matplotlib, ~1 s a failed
        command would otherwise spend waiting before its error line.

        The helper is ended, not asked to exit, either way: once its last figure is written
        and its result received it has nothing left to do, and a Python process that has
        loaded matplotlib takes 0.15-0.35 s (here) to tear its modules down, which the
        command would otherwise wait for.
        """
        if self._executor is None:
            return
        executor, self._executor = self._executor, None
        if not cancel:
            wait(self._submitted)
        # ProcessPoolExecutor has no public way to end its workers before Python 3.14
        helpers = list(getattr(executor, "_processes", {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for helper in helpers:
            helper.terminate()
        for helper in helpers:
            helper.join()

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close(cancel=error is not None)

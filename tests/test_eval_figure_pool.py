"""The report's figures drawn in a helper process (gsf_eval/figure_pool.py): same results as
drawn here, errors raised where asked for, and a `gsf-eval report` process that never imports
matplotlib itself."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_eval.figure_pool import FigurePool
from gsf_eval.training_log import TrainingLog

COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


def _log() -> TrainingLog:
    import numpy as np

    steps = np.arange(1, 11)
    return TrainingLog(
        steps=steps,
        loss=10.0 / steps,
        terms={"a": 5.0 / steps},
        val_steps=np.array([10]),
        val_loss=np.array([1.5]),
    )


def test_background_pool_draws_in_another_process(tmp_path: Path) -> None:
    with FigurePool(background=True) as pool:
        assert pool.submit("os:getpid").result() != os.getpid()
        drawn = pool.submit("gsf_eval.plots:plot_loss_curve", _log(), tmp_path / "a.png", title="t")
    with FigurePool(background=False) as here:
        inline = here.submit(
            "gsf_eval.plots:plot_loss_curve", _log(), tmp_path / "b.png", title="t"
        )
    assert drawn.result() == tmp_path / "a.png" and inline.result() == tmp_path / "b.png"
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


@pytest.mark.parametrize("background", [True, False])
def test_a_failing_figure_raises_where_its_result_is_asked(tmp_path: Path, background) -> None:
    with FigurePool(background=background) as pool:
        future = pool.submit("gsf_eval.plots:plot_loss_curve", None, tmp_path / "x.png", title="t")
        with pytest.raises(AttributeError):
            future.result()


def test_report_command_draws_without_importing_matplotlib(tmp_path: Path) -> None:
    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=2, rig="none"), progress=False)
    boxes = Dataset.open(tmp_path / "synth").read_component("boxes").select(COLUMNS)
    # frame 1 without detections: its boxes are missed, so the gallery has an entry to return
    boxes = boxes.filter(pc.equal(boxes.column("frame_id"), 0))
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(
        boxes.append_column("score", [[0.9] * boxes.num_rows]), run / "predictions.parquet"
    )
    (run / "run.json").write_text(json.dumps({"dataset": str(tmp_path / "synth")}))
    code = f"""
import sys
import gsf_eval.cli
sys.argv = ["gsf-eval", "report", {str(run)!r}, "--bootstrap", "0"]
if __name__ == "__main__":
    try:
        gsf_eval.cli.run()
    except SystemExit as e:
        assert not e.code, e.code
    # the gallery's entries come back without bringing the drawing code (PIL, the renderer)
    print("matplotlib" in sys.modules, "pandas" in sys.modules, "gsf_eval.gallery" in sys.modules)
"""
    script = tmp_path / "report.py"
    script.write_text(code)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-3:] == ["False", "False", "False"], out.stdout
    eval_dir = run / "eval"
    for name in ("ap_vs_distance.png", "pr_curve.png", "metrics.json", "report.md"):
        assert (eval_dir / name).stat().st_size > 0, name
    assert "![" in (eval_dir / "report.md").read_text()
    assert "| most misses |" in (eval_dir / "report.md").read_text()


def test_leaving_on_an_error_ends_the_helper_without_waiting_for_it() -> None:
    """A command that fails early does not wait for the helper to finish importing
    matplotlib: the helper is ended and the error goes on."""
    with pytest.raises(RuntimeError, match="early"), FigurePool(background=True) as pool:
        executor = pool._executor
        assert executor is not None
        helpers = list(executor._processes.values())  # type: ignore[attr-defined]
        raise RuntimeError("early")
    assert helpers and not any(h.is_alive() for h in helpers)


def test_plots_are_cropped_as_matplotlibs_tight_bbox(tmp_path: Path) -> None:
    """The plots' crop, measured once from the canvas's renderer, gives the pixels
    matplotlib's bbox_inches="tight" (which draws the figure an extra time) gives."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    from gsf_eval.plots import _save

    def figure() -> Figure:
        fig = Figure(figsize=(6.0, 4.0), dpi=110)
        FigureCanvasAgg(fig)
        top, bottom = fig.subplots(2, 1, sharex=True)
        top.plot([0, 10, 20, 50], [90, 80, 60, 30], marker="o", label="a long series label")
        # wider than the figure: the crop must grow past the canvas, as "tight" does
        top.set_title(
            "car: BEV AP by distance (IoU 0.5, all-points AP, < 50 m, visible in front)" * 2
        )
        top.legend(loc="lower left")
        bottom.bar([5, 15, 25], [300, 200, 100])
        bottom.set_xlabel("distance (m)")
        bottom.set_ylabel("ground truth\n(boxes)")
        return fig

    _save(figure(), tmp_path / "ours.png")
    figure().savefig(tmp_path / "tight.png", format="png", bbox_inches="tight")
    ours = np.asarray(Image.open(tmp_path / "ours.png"))
    tight = np.asarray(Image.open(tmp_path / "tight.png"))
    assert ours.shape == tight.shape and ours.shape[1] > 6.0 * 110  # the title widened it
    assert np.array_equal(ours, tight)

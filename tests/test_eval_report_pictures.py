"""`gsf-eval report` with pictures: matches.parquet, the gallery of the worst frames and the
loss curve from the run's metrics.jsonl."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from click.testing import CliRunner
from PIL import Image

from gsf_data.sim.synth_job import SynthSpec, synthesize
from gsf_data.store.dataset import Dataset
from gsf_eval.cli import main

COLUMNS = ["log_id", "frame_id", "category", "x", "y", "z", "length", "width", "height", "yaw"]


def test_report_pictures(tmp_path: Path) -> None:
    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=3, rig="none"), progress=False)
    boxes = Dataset.open(tmp_path / "synth").read_component("boxes")
    frame_id = boxes.column("frame_id").to_numpy()
    # frame 2 loses every detection (its boxes all missed), frame 1 gains far false positives
    kept = boxes.filter(pa.array(frame_id != 2)).select(COLUMNS).to_pandas()
    ghosts = kept[kept["frame_id"] == 1].copy()
    ghosts["x"] += 500.0
    detections = pa.Table.from_pandas(
        pd.concat([kept, ghosts]).assign(score=0.9), preserve_index=False
    )
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(detections, run / "predictions.parquet")
    (run / "run.json").write_text(json.dumps({"dataset": str(tmp_path / "synth")}))
    with (run / "metrics.jsonl").open("w") as f:
        for step in range(1, 21):
            f.write(
                json.dumps({"step": step, "loss": 10.0 / step, "losses": {"a": 5.0 / step}}) + "\n"
            )
        f.write(json.dumps({"step": 20, "val_loss": 1.5}) + "\n")
    result = CliRunner().invoke(main, ["report", str(run), "--bootstrap", "0"])
    assert result.exit_code == 0, result.output
    out = run / "eval"
    matches = pq.read_table(out / "matches.parquet").to_pandas()
    truth = matches[matches["kind"] == "ground_truth"]
    assert len(truth) == boxes.num_rows
    assert set(truth.loc[truth["frame_id"] == 2, "status"].astype(str)) <= {"missed", "ignored"}
    detected = matches[matches["kind"] == "detection"]
    assert sorted(detected["index"]) == list(range(detections.num_rows))
    report = (out / "report.md").read_text()
    assert "## Frames to look at" in report and "| most misses |" in report
    pictures = sorted((out / "gallery").glob("*.png"))
    assert any("misses" in p.name and p.name.endswith("_000002.png") for p in pictures)
    assert any("false_positives" in p.name and p.name.endswith("_000001.png") for p in pictures)
    assert all(Image.open(p).size[0] > 100 for p in pictures)
    assert "![loss curve](loss_curve.png)" in report
    assert (out / "loss_curve.png").read_bytes()[:4] == b"\x89PNG"
    none = CliRunner().invoke(
        main,
        ["report", str(run), "--bootstrap", "0", "--gallery", "0", "--out", str(tmp_path / "e")],
    )
    assert none.exit_code == 0, none.output
    assert not (tmp_path / "e" / "gallery").exists()
    assert np.isfinite(json.loads((out / "metrics.json").read_text())["ap"])


def test_gallery_frames_are_chosen_here_and_drawn_from_their_boxes_alone(tmp_path: Path) -> None:
    """The frames are ranked where the evaluation ran (most misses, then most false
    positives; ties: the earlier frame), and the pictures drawn from only those frames'
    boxes (what travels to the figures' process) are the pictures drawn from all of them."""
    from gsf_eval.evaluate import evaluate_run
    from gsf_eval.gallery import write_gallery
    from gsf_eval.gallery_index import choose_frames
    from gsf_eval.settings import EvalSettings

    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=4, rig="panoramic"), progress=False)
    boxes = Dataset.open(tmp_path / "synth").read_component("boxes").select(COLUMNS)
    table = boxes.to_pandas()
    # frames 1 and 3 lose every detection, frame 2 gains far false positives
    kept = table[~table["frame_id"].isin([1, 3])]
    ghosts = table[table["frame_id"] == 2].assign(x=lambda t: t["x"] + 500.0)
    run = tmp_path / "run"
    run.mkdir()
    pq.write_table(
        pa.Table.from_pandas(pd.concat([kept, ghosts]).assign(score=0.9), preserve_index=False),
        run / "predictions.parquet",
    )
    (run / "run.json").write_text(json.dumps({"dataset": str(tmp_path / "synth")}))
    evaluation, _ = evaluate_run(run, EvalSettings(bootstrap=0))
    outcomes = evaluation.outcomes
    assert outcomes is not None and outcomes.dataset is not None
    misses, false = outcomes.per_frame()
    chosen = choose_frames(outcomes, 2)
    keys = [(c.reason, outcomes.frames.key(c.frame)[1]) for c in chosen]
    worst = sorted({1, 3}, key=lambda f: (-misses[f], f))
    assert keys == [("misses", f) for f in worst] + [("false positives", 2)]
    assert [(c.misses, c.false_positives) for c in chosen] == [
        (int(misses[c.frame]), int(false[c.frame])) for c in chosen
    ]
    part = outcomes.in_frames([c.frame for c in chosen])
    assert part.dataset is None and set(part.gt_frame) == {c.frame for c in chosen}
    assert len(part.gt) < len(outcomes.gt)
    whole = write_gallery(chosen, outcomes, outcomes.dataset, tmp_path / "whole")
    alone = write_gallery(chosen, part, outcomes.dataset, tmp_path / "alone")
    assert whole == alone and len(whole) == 3
    for entry in whole:
        assert (tmp_path / "whole" / entry.path).read_bytes() == (
            tmp_path / "alone" / entry.path
        ).read_bytes()

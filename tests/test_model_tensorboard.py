"""`gsf-model train --tensorboard` (train.tensorboard): metrics.jsonl's records as TensorBoard
scalars, read back with TensorBoard's own event reader."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from model_fixtures import tiny_config, tiny_dataset  # noqa: F401 (fixture)

from gsf_model.train import train


def test_tensorboard_scalars_are_the_logged_records(tiny_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = tiny_config(epochs=1, tensorboard=True)
    train(config, tiny_dataset, tmp_path / "run", max_steps=3, progress=False, predict=False)
    logged = [
        json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    steps = [r for r in logged if "loss" in r]
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"loss", "lr"} <= tags
    assert {f"losses/{term}" for term in steps[0]["losses"]} <= tags
    loss = events.Scalars("loss")
    assert [e.step for e in loss] == [r["step"] for r in steps]
    assert [e.value for e in loss] == pytest.approx([r["loss"] for r in steps], rel=1e-6)


def test_no_tensorboard_directory_by_default(tiny_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    train(
        tiny_config(epochs=1),
        tiny_dataset,
        tmp_path / "run",
        max_steps=1,
        progress=False,
        predict=False,
    )
    assert not (tmp_path / "run" / "tensorboard").exists()

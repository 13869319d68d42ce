from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from vision_fixtures import panoramic_dataset, stereo_dataset  # noqa: F401 (fixtures)

from gsf_data.store.dataset import Dataset
from gsf_model.cli import main
from gsf_model.config import load_config, shipped_configs
from gsf_model.data import Collate, FrameSamples
from gsf_model.model import GSFModel

VISION_CONFIGS = [
    "vision",
    "ld_lidar_vision",
    "hd_lidar_vision",
    "vision_hd_occupancy",
    "mono_nfov",
    "multiview",
    "stereo_cv_supervised",
    "stereo_cv_unsupervised",
    "raycast_stereo_occupancy",
    "raycast_stereo",
    "raycast_mono_occupancy",
]


def _batch(model: GSFModel, root: Path) -> dict:
    ds = Dataset.open(root)
    samples = FrameSamples(
        ds, ds.frame_indices("train"), model.encoder_inputs(), model.head_targets()
    )
    return Collate(samples.inputs, samples.targets)([samples[0], samples[1]])


def _is_stereo(config_name: str) -> bool:
    return "stereo" in config_name or "raycast_mono" in config_name


def test_every_vision_config_is_shipped_and_builds() -> None:
    shipped = set(shipped_configs())
    for name in VISION_CONFIGS:
        assert {name, f"{name}_tiny"} <= shipped
        model = GSFModel.from_config(load_config(name))
        kinds = {type(e).__name__ for e in model.encoders.values()}
        assert kinds & {"RaycastEncoder", "StereoCostVolumeEncoder"}, name


@pytest.mark.parametrize("name", [f"{n}_tiny" for n in VISION_CONFIGS])
def test_tiny_config_takes_a_training_step(
    name: str,
    panoramic_dataset: Path,  # noqa: F811
    stereo_dataset: Path,  # noqa: F811
) -> None:
    torch.manual_seed(0)
    model = GSFModel.from_config(load_config(name))
    batch = _batch(model, stereo_dataset if _is_stereo(name) else panoramic_dataset)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = model.losses(model(batch["inputs"]), batch["targets"])
    optimizer.zero_grad()
    losses["total"].backward()
    optimizer.step()
    assert torch.isfinite(losses["total"])
    assert any(k.startswith("detection/") for k in losses)
    if "stereo_cv" in name:
        assert {"stereo/depth"} <= set(losses) or {"stereo/photometric"} <= set(losses)
    vision = next(e for e in model.encoders.values() if hasattr(e, "features"))
    assert vision.features.stem[0].weight.grad is not None  # the images are learnt from


def test_tiny_multiview_overfits_two_frames(panoramic_dataset: Path) -> None:  # noqa: F811
    torch.manual_seed(0)
    model = GSFModel.from_config(load_config("multiview_tiny"))
    batch = _batch(model, panoramic_dataset)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    # 40 steps: AFDet's neighbourhood offsets learn more slowly than a centre-cell regression
    for _ in range(40):
        loss = model.losses(model(batch["inputs"]), batch["targets"])["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-3:]) < 0.4 * np.mean(losses[:3]), losses


def test_cli_trains_a_vision_config(panoramic_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    run = tmp_path / "run"
    args = ["train", "--config", "mono_nfov_tiny", "--data", str(panoramic_dataset)]
    args += ["--out", str(run), "--epochs", "1", "--batch-size", "2", "--loader-workers", "0"]
    args += ["--eval-split", "val"]  # the fixture's logs: one train, one val
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["config"]["encoders"][0]["type"] == "raycast"
    assert (run / "checkpoints" / "last.pt").exists()
    assert pq.read_table(run / "predictions.parquet").num_rows >= 0
    steps = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps and "loss" in steps[0]


def test_training_warns_when_an_encoder_enlarges_the_images(
    stereo_dataset: Path,  # noqa: F811
) -> None:
    """The stereo tiny configs read 576 x 270; the fixture's pair is 96 x 48."""
    from gsf_data.store.dataset import Dataset
    from gsf_model.train_checks import upsampling_warnings

    dataset = Dataset.open(stereo_dataset)
    inputs = GSFModel.from_config(load_config("raycast_stereo_tiny")).encoder_inputs()
    warnings = list(upsampling_warnings(inputs, dataset))
    assert len(warnings) == 2, warnings  # each camera once, whatever the number of logs
    assert all(
        w.startswith(f"warning: {stereo_dataset}: encoder 'vision' enlarges") for w in warnings
    )
    assert "the 96x48 images of camera 'stereo_left' to 576x270" in warnings[0]
    assert "--image-size 576x270" in warnings[0]
    native = GSFModel.from_config(load_config("raycast_stereo_tiny")).encoder_inputs()
    for encoder_input in native.values():
        encoder_input.image_size = (96, 48)  # type: ignore[attr-defined]
    assert list(upsampling_warnings(native, dataset)) == []

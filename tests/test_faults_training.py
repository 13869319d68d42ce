"""Issue #16: `gsf-model train` refuses, before any checkpoint, a run that could only fail
after training (a missing selection or eval split, bad settings, a config value out of
range); a run that fails or is interrupted once started says so in run.json, at its step."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import Result
from dataset_factory import make_logs, write_dataset
from test_faults_empty_scans import _strict_json
from test_faults_options import PROGRAMS, invoke, one_error_line

from gsf_data.store.dataset import Dataset


@pytest.fixture(scope="module")
def train_only(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset with a train split of 3 frames and no val split."""
    root = tmp_path_factory.mktemp("train_only") / "data"
    log = make_logs(num_frames=3)[0]
    write_dataset(root, [log])
    assert Dataset.open(root).splits == {"train": 3}
    return root


def _train(data: Path, out: Path, *args: object) -> Result:
    return invoke(
        "gsf-model",
        "train",
        "--config",
        "hd_lidar_tiny",
        "--data",
        data,
        "--out",
        out,
        "--loader-workers",
        "0",
        "--quiet",
        *args,
    )


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
@pytest.mark.parametrize(
    ("extra", "split", "needs"),
    [
        ((), "'val'", "validation"),
        (("--no-predict",), "'val'", "validation"),
        (("--selection-split", "train"), "'test'", "final predictions"),
    ],
    ids=["selection", "selection-no-predict", "eval"],
)
def test_train_without_the_selection_or_eval_split_fails_before_any_step(
    train_only: Path, tmp_path: Path, extra: tuple[str, ...], split: str, needs: str
) -> None:
    out = tmp_path / "run"
    result = _train(train_only, out, "--batch-size", "1", "--epochs", "1", *extra)
    one_error_line(result, 1, str(train_only), split, "train: 3 frames", needs)
    assert not out.exists()


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
@pytest.mark.parametrize(
    ("args", "status", "needles"),
    [
        (("--batch-size", "0"), 2, ("'--batch-size'",)),
        (("--epochs", "0"), 2, ("'--epochs'",)),
        (("--max-steps", "0"), 2, ("'--max-steps'",)),
        (("--batch-size", "4"), 1, ("--batch-size", "3 frames", "one batch of 4")),
    ],
)
def test_train_checks_its_settings_before_any_step(
    train_only: Path, tmp_path: Path, args: tuple[str, ...], status: int, needles
) -> None:
    out = tmp_path / "run"
    one_error_line(_train(train_only, out, *args), status, *needles)
    assert not out.exists()


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
@pytest.mark.parametrize(
    ("key", "value"), [("batch_size", "0"), ("epochs", "0"), ("lr", "nan"), ("pct_start", "1.0")]
)
def test_a_config_train_value_out_of_range_names_the_file_and_key(
    train_only: Path, tmp_path: Path, key: str, value: str
) -> None:
    from importlib import resources

    text = (resources.files("gsf_model") / "configs" / "hd_lidar_tiny.toml").read_text()
    config = tmp_path / "bad.toml"
    lines = [line for line in text.splitlines() if not line.startswith(f"{key} =")]
    config.write_text("\n".join(lines).replace("[train]", f"[train]\n{key} = {value}") + "\n")
    out = tmp_path / "run"
    result = invoke("gsf-model", "train", "--config", config, "--data", train_only, "--out", out)
    one_error_line(result, 1, str(config), f"train.{key} = {value}")
    assert not out.exists()


@pytest.fixture(scope="module")
def three_splits(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("three_splits") / "data"
    write_dataset(root, make_logs(num_frames=2, splits=("train", "val", "test")))
    return root


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
def test_a_loss_that_is_not_finite_ends_the_run_at_its_step(
    three_splits: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A diverged run stops at the step whose loss is NaN, naming every loss term, instead of
    writing NaN weights into its checkpoints (and bare NaN into metrics.jsonl)."""
    import torch

    from gsf_model.model import GSFModel

    real = GSFModel.losses
    calls = []

    def diverging(self: GSFModel, *args: object) -> dict[str, torch.Tensor]:
        losses = real(self, *args)
        calls.append(1)
        if len(calls) == 2 and self.training:
            losses["total"] = losses["total"] * float("nan")
        return losses

    monkeypatch.setattr(GSFModel, "losses", diverging)
    out = tmp_path / "run"
    result = _train(three_splits, out, "--batch-size", "1", "--epochs", "2")
    line = one_error_line(result, 1, "step 2: the loss is not finite (", "total nan)")
    assert "lower train.lr" in line
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["step"] == 1
    for text in (out / "metrics.jsonl").read_text().splitlines():
        _strict_json(text)


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
def test_a_run_that_fails_after_training_says_failed(
    three_splits: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gsf_model.train

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("the disk went away")

    monkeypatch.setattr(gsf_model.train, "run_inference", broken)
    out = tmp_path / "run"
    result = _train(three_splits, out, "--batch-size", "1", "--epochs", "1")
    one_error_line(result, 1, "the disk went away")
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["error"] == "RuntimeError: the disk went away"
    assert info["step"] == info["total_steps"] == 2
    assert (out / info["checkpoint"]).is_file()
    assert not (out / "predictions.parquet").exists()


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
def test_an_interrupted_run_says_stopped_at_its_step(
    three_splits: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gsf_model.train

    real_step = gsf_model.train._train_step
    calls = []

    def interrupted(job, batch):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_step(job, batch)

    monkeypatch.setattr(gsf_model.train, "_train_step", interrupted)
    out = tmp_path / "run"
    result = _train(three_splits, out, "--batch-size", "1", "--epochs", "1")
    one_error_line(result, 130, "interrupted")
    info = json.loads((out / "run.json").read_text())
    assert (info["status"], info["error"], info["step"]) == ("stopped", "interrupted", 1)
    # checkpoint_every is 50: no checkpoint yet, so none is named
    assert "checkpoint" not in info or (out / info["checkpoint"]).is_file()

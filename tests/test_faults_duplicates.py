"""The same data given twice: `convert` refuses a log given as two inputs (a symlink, a copy,
the path twice), which would put its frames in two splits at once (train/test leakage), and
`train --resume` refuses a checkpoint trained on another dataset at the same path."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from dataset_factory import make_logs, write_dataset
from real_data import real_file
from test_faults_options import PROGRAMS, invoke, one_error_line

KITTI_MCAP = "mcap/kitti_000000_ros2.mcap"


@pytest.mark.parametrize(
    ("duplicate", "reason"),
    [("symlink", "same file"), ("copy", "same content"), ("twice", "same file")],
)
def test_convert_refuses_one_log_given_as_two_inputs_before_writing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, duplicate: str, reason: str
) -> None:
    """A symlink resolves to the input's path, a byte-identical copy has its content
    fingerprint (`jobs.input_identity`): either would convert the log twice, here into train
    and test. Refused before anything is written, naming both inputs."""
    source = real_file(KITTI_MCAP)
    monkeypatch.chdir(tmp_path)
    shutil.copy(source, "a.mcap")
    second = "a.mcap"
    if duplicate == "symlink":
        second = "b.mcap"
        os.symlink("a.mcap", second)
    elif duplicate == "copy":
        second = "b.mcap"
        shutil.copy("a.mcap", second)
    splits = ["--split", "a.mcap=train"]
    if second != "a.mcap":
        splits += ["--split", f"{second}=test"]
    result = invoke("gsf-data", "--quiet", "convert", "a.mcap", second, *splits, "--out", "dup")
    line = one_error_line(result, 1)
    assert line == f"error: {second}: the same log as a.mcap ({reason}); expected each log once"
    assert not Path("dup").exists()


@pytest.mark.skipif("gsf-model" not in PROGRAMS, reason="needs torch")
def test_resume_refuses_a_dataset_changed_at_the_same_path(tmp_path: Path) -> None:
    """The run records its dataset's identity (the sha256 of manifest.json) in every
    checkpoint; `--resume` on another dataset at the same path is refused, while a checkpoint
    from before the identity was recorded resumes as it did (judged by path and config)."""
    import torch

    from gsf_model.run_dir import DATASET_SHA256, dataset_sha256

    data, run = tmp_path / "data", tmp_path / "run"
    write_dataset(data, make_logs(num_frames=2, splits=("train", "val", "test")))
    args = ("--config", "hd_lidar_tiny", "--data", data, "--out", run, "--loader-workers", "0")
    tiny = (*args, "--batch-size", "1", "--epochs", "1", "--no-predict", "--quiet")
    first = invoke("gsf-model", "train", *tiny, "--max-steps", "1")
    assert first.exit_code == 0, first.stderr
    last = run / "checkpoints" / "last.pt"
    recorded = torch.load(last, weights_only=True)[DATASET_SHA256]
    assert recorded == dataset_sha256(data)
    # into the same run again without --resume: refused, and not worded as if --resume was
    # given
    again = invoke("gsf-model", "train", *tiny, "--max-steps", "1")
    line = one_error_line(again, 1, "holds checkpoints of an earlier run", "or to resume that run")
    assert not line.startswith("error: --resume:")

    shutil.rmtree(data)  # another dataset, same path, same frame count (same schedule)
    write_dataset(data, make_logs(seed=1, num_frames=2, splits=("train", "val", "test")))
    changed = invoke("gsf-model", "train", *tiny, "--max-steps", "2", "--resume")
    one_error_line(
        changed,
        1,
        f"error: --resume: {run} was trained on {data} as it was (manifest sha256 "
        f"{recorded[:12]}...), which has changed since; expected the same dataset",
    )
    assert torch.load(last, weights_only=True)["step"] == 1  # the checkpoint is as it was

    # an old run directory's checkpoint, without the identity, resumes as before
    saved = torch.load(last, weights_only=True)
    del saved[DATASET_SHA256]
    torch.save(saved, last)
    old = invoke("gsf-model", "train", *tiny, "--max-steps", "2", "--resume")
    assert old.exit_code == 0, old.stderr
    resumed = torch.load(last, weights_only=True)
    assert resumed["step"] == 2 and resumed[DATASET_SHA256] == dataset_sha256(data)

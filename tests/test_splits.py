"""Splits: whole logs dealt to train / val / test (synth), a split per input (convert), and
training that chooses its checkpoint on one split and is scored on another (issue #19)."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner, Result
from dataset_factory import make_logs, write_dataset

from gsf_data.store.dataset import Dataset
from gsf_data.store.splits import (
    DEFAULT_SPLIT_RATIOS,
    assign_log_splits,
    parse_split_ratios,
    split_counts,
)


def invoke(program: str, *args: object) -> Result:
    if program == "gsf-data":
        from gsf_data.cli import main
    elif program == "gsf-eval":
        from gsf_eval.cli import main
    else:
        from gsf_model.cli import main
    return CliRunner().invoke(main, [str(a) for a in args])


def _split_of_logs(root: Path) -> dict[str, set[str]]:
    """{log id: the splits its frames are in}."""
    frames = Dataset.open(root).read_component("frames", ["log_id", "split"]).to_pandas()
    return {log: set(group.split) for log, group in frames.groupby("log_id")}


@pytest.mark.parametrize("num_logs", range(1, 30))
def test_every_split_gets_a_log_from_three_logs_and_counts_follow_the_ratios(
    num_logs: int,
) -> None:
    counts = split_counts(num_logs, DEFAULT_SPLIT_RATIOS)
    assert sum(counts) == num_logs
    if num_logs >= 3:
        assert min(counts) >= 1
    for count, (_, ratio) in zip(counts, DEFAULT_SPLIT_RATIOS, strict=True):
        # each split within one log of its quota once every split has one
        assert count == 0 or abs(count - num_logs * ratio) < 1 or count == 1
    splits = assign_log_splits(num_logs, DEFAULT_SPLIT_RATIOS, seed=3)
    assert [splits.count(name) for name, _ in DEFAULT_SPLIT_RATIOS] == counts


def test_the_documented_protocol_of_12_logs_is_8_2_2() -> None:
    assert split_counts(12, DEFAULT_SPLIT_RATIOS) == [8, 2, 2]
    assert split_counts(3, DEFAULT_SPLIT_RATIOS) == [1, 1, 1]
    assert split_counts(2, DEFAULT_SPLIT_RATIOS) == [1, 1, 0]


def test_the_deal_is_deterministic_from_the_seed_and_depends_on_it() -> None:
    deals = {tuple(assign_log_splits(12, DEFAULT_SPLIT_RATIOS, seed)) for seed in range(8)}
    assert len(deals) > 1  # which logs are held out is not their index
    assert assign_log_splits(12, DEFAULT_SPLIT_RATIOS, 5) == assign_log_splits(
        12, DEFAULT_SPLIT_RATIOS, 5
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("train", "expected NAME=RATIO"),
        ("train=0", "a ratio > 0"),
        ("train=nan", "a ratio > 0"),
        ("train=1,train=2", "repeat"),
        ("all=1", "not 'all'"),
        ("tr ain=1", "letters, digits"),
    ],
)
def test_bad_split_ratios_are_refused(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_split_ratios(text)


def test_ratios_are_normalised() -> None:
    assert parse_split_ratios("train=8,val=2,test=2") == (
        ("train", 8 / 12),
        ("val", 2 / 12),
        ("test", 2 / 12),
    )


def test_synth_deals_whole_logs_to_the_splits_it_is_given(tmp_path: Path) -> None:
    out = tmp_path / "synth"
    args = ["--logs", "4", "--frames", "1", "--rig", "none", "--seed", "2", "--quiet"]
    result = invoke("gsf-data", "synth", "--out", out, *args, "--splits", "a=1,b=1")
    assert result.exit_code == 0, result.stderr
    ds = Dataset.open(out)
    assert ds.splits == {"a": 2, "b": 2}
    assert all(len(splits) == 1 for splits in _split_of_logs(out).values())
    again = tmp_path / "default"
    result = invoke("gsf-data", "synth", "--out", again, *args[:-1])
    assert Dataset.open(again).splits == {"train": 2, "val": 1, "test": 1}
    bad = invoke("gsf-data", "synth", "--out", tmp_path / "bad", *args, "--splits", "a=x")
    assert bad.exit_code == 2 and "'--splits'" in bad.stderr and not (tmp_path / "bad").exists()


def _mcap_logs(tmp_path: Path) -> list[Path]:
    """Three MCAP logs a, b and c (synthetic logs of different seeds: convert refuses a log
    given twice)."""
    from gsf_data.convert.export_mcap import export_mcap
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    for seed, name in enumerate("abc"):
        spec = SynthSpec(logs=1, frames=2, rig="none", seed=seed)
        synthesize(tmp_path / f"synth_{name}", spec, progress=False)
        export_mcap(tmp_path / f"synth_{name}", tmp_path / f"{name}.mcap", progress=False)
    return [tmp_path / f"{name}.mcap" for name in "abc"]


def test_convert_sets_a_split_per_input_and_for_all_inputs(tmp_path: Path) -> None:
    logs = _mcap_logs(tmp_path)
    out = tmp_path / "per_input"
    split_args = ["--split", "val", "--split", f"{logs[2]}=test", "--split", f"{logs[0]}=train"]
    result = invoke("gsf-data", "convert", *logs, "--out", out, *split_args, "--quiet")
    assert result.exit_code == 0, result.stderr
    assert _split_of_logs(out) == {"a": {"train"}, "b": {"val"}, "c": {"test"}}
    # the splits are part of the input: another split is another conversion, not a resume
    again = invoke("gsf-data", "convert", *logs, "--out", out, "--split", "test", "--quiet")
    assert again.exit_code == 1 and "split" in again.stderr
    wrong = invoke(
        "gsf-data", "convert", *logs, "--out", tmp_path / "w", "--split", "other.mcap=test"
    )
    assert wrong.exit_code == 1 and "other.mcap is not one of the inputs" in wrong.stderr
    assert not (tmp_path / "w").exists()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """hd_lidar_tiny for 2 epochs on a train / val / test dataset of one log each, validated
    every epoch: (dataset, run)."""
    pytest.importorskip("torch", reason="training needs the model extra (torch)")
    root = tmp_path_factory.mktemp("three_splits")
    data = root / "data"
    write_dataset(data, make_logs(num_frames=2, splits=("train", "val", "test")))
    run = root / "run"
    fast = ["--epochs", "2", "--batch-size", "1", "--loader-workers", "0", "--quiet"]
    result = invoke(
        "gsf-model", "train", "--config", "hd_lidar_tiny", "--data", data, "--out", run, *fast
    )
    assert result.exit_code == 0, result.stderr
    return data, run


def test_training_chooses_on_val_and_is_scored_on_test(trained: tuple[Path, Path]) -> None:
    _, run = trained
    info = json.loads((run / "run.json").read_text())
    assert info["selection_split"] == "val" and info["split"] == "test"
    assert info["checkpoint"] == "checkpoints/best.pt"
    validations = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("val_loss" in v for v in validations)
    test_log = {"log-c"}
    predicted = set(pq.read_table(run / "predictions.parquet").column("log_id").to_pylist())
    assert predicted <= test_log
    report = invoke("gsf-eval", "report", run, "--quiet")
    assert report.exit_code == 0 and "optimistic" not in report.stderr, report.stderr


def _predict(run: Path, data: Path, out: Path, split: str) -> Path:
    result = invoke(
        "gsf-model", "predict", "--run", run, "--data", data, "--out", out,
        "--split", split, "--loader-workers", "0", "--warmup", "0", "--quiet",
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    return out


@pytest.mark.parametrize(("split", "warned"), [("val", True), ("all", True), ("test", False)])
def test_scoring_the_split_that_chose_the_checkpoint_warns_in_one_line(
    trained: tuple[Path, Path], tmp_path: Path, split: str, warned: bool
) -> None:
    """best.pt run on its own dataset's val split (or every split) is scored with one warning
    line, also in metrics.json; on the test split, without."""
    data, run = trained
    again = _predict(run, data, tmp_path / "again", split)
    recorded = json.loads((again / "run.json").read_text())["selection_split"]
    assert recorded == "val"
    result = invoke("gsf-eval", "report", again)
    assert result.exit_code == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if "optimistic" in line]
    assert len(lines) == (1 if warned else 0), result.stderr
    if warned:
        assert lines[0].startswith("warning: ") and "'val'" in lines[0]
    metrics = json.loads((again / "eval" / "metrics.json").read_text())
    assert any("optimistic" in w for w in metrics["warnings"]) == warned


def test_validate_refuses_a_log_spread_over_two_splits(tmp_path: Path) -> None:
    """A log's frames are near-copies: a log in train and test would score the model on what
    it trained on, so `gsf-data validate` names such a log."""
    import dataclasses

    from dataset_factory import Log

    log = make_logs(num_frames=4, splits=("train",))[0]
    frames = [dataclasses.replace(f, split="test") if f.frame_id >= 2 else f for f in log.frames]
    write_dataset(tmp_path / "mixed", [Log(log.log_id, frames, log.calibration)])
    result = invoke("gsf-data", "validate", tmp_path / "mixed")
    assert result.exit_code == 1
    assert "log 'log-a' is in splits ['test', 'train']" in result.output + result.stderr
    clean = tmp_path / "clean"
    write_dataset(clean, make_logs(num_frames=2, splits=("train", "test")))
    assert invoke("gsf-data", "validate", clean).exit_code == 0

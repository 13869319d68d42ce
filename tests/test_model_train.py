from __future__ import annotations

import copy
import json
import os
import shutil
import socket
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
import torch.multiprocessing as mp
from click.testing import CliRunner
from model_fixtures import TINY_CONFIG, tiny_config, tiny_dataset  # noqa: F401 (fixture)

from gsf_data.errors import GsfError
from gsf_data.store.dataset import Dataset
from gsf_model.cli import main
from gsf_model.config import from_dict
from gsf_model.data import Collate, FrameSamples
from gsf_model.model import GSFModel
from gsf_model.train import train


def test_overfits_two_frames(tiny_dataset: Path) -> None:  # noqa: F811
    """Adam on one fixed batch of the 2 training frames: the loss collapses and the decoded
    cars land on the ground-truth ones."""
    torch.manual_seed(0)
    model = GSFModel.from_config(tiny_config())
    ds = Dataset.open(tiny_dataset)
    samples = FrameSamples(
        ds, ds.frame_indices("train"), model.encoder_inputs(), model.head_targets()
    )
    batch = Collate(samples.inputs, samples.targets)([samples[0], samples[1]])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    # 80 steps: at 40 the cars found ranged 14-17 of 21 across CPU kinds and thread counts
    for _ in range(80):
        loss = model.losses(model(batch["inputs"]), batch["targets"])["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-3:]) < 0.3 * np.mean(losses[:3]), losses
    model.eval()
    with torch.no_grad():
        detections = model.detect(model(batch["inputs"]))
    boxes = ds.read_component("boxes").to_pandas()
    found = total = 0
    for (log_id, frame_id), det in zip(batch["keys"], detections, strict=True):
        gt = boxes[
            (boxes.log_id == log_id)
            & (boxes.frame_id == frame_id)
            & (boxes.category == "car")
            & (boxes.x.abs() < 24)
            & (boxes.y.abs() < 24)
            & (boxes.num_lidar_points > 20)
        ]
        cars = det.boxes[(det.label == 0) & (det.score > 0.3)]
        for row in gt.itertuples():
            total += 1
            found += bool((np.hypot(cars[:, 0] - row.x, cars[:, 1] - row.y) < 1.0).any())
    assert total > 0 and found >= 0.7 * total, (found, total)


def test_resume_refuses_another_config_or_dataset(
    tiny_dataset: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    """A resume continues the same run: weights of another config (even one that builds the
    same network) or of another dataset are refused, naming what differs; loader workers may
    change."""
    config = tiny_config(epochs=2, batch_size=1)
    run = tmp_path / "run"
    train(config, tiny_dataset, run, max_steps=1, progress=False, predict=False)
    raw = copy.deepcopy(config.raw)
    raw["name"] = "other"  # the same network and schedule under another config's name
    other = from_dict(raw, "other.toml")
    with pytest.raises(GsfError, match=r"last.pt: is a checkpoint of another run \(name "):
        train(other, tiny_dataset, run, max_steps=2, resume=True, progress=False, predict=False)
    copy_of_data = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy_of_data)
    with pytest.raises(GsfError, match=rf"\(dataset {tiny_dataset}, now {copy_of_data}\)"):
        train(config, copy_of_data, run, max_steps=2, resume=True, progress=False, predict=False)
    fewer_workers = tiny_config(epochs=2, batch_size=1, num_workers=0)
    resumed = train(
        fewer_workers, tiny_dataset, run, max_steps=2, resume=True, progress=False, predict=False
    )
    assert resumed.step == 2


def test_resume_gives_the_same_next_step_loss(tiny_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    config = tiny_config(epochs=3, batch_size=1, checkpoint_every=1)
    straight = train(config, tiny_dataset, tmp_path / "a", progress=False, predict=False)
    assert straight.step == 6
    first = train(config, tiny_dataset, tmp_path / "b", max_steps=3, progress=False, predict=False)
    assert first.losses == straight.losses[:3]
    resumed = train(
        config,
        tiny_dataset,
        tmp_path / "b",
        max_steps=4,
        resume=True,
        progress=False,
        predict=False,
    )
    assert resumed.losses == [straight.losses[3]]
    assert torch.equal(
        resumed.parameters,
        train(
            config, tiny_dataset, tmp_path / "c", max_steps=4, progress=False, predict=False
        ).parameters,
    )
    steps = [json.loads(line)["step"] for line in (tmp_path / "b" / "metrics.jsonl").open()]
    assert steps == [1, 2, 3, 4]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_rank(rank: int, world: int, port: int, data: str, out: str) -> None:
    os.environ.update(
        {
            "RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_RANK": str(rank),
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
        }
    )
    torch.set_num_threads(1)
    result = train(
        tiny_config(epochs=2, batch_size=1), data, Path(out) / "run", progress=False, predict=False
    )
    assert not torch.distributed.is_initialized()  # train() closes the group it opened
    torch.save(
        {"parameters": result.parameters, "losses": result.losses}, Path(out) / f"rank{rank}.pt"
    )


def test_ddp_two_cpu_processes_agree(tiny_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    mp.spawn(_ddp_rank, args=(2, _free_port(), str(tiny_dataset), str(tmp_path)), nprocs=2)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert len(r0["losses"]) == len(r1["losses"]) == 2
    assert r0["losses"] != r1["losses"]  # each rank saw its own frame
    assert torch.allclose(r0["parameters"], r1["parameters"], atol=1e-6)
    assert (tmp_path / "run" / "checkpoints" / "last.pt").exists()


def test_cli_train_and_predict_write_the_run_dir(tiny_dataset: Path, tmp_path: Path) -> None:  # noqa: F811
    import tomllib

    config = tmp_path / "tiny.toml"
    config.write_text(_to_toml(TINY_CONFIG))
    assert tomllib.loads(config.read_text())["encoders"][0]["space"]["resolution"] == [
        0.8,
        0.8,
        8.0,
    ]
    runner = CliRunner()
    result = runner.invoke(
        main,
        [
            "train",
            "--config",
            str(config),
            "--data",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "run"),
            "--epochs",
            "1",
            "--batch-size",
            "2",
            "--loader-workers",
            "0",
        ],
    )
    assert result.exit_code == 0, result.output
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["dataset"] == str(tiny_dataset) and info["split"] == "test"
    assert {"config", "seed", "versions", "timings"} <= set(info)
    table = pq.read_table(tmp_path / "run" / "predictions.parquet")
    assert table.column_names == [
        "log_id",
        "frame_id",
        "category",
        "x",
        "y",
        "z",
        "length",
        "width",
        "height",
        "yaw",
        "score",
    ]
    result = runner.invoke(
        main,
        [
            "predict",
            "--run",
            str(tmp_path / "run"),
            "--data",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "again"),
            "--split",
            "all",
            "--loader-workers",
            "0",
            "--warmup",
            "2",
        ],
    )
    assert result.exit_code == 0, result.output
    again = json.loads((tmp_path / "again" / "run.json").read_text())
    assert again["timings"]["frames"] == 6
    assert again["latency_ms"]["warmup"] == 2
    assert again["latency_ms"]["device"].startswith("cpu (")
    assert again["timings"]["latency_ms_p95"] >= again["timings"]["latency_ms_mean"] * 0.5
    assert set(pd.read_parquet(tmp_path / "again" / "predictions.parquet").frame_id) <= {0, 1}
    result = runner.invoke(
        main,
        [
            "train",
            "--config",
            "no_such_config",
            "--data",
            str(tiny_dataset),
            "--out",
            str(tmp_path / "x"),
        ],
    )
    assert result.exit_code != 0 and "shipped" in result.output


def _to_toml(data: dict, prefix: str = "") -> str:
    """Just enough TOML writing for the test config (tables, arrays of tables, scalars)."""
    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value, False))
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            tables += [(key, v, True) for v in value]
        else:
            lines.append(f"{key} = {json.dumps(value)}")
    for key, value, array in tables:
        name = f"{prefix}{key}"
        lines.append(f"[[{name}]]" if array else f"[{name}]")
        lines.append(_to_toml(value, f"{name}."))
    return "\n".join(lines) + "\n"


def test_a_second_writer_on_a_run_directory_fails_at_once(
    tiny_dataset: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    """`train` holds the run directory's writer lock, as dataset jobs hold theirs: while
    another writer holds it, training fails naming that writer and writes nothing."""
    from gsf_data.errors import DatasetError
    from gsf_data.jobs.output_lock import LOCK_FILE, output_lock

    run = tmp_path / "run"
    config = tiny_config(epochs=1, batch_size=1)
    with output_lock(run):
        with pytest.raises(DatasetError, match=r"is being written by process \d+"):
            train(config, tiny_dataset, run, progress=False, predict=False)
        assert sorted(p.name for p in run.iterdir()) == [LOCK_FILE]
    done = train(config, tiny_dataset, run, progress=False, predict=False)
    assert done.step > 0 and not (run / LOCK_FILE).exists()  # released with the run


def test_a_labelled_job_labels_the_notes_it_prints(
    tiny_dataset: Path,  # noqa: F811
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A run of `ablate --jobs` (its process labelled with run and seed) begins the lines it
    prints beside its bars with the label, so several runs' lines on one terminal say whose."""
    from gsf_data.progress import labelled, set_label

    set_label("hd (seed 0)")
    try:
        assert labelled("warning: x") == "hd (seed 0): warning: x"
        train(tiny_config(), tiny_dataset, tmp_path / "run", resume=True, max_steps=1,
              progress=False, predict=False)  # fmt: skip
    finally:
        set_label(None)
    assert "hd (seed 0): no checkpoint in " in capsys.readouterr().out
    assert labelled("warning: x") == "warning: x"

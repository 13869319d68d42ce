"""Inference: a trained model over a dataset split -> predictions.parquet + run.json."""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gsf_data.errors import GsfError
from gsf_data.progress import progress_bar
from gsf_data.store.dataset import Dataset
from gsf_eval.run_dir import (
    BEST_CHECKPOINT,
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT,
    RUN_JSON,
    RunJson,
    read_run_json,
)
from gsf_model.config import TrainSettings, from_dict
from gsf_model.data import EpochSampler, FrameSamples, make_loader, to_device
from gsf_model.heads import Detections
from gsf_model.model import GSFModel
from gsf_model.run_dir import (
    check_predict_output,
    predictions_table,
    write_predictions,
    write_run_json,
)

# untimed forward passes on the first frame before latency is measured (see run_inference)
WARMUP_PASSES = 3


def run_inference(
    model: GSFModel,
    dataset: Dataset,
    split: str | None,
    device: torch.device,
    num_workers: int = 1,
    progress: bool = True,
    warmup: int = WARMUP_PASSES,
) -> tuple[Any, dict[str, Any]]:
    """Detections of every frame of `split`, one frame per forward pass.

    Before the first frame is timed the model runs `warmup` untimed passes on it: the first
    calls pay for allocator growth, lazy kernel selection (cuDNN autotuning, numba dispatch)
    and cold caches, which are not what a deployed model costs per frame.

    Returns the predictions table and timings: latency_ms_mean / latency_ms_p95 per frame
    (forward + decode, data loading excluded; every frame timed after the warm-up),
    latency_warmup_passes, latency_device (a readable device name) and total seconds.
    """
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0 passes, got {warmup}")
    indices = dataset.frame_indices(split)
    samples = FrameSamples(dataset, indices, model.encoder_inputs())
    loader = make_loader(samples, 1, EpochSampler(len(samples), 0, False), num_workers, False)
    model.eval()
    keys: list[tuple[str, int]] = []
    detections: list[Detections] = []
    latencies: list[float] = []
    start = time.perf_counter()
    with torch.no_grad():
        batches = progress_bar(loader, desc=f"predict {split}", unit="frame", enabled=progress)
        for batch in batches:
            inputs = to_device(batch["inputs"], device)
            for _ in range(warmup if not latencies else 0):
                model.detect(model(inputs))
            _synchronize(device)
            t = time.perf_counter()
            dets = model.detect(model(inputs))
            _synchronize(device)
            latencies.append((time.perf_counter() - t) * 1e3)
            keys += batch["keys"]
            detections += dets
    lat = np.asarray(latencies)
    timings = {
        "frames": len(keys),
        "predict_s": time.perf_counter() - start,
        "latency_ms_mean": float(lat.mean()) if len(lat) else float("nan"),
        "latency_ms_p95": float(np.percentile(lat, 95)) if len(lat) else float("nan"),
        "latency_warmup_passes": warmup,
        "latency_device": device_label(device),
    }
    return predictions_table(keys, detections, model.classes), timings


def _synchronize(device: torch.device) -> None:
    # CUDA launches are asynchronous: without this the timer stops before the kernels do.
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def device_label(device: torch.device) -> str:
    """A readable name of what runs inference, e.g. "cuda:0 (NVIDIA H100 80GB HBM3)" or
    "cpu (AMD EPYC 7B13, 1 thread)": latency means little without it."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    threads = torch.get_num_threads()
    return f"cpu ({_cpu_model()}, {threads} thread{'s' if threads != 1 else ''})"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def load_trained(run: Path, checkpoint: str = "best") -> tuple[GSFModel, dict[str, Any]]:
    """The model of a run directory with the weights of checkpoints/<checkpoint>.pt (falls
    back to last.pt when there is no best.pt)."""
    info = read_run_json(run)
    config = from_dict(info["config"], f"{run / RUN_JSON}:config")
    model = GSFModel.from_config(config)
    folder = run / CHECKPOINTS_DIR
    path = folder / f"{checkpoint}.pt"
    if not path.exists():
        path = folder / LAST_CHECKPOINT
    if not path.exists():
        raise FileNotFoundError(f"{folder}: no {checkpoint}.pt or {LAST_CHECKPOINT}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    model.load_state_dict(state["model"])
    return model, {**info, "checkpoint_path": str(path)}


def predict(
    run: Path,
    data: Path,
    out: Path,
    split: str | None = "test",
    checkpoint: str = "best",
    num_workers: int = 1,
    progress: bool = True,
    warmup: int = WARMUP_PASSES,
) -> RunJson:
    """Run the model trained in `run` on `data` and write the run-dir layout to `out`;
    `warmup` untimed passes precede the latency measurement (see `run_inference`).

    A split without frames is an error: its predictions would be empty and its latency
    undefined (NaN in run.json), and scoring them would silently give AP 0.
    """
    dataset = Dataset.open(data)
    check_predict_output(Path(out), Path(run), dataset)
    if len(dataset.frame_indices(split)) == 0:
        what = "the dataset" if split is None else f"split {split!r}"
        raise GsfError(f"{dataset.root}: no frames in {what} to predict on", field="split")
    model, info = load_trained(run, checkpoint)
    threads = int(info.get("train_settings", {}).get("threads", TrainSettings().threads))
    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    model.to(device)
    table, timings = run_inference(model, dataset, split, device, num_workers, progress, warmup)
    write_predictions(out, table)
    # best.pt was chosen on the training run's selection split of its dataset: scoring that
    # split of that dataset again is optimistic, which run.json says for gsf-eval to warn
    same_data = str(Path(data).absolute()) == str(info.get("dataset"))
    from_best = Path(info["checkpoint_path"]).name == BEST_CHECKPOINT
    chosen_on = info.get("selection_split") if same_data and from_best else None
    content: RunJson = {
        "kind": "predict",
        "name": f"{info.get('name') or info.get('config_name')} on {Path(data).name}",
        "config": info["config"],
        "config_name": info.get("config_name"),
        "dataset": str(Path(data).absolute()),
        "split": split,
        "selection_split": chosen_on,
        "seed": info.get("seed"),
        "classes": list(model.classes),
        "source_run": str(Path(run).absolute()),
        "checkpoint": info["checkpoint_path"],
        "trained_on": info.get("dataset"),
        "timings": timings,
    }
    write_run_json(out, content)
    return content

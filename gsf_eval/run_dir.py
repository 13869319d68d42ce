"""What gsf-eval reads from a run directory (docs/format.md, ../DESIGN run-dir contract).

RUN_DIR/predictions.parquet holds the detections; RUN_DIR/run.json (optional when ground
truth is given explicitly) names the dataset and split they were made on and, once measured,
the inference latency. Keys read from run.json:

- "dataset" (or "data"): dataset path, absolute, or relative to RUN_DIR or to the working
  directory (tried in that order);
- "split": the split predicted on (all frames when absent);
- "name": a label for tables and plots (default: the directory's name);
- "latency_ms": mean inference milliseconds per frame, a number or {"mean": ..., "p95": ...,
  "device": ...}; else "timings" {"latency_ms": ...} or {"latency_ms_mean", "latency_ms_p95",
  "latency_device"}; "device" may also stand at the top level.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gsf_eval.errors import EvaluationError

RUN_JSON = "run.json"
PREDICTIONS = "predictions.parquet"
EVAL_DIR = "eval"


@dataclass(frozen=True)
class RunInfo:
    """A run directory as gsf-eval sees it.

    dataset: the dataset named in run.json (resolved), None when run.json names none;
    latency_ms_mean / latency_ms_p95: milliseconds per frame, None when not recorded.
    """

    path: Path
    name: str
    dataset: Path | None
    split: str | None
    latency_ms_mean: float | None
    latency_ms_p95: float | None
    device: str | None

    @property
    def predictions(self) -> Path:
        return self.path / PREDICTIONS

    @property
    def eval_dir(self) -> Path:
        return self.path / EVAL_DIR


def read_run(run_dir: Path | str) -> RunInfo:
    """The run at `run_dir`; run.json may be absent (then only predictions are known)."""
    path = Path(run_dir)
    if not path.is_dir():
        raise EvaluationError(f"{path}: not a directory; expected a run directory")
    source = path / RUN_JSON
    data: dict[str, Any] = {}
    if source.exists():
        try:
            data = json.loads(source.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise EvaluationError(f"{source}: cannot read JSON ({e})") from None
        if not isinstance(data, dict):
            raise EvaluationError(f"{source}: expected a JSON object")
    name = _text(data, "name", source) or path.resolve().name
    dataset = _text(data, "dataset", source) or _text(data, "data", source)
    mean, p95, device = _latency(data, source)
    return RunInfo(
        path=path,
        name=name,
        dataset=None if dataset is None else _resolve(dataset, path, source),
        split=_text(data, "split", source),
        latency_ms_mean=mean,
        latency_ms_p95=p95,
        device=device,
    )


def _text(data: dict[str, Any], key: str, source: Path) -> str | None:
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, dict) and isinstance(value.get("path"), str):
        return value["path"]
    if not isinstance(value, str) or not value:
        raise EvaluationError(f"{source}: {key!r} is {value!r}; expected a non-empty string")
    return value


def _resolve(dataset: str, run_dir: Path, source: Path) -> Path:
    given = Path(dataset)
    candidates = [given] if given.is_absolute() else [run_dir / given, given]
    for candidate in candidates:
        if candidate.exists():
            return candidate
    raise EvaluationError(
        f"{source}: dataset {dataset!r} not found (tried {[str(c) for c in candidates]}); "
        "expected an existing dataset, or pass --gt"
    )


def _latency(data: dict[str, Any], source: Path) -> tuple[float | None, float | None, str | None]:
    value = data.get("latency_ms")
    timings = data.get("timings")
    if value is None and isinstance(timings, dict):
        value = timings.get("latency_ms")
        if value is None and "latency_ms_mean" in timings:
            # gsf-model's own timing keys
            value = {
                "mean": timings["latency_ms_mean"],
                "p95": timings.get("latency_ms_p95"),
                "device": timings.get("latency_device"),
            }
    device = data.get("device")
    mean = p95 = None
    if isinstance(value, dict):
        mean, p95 = value.get("mean"), value.get("p95")
        device = value.get("device", device)
    elif value is not None:
        mean = value
    for label, number in (("mean", mean), ("p95", p95)):
        is_number = isinstance(number, int | float) and not isinstance(number, bool)
        if number is not None and not (is_number and math.isfinite(number)):
            raise EvaluationError(
                f"{source}: latency_ms {label} is {number!r}; expected milliseconds as a number"
            )
    if device is not None and not isinstance(device, str):
        device = str(device)
    return (
        None if mean is None else float(mean),
        None if p95 is None else float(p95),
        device,
    )

"""A run's training log (`metrics.jsonl`, docs/format.md#run-directory) as arrays to plot.

Each line is one JSON object: a training step ({"step", "loss", "losses": {term: value}, ...})
or a validation pass ({"step", "val_loss", "val_losses"}). Lines that are neither are skipped;
a line that is not JSON is an error naming the file and line.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsf_eval.errors import EvaluationError


@dataclass(frozen=True, eq=False)
class TrainingLog:
    """steps, loss: (S,) the training steps and their total loss; terms: {name: (S,)} each
    loss term (NaN where a step lacks it); val_steps, val_loss: (V,) the validation passes."""

    steps: np.ndarray
    loss: np.ndarray
    val_steps: np.ndarray
    val_loss: np.ndarray
    terms: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.steps)


def read_training_log(path: Path) -> TrainingLog:
    steps, loss, val_steps, val_loss = [], [], [], []
    term_rows: list[dict[str, float]] = []
    with path.open() as f:
        for number, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as e:
                raise EvaluationError(
                    f"{path}: line {number} is not JSON ({e.msg}); expected one object per line"
                ) from None
            if "loss" in record and "step" in record:
                steps.append(int(record["step"]))
                loss.append(float(record["loss"]))
                term_rows.append({k: float(v) for k, v in record.get("losses", {}).items()})
            elif "val_loss" in record and "step" in record:
                val_steps.append(int(record["step"]))
                val_loss.append(float(record["val_loss"]))
    names = sorted({k for row in term_rows for k in row})
    terms = {n: np.array([row.get(n, np.nan) for row in term_rows]) for n in names}
    return TrainingLog(
        np.array(steps, np.int64),
        np.array(loss),
        np.array(val_steps, np.int64),
        np.array(val_loss),
        terms,
    )

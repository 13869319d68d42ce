"""The training log: RUN/metrics.jsonl, and the same records as TensorBoard scalars on request.

Every record is one JSON line (a training step, or a validation pass); with TensorBoard on
(`[train] tensorboard = true` or `gsf-model train --tensorboard`), each number of it is also a
scalar in RUN/tensorboard/ at the record's step: `loss`, `lr`, `losses/<term>`, `val_loss`,
`val_losses/<term>`. TensorBoard is an extra (`pip install gsf[tensorboard]`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gsf_data.store import strict_json
from gsf_model.config import ConfigError

TENSORBOARD_DIR = "tensorboard"


class TrainingLog:
    """Appends records to `path` and, where `tensorboard` names a directory, to TensorBoard."""

    def __init__(self, path: Path, tensorboard: Path | None = None) -> None:
        self.path = path
        self.tensorboard = tensorboard
        self._writer: Any = None

    def truncate(self, step: int) -> None:
        """Drop the lines past `step` (a resumed run recomputes them)."""
        if not self.path.exists():
            return
        keep = [
            line
            for line in self.path.read_text().splitlines()
            if line.strip() and json.loads(line).get("step", 0) <= step
        ]
        self.path.write_text("".join(line + "\n" for line in keep))

    def append(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(strict_json.dumps(record, str(self.path), indent=None) + "\n")
        if self.tensorboard is not None:
            self._scalars(record)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _scalars(self, record: dict[str, Any]) -> None:
        if self._writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise ConfigError(
                    "tensorboard logging needs the tensorboard package; install gsf's extra "
                    "(pip install 'gsf[tensorboard]') or leave it off",
                    field="tensorboard",
                ) from None
            assert self.tensorboard is not None
            self._writer = SummaryWriter(log_dir=str(self.tensorboard))
        step = int(record["step"])
        for key, value in record.items():
            if key in ("step", "epoch", "time_s"):
                continue
            if isinstance(value, dict):
                for term, number in value.items():
                    self._writer.add_scalar(f"{key}/{term}", float(number), step)
            elif isinstance(value, int | float):
                self._writer.add_scalar(key, float(value), step)
        self._writer.flush()

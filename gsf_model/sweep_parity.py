"""Sweep parity: the runs of a sensor sweep may differ in their encoders and nothing else.

A sweep answers "what AP would these sensors give?", so every other part of the model must be
the same in all its runs: the backbone's BEV lattice (its Space) and its layers, the detection
head, and the schedule (every [train] setting that changes the weights; loader workers,
threads and checkpoint spacing do not). Auxiliary heads (occupancy) are train-time
supervision from a sensor, so like encoders they may differ. Two runs on the same dataset with
different sensor sets must read the sensors they share through the same encoder: "adding
vision" must leave the LiDAR encoder as it was. Runs with the same sensors compare encoders by
design (stereo cost volume vs Raycast), and across datasets the sensor itself changes (HD vs
LD LiDAR), and its encoder with it. Every camera encoder of a sweep reads its images through
the same image featurizer (channels, blocks, out_channels, output_stride): the paper's stereo
approaches share one, so a gap between them is the uplift's, not the featurizer's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

from gsf_model.backbone import HourglassConfig
from gsf_model.config import ModelConfig, part_config
from gsf_model.encoders.image_features import ImageFeatureConfig
from gsf_model.heads import DETECTION_HEADS, HEADS, CentreHead

# [train] settings that do not change what is learnt
_NOT_SCHEDULE = ("num_workers", "threads", "checkpoint_every")


@dataclass(frozen=True)
class SweepEntry:
    """One run of a sweep as parity sees it: its name, dataset name and resolved config."""

    name: str
    dataset: str
    config: ModelConfig


def run_design(config: ModelConfig) -> dict[str, Any]:
    """What must be equal across a sweep's runs, as plain data with every default filled in:
    "lattice" (the backbone Space table), "backbone", "detection" (type, loss weight and
    settings of the detection head) and "schedule"."""
    backbone = config.backbone
    lattice = backbone.get("space") or config.encoders[0].get("space")
    layers = {k: v for k, v in backbone.items() if k not in ("space", "type")}
    resolved = part_config(HourglassConfig, layers, f"{config.source}: backbone")
    detection = [h for h in config.heads if h.get("type") in DETECTION_HEADS]
    heads = []
    for table in detection:
        settings = {k: v for k, v in table.items() if k not in ("name", "type", "loss_weight")}
        kind = cast(type[CentreHead], HEADS[table["type"]])
        where = f"{config.source}: head {table['name']}"
        head = part_config(kind.config_class, settings, where, ("space",))
        heads.append(
            {
                "type": table["type"],
                "loss_weight": float(table.get("loss_weight", 1.0)),
                "space": table.get("space"),
                **_resolved(head, kind.loss_terms),
            }
        )
    schedule = {k: v for k, v in config.train.as_table().items() if k not in _NOT_SCHEDULE}
    return {
        "lattice": _plain(lattice),
        "backbone": {"type": backbone.get("type", "hourglass"), **_resolved(resolved)},
        "detection": heads,
        "schedule": schedule,
    }


def parity_problems(entries: Sequence[SweepEntry]) -> list[str]:
    """Each way the runs differ beyond their encoders, as one line naming the runs and the
    part; empty when the sweep compares sensors only."""
    problems: list[str] = []
    if not entries:
        return problems
    first = entries[0]
    reference = run_design(first.config)
    for entry in entries[1:]:
        design = run_design(entry.config)
        for part, value in design.items():
            if value != reference[part]:
                problems.append(
                    f"runs {first.name!r} and {entry.name!r} differ in their {part}: "
                    f"{_difference(reference[part], value)}"
                )
    for i, a in enumerate(entries):
        for b in entries[i + 1 :]:
            problems += _encoder_problems(a, b)
    return problems + _featurizer_problems(entries)


def image_featurizers(config: ModelConfig) -> list[tuple[str, dict[str, Any]]]:
    """(encoder name, its image featurizer with every default filled in) of each camera
    encoder (one with `cameras`) of a config."""
    return [
        (
            str(e["name"]),
            _resolved(
                part_config(
                    ImageFeatureConfig,
                    e.get("features", {}),
                    f"{config.source}: encoder {e['name']}.features",
                )
            ),
        )
        for e in config.encoders
        if "cameras" in e
    ]


def _featurizer_problems(entries: Sequence[SweepEntry]) -> list[str]:
    """One line per camera encoder whose image featurizer differs from the sweep's first."""
    found = [(entry.name, *f) for entry in entries for f in image_featurizers(entry.config)]
    if not found:
        return []
    run, encoder, reference = found[0]
    return [
        f"runs {run!r} and {other!r} differ in their image featurizer (encoders {encoder!r} "
        f"and {name!r}): {_difference(reference, features)}"
        for other, name, features in found[1:]
        if features != reference
    ]


def _encoder_problems(a: SweepEntry, b: SweepEntry) -> list[str]:
    """Two runs on one dataset with different sensor sets must read the sensors they share
    through the same encoder (else the gap is not the sensors'); runs with the same sensors
    compare encoders by design, and runs on different datasets read different sensors."""
    if a.dataset != b.dataset:
        return []
    encoders_a = {_sensors(e): _plain(e) for e in a.config.encoders}
    encoders_b = {_sensors(e): _plain(e) for e in b.config.encoders}
    if set(encoders_a) == set(encoders_b):
        return []
    return [
        f"runs {a.name!r} and {b.name!r} on dataset {a.dataset!r} differ in their encoder of "
        f"{', '.join(sensors)}: {_difference(encoders_a[sensors], encoders_b[sensors])}"
        for sensors in encoders_a.keys() & encoders_b.keys()
        if encoders_a[sensors] != encoders_b[sensors]
    ]


def _sensors(encoder: dict[str, Any]) -> tuple[str, ...]:
    """The sensors an encoder table reads: its `sensor` or its `cameras`."""
    if "sensor" in encoder:
        return (str(encoder["sensor"]),)
    return tuple(sorted(str(c) for c in encoder.get("cameras", ())))


def _resolved(config: Any, loss_terms: tuple[str, ...] = ()) -> dict[str, Any]:
    """A part config's fields with the weights of `loss_terms` spelled out (a term the config
    leaves out weighs 1)."""
    fields = dataclasses.asdict(config)
    if loss_terms and "loss_weights" in fields:
        fields["loss_weights"] = {t: 1.0 for t in loss_terms} | dict(fields["loss_weights"])
    return {k: _plain(v) for k, v in fields.items()}


def _plain(value: Any) -> Any:
    """Tuples as lists and ints as floats inside numbers' lists, so TOML spellings compare."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _difference(a: Any, b: Any) -> str:
    """The first keys where two designs differ, e.g. "resolution [0.64, 0.64, 8.0] vs [...]"."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)]
        return "; ".join(f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in keys[:3])
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return "; ".join(_difference(x, y) for x, y in zip(a, b, strict=True) if x != y)
    return f"{a!r} vs {b!r}"

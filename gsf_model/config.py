"""Model configs: TOML (or YAML, when PyYAML is installed) files naming encoders, backbone,
heads and training settings. Shipped configs live in gsf_model/configs/ and are found by name.

Top-level keys: name, classes, [[encoders]] (name, type, + the encoder's keys), [backbone],
[[heads]] (name, type, loss_weight, + the head's keys), [train]. Unknown keys are errors, so a
typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import types
import typing
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, Union

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, as a package, before Python 3.11
    import tomli as tomllib

from gsf_data.errors import GsfError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

TOP_LEVEL = ("name", "classes", "encoders", "backbone", "heads", "train")

PartConfig = TypeVar("PartConfig", bound="DataclassInstance")


class ConfigError(GsfError):
    """A config file that cannot be used; the message names the file and key."""


def part_config(
    kind: type[PartConfig], table: Mapping[str, Any], where: str, skip: Collection[str] = ()
) -> PartConfig:
    """`kind` (a dataclass of config keys and their defaults) from a config table.

    Every key of `table` must be a field of `kind` or in `skip` (keys the caller reads
    itself, e.g. "space"); each value must fit its field's type: an int is taken for a float,
    a list for a tuple (element by element), a table for a nested dataclass, a Literal's
    value must be one of its strings; a bool is never a number. Fields the table leaves out
    keep their defaults. where: the file and table, e.g. "x.toml: encoders[0] (lidar)".
    """
    names = [f.name for f in dataclasses.fields(kind)]
    unknown = sorted(set(table) - set(names) - set(skip))
    if unknown:
        allowed = sorted({*names, *skip})
        raise ConfigError(f"{where}: unknown keys {unknown}; expected some of {allowed}")
    hints = typing.get_type_hints(kind)
    values = {
        name: _typed(table[name], hints[name], f"{where}.{name}") for name in names if name in table
    }
    return kind(**values)


def _typed(value: Any, hint: Any, where: str) -> Any:
    """`value` checked against type `hint` (and converted: ints to floats, lists to tuples,
    tables to dataclasses); raises ConfigError naming `where` and what was expected."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, Mapping):
            return part_config(hint, value, where)
    elif origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        arms = [a for a in args if a is not type(None)]
        if len(arms) == 1:
            return _typed(value, arms[0], where)
    elif origin is Literal:
        if value in args:
            return value
    elif origin is tuple:
        if isinstance(value, list | tuple):
            each = args[:1] * len(value) if args[1:] == (Ellipsis,) else args
            if len(each) == len(value):
                return tuple(
                    _typed(v, t, f"{where}[{i}]")
                    for i, (v, t) in enumerate(zip(value, each, strict=True))
                )
    elif origin in (dict, Mapping):
        if isinstance(value, Mapping):
            return {str(k): _typed(v, args[1], f"{where}.{k}") for k, v in value.items()}
    elif hint is Any:
        return value
    elif isinstance(value, bool):
        if hint is bool:
            return value
    elif hint is float and isinstance(value, int | float):
        return float(value)
    elif hint in (int, str) and isinstance(value, hint):
        return value
    raise ConfigError(f"{where} = {value!r}; expected {_describe(hint)}")


_NOUNS = {int: ("an", "int"), float: ("a", "number"), str: ("a", "string"), bool: ("a", "boolean")}


def _describe(hint: Any) -> str:
    """What a value of type `hint` is, for messages ("an int", "a list [number, int]")."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is Literal:
        return f"one of {list(args)}"
    if origin is tuple and args[1:] == (Ellipsis,):
        return f"a list of {_noun(args[0])}s"
    if origin is tuple:
        return f"a list [{', '.join(_noun(a) for a in args)}]"
    if origin in (dict, Mapping):
        return f"a table of {_noun(args[1])}s"
    if hint in _NOUNS:
        return " ".join(_NOUNS[hint])
    return "a table" if dataclasses.is_dataclass(hint) else f"a {hint}"


def _noun(hint: Any) -> str:
    return _NOUNS[hint][1] if hint in _NOUNS else _describe(hint)


@dataclass(frozen=True, kw_only=True)
class TrainSettings:
    """The [train] table: optimisation, data loading and checkpointing of `gsf-model train`.

    epochs, batch_size (per rank); lr (Adam, and OneCycle's peak), weight_decay, pct_start
    (OneCycle's warm-up fraction), grad_clip (max gradient norm, 0: none); seed (weights and
    batch order); num_workers (DataLoader processes, 0: load in the training process); threads
    (torch intra-op threads of the training and inference process, 0: torch's default: on
    small shared CPUs several threads spin against each other and make ops 10-100x slower);
    checkpoint_every (steps between checkpoints/last.pt); val_every (epochs between
    validation passes, 0: none); train_split (trained on); selection_split (validated on:
    its loss chooses best.pt); eval_split (predicted on with best.pt, and so scored). The
    defaults keep the split that chose the checkpoint out of the one that scores it.
    tensorboard: also log metrics.jsonl's records as TensorBoard scalars (RUN/tensorboard/).
    """

    epochs: int = 10
    batch_size: int = 4
    lr: float = 2e-3
    weight_decay: float = 1e-4
    pct_start: float = 0.3
    grad_clip: float = 10.0
    seed: int = 0
    num_workers: int = 1
    threads: int = 1
    checkpoint_every: int = 50
    val_every: int = 1
    train_split: str = "train"
    selection_split: str = "val"
    eval_split: str = "test"
    tensorboard: bool = False

    @staticmethod
    def from_table(table: Mapping[str, Any], source: str) -> TrainSettings:
        """From a config's [train] table (unknown keys and values of the wrong type are
        ConfigErrors naming `source` and the key)."""
        names = sorted(f.name for f in dataclasses.fields(TrainSettings))
        unknown = sorted(set(table) - set(names))
        if unknown:
            raise ConfigError(f"{source}: unknown [train] keys {unknown}; expected some of {names}")
        settings = part_config(TrainSettings, table, f"{source}: train")
        settings.check(f"{source}: train")
        return settings

    def check(self, where: str) -> None:
        """Raise a ConfigError naming `where` (the file and table) and the key of a value out
        of its range: zero epochs, batches, or checkpoint spacing; a negative count or seed;
        a learning rate, decay or clip that is NaN, infinite or negative; an empty split."""
        for name, value in self.as_table().items():
            low, low_open = _TRAIN_RANGES.get(name, (None, False))
            if isinstance(value, str):
                bad, expected = not value, "a split name"
            elif low is None:
                continue
            else:
                bad = not math.isfinite(value) or value < low or (low_open and value == low)
                sign = ">" if low_open else ">="
                expected = f"{'an int' if isinstance(value, int) else 'a number'} {sign} {low:g}"
                if name == "pct_start":
                    bad, expected = bad or value >= 1, "a number in (0, 1)"
            if bad:
                raise ConfigError(f"{where}.{name} = {value!r}; expected {expected}")

    def as_table(self) -> dict[str, Any]:
        """Every setting by name, in field order (run.json's "train_settings")."""
        return dataclasses.asdict(self)


# each numeric [train] setting's lowest value, and whether it is excluded
_TRAIN_RANGES: dict[str, tuple[float, bool]] = {
    "epochs": (1, False),
    "batch_size": (1, False),
    "checkpoint_every": (1, False),
    "num_workers": (0, False),
    "threads": (0, False),
    "val_every": (0, False),
    "seed": (0, False),
    "lr": (0.0, True),
    "weight_decay": (0.0, False),
    "grad_clip": (0.0, False),
    "pct_start": (0.0, True),
}


@dataclass(frozen=True)
class ModelConfig:
    """A parsed config. raw: the file's content as plain data (stored in run.json and
    checkpoints); source: where it came from."""

    raw: dict[str, Any]
    source: str
    train: TrainSettings = field(default_factory=TrainSettings)

    @property
    def name(self) -> str:
        return str(self.raw.get("name", Path(self.source).stem))

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.raw["classes"])

    @property
    def encoders(self) -> list[dict[str, Any]]:
        return list(self.raw["encoders"])

    @property
    def backbone(self) -> dict[str, Any]:
        return dict(self.raw.get("backbone", {}))

    @property
    def heads(self) -> list[dict[str, Any]]:
        return list(self.raw["heads"])

    def with_train(self, **overrides: Any) -> ModelConfig:
        """A copy with training settings replaced (None values are ignored)."""
        raw = json.loads(json.dumps(self.raw))
        train = dict(raw.get("train", {}))
        train.update({k: v for k, v in overrides.items() if v is not None})
        raw["train"] = train
        return from_dict(raw, self.source)


def shipped_configs() -> list[str]:
    """Names of the configs shipped in gsf_model/configs/."""
    folder = resources.files("gsf_model") / "configs"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_config(path_or_name: str | Path) -> ModelConfig:
    """Load a config file, or a shipped config by name (e.g. "hd_lidar_tiny")."""
    path = Path(path_or_name)
    # a folder of that name (e.g. a run directory) does not hide a shipped config
    if not path.is_file() and path.suffix == "" and str(path_or_name) in shipped_configs():
        text = (resources.files("gsf_model") / "configs" / f"{path_or_name}.toml").read_text()
        return from_dict(
            _parse_toml(text, f"gsf_model/configs/{path_or_name}.toml"),
            f"gsf_model/configs/{path_or_name}.toml",
        )
    if not path.is_file():
        raise ConfigError(
            f"{path}: no such config file, and not a shipped config (shipped: {shipped_configs()})"
        )
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        try:
            import yaml  # type: ignore[import-untyped]
        except ImportError:
            raise ConfigError(
                f"{path}: YAML configs need PyYAML (pip install pyyaml); "
                "or write the config as TOML"
            ) from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})") from None
    elif path.suffix == ".toml":
        data = _parse_toml(text, str(path))
    else:
        raise ConfigError(f"{path}: expected a .toml, .yaml or .yml config file")
    return from_dict(data, str(path))


def _parse_toml(text: str, where: str) -> dict[str, Any]:
    try:
        data: dict[str, Any] = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML ({e})") from None
    return data


def from_dict(data: Any, source: str) -> ModelConfig:
    """Validate the structure of a config's plain data (the parts' own keys are checked when
    the parts are built)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table at the top level")
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise ConfigError(f"{source}: unknown top-level keys {unknown}; expected {list(TOP_LEVEL)}")
    classes = data.get("classes")
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
        raise ConfigError(f"{source}: 'classes' must be a non-empty list of category names")
    for part in ("encoders", "heads"):
        items = data.get(part)
        if not isinstance(items, list) or not items:
            raise ConfigError(f"{source}: expected at least one [[{part}]] table")
        names = []
        for i, item in enumerate(items):
            where = f"{source}: {part}[{i}]"
            if not isinstance(item, dict) or "type" not in item or "name" not in item:
                raise ConfigError(f"{where}: expected a table with 'name' and 'type'")
            names.append(item["name"])
        if len(set(names)) != len(names):
            raise ConfigError(f"{source}: {part} names must be unique, got {names}")
    if "backbone" in data and not isinstance(data["backbone"], dict):
        raise ConfigError(f"{source}: [backbone] must be a table")
    given = data.get("train", {})
    if not isinstance(given, dict):
        raise ConfigError(f"{source}: [train] must be a table")
    return ModelConfig(raw=data, source=source, train=TrainSettings.from_table(given, source))

"""`gsf-model ablate`: train, predict and evaluate every (dataset, config) pair of a sweep,
then compare all runs in one table and one AP-vs-distance plot.

A sweep is a TOML file (or the name of one shipped in gsf_model/sweeps/):

    name = "panoramic"
    [datasets]               # name -> dataset directory (relative: to the working directory)
    hd = "data/synth_hd_vis"
    [train]                  # optional overrides of every run's train settings
    epochs = 2
    [eval]                   # optional scoring region of every report and the comparison
    max_range = 51.2         # metres
    visible_in = []          # cameras every scored object must be visible in
    [[runs]]                 # one per (dataset, config); name defaults to CONFIG-DATASET
    dataset = "hd"
    config = "hd_lidar"      # a shipped config name or a file (relative: to the sweep file)

Each run trains into OUT/NAME (resuming from its last checkpoint when interrupted) and is
skipped once finished, so rerunning a sweep only does what is missing; its report goes to
OUT/NAME/eval and the comparison of all runs to OUT/compare. `Sweep.tiny` swaps every
shipped config for its `*_tiny` variant (`gsf-model ablate SWEEP --tiny`), the scale a CPU
finishes.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, before it joined the standard library
    import tomli as tomllib

from gsf_data.jobs.output_lock import output_lock
from gsf_data.jobs.output_paths import check_outside_inputs
from gsf_data.store.atomic import write_json
from gsf_data.store.dataset import Dataset
from gsf_eval.compare import ComparedRun, compare_runs, write_comparison
from gsf_eval.findings import Claim
from gsf_eval.report import report_run
from gsf_eval.run_dir import PREDICTIONS, RUN_JSON, RunStatus, read_run_json
from gsf_eval.settings import EvalSettings
from gsf_model.config import ConfigError, ModelConfig, load_config, shipped_configs
from gsf_model.sweep_parity import SweepEntry, parity_problems
from gsf_model.sweep_report import write_sweep_report
from gsf_model.sweep_training import TrainTask, train_tasks
from gsf_model.train_checks import check_training_inputs

COMPARE_DIR = "compare"
TINY_SUFFIX = "_tiny"
EVAL_KEYS = ("max_range", "visible_in")


@dataclass(frozen=True)
class SweepRun:
    name: str
    dataset: str
    config: str


@dataclass(frozen=True)
class Sweep:
    """datasets: name -> path; train: overrides applied to every run's train settings;
    evaluation: the scoring region (keys of EVAL_KEYS) unless the caller chooses another."""

    name: str
    source: str
    datasets: dict[str, str]
    runs: tuple[SweepRun, ...]
    train: dict[str, Any] = field(default_factory=dict)
    base: Path | None = None  # folder of the sweep file, for relative config paths
    evaluation: dict[str, Any] = field(default_factory=dict)
    claims: tuple[Claim, ...] = ()  # the paper's findings this sweep tests ([[findings]])

    def tiny(self) -> Sweep:
        """The same sweep with every shipped config replaced by its `*_tiny` variant (narrow
        layers, coarse voxels, small images); a config file, or a config without a shipped
        tiny variant, is an error rather than a silent full-size run."""
        shipped = set(shipped_configs())
        runs = []
        for run in self.runs:
            config = run.config
            if not config.endswith(TINY_SUFFIX):
                config += TINY_SUFFIX
            if config not in shipped:
                raise ConfigError(
                    f"{self.source}: run {run.name!r}: the tiny variant needs a shipped config "
                    f"with a {TINY_SUFFIX} variant; {run.config!r} has none",
                    field="tiny",
                )
            runs.append(dataclasses.replace(run, config=config))
        return dataclasses.replace(self, name=self.name + TINY_SUFFIX, runs=tuple(runs))

    def eval_settings(
        self, max_range: float | None = None, visible_in: tuple[str, ...] | None = None
    ) -> EvalSettings:
        """EvalSettings for the sweep: the caller's max_range / visible_in where given, else
        the sweep's [eval], else gsf_eval's defaults (every box, no camera filter)."""
        if max_range is None:
            max_range = self.evaluation.get("max_range")
        if visible_in is None:
            visible_in = tuple(self.evaluation.get("visible_in", ()))
        return EvalSettings(max_range=max_range, visible_in=visible_in)


def shipped_sweeps() -> list[str]:
    folder = resources.files("gsf_model") / "sweeps"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_sweep(path_or_name: str | Path) -> Sweep:
    """A sweep file, or a shipped sweep by name (e.g. "panoramic")."""
    path = Path(path_or_name)
    # a folder of that name (e.g. the sweep's own --out) does not hide a shipped sweep
    if not path.is_file() and path.suffix == "" and str(path_or_name) in shipped_sweeps():
        source = f"gsf_model/sweeps/{path_or_name}.toml"
        text = (resources.files("gsf_model") / "sweeps" / f"{path_or_name}.toml").read_text()
        base = None
    elif path.is_file():
        source, text, base = str(path), path.read_text(), path.resolve().parent
    else:
        raise ConfigError(
            f"{path}: no such sweep file, and not a shipped sweep (shipped: {shipped_sweeps()})"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML ({e})") from None
    return _parse(data, source, base)


def _parse(data: dict[str, Any], source: str, base: Path | None) -> Sweep:
    datasets = data.get("datasets")
    if not isinstance(datasets, dict) or not datasets:
        raise ConfigError(f"{source}: [datasets] must map names to dataset directories")
    runs = data.get("runs")
    if not isinstance(runs, list) or not runs:
        raise ConfigError(f"{source}: expected at least one [[runs]] with dataset and config")
    parsed = []
    for i, run in enumerate(runs):
        if not isinstance(run, dict) or not {"dataset", "config"} <= run.keys():
            raise ConfigError(f"{source}: runs[{i}]: expected keys dataset and config")
        if run["dataset"] not in datasets:
            raise ConfigError(
                f"{source}: runs[{i}]: dataset {run['dataset']!r} is not in [datasets] "
                f"({sorted(datasets)})"
            )
        name = str(run.get("name") or f"{run['config']}-{run['dataset']}")
        parsed.append(SweepRun(name=name, dataset=str(run["dataset"]), config=str(run["config"])))
    names = [r.name for r in parsed]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: run names must be distinct, got {names}")
    train = data.get("train", {})
    if not isinstance(train, dict):
        raise ConfigError(f"{source}: [train] must be a table of train settings")
    evaluation = data.get("eval", {})
    if not isinstance(evaluation, dict) or not set(evaluation) <= set(EVAL_KEYS):
        raise ConfigError(f"{source}: [eval] may only set {list(EVAL_KEYS)}")
    max_range = evaluation.get("max_range")
    if max_range is not None and (
        not isinstance(max_range, int | float) or isinstance(max_range, bool) or max_range <= 0
    ):
        raise ConfigError(f"{source}: [eval] max_range must be a positive number of metres")
    cameras = evaluation.get("visible_in", [])
    if not isinstance(cameras, list) or not all(isinstance(c, str) and c for c in cameras):
        raise ConfigError(f"{source}: [eval] visible_in must be a list of camera names")
    findings = data.get("findings", [])
    if not isinstance(findings, list) or not all(isinstance(f, dict) for f in findings):
        raise ConfigError(f"{source}: [[findings]] must be tables of claims")
    try:
        claims = tuple(
            Claim.from_table(f, f"{source}: findings[{i}]", names) for i, f in enumerate(findings)
        )
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return Sweep(
        name=str(data.get("name") or Path(source).stem),
        source=source,
        datasets={str(k): str(v) for k, v in datasets.items()},
        runs=tuple(parsed),
        train=dict(train),
        base=base,
        evaluation=dict(evaluation),
        claims=claims,
    )


def run_config(sweep: Sweep, run: SweepRun, overrides: Mapping[str, Any]) -> ModelConfig:
    """The run's model config with the sweep's and then the caller's train overrides."""
    config = run.config
    if sweep.base is not None and Path(config).suffix and not Path(config).is_absolute():
        config = str(sweep.base / config)
    # a None override means "not given", so it must not mask the sweep's own setting
    given = {k: v for k, v in overrides.items() if v is not None}
    return load_config(config).with_train(**{**sweep.train, **given})


def is_finished(run_dir: Path, max_steps: int | None = None) -> bool:
    """Trained to the end (or to max_steps) with predictions written; a run that failed is
    not finished, even past max_steps (its predictions may be an earlier run's)."""
    if not (run_dir / PREDICTIONS).is_file() or not (run_dir / RUN_JSON).is_file():
        return False
    info = read_run_json(run_dir)
    done: RunStatus = "done"
    failed: RunStatus = "failed"
    if info.get("status") == done:
        return True
    if info.get("status") == failed:
        return False
    return max_steps is not None and int(info.get("step") or 0) >= max_steps


def seed_dir(seed: int) -> str:
    """The folder of one training seed below a run's or the comparison's folder."""
    return f"seed-{seed}"


def run_sweep(
    sweep: Sweep,
    out: Path | str,
    *,
    data: Mapping[str, str | Path] | None = None,
    train_overrides: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
    max_steps: int | None = None,
    settings: EvalSettings | None = None,
    finished_only: bool = False,
    jobs: int = 1,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[int, list[ComparedRun]]:
    """Train, predict and report every run of `sweep` with each seed under `out`, compare
    the runs of each seed, and write the sweep's table and findings.

    OUT/RUN/seed-S is one run at one training seed (every seed's runs finish before the next
    seed starts, so an interrupted sweep has whole seeds); OUT/compare/seed-S compares one
    seed's runs; OUT/compare/sweep.md and sweep.json hold the table over seeds and the
    verdicts of the sweep's [[findings]]. data: dataset paths replacing the sweep's, by name.
    seeds: training seeds (default: the configs' train.seed). settings: gsf_eval EvalSettings
    for every report and the comparison (default: the sweep's `eval_settings()`).
    finished_only: train nothing; compare the runs that are finished (a long sweep's partial
    table), each unfinished one left out of its seed and named under the table. A run is
    reported under its own writer lock and OUT/compare written under compare's, so a
    --finished-only table beside a live sweep fails at once, naming the other process,
    rather than write the same files at the same time (the sweep itself waits for them). jobs: runs
    trained at once, each in a process of its own (`sweep_training`; 1: one after another,
    a seed's runs compared as soon as they are all done). Returns each seed's comparison rows.
    """
    settings = settings or sweep.eval_settings()
    out = Path(out)
    paths = {**sweep.datasets, **{k: str(v) for k, v in (data or {}).items()}}
    unknown = sorted(set(data or {}) - set(sweep.datasets))
    if unknown:
        raise ConfigError(
            f"names {unknown}, which {sweep.source} lacks in [datasets]", field="data"
        )
    # every config loads before the first run trains, so a typo fails in seconds
    configs = {r.name: run_config(sweep, r, train_overrides or {}) for r in sweep.runs}
    unequal = parity_problems([SweepEntry(r.name, r.dataset, configs[r.name]) for r in sweep.runs])
    for problem in unequal:
        log(f"warning: {sweep.source}: {problem}; its gaps are not the sensors' alone")
    chosen = tuple(seeds) if seeds else (configs[sweep.runs[0].name].train.seed,)
    # its runs train from these datasets: none may lie in, be or hold the sweep's folder
    check_outside_inputs(out, [("dataset", path) for path in sorted(set(paths.values()))])
    if not finished_only:
        _check_inputs(sweep, configs, paths)

    def task(run: SweepRun, seed: int) -> TrainTask:
        config = configs[run.name].with_train(seed=seed)
        where = Path(paths[run.dataset])
        return TrainTask(
            run.name, seed, run.config, config, where, out / run.name / seed_dir(seed), max_steps
        )

    if jobs > 1 and not finished_only:
        # every unfinished run of every seed first, the earlier seeds' first
        every = [task(r, s) for s in chosen for r in sweep.runs]
        todo = [t for t in every if not is_finished(t.run_dir, max_steps)]
        train_tasks(todo, jobs, progress=progress, log=log)
        trained = {t.run_dir for t in todo}
    else:
        trained = set()
    compared: dict[int, list[ComparedRun]] = {}
    left_out: dict[str, list[int]] = {}
    wait = not finished_only  # for the writer locks: the live sweep waits, a table fails
    for seed in chosen:
        run_dirs = []
        for run in sweep.runs:
            run_dir = out / run.name / seed_dir(seed)
            if run_dir in trained:
                pass  # trained above, at once with others, and said so
            elif is_finished(run_dir, max_steps):
                log(f"{run.name} (seed {seed}): finished, skipped")
            elif finished_only:
                log(f"{run.name} (seed {seed}): not finished, left out")
                left_out.setdefault(run.name, []).append(seed)
                continue
            else:
                train_tasks([task(run, seed)], 1, progress=progress, log=log)
            run_dirs.append(run_dir)
            _report(run_dir, run.name, settings, wait)
        if run_dirs:
            compared[seed] = compare_runs(run_dirs, settings)
            with output_lock(out / COMPARE_DIR, wait=wait):
                write_comparison(compared[seed], out / COMPARE_DIR / seed_dir(seed))
    if not compared:
        raise ConfigError(
            f"no run of {sweep.source} is finished under {out} with seeds "
            f"{', '.join(map(str, chosen))}; expected at least one to compare",
            field="finished_only",
        )
    with output_lock(out / COMPARE_DIR, wait=wait):
        write_sweep_report(sweep, compared, configs, out / COMPARE_DIR, unequal, left_out)
    return compared


def _check_inputs(
    sweep: Sweep, configs: Mapping[str, ModelConfig], paths: Mapping[str, str]
) -> None:
    """Open every run's dataset and check it holds the splits the run needs, so a wrong path
    or a missing split fails before hours of the other runs (GsfError naming it)."""
    opened = {name: Dataset.open(paths[name]) for name in sorted({r.dataset for r in sweep.runs})}
    for run in sweep.runs:
        check_training_inputs(configs[run.name].train, opened[run.dataset], world=1, predict=True)


def _report(run_dir: Path, name: str, settings: EvalSettings, wait: bool) -> None:
    """The run's report, under the run's writer lock (which its training held), so that a
    second `ablate` (a --finished-only table beside the live sweep) never writes it at once."""
    with output_lock(run_dir, wait=wait):
        _label(run_dir, name)
        report_run(run_dir, settings)


def _label(run_dir: Path, name: str) -> None:
    """Name the run after its sweep entry in run.json, which tables and plots label rows by:
    the config's name alone would not tell one config on two datasets apart."""
    info = read_run_json(run_dir)
    if info.get("name") != name:
        info["name"] = name
        write_json(run_dir / RUN_JSON, info)

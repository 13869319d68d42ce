"""`gsf-model`: train GSF models and run them on datasets."""

from __future__ import annotations

from pathlib import Path

import click

from gsf_data.jobs import entry_point
from gsf_data.jobs.entry_point import Program, user_errors
from gsf_data.jobs.option_types import (
    NAMES,
    NON_NEGATIVE_INT,
    NON_NEGATIVE_INTS,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    NameValue,
    ignored_with,
)
from gsf_data.store import strict_json
from gsf_model.config import load_config, shipped_configs


@click.group("gsf-model", cls=Program)
def main() -> None:
    """Train GSF models (gsf-model train) and run them on datasets (gsf-model predict).

    Errors are one `error:` line on stderr (exit 1; 2 for a bad option); --debug shows the
    traceback, --quiet hides progress bars.
    """


@main.command("train")
@click.option(
    "--config",
    "config_path",
    required=True,
    help="Config file (.toml/.yaml) or a shipped config name, e.g. hd_lidar_tiny.",
)
@click.option(
    "--data", required=True, type=click.Path(path_type=Path), help="gsf dataset directory."
)
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Run directory.")
@click.option("--epochs", type=POSITIVE_INT, default=None, help="Override train.epochs.")
@click.option("--batch-size", type=POSITIVE_INT, default=None, help="Override train.batch_size.")
@click.option(
    "--loader-workers",
    "workers",
    type=NON_NEGATIVE_INT,
    default=None,
    help="DataLoader worker processes (train.num_workers; 0: load in the training process).",
)
@click.option(
    "--max-steps",
    type=POSITIVE_INT,
    default=None,
    help="Stop after this global step (the LR schedule still spans all epochs).",
)
@click.option(
    "--selection-split",
    default=None,
    help="Override train.selection_split (validated on; chooses best.pt; default val).",
)
@click.option(
    "--eval-split",
    default=None,
    help="Override train.eval_split (predicted on at the end, and so scored; default test).",
)
@click.option("--resume", is_flag=True, help="Continue from RUN_DIR/checkpoints/last.pt.")
@click.option("--no-predict", is_flag=True, help="Skip predictions on the eval split at the end.")
@click.option(
    "--tensorboard",
    is_flag=True,
    help="Also log to RUN_DIR/tensorboard/ (train.tensorboard; needs gsf[tensorboard]).",
)
@ignored_with("eval_split", "no_predict", True)
def train_command(
    config_path: str,
    data: Path,
    out: Path,
    epochs: int | None,
    batch_size: int | None,
    workers: int | None,
    max_steps: int | None,
    selection_split: str | None,
    eval_split: str | None,
    resume: bool,
    no_predict: bool,
    tensorboard: bool,
) -> None:
    """Train a model on the train split, choose best.pt on the selection split (val) and
    predict the eval split (test); under torchrun --nproc_per_node N it trains with DDP."""
    from gsf_model.train import train

    with user_errors(ValueError, KeyError):
        config = load_config(config_path).with_train(
            selection_split=selection_split,
            eval_split=eval_split,
            tensorboard=True if tensorboard else None,
        )
        result = train(
            config,
            data,
            out,
            epochs=epochs,
            batch_size=batch_size,
            resume=resume,
            max_steps=max_steps,
            num_workers=workers,
            predict=not no_predict,
        )
    click.echo(f"trained {result.step} steps into {result.run}")
    if "latency_ms_mean" in result.timings:
        click.echo(f"predictions: {result.run / 'predictions.parquet'}")


@main.command("predict")
@click.option(
    "--run",
    "run_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="A training run directory.",
)
@click.option(
    "--data", required=True, type=click.Path(path_type=Path), help="gsf dataset to run on."
)
@click.option(
    "--out", required=True, type=click.Path(path_type=Path), help="Run directory to write."
)
@click.option(
    "--split", default="test", show_default=True, help="Split to run on ('all': every frame)."
)
@click.option(
    "--checkpoint",
    default="best",
    show_default=True,
    type=click.Choice(["best", "last"]),
    help="Weights of checkpoints/best.pt (falls back to last.pt) or last.pt.",
)
@click.option(
    "--loader-workers",
    "workers",
    type=NON_NEGATIVE_INT,
    default=1,
    show_default=True,
    help="DataLoader worker processes (0: load in this process).",
)
@click.option(
    "--warmup",
    type=NON_NEGATIVE_INT,
    default=3,
    show_default=True,
    help="Untimed passes on the first frame before latency is measured.",
)
def predict_command(
    run_dir: Path, data: Path, out: Path, split: str, checkpoint: str, workers: int, warmup: int
) -> None:
    """Run a trained model on DATA's split; writes predictions.parquet and run.json."""
    from gsf_model.predict import predict

    with user_errors(ValueError, KeyError):
        content = predict(
            run_dir,
            data,
            out,
            None if split == "all" else split,
            checkpoint,
            workers,
            warmup=warmup,
        )
    t = content["timings"]
    click.echo(
        f"{t['frames']} frames -> {out / 'predictions.parquet'}; latency per frame "
        f"{t['latency_ms_mean']:.1f} ms mean, {t['latency_ms_p95']:.1f} ms p95 "
        f"after {t['latency_warmup_passes']} warm-up passes ({t['latency_device']})"
    )


@main.command("configs")
@click.option("--show", default=None, help="Print this shipped config as JSON.")
def configs_command(show: str | None) -> None:
    """List the shipped configs."""
    if show is None:
        for name in shipped_configs():
            click.echo(name)
        return
    config = load_config(show)
    click.echo(strict_json.dumps(config.raw, config.source))


@main.command("ablate")
@click.argument("sweep_file")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Sweep folder.")
@click.option(
    "--data",
    "data",
    multiple=True,
    type=NameValue(),
    metavar="NAME=PATH",
    help="Use PATH for the sweep's dataset NAME (repeatable).",
)
@click.option(
    "--tiny",
    is_flag=True,
    help="Train every run's *_tiny config variant (the scale a CPU finishes).",
)
@click.option(
    "--epochs", type=POSITIVE_INT, default=None, help="Override every run's train.epochs."
)
@click.option("--batch-size", type=POSITIVE_INT, default=None, help="Override train.batch_size.")
@click.option(
    "--eval-split", default=None, help="Override train.eval_split (predicted; default test)."
)
@click.option(
    "--max-steps", type=POSITIVE_INT, default=None, help="Stop each run after this global step."
)
@click.option(
    "--seeds",
    type=NON_NEGATIVE_INTS,
    default=None,
    metavar="S,S,...",
    help="Train every run with each of these seeds, e.g. 0,1,2 (default: the configs' "
    "train.seed); the table shows mean ± std and each seed, the findings use the spread.",
)
@click.option(
    "--max-range",
    type=POSITIVE_FLOAT,
    default=None,
    help="Score only within this ground range (m), e.g. the models' 51.2 m "
    "(default: the sweep's [eval] max_range, else every box).",
)
@click.option(
    "--visible-in",
    default=None,
    type=NAMES,
    metavar="CAM,CAM",
    help="Score only objects visible in every named camera, e.g. both frustums (default: the "
    "sweep's [eval] visible_in; '' for none).",
)
@click.option(
    "--finished-only",
    is_flag=True,
    help="Train nothing: compare the runs already finished under OUT (a long sweep's "
    "partial table); each unfinished run is left out and named under the table.",
)
@click.option(
    "--jobs",
    type=POSITIVE_INT,
    default=1,
    show_default=True,
    help="Train this many runs at once, each in a process of its own with the configs' "
    "threads (e.g. 2 on a 2-core machine); progress then comes as lines labelled by run.",
)
def ablate_command(
    sweep_file: str,
    out: Path,
    data: tuple[tuple[str, str], ...],
    tiny: bool,
    epochs: int | None,
    batch_size: int | None,
    eval_split: str | None,
    max_steps: int | None,
    seeds: tuple[int, ...] | None,
    max_range: float | None,
    visible_in: tuple[str, ...] | None,
    finished_only: bool,
    jobs: int,
) -> None:
    """Train, predict and evaluate every run of SWEEP_FILE (a file or shipped sweep name)
    with each seed, skipping finished runs; the comparison, the table over seeds and the
    findings' verdicts go to OUT/compare."""
    from gsf_model.ablate import COMPARE_DIR, load_sweep, run_sweep
    from gsf_model.sweep_report import SWEEP_TABLE

    paths = dict(data)
    if len(paths) < len(data):
        names = sorted({n for n, _ in data if sum(m == n for m, _ in data) > 1})
        raise click.BadParameter(f"dataset {', '.join(names)} given twice", param_hint="--data")
    overrides = {
        "epochs": epochs,
        "batch_size": batch_size,
        "eval_split": eval_split,
    }
    with user_errors(ValueError, KeyError):
        sweep = load_sweep(sweep_file)
        if tiny:
            sweep = sweep.tiny()
        settings = sweep.eval_settings(max_range, visible_in)
        run_sweep(
            sweep,
            out,
            data=paths,
            train_overrides=overrides,
            seeds=seeds,
            max_steps=max_steps,
            settings=settings,
            finished_only=finished_only,
            jobs=jobs,
            log=click.echo,
        )
    click.echo(f"comparison: {out / COMPARE_DIR} ({SWEEP_TABLE}, seed-S/comparison.md, plots)")


def run() -> None:
    """The `gsf-model` program (pyproject's entry point)."""
    entry_point.run(main)

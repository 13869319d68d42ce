"""The shipped sweep files: they load with their configs at both scales, change only the
sensors between runs, keep their scoring region, and refuse what a sweep may not set."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from test_model_ablate import SWEEP

from gsf_model.ablate import load_sweep, run_config, shipped_sweeps
from gsf_model.cli import main
from gsf_model.config import ConfigError, from_dict, load_config
from gsf_model.sweep_parity import SweepEntry, parity_problems

SHIPPED_SWEEP_CONFIGS = {
    "panoramic": {
        "hd_lidar",
        "hd_lidar_vision",
        "ld_lidar",
        "ld_lidar_vision",
        "vision",
        "vision_hd_occupancy",
    },
    "multiview": {"mono_nfov", "multiview"},
    "stereo": {
        "stereo_cv_supervised",
        "stereo_cv_unsupervised",
        "raycast_stereo",
        "raycast_stereo_occupancy",
        "raycast_mono_occupancy",
    },
}


def test_shipped_sweeps_load_with_their_configs_at_both_scales() -> None:
    assert set(shipped_sweeps()) == set(SHIPPED_SWEEP_CONFIGS)
    for name in shipped_sweeps():
        sweep = load_sweep(name)
        assert {run.config for run in sweep.runs} == SHIPPED_SWEEP_CONFIGS[name], name
        tiny = sweep.tiny()
        assert tiny.name == f"{name}_tiny"
        assert [r.config for r in tiny.runs] == [f"{r.config}_tiny" for r in sweep.runs]
        assert [r.name for r in tiny.runs] == [r.name for r in sweep.runs]
        for run in sweep.runs + tiny.runs:
            run_config(sweep, run, {})  # raises on a config that does not load


@pytest.mark.parametrize(
    ("part", "whole"),
    [("stereo_raycast.toml", "stereo")],
)
def test_a_documented_part_of_a_sweep_is_the_sweeps_own(part: str, whole: str) -> None:
    """docs/sweeps/ files that train some of a shipped sweep's runs first, into its folder:
    the same name, runs (name, dataset, config), scoring region and settings as the shipped
    sweep's, so that the whole sweep later skips them as finished; findings on its runs."""
    piece = load_sweep(Path(__file__).parents[1] / "docs" / "sweeps" / part)
    sweep = load_sweep(whole)
    assert piece.name == sweep.name
    assert set(piece.runs) < set(sweep.runs)
    assert (piece.evaluation, piece.train) == (sweep.evaluation, sweep.train)
    names = {run.name for run in piece.runs}
    assert all({claim.a, claim.b} <= names for claim in piece.claims)


def test_sweep_eval_region_and_its_overrides(tmp_path: Path) -> None:
    multiview = load_sweep("multiview")
    settings = multiview.eval_settings()
    assert settings.max_range == 50.0
    assert settings.visible_in == ("cam_front_narrow", "cam_front")
    # the caller's choice wins, and an empty camera list means no camera filter
    settings = multiview.eval_settings(max_range=30.0, visible_in=())
    assert settings.max_range == 30.0 and settings.visible_in == ()
    assert load_sweep("stereo").eval_settings().max_range is None

    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP.replace("max_range = 60.0", "max_range = 60.0\nmin_range = 5"))
    with pytest.raises(ConfigError, match=r"\[eval\] may only set"):
        load_sweep(sweep)
    sweep.write_text(SWEEP.replace("max_range = 60.0", "max_range = -1"))
    with pytest.raises(ConfigError, match="max_range"):
        load_sweep(sweep)


def test_tiny_refuses_a_config_without_a_tiny_variant(tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text("[train]\nepochs = 1\n")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SWEEP.replace('config = "ld_lidar_tiny"', 'config = "mine.toml"'))
    with pytest.raises(ConfigError, match=r"mine\.toml"):
        load_sweep(sweep).tiny()
    # a config that already is a tiny variant stays as it is
    sweep.write_text(SWEEP)
    assert [r.config for r in load_sweep(sweep).tiny().runs] == ["hd_lidar_tiny", "ld_lidar_tiny"]


def test_bad_sweep_is_one_error(tmp_path: Path) -> None:
    sweep = tmp_path / "bad.toml"
    sweep.write_text(SWEEP.replace('dataset = "ld"', 'dataset = "lx"'))
    with pytest.raises(ConfigError, match="lx"):
        load_sweep(sweep)
    result = CliRunner().invoke(main, ["ablate", str(sweep), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "lx" in result.output


@pytest.mark.parametrize("tiny", [False, True], ids=["full", "tiny"])
@pytest.mark.parametrize("name", shipped_sweeps())
def test_every_shipped_sweep_changes_only_the_sensors(name: str, tiny: bool) -> None:
    """Same lattice, backbone, detection head and schedule in every run; runs on one dataset
    read the sensors they share through the same encoder."""
    sweep = load_sweep(name).tiny() if tiny else load_sweep(name)
    entries = [SweepEntry(r.name, r.dataset, run_config(sweep, r, {})) for r in sweep.runs]
    assert parity_problems(entries) == []


def test_parity_names_the_runs_and_the_part_that_differ() -> None:
    hd = load_config("hd_lidar_tiny")
    coarse = hd.with_train(lr=1e-3)
    other_lattice = from_dict(
        {**hd.raw, "backbone": {**hd.raw["backbone"], "space": _space(0.8)}}, "coarse"
    )
    wider_lidar = from_dict(
        {**hd.raw, "encoders": [{**hd.raw["encoders"][0], "max_voxels": 999}]}, "wider"
    )
    problems = parity_problems(
        [
            SweepEntry("a", "hd", hd),
            SweepEntry("b", "hd", coarse),
            SweepEntry("c", "ld", other_lattice),
        ]
    )
    assert any("'a' and 'b'" in p and "schedule" in p and "lr" in p for p in problems)
    assert any("'a' and 'c'" in p and "lattice" in p and "0.8" in p for p in problems)
    # the same sensors through another encoder: a comparison of encoders, by design
    assert parity_problems([SweepEntry("a", "hd", hd), SweepEntry("w", "hd", wider_lidar)]) == []
    # adding vision must leave the LiDAR encoder as it was
    fusion = load_config("hd_lidar_vision_tiny")
    changed = from_dict(
        {**fusion.raw, "encoders": [wider_lidar.raw["encoders"][0], fusion.raw["encoders"][1]]},
        "fusion",
    )
    problems = parity_problems([SweepEntry("a", "hd", hd), SweepEntry("f", "hd", changed)])
    assert (
        len(problems) == 1 and "encoder of lidar_top" in problems[0] and "max_voxels" in problems[0]
    )


def _space(cell: float) -> dict[str, list[float]]:
    return {
        "range_min": [-51.2, -51.2, -2.0],
        "range_max": [51.2, 51.2, 6.0],
        "resolution": [cell, cell, 8.0],
    }


def test_a_folder_named_like_a_shipped_sweep_or_config_does_not_hide_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`gsf-model ablate multiview --out multiview` run twice from one folder: the second
    run finds the folder `multiview` (its own output) and must still load the shipped sweep."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "multiview").mkdir()
    (tmp_path / "hd_lidar_tiny").mkdir()
    assert load_sweep("multiview").name == "multiview"
    assert load_config("hd_lidar_tiny").name == "hd_lidar_tiny"

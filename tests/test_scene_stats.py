"""Scene statistics a user sets (`synth --lanes --parked-share --traffic-gap --car-height`)
and `gsf-data info` measures on any dataset (tracks parked or moving, density near the ego,
occlusion)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from gsf_data.cli import main
from gsf_data.sim.scene import SceneParams, generate_scene
from gsf_data.store.dataset import Dataset
from gsf_data.store.scene_stats import scene_statistics
from gsf_data.store.tables import boxes_from_table


def test_settings_shape_the_street() -> None:
    def scene(params: SceneParams):
        return generate_scene(np.random.default_rng(3), 2.0, "log", params)

    wide = scene(SceneParams(lanes_per_direction=3))
    assert len(wide.layout.lane_centres()) == 6 and wide.layout.half_width == 13.0
    assert scene(SceneParams()).layout.half_width == 9.5
    empty = scene(SceneParams(parked_share=0.0))
    full = scene(SceneParams(parked_share=1.0))
    parked = [
        sum(a.speed == 0 and a.category != "pedestrian" for a in s.actors) for s in (empty, full)
    ]
    assert parked[0] <= 8 < parked[1]  # only the junction's queue waits when no slot is filled
    low = scene(SceneParams(car_height_m=(1.4, 1.5)))
    heights = [a.size[2] for a in low.actors if a.category == "car"]
    assert heights and min(heights) >= 1.4 and max(heights) <= 1.5
    with pytest.raises(ValueError, match="expected 1-6 lanes"):
        SceneParams(lanes_per_direction=0)


def test_info_measures_what_synth_was_set_to(tmp_path: Path) -> None:
    runner = CliRunner()
    common = ["--logs", "1", "--frames", "3", "--rig", "none"]
    for name, extra in (("sparse", ["--parked-share", "0"]), ("dense", ["--parked-share", "1"])):
        result = runner.invoke(main, ["synth", "--out", str(tmp_path / name), *common, *extra])
        assert result.exit_code == 0, result.output
    sparse = scene_statistics(Dataset.open(tmp_path / "sparse"))
    dense = scene_statistics(Dataset.open(tmp_path / "dense"))
    assert sparse is not None and dense is not None
    assert sparse["settings"]["parked_share"] == 0.0 and dense["settings"]["parked_share"] == 1.0
    assert dense["tracks"]["car"]["static_share"] > sparse["tracks"]["car"]["static_share"]
    # a parked track is one whose box stays put in the world: checked against the scene
    ds = Dataset.open(tmp_path / "dense")
    boxes = boxes_from_table(ds.read_component("boxes"))
    assert dense["tracks"]["car"]["tracks"] == len(set(boxes.track_id[boxes.category == "car"]))
    info = runner.invoke(main, ["info", str(tmp_path / "dense")])
    assert "scene     settings: lanes_per_direction 2, parked_share 1.0" in info.output
    assert "occluded boxes (visibility < 0.3): unknown (run gsf-data visibility)" in info.output
    vis = runner.invoke(main, ["visibility", str(tmp_path / "dense"), "--out", str(tmp_path / "v")])
    assert vis.exit_code == 0, vis.output
    measured = scene_statistics(Dataset.open(tmp_path / "v"))
    assert measured is not None and 0 < measured["occluded_share"] < 1


def test_bad_scene_options_are_usage_errors(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        main, ["synth", "--out", str(tmp_path / "x"), "--traffic-gap", "40,12"]
    )
    assert result.exit_code == 2 and "--traffic-gap: expected MIN,MAX" in result.output


def test_the_default_scene_is_recorded_as_before(tmp_path: Path) -> None:
    """A default scene is left out of the recorded spec, so a dataset made before scenes
    could be set (the same world) is still the finished output of the same command."""
    import json

    runner = CliRunner()
    args = ["synth", "--out", str(tmp_path / "ds"), "--logs", "1", "--frames", "1", "--rig", "none"]
    assert runner.invoke(main, args).exit_code == 0
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert "scene" not in manifest["provenance"]["spec"]
    again = runner.invoke(main, args)
    assert again.exit_code == 0, again.output
    info = runner.invoke(main, ["info", str(tmp_path / "ds")])
    assert "scene     settings: the defaults" in info.output
    changed = runner.invoke(main, [*args, "--lanes", "3"])
    assert changed.exit_code != 0 and "scene" in changed.output

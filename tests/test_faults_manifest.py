"""Strict JSON both ways, and counts that come from the shards (issue #16): a manifest that
disagrees with them, edited by hand or consistently, is an error naming both numbers."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from dataset_factory import (
    CAMERA,
    LIDAR,
    SENSORS,
    Log,
    log_components,
)
from test_faults_store import _file

from gsf_data.cli import main
from gsf_data.errors import DatasetError, GsfError
from gsf_data.store import strict_json
from gsf_data.store.atomic import write_json
from gsf_data.store.dataset import Dataset
from gsf_data.store.finalize import finalize
from gsf_data.store.info import summarize
from gsf_data.store.shard import write_shard
from gsf_data.store.tables import calibration_table


def test_write_json_refuses_nan_naming_the_key_path(tmp_path: Path) -> None:
    path = tmp_path / "manifest.json"
    record = {"provenance": {"spec": {"target_elevations_deg": [math.nan, 1.0]}}}
    with pytest.raises(GsfError) as caught:
        write_json(path, record)
    assert str(caught.value) == (
        f"{path}: provenance.spec.target_elevations_deg[0] is NaN; expected a finite number"
    )
    with pytest.raises(GsfError, match=r"\[1\]\.b is -inf"):
        write_json(path, [1, {"a": 2.0, "b": -math.inf}])
    assert not path.exists() and not list(tmp_path.iterdir())  # nothing written, no temp file


def test_finalize_with_nan_provenance_writes_nothing(tmp_path: Path, logs: list[Log]) -> None:
    write_shard(tmp_path, "part-00000", log_components(logs[0]))
    provenance = {"spec": {"target_elevations_deg": [math.nan]}}
    with pytest.raises(GsfError) as caught:
        finalize(tmp_path, ["part-00000"], sensors=SENSORS, provenance=provenance)
    assert str(caught.value) == (
        f"{tmp_path / 'manifest.json'}: provenance.spec.target_elevations_deg[0] is NaN; "
        "expected a finite number"
    )
    sensors = {"lidar": {LIDAR: {"range_m": math.inf}}, "camera": {CAMERA: {}}}
    with pytest.raises(GsfError, match=rf"sensors\.lidar\.{LIDAR}\.range_m is inf"):
        finalize(tmp_path, ["part-00000"], sensors=sensors, provenance={})
    assert not (tmp_path / "manifest.json").exists()
    assert not (tmp_path / "calibration.parquet").exists()


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_hand_edited_manifest_with_nan_is_an_error(dataset_path: Path, token: str) -> None:
    path = dataset_path / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["provenance"]["seed"] = 0.5
    path.write_text(json.dumps(manifest, indent=2).replace("0.5", token))
    name = {"NaN": "NaN", "Infinity": "inf", "-Infinity": "-inf"}[token]
    with pytest.raises(DatasetError, match=f"^{path}: provenance.seed is {name}; expected"):
        Dataset.open(dataset_path)
    result = CliRunner().invoke(main, ["validate", str(dataset_path)])
    assert result.exit_code == 1 and f"{path}: provenance.seed is {name}" in result.output


def test_strict_loads_accepts_ordinary_json() -> None:
    assert strict_json.loads('{"a": [1.5, "NaN"]}', "x.json") == {"a": [1.5, "NaN"]}


# ---------------------------------------------------------------- 4. counts from the shards


def _edit_manifest(root: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest, indent=2))


def test_hand_edited_num_frames_is_an_error_naming_both(dataset_path: Path) -> None:
    _edit_manifest(dataset_path, lambda m: m.update(num_frames=12))
    source = dataset_path / "manifest.json"
    message = f"^{source}: num_frames is 12 but its shards hold 10 frames"
    with pytest.raises(DatasetError, match=message):
        Dataset.open(dataset_path)
    result = CliRunner().invoke(main, ["info", str(dataset_path)])
    assert result.exit_code == 1 and "num_frames is 12 but its shards hold 10" in result.output
    assert any("num_frames 12; expected 10" in e for e in _validate_errors(dataset_path))


def test_consistently_edited_counts_are_caught_by_the_footer(dataset_path: Path) -> None:
    """num_frames, splits, shard rows and file rows all edited to agree: the Parquet footers
    still count the real rows."""

    def edit(m: dict[str, Any]) -> None:
        m["num_frames"], m["splits"]["train"] = 11, 6
        m["shards"][0]["rows"] = 6
        for name, files in m["components"].items():
            if name not in ("boxes", "calibration"):
                files[0]["rows"] = 6

    _edit_manifest(dataset_path, edit)
    frames = _file(dataset_path, "frames")
    with pytest.raises(DatasetError, match=rf"^{frames}: the Parquet footer lists 5 rows .*6"):
        summarize(dataset_path)
    with pytest.raises(DatasetError, match=r"lists 5 rows .* expected 6"):
        Dataset.open(dataset_path).frame(0)


def test_hand_edited_splits_are_an_error_in_info(dataset_path: Path) -> None:
    _edit_manifest(dataset_path, lambda m: m.update(splits={"train": 3, "val": 7}))
    with pytest.raises(DatasetError, match=r"splits \{'train': 3, 'val': 7\}; the frames"):
        summarize(dataset_path)


def test_derived_dataset_counts_come_from_the_parent_shards(
    dataset_path: Path, tmp_path: Path, logs: list[Log]
) -> None:
    child = tmp_path / "child"
    for i, log in enumerate(logs):
        write_shard(
            child,
            f"part-0000{i}",
            {
                "boxes": log_components(log)["boxes"],
                "calibration": calibration_table(log.log_id, log.calibration),
            },
        )
    finalize(child, ["part-00000", "part-00001"], sensors={}, provenance={}, parent=dataset_path)
    assert summarize(child)["num_frames"] == 10
    _edit_manifest(child, lambda m: m.update(num_frames=9))
    with pytest.raises(DatasetError, match="num_frames is 9 but its shards hold 10"):
        summarize(child)


def _validate_errors(root: Path) -> tuple[str, ...]:
    from gsf_data.store.validate import validate

    return validate(root).errors


def test_a_replaced_parent_is_an_error_naming_both(
    dataset_path: Path, tmp_path: Path, logs: list[Log]
) -> None:
    """A derived dataset records its parent's manifest sha256: a parent replaced (or
    rewritten) at the same path afterwards is an error on open, in validate and in `info`,
    never the new parent's frames under the old child's boxes."""
    child = tmp_path / "child"
    for i, log in enumerate(logs):
        write_shard(child, f"part-0000{i}", {"boxes": log_components(log)["boxes"]})
    finalize(child, ["part-00000", "part-00001"], sensors={}, provenance={}, parent=dataset_path)
    assert len(Dataset.open(child)) == 10
    _edit_manifest(dataset_path, lambda m: m["provenance"].update(command="another"))
    with pytest.raises(DatasetError, match="has changed since this dataset was derived from it"):
        Dataset.open(child)
    assert any("has changed since" in e for e in _validate_errors(child))
    result = CliRunner().invoke(main, ["info", str(child)])
    assert result.exit_code == 1 and "the parent" in result.output and "changed" in result.output
    # a manifest written before gsf recorded the parent's identity opens as before
    _edit_manifest(child, lambda m: m.pop("parent_sha256"))
    assert len(Dataset.open(child)) == 10


def test_a_rerun_onto_a_replaced_parent_is_refused(tmp_path: Path) -> None:
    """`simulate-lidar P --out D` again after P was made anew at the same path: D is not the
    same job's output, and the rerun says what differs (it used to exit 0 with D stale)."""
    runner = CliRunner()
    parent, child = tmp_path / "p", tmp_path / "d"

    def run(*args: object) -> Any:
        return runner.invoke(main, ["--quiet", *map(str, args)])

    synth = ("synth", "--out", parent, "--logs", "1", "--frames", "2", "--rig", "none")
    assert run(*synth).exit_code == 0
    assert run("simulate-lidar", parent, "--out", child).exit_code == 0
    shutil.rmtree(parent)
    assert run(*synth, "--lanes", "3").exit_code == 0
    again = run("simulate-lidar", parent, "--out", child)
    assert again.exit_code == 1, again.output
    assert "already holds a dataset made with other settings" in again.output
    assert "parent manifest sha256" in again.output


def test_a_hand_edited_resolved_list_is_an_error_naming_both(
    dataset_path: Path, tmp_path: Path, logs: list[Log]
) -> None:
    """Plain tools (and `gsf-data views`) read the manifest's resolved files: a path edited
    to point elsewhere is an error on open and in validate, not a view of another file."""
    child = tmp_path / "child"
    for i, log in enumerate(logs):
        write_shard(child, f"part-0000{i}", {"boxes": log_components(log)["boxes"]})
    finalize(child, ["part-00000", "part-00001"], sensors={}, provenance={}, parent=dataset_path)
    _edit_manifest(child, lambda m: m["resolved"]["frames"].__setitem__(0, "../../etc/passwd"))
    with pytest.raises(DatasetError, match=r"resolved\.frames lists \['\.\./\.\./etc/passwd'"):
        Dataset.open(child)
    assert any("resolved.frames lists" in e for e in _validate_errors(child))
    views = CliRunner().invoke(main, ["views", str(child)])
    assert views.exit_code == 1 and "expected the files its components and parents hold" in (
        views.output
    )


def test_a_parent_that_is_no_dataset_names_the_child_manifest(
    dataset_path: Path, tmp_path: Path, logs: list[Log]
) -> None:
    child = tmp_path / "child"
    for i, log in enumerate(logs):
        write_shard(child, f"part-0000{i}", {"boxes": log_components(log)["boxes"]})
    finalize(child, ["part-00000", "part-00001"], sensors={}, provenance={}, parent=dataset_path)
    (tmp_path / "plain").mkdir()
    _edit_manifest(child, lambda m: m.update(parent="../plain"))
    with pytest.raises(DatasetError) as caught:
        Dataset.open(child)
    assert str(caught.value).startswith(f"{child / 'manifest.json'}: parent '../plain'")
    assert "holds no manifest.json; expected the parent dataset there" in str(caught.value)

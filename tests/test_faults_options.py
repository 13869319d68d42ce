"""Issue #16, "nothing lost, nothing silently wrong": options, up-front checks, bad tables and
empty scans, through the three programs as a user runs them.

- Every float option of every command rejects NaN and inf, every integer option a negative
  value, and the options where zero means nothing reject 0: click's usage error (exit 2, one
  `error: Invalid value for '--x'` line). The options are read off the click commands, so a
  new option is covered without a new test.
- Options that exclude each other, or that mean nothing without another, are usage errors.
- A bad detection-probability map names the file, the cell and the value.

Train's up-front checks are in test_faults_training.py, empty scans in
test_faults_empty_scans.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from click.testing import CliRunner, Result

from gsf_data.cli import main as data_main
from gsf_data.jobs.option_types import CommaList, FiniteFloat
from gsf_data.lidar.pd_map import builtin_ld
from gsf_eval.cli import main as eval_main

PROGRAMS: dict[str, click.Group] = {"gsf-data": data_main, "gsf-eval": eval_main}
try:  # gsf-model needs torch (the model extra)
    from gsf_model.cli import main as model_main

    PROGRAMS["gsf-model"] = model_main
except ModuleNotFoundError:  # pragma: no cover
    model_main = None

# options where 0 makes no sense: each must be a positive-int type (more may be)
POSITIVE = {
    ("gsf-data", "synth", "--logs"),
    ("gsf-data", "synth", "--frames"),
    ("gsf-data", "synth", "--workers"),
    ("gsf-data", "simulate-lidar", "--beams"),
    ("gsf-data", "simulate-lidar", "--azimuth-subsample"),
    ("gsf-data", "convert", "--frames-per-shard"),
    ("gsf-model", "train", "--epochs"),
    ("gsf-model", "train", "--batch-size"),
    ("gsf-model", "train", "--max-steps"),
    ("gsf-model", "ablate", "--epochs"),
    ("gsf-model", "ablate", "--batch-size"),
    ("gsf-model", "ablate", "--max-steps"),
}


def invoke(program: str, *args: object) -> Result:
    return CliRunner().invoke(PROGRAMS[program], [str(a) for a in args])


def one_error_line(result: Result, status: int, *needles: str) -> str:
    """The single `error:` line of a run that exited with `status`, holding every needle."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == status, (result.exit_code, result.stderr, result.stdout)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _number_kind(kind: click.ParamType) -> type | None:
    """float or int for a numeric option type (or a comma list of one), else None."""
    if isinstance(kind, CommaList):
        return _number_kind(kind.item)
    if isinstance(kind, click.types.FloatParamType):
        return float
    if isinstance(kind, click.types.IntParamType):
        return int
    return None


def _options(number: type) -> list[tuple[str, str, str]]:
    """(program, command, flag) of every option of type `number` (or a list of them)."""
    return [
        (program, name, max(param.opts, key=len))
        for program, group in sorted(PROGRAMS.items())
        for name, command in sorted(group.commands.items())
        for param in command.params
        if isinstance(param, click.Option) and _number_kind(param.type) is number
    ]


def _usage(program: str, command_name: str, flag: str, value: str) -> Result:
    """`command` with placeholders for its required arguments and options, and flag=value:
    click checks the value while parsing, before anything runs."""
    command = PROGRAMS[program].commands[command_name]
    args: list[str] = [command_name]
    for param in command.params:
        if isinstance(param, click.Argument):
            args.append("placeholder")
        elif isinstance(param, click.Option) and param.required and flag not in param.opts:
            args += [param.opts[0], "placeholder"]
    return invoke(program, *args, flag, value)


FLOATS = _options(float)
INTS = _options(int)


def test_the_option_lists_cover_the_known_options() -> None:
    floats = {(c, f) for _, c, f in FLOATS}
    assert {("simulate-lidar", "--elevations"), ("visibility", "--threshold")} <= floats
    assert {("report", "--iou"), ("compare", "--max-range")} <= floats
    positive = {(p, c, f) for p, c, f in INTS if p in PROGRAMS}
    assert {k for k in POSITIVE if k[0] in PROGRAMS} <= positive


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize(("program", "command", "flag"), FLOATS, ids=" ".join)
def test_every_float_option_rejects_nan_and_inf(
    program: str, command: str, flag: str, value: str
) -> None:
    param = next(p for p in PROGRAMS[program].commands[command].params if flag in p.opts)
    kind = param.type.item if isinstance(param.type, CommaList) else param.type
    assert isinstance(kind, FiniteFloat), (flag, kind)
    one_error_line(_usage(program, command, flag, value), 2, f"'{flag}'", "finite")


@pytest.mark.parametrize(("program", "command", "flag"), INTS, ids=" ".join)
def test_every_int_option_rejects_negative_values(program: str, command: str, flag: str) -> None:
    one_error_line(_usage(program, command, flag, "-1"), 2, f"Invalid value for '{flag}'")


@pytest.mark.parametrize(
    ("program", "command", "flag"), sorted(k for k in POSITIVE if k[0] in PROGRAMS), ids=" ".join
)
def test_positive_int_options_reject_zero(program: str, command: str, flag: str) -> None:
    one_error_line(_usage(program, command, flag, "0"), 2, f"Invalid value for '{flag}'", "0")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--elevations", "-5,nan"), "item 2 of '-5,nan'"),
        (("--elevations", "1,,2"), "is empty"),
        (("--keep-beams", ""), "at least one value"),
        (("--keep-beams", "1,1"), "more than once"),
        (("--keep-beams", "1,x"), "item 2"),
    ],
)
def test_comma_lists_check_every_item(dataset_path: Path, tmp_path: Path, args, needle) -> None:
    out = tmp_path / "ld"
    result = invoke("gsf-data", "simulate-lidar", dataset_path, "--out", out, *args)
    one_error_line(result, 2, f"'{args[0]}'", needle)
    assert not out.exists()


@pytest.mark.parametrize(
    "args",
    [
        ("--beams", "4", "--keep-beams", "1,2"),
        ("--beams", "13", "--elevations", "-10"),  # 13 is the default, but given
        ("--keep-beams", "1,2", "--elevations", "-10"),
    ],
)
def test_beam_selectors_exclude_each_other(dataset_path: Path, tmp_path: Path, args) -> None:
    out = tmp_path / "ld"
    result = invoke("gsf-data", "simulate-lidar", dataset_path, "--out", out, *args)
    one_error_line(result, 2, args[0], args[2], "exclude each other")
    assert not out.exists()


def test_keep_beams_alone_is_not_taken_for_a_clash_with_the_default_beams(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ld"
    result = invoke(
        "gsf-data", "simulate-lidar", dataset_path, "--out", out, "--keep-beams", "2,5", "--quiet"
    )
    assert result.exit_code == 0, result.stderr
    spec = json.loads((out / "manifest.json").read_text())["provenance"]["spec"]
    assert spec["beams"] is None and spec["keep_beams"] == [2, 5]


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (("--ray-address", "auto"), "--ray-address"),
        (("--retries", "3"), "--retries"),
        (("--executor", "ray", "--workers", "2"), "--workers"),
    ],
)
def test_executor_options_for_the_other_executor_are_usage_errors(
    dataset_path: Path, tmp_path: Path, args, flag: str
) -> None:
    result = invoke("gsf-data", "visibility", dataset_path, "--out", tmp_path / "v", *args)
    one_error_line(result, 2, flag, "--executor")


@pytest.mark.parametrize("args", [("--min-visible", "0.5"), ("--visibility", "table.parquet")])
def test_visibility_refinements_need_visible_in(tmp_path: Path, args) -> None:
    (tmp_path / "run").mkdir()
    result = invoke("gsf-eval", "report", tmp_path / "run", *args)
    one_error_line(result, 2, args[0], "--visible-in")


def test_ablate_names_each_dataset_once(tmp_path: Path) -> None:
    if "gsf-model" not in PROGRAMS:
        pytest.skip("needs torch")
    result = invoke("gsf-model", "ablate", "panoramic", "--out", tmp_path, "--data", "hd=a")
    assert result.exit_code != 2
    result = invoke(
        "gsf-model", "ablate", "panoramic", "--out", tmp_path, "--data", "hd=a", "--data", "hd=b"
    )
    one_error_line(result, 2, "--data", "hd")
    one_error_line(invoke("gsf-model", "ablate", "x", "--out", tmp_path, "--data", "hd"), 2)


# ---- detection-probability maps -------------------------------------------------------

CSV_HEADER = "range_min,range_max,intensity_min,intensity_max,probability\n"


def _json_map(cell: tuple[int, int], value: object) -> str:
    data = builtin_ld().to_json()
    data["probability"][cell[0]][cell[1]] = value
    return json.dumps(data)


@pytest.mark.parametrize(
    ("name", "text", "needles"),
    [
        (
            "abc.csv",
            CSV_HEADER + "0,50,0,1,1\n50,100,0,1,abc\n",
            ("line 3", "probability", "'abc'"),
        ),
        ("nan.csv", CSV_HEADER + "0,50,0,1,nan\n50,100,0,1,0\n", ("line 2", "'nan'")),
        ("high.csv", CSV_HEADER + "0,50,0,1,1.5\n", ("line 2", "probability", "1.5")),
        ("short.csv", CSV_HEADER + "0,50,0,1\n", ("line 2", "missing value")),
        (
            "gap.csv",
            CSV_HEADER + "0,50,0,0.5,1\n50,100,0,0.5,0\n0,50,0.5,1,1\n",
            ("missing 1", "range [50, 100) x intensity [0.5, 1)"),
        ),
        ("dup.csv", CSV_HEADER + "0,50,0,1,1\n0,50,0,1,0\n", ("line 3", "also at line 2")),
        ("wide.csv", CSV_HEADER + "0,50,0,1,1\n50,90,0,1,0\n0,90,0,1,1\n", ("line 4", "spans")),
        ("empty.csv", CSV_HEADER, ("no cells",)),
        ("abc.json", _json_map((2, 3), "abc"), ("probability[2][3] = 'abc'",)),
        ("nan.json", _json_map((1, 0), float("nan")), ("probability[1][0] = nan",)),
        ("neg.json", _json_map((0, 4), -0.25), ("probability[0][4] = -0.25",)),
        ("typo.json", json.dumps({**builtin_ld().to_json(), "incidence": []}), ("'incidence'",)),
    ],
)
def test_a_bad_detection_map_names_the_file_the_cell_and_the_value(
    dataset_path: Path, tmp_path: Path, name: str, text: str, needles: tuple[str, ...]
) -> None:
    table = tmp_path / name
    table.write_text(text)
    out = tmp_path / "ld"
    result = invoke("gsf-data", "simulate-lidar", dataset_path, "--out", out, "--pd-map", table)
    one_error_line(result, 1, "--pd-map", str(table), *needles)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "status", "needles"),
    [
        # a class the dataset has no box of reads as "no points", not as the typo it is
        (("--category", "nosuch"), 1, ("--category", "no boxes of category 'nosuch'")),
        (("--by-range", "--category", "nosuch"), 1, ("no boxes of category 'nosuch'",)),
        # 8 million range bins took minutes
        (("--by-range", "--bin", "0.00001"), 1, ("--bin", "expected at most 1000")),
    ],
)
def test_lidar_stats_refuses_an_unknown_class_and_too_many_bins(
    dataset_path: Path, args, status: int, needles: tuple[str, ...]
) -> None:
    one_error_line(invoke("gsf-data", "lidar-stats", dataset_path, *args), status, *needles)


def test_render_and_synth_refuse_sizes_that_cannot_be_drawn(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "pictures"
    result = invoke("gsf-data", "render", dataset_path, "--lidar", "nosuch", "--out", out)
    one_error_line(result, 1, "--lidar", "no LiDAR 'nosuch'; it has")
    result = invoke("gsf-data", "render", dataset_path, "--extent", "1e30", "--out", out)
    one_error_line(result, 2, "'--extent'", "<=1000")
    assert not out.exists()
    result = invoke("gsf-data", "synth", "--out", out, "--image-size", "100000x100000")
    one_error_line(result, 2, "'--image-size'", "at most 8192 pixels a side")
    assert not out.exists()


@pytest.mark.parametrize(
    ("program", "args", "needles"),
    [
        ("gsf-data", ("synth", "--rig", "none", "--image-size", "64x32"), ("--image-size",)),
        ("gsf-data", ("synth", "--rig", "none", "--image-format", "png"), ("--image-format",)),
        ("gsf-eval", ("export", "RUN", "--format", "nuscenes", "--camera", "c"), ("--camera",)),
        ("gsf-eval", ("export", "RUN", "--format", "av2", "--kitti-calib", "k"),
         ("--kitti-calib",)),
        ("gsf-model", ("train", "--config", "hd_lidar_tiny", "--data", "D", "--no-predict",
                       "--eval-split", "val"), ("--eval-split", "--no-predict")),
    ],
)  # fmt: skip
def test_options_that_would_be_ignored_are_usage_errors(
    tmp_path: Path, program: str, args: tuple[str, ...], needles: tuple[str, ...]
) -> None:
    if program not in PROGRAMS:
        pytest.skip("gsf-model needs torch (the model extra)")
    out = tmp_path / "out"
    result = invoke(program, *args, "--out", out)
    one_error_line(result, 2, *needles, "means nothing with")
    assert not out.exists()

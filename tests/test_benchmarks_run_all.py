"""benchmarks/run_all.py --quick end to end: every benchmark runs, or says what it skipped and
why, and what run_all writes is well formed. The figures themselves are not asserted: quick
sizes are too small for them to mean anything, and a shared machine's timings wander. The run
takes about a minute on 2 cores."""

from __future__ import annotations

import json
import math
import operator
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
import run_all  # noqa: E402
from record import Figure, target_met  # noqa: E402

FIGURE_KEYS: dict[str, type | tuple[type, ...]] = {
    "benchmark": str,
    "name": str,
    "value": float,
    "unit": str,
    "baseline": str,
    "baseline_value": float,
    "ratio": float,
    "ratio_means": str,
    "target": (str, type(None)),
    "met": (bool, type(None)),
    "peak_mib": (float, type(None)),
}
ENTRY_KEYS = {
    "name", "script", "args", "status", "failure", "returncode", "seconds", "peak_rss_mib",
    "finished", "log", "figures", "skipped", "failure_tail",
}  # fmt: skip
COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict[str, Any], str]:
    """(printed progress, results.json, results.md) of one quick run of every benchmark."""
    out = tmp_path_factory.mktemp("run_all")
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=REPO,
    )
    assert done.returncode == 0, f"run_all --quick failed:\n{done.stdout[-4000:]}{done.stderr}"
    results = json.loads((out / "results.json").read_text())
    return done.stdout, results, (out / "results.md").read_text()


def _figures(results: dict[str, Any]) -> list[dict[str, Any]]:
    return [f for entry in results["benchmarks"] for f in entry["figures"]]


def test_every_benchmark_ran_and_recorded_figures_or_why_not(
    quick_run: tuple[str, dict[str, Any], str],
) -> None:
    printed, results, _ = quick_run
    assert results["schema"] == run_all.SCHEMA and results["quick"] is True
    machine = results["machine"]
    assert machine["cpu"] and machine["logical_cores"] >= 1 and "python" in machine["versions"]
    names = [entry["name"] for entry in results["benchmarks"]]
    assert names == [b.name for b in run_all.BENCHMARKS]
    for entry in results["benchmarks"]:
        assert set(entry) == ENTRY_KEYS, entry["name"]
        assert entry["status"] == "ok" and entry["failure"] is None, entry
        assert math.isfinite(entry["seconds"]) and entry["seconds"] > 0
        assert entry["figures"] or entry["skipped"], f"{entry['name']} recorded nothing"
        for skip in entry["skipped"]:
            assert skip["what"] and skip["why"], entry["name"]
        assert f"{entry['name']}: ok" in printed


def test_figures_are_finite_and_met_follows_from_ratio_and_target(
    quick_run: tuple[str, dict[str, Any], str],
) -> None:
    _, results, _ = quick_run
    for entry in results["benchmarks"]:
        script = Path(entry["script"]).stem
        for f in entry["figures"]:
            assert set(f) == set(FIGURE_KEYS), f
            for key, kind in FIGURE_KEYS.items():
                assert isinstance(f[key], kind), (key, f)
            assert f["benchmark"] == script
            numbers = [f["value"], f["baseline_value"], f["ratio"]]
            numbers += [] if f["peak_mib"] is None else [f["peak_mib"]]
            assert all(math.isfinite(n) for n in numbers), f
            ours_first = f["ratio_means"].split("/")[0].strip() == "ours"
            want = f["value"] / f["baseline_value"]
            assert f["ratio"] == pytest.approx(want if ours_first else 1 / want), f
            if f["target"] is None:
                assert f["met"] is None, f
            else:
                match = re.fullmatch(r"\s*(<=|>=|<|>)\s*([0-9.eE+-]+)\s*", f["target"])
                assert match, f["target"]
                assert f["met"] is COMPARE[match[1]](f["ratio"], float(match[2])), f
            assert Figure.from_dict(f).to_dict() == f


def test_markdown_table_has_a_row_per_figure(quick_run: tuple[str, dict[str, Any], str]) -> None:
    _, results, markdown = quick_run
    lines = markdown.splitlines()
    assert any(line.startswith("Machine: ") for line in lines)
    header = "| benchmark | figure | ours | baseline | ratio | target | met | peak MiB |"
    start = lines.index(header)
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    figures = _figures(results)
    assert len(rows) == len(figures)
    for row, f in zip(rows, figures, strict=True):
        assert row.count(" | ") == 7, row
        assert f["name"] in row
    for entry in results["benchmarks"]:
        for skip in entry["skipped"]:
            assert f"`{entry['name']}` skipped {skip['what']}" in markdown
        assert f"| `{entry['name']}` | `{entry['script']}" in markdown  # the runs table


def test_met_is_computed_and_bad_figures_are_refused() -> None:
    made = Figure(
        benchmark="bench_x", name="n", value=2.0, unit="ms", baseline="floor",
        baseline_value=1.0, ratio_means="ours / floor", target="<= 3",
    )  # fmt: skip
    assert made.ratio == 2.0 and made.met is True
    assert target_met(0.5, ">= 0.8") is False and target_met(1.0, None) is None
    with pytest.raises(TypeError):
        Figure(  # type: ignore[call-arg]
            benchmark="b", name="n", value=1.0, unit="s", baseline="x", baseline_value=1.0,
            ratio_means="ours / x", met=True,
        )  # fmt: skip
    for bad in ({"value": math.nan}, {"baseline_value": 0.0}, {"ratio_means": "x / y"}):
        fields: dict[str, Any] = {
            "benchmark": "b", "name": "n", "value": 1.0, "unit": "s", "baseline": "x",
            "baseline_value": 1.0, "ratio_means": "ours / x",
        }  # fmt: skip
        with pytest.raises(ValueError):
            Figure(**(fields | bad))
    with pytest.raises(ValueError, match="target"):
        target_met(1.0, "about 3")


def test_a_failing_or_hanging_benchmark_is_recorded_and_stops_nothing(tmp_path: Path) -> None:
    (tmp_path / "bad.py").write_text("print('measuring')\nraise SystemExit('broken')\n")
    (tmp_path / "slow.py").write_text("import time\ntime.sleep(60)\n")
    bad = run_all.run_one(run_all.Benchmark("bad", str(tmp_path / "bad.py"), ""), True, tmp_path,
                          tmp_path, timeout=60)  # fmt: skip
    assert bad["status"] == "failed" and bad["returncode"] == 1
    assert "broken" in bad["failure_tail"]
    slow = run_all.run_one(run_all.Benchmark("slow", str(tmp_path / "slow.py"), ""), True,
                           tmp_path, tmp_path, timeout=1)  # fmt: skip
    assert slow["status"] == "failed" and slow["failure"] == "timed out after 1 s"
    assert slow["seconds"] < 30

"""gsf-eval against hostile input: what a tester found scored silently, or crashed, now fails
with one `error:` line naming the problem, and writes nothing half-done.

The tiny dataset and runs are test_eval_cli's (a val log of two frames, a train log of one;
detections written directly, no training).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from test_eval_cli import FULL_AP, invoke, make_run, metrics, visibility_table, write_dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("faults_eval") / "dataset")


@pytest.fixture
def run(data: Path, tmp_path: Path) -> Path:
    return make_run(data, tmp_path.name)


def error_line(result) -> str:
    """The one `error:` line of a failed command (and nothing like a traceback)."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output and "unexpected" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.output
    return errors[0]


def whole_ground_truth(data: Path, path: Path, extra_rows: int = 0) -> Path:
    """Both logs' boxes in one bare Parquet (val and train frames), with `extra_rows` of its
    first rows repeated at the end."""
    table = pa.concat_tables(pq.read_table(p) for p in sorted((data / "boxes").glob("*.parquet")))
    pq.write_table(pa.concat_tables([table, table.slice(0, extra_rows)]), path)
    return path


def test_bare_ground_truth_refuses_a_split_and_scores_the_predicted_frames(
    data: Path, run: Path, tmp_path: Path
) -> None:
    gt = whole_ground_truth(data, tmp_path / "gt.parquet")
    out = tmp_path / "e6"
    line = error_line(invoke("report", run, "--gt", gt, "--split", "nosuch", "--out", out))
    assert line.startswith("error: --split:") and "'nosuch'" in line
    assert "bare boxes table" in line and "no splits" in line
    assert not out.exists()
    # without --split: the two val frames the detections are in, not the train frame, whose
    # car F would otherwise count as a miss
    result = invoke("report", run, "--gt", gt, "--bootstrap", "0", "--gallery", "0", "--out", out)
    assert result.exit_code == 0, result.output
    assert "scoring the 2 frames the predictions cover, not its 1 other frames" in result.output
    data_out = metrics(out)
    assert data_out["num_frames"] == 2 and data_out["num_gt"] == 3
    assert data_out["ap"] == pytest.approx(FULL_AP)


def test_bare_ground_truth_refuses_duplicate_rows(data: Path, run: Path, tmp_path: Path) -> None:
    gt = whole_ground_truth(data, tmp_path / "twice.parquet", extra_rows=1)
    first = pq.read_table(gt).slice(0, 1).to_pylist()[0]
    out = tmp_path / "dup"
    line = error_line(invoke("report", run, "--gt", gt, "--out", out))
    assert "twice.parquet: 1 duplicate rows" in line and "repeat another row exactly" in line
    assert f"frame ({first['log_id']!r}, {first['frame_id']})" in line
    assert f"track {first['track_id']!r}" in line
    assert not out.exists()


def test_visibility_table_must_cover_every_evaluated_frame(run: Path, tmp_path: Path) -> None:
    table = pq.read_table(visibility_table(tmp_path / "vis.parquet", "plain"))
    # only val frame 0: frame 1 (car D, pedestrian E) is not covered
    partial = tmp_path / "partial.parquet"
    frame_0 = pc.and_(pc.equal(table["log_id"], "log-v"), pc.equal(table["frame_id"], 0))
    pq.write_table(table.filter(frame_0), partial)
    out = tmp_path / "out"
    line = error_line(
        invoke("report", run, "--visible-in", "front", "--visibility", partial, "--out", out)
    )
    assert "partial.parquet: no rows for 1 of the 2 evaluated frames" in line
    assert "('log-v', 1)" in line and "logs 'log-v'" in line
    assert not out.exists()
    # none of the evaluated frames (only the train log's): an error, not an IndexError
    none = tmp_path / "none.parquet"
    pq.write_table(table.filter(pc.equal(table["log_id"], "log-t")), none)
    line = error_line(
        invoke("report", run, "--visible-in", "front", "--visibility", none, "--out", out)
    )
    assert "none.parquet: no rows for 2 of the 2 evaluated frames" in line
    assert not out.exists()


@contextmanager
def lock_held_elsewhere(path: Path) -> Iterator[int]:
    """`path`'s output lock held by another process for the block; its process id."""
    code = (
        "import sys\n"
        "from gsf_data.jobs.output_lock import output_lock\n"
        "with output_lock(sys.argv[1]):\n"
        "    print('held', flush=True)\n"
        "    sys.stdin.read()\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdin is not None and holder.stdout is not None
    try:
        assert holder.stdout.readline().strip() == "held"
        yield holder.pid
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)


def test_report_replaces_the_earlier_one_as_a_whole(run: Path) -> None:
    out = run / "eval"
    # an earlier report drew its gallery and a protocol's figure; the folder has a user's file
    result = invoke("report", run, "--bootstrap", "0", "--gallery", "1")
    assert result.exit_code == 0, result.output
    pictures = sorted(p.name for p in (out / "gallery").iterdir())
    assert pictures and all(name.endswith(".png") for name in pictures)
    (out / "nuscenes.png").write_bytes(b"stale")
    (out / "notes.txt").write_text("mine")
    result = invoke("report", run, "--bootstrap", "0", "--gallery", "0", "--iou", "0.7")
    assert result.exit_code == 0, result.output
    left = sorted(p.name for p in out.iterdir())
    report = ["ap_vs_distance.png", "matches.parquet", "metrics.json", "pr_curve.png", "report.md"]
    assert left == sorted([*report, "notes.txt"])
    assert metrics(out)["iou_threshold"] == 0.7
    assert "gallery/" not in (out / "report.md").read_text()
    # a report that fails leaves the earlier one as it was
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    error_line(invoke("report", run, "--category", "nosuch"))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_second_report_into_the_same_folder_fails_at_once(run: Path) -> None:
    out = run / "eval"
    result = invoke("report", run, "--bootstrap", "0", "--gallery", "0")
    assert result.exit_code == 0, result.output
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with lock_held_elsewhere(out) as pid:
        started = time.monotonic()
        line = error_line(invoke("report", run, "--bootstrap", "0", "--iou", "0.7"))
        assert time.monotonic() - started < 30
        assert f"{out} is being written by process {pid}" in line
        lock = json.loads((out / ".gsf-lock").read_text())
        assert lock["pid"] == pid  # the holder's record is untouched
        assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != ".gsf-lock"} == before
    assert sorted(p.name for p in out.iterdir()) == sorted(before)


def test_unknown_category_is_an_error(run: Path, tmp_path: Path) -> None:
    line = error_line(invoke("report", run, "--category", "nosuch"))
    assert line.startswith("error: --category:") and "'nosuch'" in line
    assert "['car', 'pedestrian']" in line
    assert not (run / "eval").exists()
    line = error_line(invoke("compare", run, "--category", "nosuch", "--out", tmp_path / "c"))
    assert "['car', 'pedestrian']" in line and not (tmp_path / "c").exists()


def test_bucket_width_is_bounded(run: Path, tmp_path: Path) -> None:
    started = time.monotonic()
    line = error_line(invoke("report", run, "--bucket-width", "1e-6", "--bootstrap", "0"))
    assert time.monotonic() - started < 30
    # rings out to past the farthest counted car, D at 30.07 m
    assert line.startswith("error: --bucket-width:") and "at most 1000" in line
    assert "30.0666 m" in line and not (run / "eval").exists()
    line = error_line(
        invoke("report", run, "--bucket-width", "0.01", "--max-range", "50", "--bootstrap", "0")
    )
    assert "5000 distance rings" in line and "maximum range, 50 m" in line
    out = tmp_path / "fine"
    result = invoke(
        "report",
        run,
        *("--bucket-width", "0.05", "--max-range", "50", "--bootstrap", "0", "--gallery", "0"),
        *("--out", out),
    )
    assert result.exit_code == 0, result.output
    assert len(metrics(out)["ap_by_distance"]) == 1000


def test_compare_refuses_runs_scored_on_different_frames(data: Path, tmp_path: Path) -> None:
    val = make_run(data, "on-val")
    every = make_run(data, "on-every-frame", split=None)  # the train frame too
    out = tmp_path / "cmp"
    line = error_line(invoke("compare", val, every, "--out", out, "--bootstrap", "0"))
    assert line.startswith("error: --allow-different-frames:")
    assert "on-val: 2 frames of" in line and "(split 'val')" in line
    assert "on-every-frame: 3 frames of" in line
    assert not out.exists()
    result = invoke(
        "compare", val, every, "--out", out, "--bootstrap", "0", "--allow-different-frames"
    )
    assert result.exit_code == 0, result.output
    assert "warning: the runs were scored on different frames" in result.output
    table = (out / "comparison.md").read_text()
    assert "**Warning**: the runs were scored on different frames" in table
    assert "on-val: 2 frames" in table and "on-every-frame: 3 frames" in table
    assert not (out / ".gsf-lock").exists()

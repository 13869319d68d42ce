"""gsf_data.store.arrow (Arrow arrays without pyarrow.array) and the frame-key checks of keys.py."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store.keys import FrameKeys, check_unique, count_distinct, frame_positions


def test_numeric_shares_memory_and_matches_pyarrow() -> None:
    values = np.arange(5, dtype=np.float32)
    array = arrays.numeric(values, pa.float32())
    assert array.buffers()[1].address == values.ctypes.data
    assert array.equals(pa.array(values))
    nulls = arrays.numeric(values, pa.float32(), valid=values != 2)
    assert nulls.to_pylist() == [0.0, 1.0, None, 3.0, 4.0]
    assert arrays.numeric([1, 2], pa.int64()).equals(pa.array([1, 2], pa.int64()))


def test_strings_binaries_booleans_and_lists_match_pyarrow() -> None:
    assert arrays.strings(["a", None, "ümlaut", ""]).equals(
        pa.array(["a", None, "ümlaut", ""], pa.string())
    )
    assert arrays.repeated_string("log", 3).equals(pa.array(["log"] * 3, pa.string()))
    assert arrays.repeated_string("log", 0).equals(pa.array([], pa.string()))
    assert arrays.binaries([b"\x00\x01", b"", b"xyz"]).equals(
        pa.array([b"\x00\x01", b"", b"xyz"], pa.binary())
    )
    assert arrays.booleans([True, False, True] * 5).equals(pa.array([True, False, True] * 5))
    assert arrays.optional_numbers([1.5, None], pa.float64()).equals(pa.array([1.5, None]))
    rows = [np.array([1.0, 2.0]), None, np.zeros(0)]
    assert arrays.optional_lists(rows, pa.float64()).equals(
        pa.array([[1.0, 2.0], None, []], pa.list_(pa.float64()))
    )
    kind = pa.list_(pa.float64(), 4)
    matrices = [np.eye(2), None]
    assert arrays.fixed_size_lists(matrices, kind).equals(
        pa.array([[1.0, 0.0, 0.0, 1.0], None], kind)
    )
    one = arrays.list_of(np.array([3, 4], np.int16), pa.int16())
    assert one.equals(pa.array([[3, 4]], pa.list_(pa.int16())))
    assert arrays.list_of(np.zeros(0, np.int16), pa.int16(), null=True).to_pylist() == [None]


def test_to_numpy_and_to_objects_read_sliced_and_chunked_columns() -> None:
    column = pa.chunked_array([pa.array(np.arange(6)).slice(2, 3), pa.array(np.arange(2))])
    assert arrays.to_numpy(column).tolist() == [2, 3, 4, 0, 1]
    assert arrays.to_objects(pa.chunked_array([pa.array(["a", "b"])])).tolist() == ["a", "b"]
    with pytest.raises(ValueError, match="nulls"):
        arrays.to_numpy(pa.array([1, None]))


@settings(max_examples=100, deadline=None)
@given(
    rows=st.lists(st.one_of(st.none(), st.floats(-1e3, 1e3, width=32)), max_size=20),
    cut=st.integers(0, 20),
)
def test_readers_agree_with_pyarrow_on_sliced_chunked_columns_with_nulls(rows, cut) -> None:
    cut = min(cut, len(rows))
    floats = pa.array(rows, pa.float32())
    column = pa.chunked_array([floats.slice(cut), floats.slice(0, cut)], pa.float32())
    expected = np.array([np.nan if v is None else v for v in column.to_pylist()], np.float64)
    np.testing.assert_array_equal(arrays.to_floats(column), expected)
    assert arrays.is_null(column).tolist() == [v is None for v in column.to_pylist()]
    flags = pa.array([None if v is None else v > 0 for v in rows], pa.bool_())
    sliced = pa.chunked_array([flags.slice(cut), flags.slice(0, cut)], pa.bool_())
    assert arrays.to_booleans(sliced).tolist() == [bool(v) for v in sliced.to_pylist()]
    kind = pa.list_(pa.float32())
    lists = pa.array([None if v is None else [v] * (i % 3) for i, v in enumerate(rows)], kind)
    lists = pa.chunked_array([lists.slice(cut), lists.slice(0, cut)], lists.type)
    assert arrays.list_lengths(lists).tolist() == [len(v or []) for v in lists.to_pylist()]


def test_empty_table_has_the_schema_and_no_rows() -> None:
    schema = pa.schema([pa.field("a", pa.float32()), pa.field("b", pa.list_(pa.int16()))])
    table = arrays.empty_table(schema)
    assert table.schema == schema and table.num_rows == 0
    assert arrays.to_numpy(table.column("a")).dtype == np.float32


def test_info_and_validate_import_no_pandas_numba_nor_compute(tmp_path) -> None:
    """Start-up of the commands that only read (issue 23's 0.3 s): pandas (~0.13 s), numba
    (~0.1 s) and pyarrow.compute (~0.04 s) would be most of it, and neither command needs one."""
    from gsf_data.sim.synth_job import SynthSpec, synthesize

    synthesize(tmp_path / "synth", SynthSpec(logs=1, frames=2, rig="none"), progress=False)
    for command in ("info", "validate"):
        code = f"""
import sys
import gsf_data.cli
sys.argv = ["gsf-data", {command!r}, {str(tmp_path / "synth")!r}]
try:
    gsf_data.cli.run()
except SystemExit as e:
    assert not e.code, e.code
print(*(name in sys.modules for name in ("pandas", "numba", "pyarrow.compute")))
"""
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert out.stdout.split()[-3:] == ["False"] * 3, (command, out.stdout)


def test_empty_is_writable_pool_memory() -> None:
    block = arrays.empty((3, 4), np.float32)
    block[:] = 1.0
    assert block.shape == (3, 4) and block.flags.c_contiguous and block.sum() == 12


def test_converting_a_log_imports_no_pandas_nor_compute(tmp_path) -> None:
    """pandas costs every conversion process ~0.2 s of start-up, pyarrow.compute ~0.07 s;
    nothing on the path needs either."""
    from gsf_data.convert.export_mcap import export_mcap
    from gsf_data.sim.synth_job import SynthSpec, synthesize
    from gsf_data.store.dataset import Dataset

    spec = SynthSpec(logs=1, frames=2, image_width=64, image_height=36)
    synthesize(tmp_path / "synth", spec, progress=False)
    log = Dataset.open(tmp_path / "synth").log_ids[0]
    export_mcap(tmp_path / "synth", tmp_path / "log.mcap", log_id=log, progress=False)
    code = f"""
import sys
from pathlib import Path
from gsf_data.convert.convert_job import convert
from gsf_data.convert.input_plan import plan_inputs
plan = plan_inputs([Path({str(tmp_path / "log.mcap")!r})], None, None)
report = convert(plan, Path({str(tmp_path / "out")!r}), progress=False)
print(report.manifest.num_frames, "pandas" in sys.modules, "pyarrow.compute" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["2", "False", "False"]


def _keys(pairs: list[tuple[str, int]]) -> FrameKeys:
    log_ids = np.empty(len(pairs), dtype=object)
    log_ids[:] = [p[0] for p in pairs]
    return FrameKeys(log_ids, np.array([p[1] for p in pairs], dtype=np.int64))


keys_lists = st.lists(st.tuples(st.sampled_from(["a", "b", "c"]), st.integers(-3, 3)), max_size=12)


@settings(max_examples=200, deadline=None)
@given(reference=keys_lists, wanted=keys_lists)
def test_frame_positions_and_uniqueness_agree_with_a_dict(reference, wanted) -> None:
    first: dict[tuple[str, int], int] = {}
    for row, key in enumerate(reference):
        first.setdefault(key, row)
    ref, keys = _keys(reference), _keys(wanted)
    assert count_distinct(ref) == len(first)
    repeats = [row for row, key in enumerate(reference) if first[key] != row]
    if repeats:
        with pytest.raises(
            DatasetError, match=re.escape(f"frame {ref.key(repeats[0])!r} appears more")
        ):
            check_unique(ref, "here")
    else:
        check_unique(ref, "here")
    missing = [row for row, key in enumerate(wanted) if key not in first]
    if missing:
        with pytest.raises(DatasetError, match=f"row {missing[0]} refers to frame"):
            frame_positions(ref, keys, "here", "there")
    else:
        expected = [first[key] for key in wanted]
        assert frame_positions(ref, keys, "here", "there").tolist() == expected

"""PCD files gsf cannot read, each one clear ConversionError naming the file and what is
wrong: bad headers, fields and VIEWPOINTs, empty or binary headers, garbage, LZF sizes that
disagree, bad ascii cells, and cut or flipped files (the readable ones: test_pcd_file.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_pcd_file import (
    MIXED,
    compressed_section,
    header_text,
    lzf_literals,
    mixed_records,
    mixed_values,
    write,
)

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.pcd_file import read_pcd, read_pcd_header


def corrupt_message(path: Path, exact: type[Exception]) -> str:
    with pytest.raises(ConversionError) as e:
        read_pcd(path)
    assert type(e.value) is exact, e.value
    assert str(e.value).startswith(f"{path}: "), e.value
    return str(e.value)


@pytest.mark.parametrize(
    "header, words",
    [
        ("FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nPOINTS 1\n", "'1 2 3' is not a PCD header"),
        ("SIZE 4\nTYPE F\nWIDTH 1\nPOINTS 1\nDATA ascii\n", "no FIELDS"),
        ("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n", "SIZE has 2 values"),
        ("FIELDS x y\nSIZE 4 4\nTYPE F\nPOINTS 1\nDATA ascii\n", "TYPE has 1 values"),
        ("FIELDS x y\nCOUNT 1 1 1\nPOINTS 1\nDATA ascii\n", "COUNT has 3 values"),
        ("FIELDS x\nSIZE 2\nTYPE F\nPOINTS 1\nDATA ascii\n", "TYPE F SIZE 2"),
        ("FIELDS x\nSIZE 4\nTYPE Q\nPOINTS 1\nDATA ascii\n", "TYPE Q SIZE 4"),
        ("FIELDS x\nWIDTH 3\nHEIGHT 2\nPOINTS 5\nDATA ascii\n", "WIDTH 3 x HEIGHT 2 = 6"),
        ("FIELDS x\nPOINTS 1\nDATA lzma\n", "DATA 'lzma'"),
        ("FIELDS x\nPOINTS -1\nDATA ascii\n", "POINTS -1"),
        ("FIELDS x\nPOINTS 1\nVIEWPOINT 0 0 0\nDATA ascii\n", "VIEWPOINT"),
        ("FIELDS x x\nPOINTS 1\nDATA ascii\n", "named twice"),
        ("FIELDS x\nPOINTS 1\nCOLOR red\nDATA ascii\n", "'COLOR red' is not a PCD header"),
    ],
)
def test_bad_headers(tmp_path, header, words):
    path = write(tmp_path / "bad.pcd", header, b"1 2 3\n")
    message = corrupt_message(path, ConversionError)
    assert words in message and "expected" in message


NOT_A_POSE = "expected a finite translation and a non-zero quaternion (tx ty tz qw qx qy qz)"


@pytest.mark.parametrize(
    "lines, words",
    [
        ("FIELDS x X", "field 'X' named twice in FIELDS (as 'x'"),
        ("FIELDS x\nCOUNT 2", "field 'x' has COUNT 2; expected 1"),
        ("FIELDS x y z Intensity\nCOUNT 1 1 1 2", "field 'Intensity' has COUNT 2; expected 1"),
        ("FIELDS x y z ring\nCOUNT 1 1 1 2", "field 'ring' has COUNT 2; expected 1"),
        ("FIELDS x y z t\nCOUNT 1 1 1 3", "field 't' has COUNT 3; expected 1"),
        ("FIELDS x y z\nTYPE I F F", "'x' has TYPE I SIZE 4 (integers); expected float x, y, z"),
        ("FIELDS X Y Z\nTYPE F F U\nSIZE 4 4 2", "field 'Z' has TYPE U SIZE 2 (integers)"),
        ("FIELDS x\nVIEWPOINT 0 0 0 0 0 0 0", f"VIEWPOINT '0 0 0 0 0 0 0': {NOT_A_POSE}"),
        ("FIELDS x\nVIEWPOINT nan 0 0 1 0 0 0", f"VIEWPOINT 'nan 0 0 1 0 0 0': {NOT_A_POSE}"),
        ("FIELDS x\nVIEWPOINT 0 0 0 1 inf 0 0", f"VIEWPOINT '0 0 0 1 inf 0 0': {NOT_A_POSE}"),
        (
            "FIELDS x\nVIEWPOINT 0 0 0 2 0 0 0",
            "unit quaternion qw qx qy qz (norm within 0.001 of 1)",
        ),
        ("FIELDS x\n" + "x" * 99, "header line 2 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx... is not"),
    ],
)
def test_fields_and_viewpoints_gsf_cannot_read(tmp_path, lines, words):
    """Fields gsf reads (x, y, z, intensity, ring, time), in any case, hold one value a point
    and x, y, z are floats; a VIEWPOINT is a pose; a bad line is quoted in 40 characters."""
    path = write(tmp_path / "bad.pcd", lines + "\nPOINTS 1\nDATA ascii\n", b"1 2 3\n")
    assert words in corrupt_message(path, ConversionError)


def test_field_names_and_viewpoint_read_in_one_form(tmp_path):
    """Field names in any case are keyed in lower case; a VIEWPOINT quaternion off unit norm
    by rounding (0.7072 0 0 0.7072: 1.0001) is normalised."""
    header = (
        "FIELDS X Y Z Intensity\nTYPE F F F U\nSIZE 4 4 4 1\nVIEWPOINT 1 2 3 0.7072 0 0 0.7072\n"
    )
    cloud = read_pcd(write(tmp_path / "u.pcd", header + "POINTS 1\nDATA ascii\n", b"1 2 3 9\n"))
    assert list(cloud.fields) == ["x", "y", "z", "intensity"] and cloud.fields["intensity"][0] == 9
    np.testing.assert_allclose(cloud.viewpoint, [1, 2, 3, 2**-0.5, 0, 0, 2**-0.5])


def test_empty_file_and_binary_before_data(tmp_path):
    """A 0-byte file says so; binary bytes where a header line should be are quoted in
    printable ASCII, at most 40 characters (a binary body after a header without DATA)."""
    path = write(tmp_path / "zero.pcd", "", b"")
    for read in (read_pcd, read_pcd_header):
        with pytest.raises(
            ConversionError, match=r"zero.pcd: is empty \(0 bytes\); expected a PCD"
        ):
            read(path)
    body = np.array([3.3, -0.1, 7e-4, 0.0, np.nan], "<f4").tobytes() * 8
    path = write(tmp_path / "bin.pcd", "VERSION 0.7\nFIELDS x\nPOINTS 40\n", body)
    message = corrupt_message(path, ConversionError)
    assert "header line 4 is binary data before a DATA line (" in message, message
    quoted = message.split("DATA line (")[1].split("); expected")[0]
    assert len(quoted) <= 40 and quoted.isascii() and quoted.isprintable(), quoted
    assert message.endswith("expected a text header ending in a DATA line")


def test_header_without_data(tmp_path):
    path = write(tmp_path / "nodata.pcd", "FIELDS x\nSIZE 4\nTYPE F\nPOINTS 1\n", b"")
    assert "no DATA line" in corrupt_message(path, ConversionError)
    with pytest.raises(ConversionError, match="no DATA line"):
        read_pcd_header(path)


def test_garbage_bytes(tmp_path):
    path = tmp_path / "garbage.pcd"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    corrupt_message(path, ConversionError)
    with pytest.raises(ConversionError):
        read_pcd_header(path)
    # a good header over garbage LZF data
    fields = [("x", "F", 4, 1)]
    body = compressed_section(bytes([0xFF] * 40), 400)
    path = write(tmp_path / "lzf.pcd", header_text(fields, 100, data="binary_compressed"), body)
    assert "back-reference" in corrupt_message(path, CorruptInputError)


def test_lzf_sizes_that_disagree(tmp_path):
    fields = [("x", "F", 4, 1)]
    header = header_text(fields, 10, data="binary_compressed")
    # the size word disagrees with the header's 10 float32 values: a bad header
    path = write(tmp_path / "a.pcd", header, compressed_section(lzf_literals(b"\0" * 44), 44))
    assert "decompresses to 44 bytes" in corrupt_message(path, ConversionError)
    # the stream itself yields fewer or more bytes than it says
    path = write(tmp_path / "b.pcd", header, compressed_section(lzf_literals(b"\0" * 36), 40))
    assert "decompresses to 36 bytes; expected 40" in corrupt_message(path, CorruptInputError)
    path = write(tmp_path / "c.pcd", header, compressed_section(lzf_literals(b"\0" * 48), 40))
    assert "more bytes than it says; expected 40" in corrupt_message(path, CorruptInputError)


def test_bad_ascii_data(tmp_path):
    fields = [("x", "F", 4, 1), ("n", "U", 1, 1)]
    header = header_text(fields, 3, data="ascii")
    path = write(tmp_path / "short.pcd", header, b"1 2\n3 4\n")
    assert "expected 3 points (lines)" in corrupt_message(path, CorruptInputError)
    path = write(tmp_path / "ragged.pcd", header, b"1 2\n3\n5 6\n")
    with pytest.raises(CorruptInputError, match="ascii point 1: 1 values; expected 2") as e:
        read_pcd(path)
    assert e.value.position == len(header) + 4
    path = write(tmp_path / "word.pcd", header, b"1 2\n3 4\n5 x\n")
    assert "'x'; expected a U1 value" in corrupt_message(path, CorruptInputError)
    path = write(tmp_path / "range.pcd", header, b"1 2\n3 256\n5 6\n")
    assert "'256'" in corrupt_message(path, CorruptInputError)


def test_cut_and_flipped_files_raise_conversion_errors_only(tmp_path):
    """Every truncation or flipped byte of a compressed and a binary file either reads or
    raises ConversionError: never a bare numpy or numba exception."""
    values = mixed_values(64, seed=5)
    columns = b"".join(values[name].tobytes() for name, *_ in MIXED if name != "_")
    sources = [
        header_text(MIXED, 64, data="binary_compressed").encode()
        + compressed_section(lzf_literals(columns), len(columns)),
        header_text(MIXED, 64).encode() + mixed_records(values),
    ]
    rng = np.random.default_rng(11)
    path = tmp_path / "fuzz.pcd"
    for raw in sources:
        for _ in range(150):
            mutated = bytearray(raw[: rng.integers(0, len(raw) + 1)])
            for at in rng.integers(0, max(len(mutated), 1), rng.integers(0, 4)):
                if at < len(mutated):
                    mutated[at] = int(rng.integers(0, 256))
            path.write_bytes(bytes(mutated))
            try:
                read_pcd(path)
            except ConversionError as e:
                assert str(e).startswith(f"{path}: ")

"""The store's page checksum verification (ISA-L's CRC-32 over pages found by walking their
Thrift headers) against pyarrow's own: the same pages pass and the same pages fail, for the
layouts Parquet writers produce (compressions, data page versions 1 and 2, dictionaries,
nulls, nested lists, several pages a chunk)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsf_data.store.page_checksums import (
    PageChecksumError,
    chunk_ranges,
    verify_chunk,
    verify_pages,
)

LAYOUTS = [
    (compression, version, dictionary)
    for compression in ("none", "snappy", "zstd", "gzip")
    for version in ("1.0", "2.0")
    for dictionary in (False, True)
]


def _table(rows: int = 3000) -> pa.Table:
    rng = np.random.default_rng(0)
    lengths = rng.integers(0, 6, rows)
    values = rng.normal(size=int(lengths.sum())).astype(np.float32)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    floats = rng.normal(size=rows)
    return pa.table(
        {
            "id": pa.array(np.arange(rows, dtype=np.int64)),
            "score": pa.array(np.where(rng.random(rows) < 0.1, np.nan, floats)),
            "maybe": pa.array([None if i % 7 == 0 else i for i in range(rows)], pa.int32()),
            "name": pa.array([f"log-{i % 13}" for i in range(rows)]),
            "flag": pa.array(rng.random(rows) < 0.5),
            "x": pa.ListArray.from_arrays(pa.array(offsets), pa.array(values)),
        }
    )


def _write(path: Path, compression: str, version: str, dictionary: bool) -> None:
    pq.write_table(
        _table(),
        path,
        compression=compression,
        data_page_version=version,
        use_dictionary=dictionary,
        data_page_size=2048,  # several pages a chunk
        row_group_size=1000,
        write_page_checksum=True,
    )


def _verify(path: Path, metadata: pq.FileMetaData | None = None) -> None:
    metadata = metadata or pq.read_metadata(path)
    with pa.memory_map(str(path)) as source:
        verify_pages(source, metadata, range(metadata.num_row_groups), None)


def _pyarrow_verdict(path: Path) -> str:
    """ "ok", "crc" (pyarrow's checksum failed) or "other" (another read error)."""
    try:
        pq.ParquetFile(path, page_checksum_verification=True).read()
    except (OSError, pa.ArrowException) as e:
        return "crc" if "CRC checksum verification failed" in str(e) else "other"
    return "ok"


@pytest.mark.parametrize(("compression", "version", "dictionary"), LAYOUTS)
def test_clean_files_pass_and_every_page_body_is_covered(
    tmp_path: Path, compression: str, version: str, dictionary: bool
) -> None:
    path = tmp_path / "t.parquet"
    _write(path, compression, version, dictionary)
    _verify(path)
    original = path.read_bytes()
    metadata = pq.read_metadata(path)
    # the last byte of each chunk is the last page's data: a flip there fails both verdicts
    for _, start, length, _ in chunk_ranges(metadata, range(metadata.num_row_groups), None):
        data = bytearray(original)
        data[start + length - 1] ^= 0x01
        path.write_bytes(bytes(data))
        with pytest.raises(PageChecksumError, match="CRC-32"):
            _verify(path)
        assert _pyarrow_verdict(path) == "crc"
    path.write_bytes(original)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str, bool], bytes]:
    root = tmp_path_factory.mktemp("pages")
    out = {}
    for layout in LAYOUTS:
        path = root / "t.parquet"
        _write(path, *layout)
        out[layout] = path.read_bytes()
    return out


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    layout=st.sampled_from(LAYOUTS),
    where=st.floats(0, 1, exclude_max=True),
    mask=st.integers(1, 255),
)
def test_a_flipped_byte_fails_our_check_exactly_when_it_fails_pyarrows_checksum(
    written: dict[tuple[str, str, bool], bytes],
    tmp_path_factory: pytest.TempPathFactory,
    layout: tuple[str, str, bool],
    where: float,
    mask: int,
) -> None:
    original = written[layout]
    metadata = pq.read_metadata(pa.BufferReader(original))
    ranges = chunk_ranges(metadata, range(metadata.num_row_groups), None)
    start = min(s for _, s, _, _ in ranges)
    stop = max(s + n for _, s, n, _ in ranges)
    at = start + int(where * (stop - start))  # in the pages, not the footer
    data = bytearray(original)
    data[at] ^= mask
    path = tmp_path_factory.mktemp("flip") / "t.parquet"
    path.write_bytes(bytes(data))
    try:
        _verify(path, metadata)
        ours = "ok"
    except PageChecksumError as e:
        ours = "crc" if "CRC-32" in str(e) else "header"
    theirs = _pyarrow_verdict(path)
    if theirs == "crc":
        assert ours != "ok", at  # every page pyarrow finds damaged, we find damaged
    if ours == "crc":
        assert theirs != "ok", at  # and we fail no page that pyarrow reads whole


@pytest.mark.parametrize("element", [1, 3, 7])  # bools, bytes, binaries of length 0
def test_a_damaged_container_count_fails_at_the_end_of_the_chunk(element: int) -> None:
    """A header whose list claims 2**40 elements that read no byte to skip (bools) or one
    each: the walk stops where the chunk ends instead of counting them all."""
    header = bytes([0x19, 0xF0 | element, 0x80, 0x80, 0x80, 0x80, 0x80, 0x20]) + bytes(64)
    with pytest.raises(PageChecksumError, match="runs past the end of its column chunk"):
        verify_chunk(memoryview(header).cast("B"), 0, 0)

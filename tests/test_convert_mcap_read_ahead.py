"""MCAP records read on a thread ahead of their use: the same records as mcap's own reading,
message data as views on the chunk, and a thread that stops when reading stops."""

from __future__ import annotations

import threading
import zlib
from pathlib import Path

import pytest
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.sources.mcap_read_ahead import (
    _has_data_section_crc,
    chunk_records,
    read_ahead,
)
from gsf_data.convert.sources.mcap_source import McapSource


def _write(path: Path, compression: CompressionType, count: int = 50) -> Path:
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=300, compression=compression)
        writer.start()
        schema = writer.register_schema("test/Blob", "ros2msg", b"uint8[] data\n")
        channel = writer.register_channel("/blob", "cdr", schema)
        for i in range(count):
            # CDR little-endian: header, then uint8[] data as its uint32 count and bytes
            payload = bytes([0, 1, 0, 0]) + (i % 256).to_bytes(4, "little") + bytes(range(i % 256))
            writer.add_message(channel, log_time=i, data=payload, publish_time=i + 1, sequence=i)
        writer.finish()
    return path


def _chunks(path: Path) -> list[Chunk]:
    with open(path, "rb") as stream:
        return [r for r in StreamReader(stream, emit_chunks=True).records if isinstance(r, Chunk)]


def _same(ours: list, theirs: list) -> None:
    assert [type(r) for r in ours] == [type(r) for r in theirs]
    for a, b in zip(ours, theirs, strict=True):
        if isinstance(b, Message):
            assert isinstance(a.data, memoryview) and bytes(a.data) == b.data
            assert (a.channel_id, a.log_time, a.publish_time, a.sequence) == (
                b.channel_id,
                b.log_time,
                b.publish_time,
                b.sequence,
            )
        else:
            assert a == b


@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
def test_chunk_records_are_those_of_breakup_chunk(tmp_path, compression):
    chunks = _chunks(_write(tmp_path / "log.mcap", compression))
    assert len(chunks) > 5
    for chunk in chunks:
        _same(chunk_records(chunk), breakup_chunk(chunk, validate_crc=True))


def test_a_chunk_that_does_not_parse_goes_to_breakup_chunk(tmp_path):
    chunk = _chunks(_write(tmp_path / "log.mcap", CompressionType.NONE))[0]
    records = chunk.data[:-3]  # the last record cut off, with a CRC that matches
    cut = Chunk(
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_size=len(records),
        uncompressed_crc=zlib.crc32(records),
        compression="",
        data=records,
    )
    try:
        theirs = breakup_chunk(cut, validate_crc=True)
    except Exception as e:  # whatever mcap makes of it, ours is the same
        with pytest.raises(type(e)):
            chunk_records(cut)
    else:
        assert [type(r) for r in chunk_records(cut)] == [type(r) for r in theirs]


def test_a_bad_chunk_crc_is_mcaps_error(tmp_path):
    chunk = _chunks(_write(tmp_path / "log.mcap", CompressionType.ZSTD))[0]
    chunk.uncompressed_crc ^= 1
    with pytest.raises(Exception) as theirs:
        breakup_chunk(chunk, validate_crc=True)
    with pytest.raises(type(theirs.value), match="crc"):
        chunk_records(chunk)


def test_read_ahead_thread_stops_when_reading_stops(tmp_path):
    path = _write(tmp_path / "log.mcap", CompressionType.ZSTD)
    before = threading.active_count()
    records = read_ahead(path, max_bytes=2**20)
    next(records)
    assert threading.active_count() == before + 1
    records.close()
    assert threading.active_count() == before
    decoded = [m.decode() for m in McapSource(path).messages(None)]
    assert len(decoded) == 50 and bytes(decoded[3].data) == bytes(range(3))
    assert threading.active_count() == before


def _set_data_section_crc(path: Path, flip: bool) -> int:
    """Write the file's data-section CRC into its DataEnd record (mcap's Python writer leaves
    it 0, "not computed"), flipped when asked; returns the record's byte offset."""
    data = bytearray(path.read_bytes())
    # footer: opcode, length, summary_start (u64), summary_offset_start (u64), summary_crc (u32)
    footer = len(data) - 8 - (1 + 8 + 8 + 8 + 4)
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    data_end = summary_start - (1 + 8 + 4)  # opcode 0x0F, length 4, data_section_crc
    assert data[data_end] == 0x0F
    crc = zlib.crc32(bytes(data[:data_end])) ^ (0xFF if flip else 0)
    data[data_end + 9 : data_end + 13] = crc.to_bytes(4, "little")
    path.write_bytes(bytes(data))
    return data_end


def test_the_data_section_crc_is_checked_as_mcap_checks_it(tmp_path):
    path = _write(tmp_path / "log.mcap", CompressionType.ZSTD)
    with open(path, "rb") as stream:
        assert not _has_data_section_crc(stream)  # 0: not computed, so not taken either
    _set_data_section_crc(path, flip=False)
    with open(path, "rb") as stream:
        assert _has_data_section_crc(stream) and stream.tell() == 0
    assert len(list(McapSource(path).messages(None))) == 50
    at = _set_data_section_crc(path, flip=True)
    with open(path, "rb") as stream, pytest.raises(Exception, match="crc") as theirs:
        for _ in StreamReader(stream, emit_chunks=True, validate_crcs=True).records:
            pass
    seen = 0
    with pytest.raises(CorruptInputError) as ours:
        for _ in McapSource(path).messages(None):
            seen += 1
    assert seen == 50  # every message before the DataEnd record was delivered
    assert "CRC mismatch" in str(ours.value) and str(at) in str(ours.value)
    assert str(theirs.value) in str(ours.value)  # the library's own words

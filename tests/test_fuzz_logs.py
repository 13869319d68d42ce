"""Log containers fed damaged bytes (hypothesis): a truncated or flipped MCAP and a damaged
ROS 1 bag give the messages written before the damage, then an error at its byte; any file
is recognised as an input kind or rejected saying what it is. The message decoders are
fuzzed in test_fuzz_decoders.py."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer
from test_fuzz_decoders import FUZZ, _check_error

from gsf_data.convert.detect import KINDS, check_input, detect
from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.sources.mcap_source import McapSource
from gsf_data.convert.sources.ros1_sequential import Ros1SequentialSource

# ---- MCAP files: truncated and flipped ---------------------------------------------------------


def _small_mcap(path: Path, compression: CompressionType) -> list[tuple[str, int, bytes]]:
    """A small MCAP of CDR blobs (`uint8[] data`) on two topics, written by the mcap library
    with small chunks; returns its messages (topic, log time, blob)."""
    written = []
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=200, compression=compression)
        writer.start(profile="ros2", library="gsf fuzz")
        schema = writer.register_schema("gsf_fuzz/msg/Blob", "ros2msg", b"uint8[] data\n")
        channels = {t: writer.register_channel(t, "cdr", schema) for t in ("/a", "/b")}
        for i in range(12):
            topic = "/a" if i % 3 else "/b"
            blob = bytes(range(i * 7 % 50))
            data = bytes([0, 1, 0, 0]) + struct.pack("<I", len(blob)) + blob
            writer.add_message(channels[topic], log_time=i, data=data, publish_time=i)
            written.append((topic, i, blob))
        writer.finish()
    return written


@pytest.fixture(scope="module")
def small_mcaps(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcap")
    out = {}
    for compression in (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE):
        path = root / f"{compression.name.lower()}.mcap"
        written = _small_mcap(path, compression)
        out[compression.name] = (path.read_bytes(), written)
    return out


@st.composite
def file_damage(draw, size: int):
    """("cut", at) or ("flip", [(at, xor mask) ...]) within a file of `size` bytes."""
    how = draw(st.sampled_from(["cut", "flip", "flips"]))
    if how == "cut":
        return ("cut", draw(st.integers(0, size - 1)))
    count = 1 if how == "flip" else draw(st.integers(2, 6))
    spots = [(draw(st.integers(0, size - 1)), draw(st.integers(1, 255))) for _ in range(count)]
    return ("flip", spots)


def _damaged(data: bytes, damage) -> bytes:
    how, what = damage
    if how == "cut":
        return data[:what]
    out = bytearray(data)
    for at, mask in what:
        out[at] ^= mask
    return bytes(out)


@FUZZ
@given(st.sampled_from(["ZSTD", "LZ4", "NONE"]), st.data())
def test_a_damaged_mcap_gives_the_messages_before_the_damage_then_its_byte(
    small_mcaps, tmp_path_factory, kind, data
):
    original, written = small_mcaps[kind]
    path = tmp_path_factory.mktemp("damaged") / "log.mcap"
    path.write_bytes(_damaged(original, data.draw(file_damage(len(original)))))
    got = []
    try:
        for message in McapSource(path).messages(None):
            got.append((message.topic, message.log_time_ns, bytes(message.decode().data)))
    except Exception as e:
        _check_error(e, str(path))
        if isinstance(e, CorruptInputError) and e.position is not None:
            assert f"at byte {e.position}" in str(e)
    else:
        assert len(got) == len(written)  # nothing reported: nothing lost
    # every message delivered is the one written there: a flip that was not reported fell on
    # bytes nothing reads (index records, chunk start times, the header's strings)
    assert got == written[: len(got)]
    try:
        McapSource(path).topics()
    except Exception as e:
        _check_error(e, str(path))


# ---- ROS 1 bags read front to back ------------------------------------------------------------


def _small_bag(path: Path) -> list[tuple[str, int, str]]:
    """A small ROS 1 bag (std_msgs/String on two topics, small chunks) written by rosbags;
    returns its messages (topic, log time, text)."""
    from rosbags.rosbag1 import Writer as BagWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    string = store.types["std_msgs/msg/String"]
    written = []
    with BagWriter(path) as writer:
        writer.chunk_threshold = 120  # several chunks, so a cut keeps some
        connections = {
            t: writer.add_connection(t, string.__msgtype__, typestore=store) for t in ("/a", "/b")
        }
        for i in range(10):
            topic = "/a" if i % 3 else "/b"
            text = "m" * (i * 5)
            raw = store.serialize_ros1(string(data=text), string.__msgtype__)
            writer.write(connections[topic], 1_000_000_000 + i, raw)
            written.append((topic, 1_000_000_000 + i, text))
    return written


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bag") / "small.bag"
    written = _small_bag(path)
    return path.read_bytes(), written


@FUZZ
@given(st.data())
def test_a_damaged_bag_read_front_to_back_gives_the_messages_before_the_damage(
    small_bag, tmp_path_factory, data
):
    original, written = small_bag
    damage = data.draw(file_damage(len(original)))
    path = tmp_path_factory.mktemp("bag") / "damaged.bag"
    path.write_bytes(_damaged(original, damage))
    got, reported = [], False
    try:
        for message in Ros1SequentialSource(path).messages(None):
            got.append((message.topic, message.log_time_ns, message.decode().data))
    except Exception as e:
        _check_error(e, str(path))
        reported = True
    if damage[0] == "cut":  # ROS 1 bags carry no CRC: a flip may change a value unseen
        assert reported  # a bag cut anywhere, even in its index, is reported
        assert got == written[: len(got)]


# ---- recognising inputs -------------------------------------------------------------------------


@FUZZ
@given(
    st.one_of(st.binary(max_size=64), st.sampled_from([b"\x89MCAP0", b"#ROSBAG V2.0\n", b""])),
    st.sampled_from(KINDS),
)
def test_any_file_is_recognised_or_rejected_with_what_it_is(tmp_path_factory, head, kind):
    path = tmp_path_factory.mktemp("in") / "input"
    path.write_bytes(head)
    for check in (lambda: detect(path), lambda: check_input(path, kind)):
        try:
            check()
        except Exception as e:
            _check_error(e, str(path))


def test_a_chunk_whose_opcode_reads_as_a_message_index_is_reported_without_the_summary(
    tmp_path,
):
    """Found by the fuzzing above: with the summary unreadable (a flipped byte there), a
    chunk whose opcode was flipped to a message index's (0x07) was skipped by the data
    section's reader, and with it every message it held; a message index must describe the
    chunk before it."""
    path = tmp_path / "log.mcap"
    written = _small_mcap(path, CompressionType.NONE)
    data = bytearray(path.read_bytes())
    records, at = [], 8
    while at < len(data) - 8:
        length = struct.unpack_from("<Q", data, at + 1)[0]
        records.append((data[at], at))
        at += 9 + length
    chunks = [at for opcode, at in records if opcode == 0x06]
    data_end = next(at for opcode, at in records if opcode == 0x0F)
    data[chunks[1]] = 0x07  # the second chunk read as a message index
    data[next(at for _, at in records if at > data_end)] ^= 0x01  # the summary's first record
    path.write_bytes(bytes(data))
    got = []
    with pytest.raises(CorruptInputError, match=rf"message index .* at byte {chunks[1]}$"):
        for message in McapSource(path).messages(None):
            got.append((message.topic, message.log_time_ns, bytes(message.decode().data)))
    assert got == written[: len(got)]

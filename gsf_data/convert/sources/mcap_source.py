"""MCAP files (ROS 2 CDR via mcap-ros2-support, ROS 1 via mcap-ros1-support), streamed record
by record in file order with CRCs checked, so a corrupt chunk is reported with its byte offset
after every message before it has been delivered.

Chunks are read, decompressed and CRC-checked on a thread ahead of decoding (`mcap_read_ahead`);
ROS 2 PointCloud2, Image, CompressedImage, MarkerArray and TFMessage messages whose schema has
the standard layout are decoded by the hand-written readers of `ros2_cdr` (same values, no
per-field Python objects, no copy of the point bytes), everything else by the generic decoder.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema

from gsf_data.convert.errors import ConversionError, CorruptInputError
from gsf_data.convert.messages import LogMessage, TopicInfo, normalize_type
from gsf_data.convert.ros2_cdr import reader_for
from gsf_data.convert.sources.mcap_read_ahead import ReadError, read_ahead

MCAP_MAGIC = b"\x89MCAP0\r\n"


class McapSource:
    """One MCAP file as a stream of LogMessages."""

    kind = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._decoders: dict[int, Callable[[bytes | memoryview], Any] | None] = {}
        self._factories: list[Any] = []
        with contextlib.suppress(ImportError):
            from mcap_ros2.decoder import DecoderFactory as Ros2Factory

            self._factories.append(Ros2Factory())
        with contextlib.suppress(ImportError):
            from mcap_ros1.decoder import DecoderFactory as Ros1Factory

            self._factories.append(Ros1Factory())

    def topics(self) -> list[TopicInfo]:
        """Topics from the summary section, or (truncated files) from the channels read."""
        try:
            with open(self.path, "rb") as stream:
                summary = make_reader(stream).get_summary()
        except (McapError, OSError, ValueError, EOFError):
            summary = None
        if summary is not None and summary.channels:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            return [
                TopicInfo(
                    c.topic, normalize_type(summary.schemas[c.schema_id].name), counts.get(cid)
                )
                for cid, c in summary.channels.items()
                if c.schema_id in summary.schemas
            ]
        seen: dict[str, TopicInfo] = {}
        counts_by_topic: dict[str, int] = {}
        with contextlib.suppress(CorruptInputError):
            for message in self.messages(set()):
                counts_by_topic[message.topic] = counts_by_topic.get(message.topic, 0) + 1
                seen.setdefault(message.topic, TopicInfo(message.topic, message.msgtype))
        return [TopicInfo(t.topic, t.msgtype, counts_by_topic.get(t.topic)) for t in seen.values()]

    def _decoder(
        self, schema: Schema | None, channel: Channel
    ) -> Callable[[bytes | memoryview], Any] | None:
        key = channel.id
        if key not in self._decoders:
            decoder = None
            for factory in self._factories:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is not None:
                    break
            if decoder is not None:
                decoder = _with_fast_path(decoder, schema, channel.message_encoding)
            self._decoders[key] = decoder
        return self._decoders[key]

    def messages(self, wanted: set[str] | None) -> Iterator[LogMessage]:
        """Every message (only those on `wanted` topics get a decoder) in file order.

        wanted: topics to decode, None for all; an empty set lists messages without decoding.
        Raises CorruptInputError at the first bad record, after yielding all messages before it.
        """
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for position, inner in read_ahead(self.path):
                for item in inner:
                    if isinstance(item, Schema):
                        schemas[item.id] = item
                    elif isinstance(item, Channel):
                        channels[item.id] = item
                    elif isinstance(item, Message):
                        yield self._message(item, schemas, channels, wanted, position)
        except ReadError as e:
            raise CorruptInputError(str(self.path), e.position, _reason(e.cause)) from None

    def _message(
        self,
        item: Message,
        schemas: dict[int, Schema],
        channels: dict[int, Channel],
        wanted: set[str] | None,
        position: int,
    ) -> LogMessage:
        channel = channels.get(item.channel_id)
        if channel is None:
            raise CorruptInputError(
                str(self.path), position, f"message on unknown channel id {item.channel_id}"
            )
        schema = schemas.get(channel.schema_id)
        msgtype = normalize_type(schema.name) if schema is not None else "(no schema)"
        topic = channel.topic
        decode: Callable[[], Any]
        if wanted is None or topic in wanted:
            decoder = self._decoder(schema, channel)
            if decoder is None:
                where = f"{self.path}: topic {topic}"

                def decode() -> Any:
                    raise ConversionError(
                        f"{where}: no decoder for encoding {channel.message_encoding!r} "
                        f"with schema {msgtype!r}; expected ROS 2 CDR or ROS 1"
                    )
            else:
                data = item.data

                def decode() -> Any:
                    return decoder(data)
        else:

            def decode() -> Any:
                raise RuntimeError(f"{topic} was not requested")

        return LogMessage(topic, msgtype, item.log_time, decode, position)


def _with_fast_path(
    generic: Callable[[bytes], Any], schema: Schema | None, encoding: str
) -> Callable[[bytes | memoryview], Any]:
    """The decoder of a channel's messages (whose data are memoryviews on their chunk).

    `generic` gets bytes; a ROS 2 schema with a hand-written reader (`ros2_cdr`) goes to that
    reader first, and a message the reader does not take (not plain CDR, or malformed) to
    `generic`, so what comes out, or the error raised, is the generic decoder's.
    """
    fast = None
    if encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
        try:
            fast = reader_for(schema.name, schema.data.decode())
        except UnicodeDecodeError:
            fast = None
    if fast is None:
        return lambda data: generic(bytes(data))

    def decode(data: bytes | memoryview) -> Any:
        try:
            return fast(data)
        except (ValueError, struct.error, IndexError):
            return generic(bytes(data))

    return decode


def _reason(error: Exception) -> str:
    name = type(error).__name__
    text = str(error) or name
    if "crc" in text.lower() or "CRC" in name:
        return f"CRC mismatch ({text})"
    if isinstance(error, EOFError) or name in ("EndOfFile",) or "end of" in text.lower():
        return "file is truncated (record cut off)"
    if "magic" in text.lower() or name == "InvalidMagic":
        return f"bad magic ({text}); expected an MCAP file"
    return f"corrupt record ({name}: {text})"

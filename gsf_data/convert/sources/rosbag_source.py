"""ROS 1 `.bag` files and ROS 2 bag folders (sqlite3 `.db3` or `.mcap` storage) through rosbags.

rosbags reads the message definitions stored in the bag, so custom types deserialise too; the
converter simply never asks for types it does not handle. A ROS 1 bag whose index is damaged
(a recording cut off mid-chunk) cannot be opened by rosbags: it is read sequentially instead
(`ros1_sequential`), delivering every message before the cut and then reporting its offset.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gsf_data.convert.errors import CorruptInputError
from gsf_data.convert.messages import LogMessage, TopicInfo, normalize_type


class RosbagSource:
    """A ROS 1 bag file or ROS 2 bag folder as a stream of LogMessages (log-time order)."""

    kind = "rosbag"

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def _open(self) -> Any:
        from rosbags.highlevel import AnyReader

        reader = AnyReader([self.path])
        try:
            reader.open()
        except Exception as e:  # rosbags' errors (ReaderError, AnyReaderError, yaml, sqlite)
            if self.path.is_file():
                from gsf_data.convert.sources.ros1_sequential import damaged_index

                if damaged_index(self.path):
                    return None
            raise CorruptInputError(str(self.path), None, f"cannot open bag ({e})") from None
        return reader

    def topics(self) -> list[TopicInfo]:
        reader = self._open()
        if reader is None:
            from gsf_data.convert.sources.ros1_sequential import Ros1SequentialSource

            return Ros1SequentialSource(self.path).topics()
        try:
            counts: dict[str, TopicInfo] = {}
            for c in reader.connections:
                previous = counts.get(c.topic)
                total = c.msgcount + (previous.count or 0 if previous else 0)
                counts[c.topic] = TopicInfo(c.topic, normalize_type(c.msgtype), total)
            return list(counts.values())
        finally:
            reader.close()

    def messages(self, wanted: set[str] | None) -> Iterator[LogMessage]:
        reader = self._open()
        if reader is None:
            from gsf_data.convert.sources.ros1_sequential import Ros1SequentialSource

            yield from Ros1SequentialSource(self.path).messages(wanted)
            return
        try:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            try:
                for connection, timestamp, raw in reader.messages(connections=connections):
                    yield LogMessage(
                        connection.topic,
                        normalize_type(connection.msgtype),
                        int(timestamp),
                        _decoder(reader, raw, connection.msgtype),
                    )
            except CorruptInputError:
                raise
            except Exception as e:
                raise CorruptInputError(
                    str(self.path), None, f"cannot read messages ({e})"
                ) from None
        finally:
            reader.close()


def _decoder(reader: Any, raw: bytes, msgtype: str) -> Any:
    return lambda: reader.deserialize(raw, msgtype)

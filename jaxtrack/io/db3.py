"""rosbag2 sqlite3 storage (``.db3``, the default of ROS 2 Humble and older) read without a
ROS install, through the ``rosbags`` library.

``Db3Source`` offers what ``McapSource`` offers (topics with types and counts, log-time
bounds, streaming ``iter_messages`` in log-time order with a constant-size cursor), so the
frame assembly does not know which storage it reads. It accepts a bag directory
(``metadata.yaml`` + ``*.db3``) or a single ``.db3`` file. Payloads are the raw CDR bytes
rosbag2 stored; jaxtrack's own decoders (``jaxtrack.io.ros2``) parse them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Union

from .errors import McapFormatError
from .reader import Source, TopicInfo

__all__ = ["Db3Source", "mcap_to_db3"]


def _rosbags_error(path, exc) -> McapFormatError:
    return McapFormatError(f"{path}: not a readable rosbag2 sqlite3 bag ({type(exc).__name__}: {exc})")


class Db3Source(Source):
    """A rosbag2 sqlite3 bag (directory or ``.db3`` file), opened for streaming.

    Attributes: path, topics {topic: TopicInfo}, metadata ({} — sqlite3 bags carry no MCAP
    metadata records), start_ns, end_ns (log time).
    """

    def __init__(self, path: Union[str, os.PathLike], progress: bool = False):
        from rosbags.rosbag2 import Reader

        self.path = Path(path)
        self.progress = progress
        self.metadata: dict = {}
        if self.path.is_file():
            with open(self.path, "rb") as f:
                head = f.read(16)
            if head != b"SQLite format 3\x00":
                raise McapFormatError(f"{self.path}: not an sqlite3 database (starts with {head[:8]!r})")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises its own error types
            raise _rosbags_error(self.path, exc) from exc
        self.topics: dict[str, TopicInfo] = {}
        self._conns = {}
        for c in self._reader.connections:
            fmt = getattr(c.ext, "serialization_format", "cdr")
            msgdef = getattr(c.msgdef, "data", "") or ""
            prev = self.topics.get(c.topic)
            n = c.msgcount + (prev.count if prev is not None else 0)
            self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, fmt, n, msgdef.encode())
            self._conns.setdefault(c.topic, []).append(c)
        if self._reader.message_count:
            self.start_ns, self.end_ns = int(self._reader.start_time), int(self._reader.end_time) - 1
        else:
            self.start_ns = self.end_ns = None

    def _iter_raw(self, topics) -> Iterator[tuple[TopicInfo, int, memoryview]]:
        conns = [c for t, cs in self._conns.items() if topics is None or t in topics for c in cs]
        if not conns:
            return
        infos = self.topics
        try:
            for c, log_time, data in self._reader.messages(connections=conns):
                yield infos[c.topic], int(log_time), memoryview(data)
        except McapFormatError:
            raise
        except Exception as exc:  # noqa: BLE001 - sqlite3.DatabaseError and friends
            if type(exc).__module__.split(".")[0] in ("sqlite3", "apsw", "rosbags"):
                raise _rosbags_error(self.path, exc) from exc
            raise

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # noqa: BLE001 - closing twice
            pass


def mcap_to_db3(src, dst) -> int:
    """Copy every CDR message of an MCAP (file or bag directory) into a new rosbag2 sqlite3
    bag directory ``dst`` (rosbags' writer, ROS 2 Humble message definitions), same log
    times and payloads. Returns the number of messages written."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from .reader import McapSource

    ts = get_typestore(Stores.ROS2_HUMBLE)
    s = McapSource(src)
    n = 0
    with Writer(dst, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {}
        for info, log, data in s.iter_messages():
            if info.encoding != "cdr":
                continue
            c = conns.get(info.topic)
            if c is None:
                c = conns[info.topic] = w.add_connection(info.topic, info.type, typestore=ts)
            w.write(c, log, bytes(data))
            n += 1
    return n

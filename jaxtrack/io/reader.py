"""Streaming access to an MCAP file or a ROS 2 bag directory (``metadata.yaml`` + ``*.mcap``).

``McapSource`` lists the topics (name, type, message encoding, message count) from the
file's summary and streams raw messages in log-time order, one chunk in memory at a time
(the mcap library's indexed reader), with an optional tqdm progress bar over log time.
Every failure a user can cause (empty file, garbage, a truncated or unfinished file, a
sqlite bag) raises ``McapFormatError`` naming the file. ``recover_mcap`` salvages the
complete chunks of an unfinished file (e.g. a writer killed with SIGKILL).
"""

from __future__ import annotations

import io
import os
import re
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Iterable, Iterator, Optional, Union

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from .errors import McapFormatError, TopicError

__all__ = ["MCAP_MAGIC", "TopicInfo", "Source", "McapSource", "open_source", "natural_key", "recover_mcap",
           "bag_storage"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


def natural_key(s: str):
    """Sort key that orders ``camera2`` before ``camera10``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


@dataclass(frozen=True)
class TopicInfo:
    """One topic (channel) of a recording."""

    topic: str
    type: str  # schema name, e.g. sensor_msgs/msg/Image
    encoding: str  # message encoding, e.g. cdr
    count: int  # messages in the file(s); -1 when the file has no statistics
    schema_data: bytes = b""


def _bag_info(path: Path) -> Optional[dict]:
    meta = path / "metadata.yaml"
    if not meta.is_file():
        return None
    import yaml

    try:
        return yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    except Exception as exc:  # noqa: BLE001
        raise McapFormatError(f"{meta}: not a rosbag2 metadata file ({exc})") from exc


def bag_storage(path: Union[str, os.PathLike]) -> str:
    """``"sqlite3"`` for a ``.db3`` file or a bag directory in sqlite3 storage, else ``"mcap"``."""
    path = Path(path)
    if path.suffix == ".db3":
        return "sqlite3"
    if path.is_dir():
        info = _bag_info(path)
        if info is not None:
            return str(info.get("storage_identifier", "mcap"))
        if not any(path.glob("*.mcap")) and any(path.glob("*.db3")):
            return "sqlite3"
    return "mcap"


def _bag_files(path: Path) -> list[Path]:
    info = _bag_info(path)
    if info is not None:
        storage = info.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise McapFormatError(f"{path}: rosbag2 storage {storage!r} is not supported (mcap and sqlite3 are)")
        files = [path / f for f in info.get("relative_file_paths", [])]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise McapFormatError(f"{path}: metadata.yaml lists missing file(s) {missing}")
        if files:
            return files
    files = sorted(path.glob("*.mcap"), key=lambda p: natural_key(p.name))
    if not files:
        raise McapFormatError(f"{path}: directory has no metadata.yaml and no .mcap file")
    return files


def _check_file(path: Path):
    size = path.stat().st_size
    if size == 0:
        raise McapFormatError(f"{path}: file is empty (0 bytes)")
    with open(path, "rb") as f:
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise McapFormatError(f"{path}: not an MCAP file (starts with {head[:8]!r})")
        f.seek(max(size - 8, 0))
        tail = f.read(8)
    if size < 2 * len(MCAP_MAGIC) + 9 or tail != MCAP_MAGIC:
        raise McapFormatError(
            f"{path}: truncated or unfinished MCAP ({size} bytes, no footer) - was the recording "
            "interrupted? jaxtrack.io.recover_mcap(path) salvages its complete chunks")


class Source:
    """What every recording reader offers: ``path``, ``topics`` {topic: TopicInfo},
    ``metadata``, ``start_ns``/``end_ns`` (log time), and ``iter_messages``."""

    path: Path
    topics: dict
    metadata: dict
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None

    progress: bool = False

    def _iter_raw(self, topics) -> Iterator[tuple[TopicInfo, int, memoryview]]:  # pragma: no cover
        raise NotImplementedError

    def iter_messages(self, topics: Optional[Iterable[str]] = None, progress: Optional[bool] = None,
                      desc: str = "reading") -> Iterator[tuple[TopicInfo, int, memoryview]]:
        """Stream (TopicInfo, log_time_ns, data) in log-time order, constant memory, with an
        optional tqdm bar over log time.

        Raises:
          McapFormatError: on corrupt data (the message names the file).
        """
        topics = None if topics is None else sorted(set(topics))
        show = self.progress if progress is None else progress
        if not show:
            yield from self._iter_raw(topics)
            return
        from tqdm.auto import tqdm

        span = ((self.end_ns or 0) - (self.start_ns or 0)) / 1e9
        bar = tqdm(total=round(span, 3), unit="s", desc=desc, leave=False,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s log time [{elapsed}<{remaining}]")
        try:
            last_shown = self.start_ns or 0
            for k, item in enumerate(self._iter_raw(topics), 1):
                if k % 256 == 0:
                    bar.update(max(item[1] - last_shown, 0) / 1e9)
                    last_shown = item[1]
                yield item
        finally:
            bar.close()

    def describe(self) -> str:
        """A table of the topics: name, type, encoding, message count."""
        if not self.topics:
            return "  (no topics)"
        return "\n".join(f"  {t.topic}  [{t.type}, {t.encoding}, {t.count} msgs]"
                         for t in sorted(self.topics.values(), key=lambda t: natural_key(t.topic)))

    def topics_of_type(self, type_name: str) -> list[str]:
        return sorted((t.topic for t in self.topics.values() if t.type == type_name), key=natural_key)

    def require(self, topic: str, type_name: Optional[str] = None) -> TopicInfo:
        """The TopicInfo of ``topic``, checked to exist, have ``type_name`` and messages."""
        info = self.topics.get(topic)
        if info is None:
            raise TopicError(f"{self.path}: no topic {topic!r} (run `jaxtrack info {self.path}` to list them)")
        if type_name is not None and info.type != type_name:
            raise TopicError(f"{self.path}: topic {topic!r} has type {info.type!r}, expected {type_name!r} "
                             f"(run `jaxtrack info {self.path}` to list the topics)")
        if info.count == 0:
            raise TopicError(f"{self.path}: topic {topic!r} ({info.type}) has no messages")
        return info

    def first_messages(self, topic: str, n: int = 1) -> list:
        """The first ``n`` (TopicInfo, log_time_ns, data) of ``topic`` (fewer if it has fewer)."""
        out = []
        for item in self.iter_messages([topic], progress=False):
            out.append(item)
            if len(out) >= n:
                break
        return out

    def first_message(self, topic: str) -> tuple[TopicInfo, int, memoryview]:
        got = self.first_messages(topic, 1)
        if not got:
            raise TopicError(f"{self.path}: topic {topic!r} has no messages")
        return got[0]

    def close(self) -> None:
        """Release open files (a no-op for readers that open them per pass)."""


class McapSource(Source):
    """An MCAP file or a ROS 2 bag directory, opened for streaming.

    Attributes:
      path: what was opened; files: the .mcap file(s), in order.
      topics: {topic: TopicInfo} over all files.
      start_ns, end_ns: first and last log time (ns), or None when unknown.
      metadata: {name: {key: value}} MCAP metadata records.
    """

    def __init__(self, path: Union[str, os.PathLike], progress: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise McapFormatError(f"{self.path}: no such file or directory")
        self.files = _bag_files(self.path) if self.path.is_dir() else [self.path]
        self.progress = progress
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict] = {}
        self.start_ns: Optional[int] = None
        self.end_ns: Optional[int] = None
        self._plans: dict = {}  # file -> (chunk indexes, {channel id: topic}) for the fast path
        for f in self.files:
            _check_file(f)
            self._scan_summary(f)

    # -- summary ------------------------------------------------------------------------

    def _scan_summary(self, f: Path):
        try:
            with open(f, "rb") as fh:
                reader = make_reader(fh)
                summary = reader.get_summary()
                if summary is None:
                    channels, schemas, counts = self._scan_records(fh)
                else:
                    channels, schemas = summary.channels, summary.schemas
                    chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
                    if chunks:
                        self._plans[f] = (chunks, {cid: ch.topic for cid, ch in channels.items()})
                    st = summary.statistics
                    counts = dict(st.channel_message_counts) if st is not None else {}
                    if st is not None and st.message_count:
                        self._extend_time(st.message_start_time, st.message_end_time)
                for m in reader.iter_metadata():
                    self.metadata[m.name] = dict(m.metadata)
        except McapFormatError:
            raise
        except (McapError, struct.error, ValueError, KeyError, EOFError, OSError) as exc:
            raise McapFormatError(f"{f}: corrupt MCAP ({type(exc).__name__}: {exc})") from exc
        for cid, ch in channels.items():
            sc = schemas.get(ch.schema_id)
            prev = self.topics.get(ch.topic)
            n = counts.get(cid, -1 if summary is None else 0)
            if prev is not None:
                n = prev.count + n if prev.count >= 0 and n >= 0 else -1
            self.topics[ch.topic] = TopicInfo(
                ch.topic, sc.name if sc else "", ch.message_encoding, n, sc.data if sc else b"")

    def _extend_time(self, a, b):
        self.start_ns = a if self.start_ns is None else min(self.start_ns, a)
        self.end_ns = b if self.end_ns is None else max(self.end_ns, b)

    def _scan_records(self, fh):
        """No summary section: one streaming pass over the records for channels and counts."""
        fh.seek(0)
        channels, schemas, counts = {}, {}, {}
        for rec in StreamReader(fh).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                self._extend_time(rec.log_time, rec.log_time)
        return channels, schemas, counts

    # -- messages -----------------------------------------------------------------------

    def _iter_raw(self, topics) -> Iterator[tuple[TopicInfo, int, memoryview]]:
        for f in self.files:
            if f in self._plans:
                yield from self._iter_chunks(f, topics)
                continue
            with open(f, "rb") as fh:
                infos: dict[int, TopicInfo] = {}
                try:
                    for _schema, channel, msg in make_reader(fh).iter_messages(topics=topics):
                        info = infos.get(channel.id)
                        if info is None:
                            info = infos[channel.id] = self.topics[channel.topic]
                        yield info, msg.log_time, msg.data
                except (McapError, struct.error, EOFError, OSError) as exc:
                    raise McapFormatError(f"{f}: corrupt MCAP data ({type(exc).__name__}: {exc})") from exc
                except Exception as exc:  # zstandard.ZstdError, lz4 errors
                    if type(exc).__module__.split(".")[0] in ("zstandard", "lz4", "_zstd"):
                        raise McapFormatError(f"{f}: corrupt compressed chunk ({exc})") from exc
                    raise

    def _iter_chunks(self, f: Path, topics):
        """Indexed fast path: chunks in start-time order, read and decompressed two ahead
        in a worker thread (zstd/lz4 release the GIL), records parsed with ``struct`` over a
        memoryview; chunks whose time ranges overlap are merged by log time."""
        chunks, chan_topic = self._plans[f]
        wanted = None
        if topics is not None:
            tset = set(topics)
            wanted = {cid for cid, t in chan_topic.items() if t in tset}
            chunks = [c for c in chunks if not c.message_index_offsets or wanted & set(c.message_index_offsets)]
        infos = {cid: self.topics[t] for cid, t in chan_topic.items()}
        key = itemgetter(0)
        fd = os.open(f, os.O_RDONLY)
        try:
            with ThreadPoolExecutor(1) as pool:
                ahead = [pool.submit(_load_chunk, fd, c, f) for c in chunks[:3]]

                def take(i):
                    data = ahead[i].result()
                    ahead[i] = None
                    if i + 3 < len(chunks):
                        ahead.append(pool.submit(_load_chunk, fd, chunks[i + 3], f))
                    return _chunk_messages(data, wanted, f)

                i, n = 0, len(chunks)
                while i < n:
                    buf = take(i)
                    i += 1
                    merged = False
                    top = buf[-1][0] if buf else -1
                    while i < n and chunks[i].message_start_time < top:  # equal: file order is log order
                        more = take(i)
                        buf.extend(more)
                        if more:
                            top = max(top, more[-1][0])
                        i += 1
                        merged = True
                    if merged:
                        buf.sort(key=key)
                    for log_time, cid, payload in buf:
                        yield infos[cid], log_time, payload
        finally:
            os.close(fd)


_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")


def _load_chunk(fd: int, index, f: Path) -> memoryview:
    """Read and decompress one chunk (runs in a worker thread)."""
    raw = os.pread(fd, index.chunk_length, index.chunk_start_offset)
    try:
        if len(raw) != index.chunk_length:
            raise McapFormatError(f"{f}: chunk at byte {index.chunk_start_offset} is cut short (file truncated?)")
        op, _ = _REC.unpack_from(raw, 0)
        if op != 0x06:
            raise McapFormatError(f"{f}: chunk index points at a record of opcode {op:#x}, not a chunk")
        _, _, size, crc = _CHUNK_HEAD.unpack_from(raw, 9)
        pos = 9 + _CHUNK_HEAD.size
        (clen,) = struct.unpack_from("<I", raw, pos)
        comp = raw[pos + 4:pos + 4 + clen].decode()
        pos += 4 + clen
        (rlen,) = struct.unpack_from("<Q", raw, pos)
        body = memoryview(raw)[pos + 8:pos + 8 + rlen]
        if comp == "zstd":
            import zstandard

            body = memoryview(zstandard.ZstdDecompressor().decompress(body, max_output_size=size))
        elif comp == "lz4":
            import lz4.frame

            body = memoryview(lz4.frame.decompress(body))
        elif comp != "":
            raise McapFormatError(f"{f}: unsupported chunk compression {comp!r}")
        if len(body) != size:
            raise McapFormatError(f"{f}: chunk at byte {index.chunk_start_offset} decompresses to "
                                  f"{len(body)} bytes, its header says {size}")
        if crc and zlib.crc32(body) != crc:
            raise McapFormatError(f"{f}: chunk at byte {index.chunk_start_offset} fails its CRC (corrupt data)")
        return body
    except McapFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - struct.error, zstd/lz4 errors
        raise McapFormatError(f"{f}: corrupt chunk at byte {index.chunk_start_offset} "
                              f"({type(exc).__name__}: {exc})") from exc


def _chunk_messages(data: memoryview, wanted, f: Path) -> list:
    """(log_time, channel_id, payload view) of the Message records of a chunk, in log-time order."""
    out = []
    pos, n = 0, len(data)
    rec, msg = _REC.unpack_from, _MSG.unpack_from
    while pos + 9 <= n:
        op, ln = rec(data, pos)
        pos += 9
        if pos + ln > n:
            raise McapFormatError(f"{f}: corrupt chunk: record of {ln} bytes overruns the chunk")
        if op == 0x05:
            cid, _seq, lt, _pt = msg(data, pos)
            if wanted is None or cid in wanted:
                out.append((lt, cid, data[pos + 22:pos + ln]))
        pos += ln
    if any(a[0] > b[0] for a, b in zip(out, out[1:])):
        out.sort(key=itemgetter(0))
    return out


def open_source(path, progress: bool = False) -> Source:
    """Open ``path`` (``.mcap``, ``.db3``, or a rosbag2 directory of either), or pass a
    ``Source`` through."""
    if isinstance(path, Source):
        return path
    if not Path(path).exists():
        raise McapFormatError(f"{path}: no such file or directory")
    if bag_storage(path) == "sqlite3":
        from .db3 import Db3Source

        return Db3Source(path, progress=progress)
    return McapSource(path, progress=progress)


def recover_mcap(src: Union[str, os.PathLike], dst: Union[str, os.PathLike, None] = None) -> dict:
    """Salvage an unfinished MCAP (no footer: the writer was killed, the disk filled):
    copy every message of its complete records into a new, finished file.

    Returns {"messages": n, "path": dst}. ``dst`` defaults to ``src`` without ``.tmp``
    or ``.N.tmp`` (or with ``.recovered.mcap``).
    """
    from mcap.writer import Writer

    src = Path(src)
    if dst is None:
        # PATH.tmp, or PATH.N.tmp when PATH.tmp existed (jaxtrack.io.files) -> PATH
        name = re.sub(r"(\.\d+)?\.tmp$", "", src.name)
        dst = src.with_name(name) if name != src.name else src.with_suffix(".recovered.mcap")
    dst = Path(dst)
    with open(src, "rb") as fh:
        if fh.read(8) != MCAP_MAGIC:
            raise McapFormatError(f"{src}: not an MCAP file")
        fh.seek(0)
        tmp = dst.with_name(dst.name + ".recovering")  # not PATH.tmp: that may be src
        n = 0
        with open(tmp, "wb") as out:
            w = Writer(out)
            w.start()
            schema_map, channel_map = {}, {}
            try:
                for rec in StreamReader(fh).records:
                    if isinstance(rec, Schema):
                        schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                    elif isinstance(rec, Channel):
                        channel_map[rec.id] = w.register_channel(
                            rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0), rec.metadata)
                    elif isinstance(rec, Message) and rec.channel_id in channel_map:
                        w.add_message(channel_map[rec.channel_id], rec.log_time, rec.data,
                                      rec.publish_time, rec.sequence)
                        n += 1
            except (McapError, struct.error, EOFError, ValueError, io.UnsupportedOperation):
                pass  # the torn tail: stop at the last complete record
            except Exception as exc:  # noqa: BLE001 - a torn compressed chunk
                if type(exc).__module__.split(".")[0] not in ("zstandard", "lz4"):
                    raise
            w.finish()
        os.replace(tmp, dst)
    return {"messages": n, "path": str(dst)}

"""Open a recording and stream its messages, decoded: one class per reading library.

* ``RosbagsSource``: ROS 1 bags, ROS 2 bag directories (sqlite3 or MCAP storage, split over any
  number of files) and lone ``.db3`` files, through rosbags' readers. Types come from the
  definitions embedded in the bag, per connection; a type the bag does not define falls back to
  the ROS1_NOETIC / ROS2_HUMBLE store (ROS 2 bags recorded before Iron embed none).
* ``McapSource``: a single MCAP file of any profile through the ``mcap`` library, with decoder
  factories for ``ros2msg`` (CDR, mcap_ros2), ``ros2idl`` (CDR, rosbags), ``ros1msg``
  (mcap_ros1), ``protobuf`` (mcap_protobuf) and ``json`` channels.

Both read the file once: ``read(handlers)`` decodes only the topics it is given a handler for and
counts every topic. Library exceptions become one-line ``RecordingError``s here, at the boundary;
every source closes what it opened on every path.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sketchify.episodes.errors import RecordingError
from sketchify.episodes.messages import ros2_type
from sketchify.errors import SketchifyError
from sketchify.io import one_line

# handler(log_time_ns, decoded_message) -> True when it needs no more messages of its topic
Handler = Callable[[int, Any], bool | None]

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQ")  # channel id, sequence, log time


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str  # ROS 2 form pkg/msg/Name, or the schema's own name (foxglove.CompressedImage)
    count: int | None  # None: not known before reading (an MCAP file without statistics)
    encoding: str  # message encoding: "cdr", "ros1", "protobuf", "json", ...


def open_source(path: Path, fmt: str) -> RosbagsSource | McapSource:
    return McapSource(path) if fmt == "mcap" else RosbagsSource(path, fmt)


class _Source:
    path: Path
    format: str
    topics: dict[str, TopicInfo]
    start_ns: int | None
    end_ns: int | None
    profile: str | None = None

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def duration_s(self) -> float | None:
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9

    def _fail(self, what: str, err: BaseException) -> RecordingError:
        return RecordingError(self.path, f"{what}: {one_line(err)}")


# -- rosbags: ROS 1 bags and ROS 2 bags ------------------------------------------------------


@functools.cache
def _default_store(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _embedded_types(connections: list[Any]) -> Any:
    """A typestore of the definitions the bag carries (per connection; unparsable ones skipped).

    Cached by the definitions themselves: a dataset's recordings share them, and generating a
    typestore's code costs more than reading a small recording.
    """
    key = tuple(sorted({(c.msgtype, c.msgdef.format.value, c.msgdef.data) for c in connections}))
    return _typestore_for(key)


@functools.lru_cache(maxsize=64)
def _typestore_for(definitions: tuple[tuple[str, int, str], ...]) -> Any:
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typs: dict[str, Any] = {}
    for msgtype, fmt_id, text in definitions:
        fmt = MessageDefinitionFormat(fmt_id)
        try:
            if fmt == MessageDefinitionFormat.MSG:
                typs.update(get_types_from_msg(text, msgtype))
            elif fmt == MessageDefinitionFormat.IDL:
                sep = "=" * 80 + "\n"
                parts = [p.split("\n", 1)[1] for p in text.split(sep)[1:]] if text.startswith(sep) else [text]
                for idl in parts:
                    typs.update(get_types_from_idl(idl))
        except Exception:  # a bad definition only matters if its topic is read
            continue
    store = get_typestore(Stores.EMPTY)
    if typs:
        store.register(typs)
    return store


class RosbagsSource(_Source):
    def __init__(self, path: Path, fmt: str) -> None:
        self.path, self.format = path, fmt
        self._ros1 = fmt == "ros1"
        what = "ROS 1 bag" if self._ros1 else "ROS 2 bag"
        self._reader: Any = None
        try:
            self._reader = self._make_reader()
            self._reader.open()
        except SketchifyError:
            raise
        except Exception as err:
            self._reader = None
            raise self._open_error(what, err) from None
        try:
            self._index()
        except Exception as err:
            self.close()
            raise self._fail(f"unreadable {what}", err) from None

    def _make_reader(self) -> Any:
        if self._ros1:
            from rosbags.rosbag1 import Reader

            return Reader(self.path)
        from rosbags.rosbag2 import Reader

        if self.path.is_dir() or self.path.suffix in (".db3", ".mcap"):
            return Reader(self.path)
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

        return _StorageReader(Sqlite3Reader(self.path))  # an sqlite bag file without .db3 suffix

    def _open_error(self, what: str, err: BaseException) -> RecordingError:
        text = one_line(err)
        if "not indexed" in text:
            return RecordingError(self.path, "unindexed ROS 1 bag (cut off while recording?): run `rosbag reindex` on it")
        if "index looks damaged" in text:
            return RecordingError(
                self.path, "truncated or corrupt ROS 1 bag: its index cannot be read (cut off? `rosbag reindex` can rebuild it)"
            )
        if "Got only" in text or "could not be read" in text.lower():
            return RecordingError(self.path, f"truncated or corrupt {what}: {text}")
        return RecordingError(self.path, f"cannot open {what}: {text}")

    def _index(self) -> None:
        reader = self._reader
        conns = list(reader.connections)
        self._conns = conns
        self._embedded = _embedded_types(conns)
        topics: dict[str, TopicInfo] = {}
        for c in conns:
            prev = topics.get(c.topic)
            count = int(c.msgcount) + (prev.count or 0 if prev else 0)
            enc = "ros1" if self._ros1 else getattr(c.ext, "serialization_format", "cdr")
            topics[c.topic] = TopicInfo(c.topic, prev.type if prev else c.msgtype, count, enc)
        self.topics = topics
        start, end = int(reader.start_time), int(reader.end_time)
        empty = start >= 2**63 - 1 or end == 0
        self.start_ns = None if empty else start
        self.end_ns = None if empty else max(start, end - 1)  # rosbags' end_time is one past the last

    def index_times(self, topic: str) -> list[int] | None:
        """Log times of ``topic``'s messages from the bag's index (ROS 1: its index records;
        no payload is read), or None where the index holds no times (ROS 2)."""
        if not self._ros1:
            return None
        indexes = getattr(self._reader, "indexes", {})
        return [int(e.time) for c in self._conns if c.topic == topic for e in indexes.get(c.id, ())]

    def _deserializer(self, conn: Any) -> Callable[[bytes], Any]:
        store = self._embedded if conn.msgtype in self._embedded.types else _default_store(self._ros1)
        if conn.msgtype not in store.types:
            distro = "ROS 1 Noetic" if self._ros1 else "ROS 2 Humble"
            raise RecordingError(
                self.path,
                f"{conn.topic}: type {conn.msgtype} is neither defined in the bag nor a {distro} type",
            )
        fn = store.deserialize_ros1 if self._ros1 else store.deserialize_cdr
        return functools.partial(_call_deser, fn, conn.msgtype)

    def read(self, handlers: Mapping[str, Handler]) -> None:
        wanted = [c for c in self._conns if c.topic in handlers]
        if not wanted:
            return
        decoders = {c.id: self._deserializer(c) for c in wanted}
        live = dict(handlers)
        try:
            for conn, log_ns, raw in self._reader.messages(connections=wanted):
                handler = live.get(conn.topic)
                if handler is None:
                    continue
                try:
                    msg = decoders[conn.id](raw)
                except Exception as err:
                    raise self._fail(f"{conn.topic}: cannot decode {conn.msgtype} message", err) from None
                if handler(int(log_ns), msg):
                    del live[conn.topic]
                    if not live:
                        break
        except SketchifyError:
            raise
        except Exception as err:
            what = "ROS 1 bag" if self._ros1 else "ROS 2 bag"
            raise self._fail(f"truncated or corrupt {what}", err) from None

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            with contextlib.suppress(Exception):  # closing must not mask the error that got us here
                reader.close()


def _call_deser(fn: Callable[[bytes, str], Any], msgtype: str, raw: bytes) -> Any:
    return fn(raw, msgtype)


class _StorageReader:
    """rosbags' storage plugin readers, seen through the Reader interface (open, times, messages)."""

    def __init__(self, storage: Any) -> None:
        self.storage = storage

    def open(self) -> None:
        self.storage.open()

    def close(self) -> None:
        self.storage.close()

    @property
    def connections(self) -> list[Any]:
        return self.storage.connections

    @property
    def start_time(self) -> int:
        return self.storage.metadata.start_time

    @property
    def end_time(self) -> int:
        return self.storage.metadata.end_time

    def messages(self, connections: Any) -> Any:
        return self.storage.messages(connections)


# -- mcap: single MCAP files of any profile -------------------------------------------------


class _JsonDecoderFactory:
    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return _json_loads


def _json_loads(data: bytes) -> Any:
    return json.loads(bytes(data).decode("utf-8"))


class _IdlDecoderFactory:
    """CDR channels whose schema is ros2idl / omgidl (mcap_ros2 reads only ros2msg): via rosbags."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        if message_encoding != "cdr" or schema is None or schema.encoding not in ("ros2idl", "omgidl"):
            return None
        from rosbags.typesys import Stores, get_types_from_idl, get_typestore

        text = schema.data.decode()
        sep = "=" * 80 + "\n"
        parts = [p.split("\n", 1)[1] for p in text.split(sep)[1:]] if text.startswith(sep) else [text]
        typs: dict[str, Any] = {}
        for idl in parts:
            typs.update(get_types_from_idl(idl))
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        name = ros2_type(schema.name.replace("::", "/"))
        return functools.partial(_call_deser, store.deserialize_cdr, name)


class _MsgDecoderFactory:
    """CDR channels with a ros2msg schema through rosbags' generated deserializers.

    mcap_ros2 decodes field by field in Python (about 10x slower on array-heavy messages such as
    a labelled Float32MultiArray); a schema rosbags cannot parse falls through to mcap_ros2.
    """

    def decoder_for(self, message_encoding: str, schema: Any) -> Callable[[bytes], Any] | None:
        if message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
            return None
        name = ros2_type(schema.name)
        store = _msg_typestore(name, bytes(schema.data))
        if store is None:
            return None
        return functools.partial(_call_deser, store.deserialize_cdr, name)


@functools.lru_cache(maxsize=64)
def _msg_typestore(name: str, text: bytes) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        typs = get_types_from_msg(text.decode(), name)
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        store.get_msgdef(name)  # generate the deserializer now: a bad schema fails here
    except Exception:  # mcap_ros2 gets its chance next
        return None
    return store


def _decoder_factories() -> list[Any]:
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [_MsgDecoderFactory(), Ros2Factory(), _IdlDecoderFactory(), Ros1Factory(), ProtobufFactory(), _JsonDecoderFactory()]


class McapSource(_Source):
    """One MCAP file. Indexed files are read through their summary; a file with an intact footer
    but no chunk index (written by a streaming writer) is read sequentially, which is sound because
    the footer proves the file is complete. A file without footer was cut off while recording: it
    is refused, since its last frame, the hindsight goal, would be an arbitrary mid-task one.
    """

    def __init__(self, path: Path) -> None:
        self.path, self.format = path, "mcap"
        self._file: Any = None
        try:
            self._file = path.open("rb")
            self._open()
        except SketchifyError:
            self.close()
            raise
        except Exception as err:
            self.close()
            raise self._fail("corrupt MCAP", err) from None

    def _open(self) -> None:
        from mcap.reader import SeekingReader

        f = self._file
        size = f.seek(0, io.SEEK_END)
        f.seek(0)
        if f.read(8) != _MCAP_MAGIC:
            raise RecordingError(self.path, "not an MCAP file (bad magic)")
        f.seek(max(0, size - 8))
        if size < 8 + 9 + 20 + 8 or f.read(8) != _MCAP_MAGIC:
            raise RecordingError(
                self.path,
                "truncated MCAP: the file ends without a footer (cut off while recording?); "
                "`mcap recover` can rebuild it",
            )
        self._size = size
        f.seek(0)
        self._reader = SeekingReader(
            f, validate_crcs=True, decoder_factories=_decoder_factories(), record_size_limit=size
        )
        self.profile = self._reader.get_header().profile or None
        summary = self._reader.get_summary()
        if summary is not None:
            self._check_summary_crc()
        self._sequential: dict[int, list[int]] | None = None  # unindexed: log times per channel
        if summary is None or not summary.chunk_indexes:
            summary = self._scan()
        self._summary = summary
        counts = summary.statistics.channel_message_counts if summary.statistics else None
        self._channels = summary.channels
        self.topics = self._topics(counts)
        stats = summary.statistics
        if stats is not None and stats.message_count:
            self.start_ns, self.end_ns = int(stats.message_start_time), int(stats.message_end_time)
        elif summary.chunk_indexes:
            self.start_ns = min(int(c.message_start_time) for c in summary.chunk_indexes)
            self.end_ns = max(int(c.message_end_time) for c in summary.chunk_indexes)
        else:
            self.start_ns = self.end_ns = None

    def _check_summary_crc(self) -> None:
        """The footer's CRC over the summary section (the python reader does not check it)."""
        from zlib import crc32

        f = self._file
        f.seek(self._size - 8 - 20)  # footer body: summary_start u64, summary_offset_start u64, crc u32
        body = f.read(20)
        summary_start = int.from_bytes(body[0:8], "little")
        crc = int.from_bytes(body[16:20], "little")
        if not crc or not summary_start:
            return
        f.seek(summary_start)
        covered = f.read(self._size - 8 - 4 - summary_start)
        if crc32(covered) != crc:
            raise RecordingError(self.path, "corrupt MCAP: summary section CRC mismatch")

    def _scan(self) -> Any:
        """Index a complete but unindexed file with one streaming pass (schemas, channels,
        counts and log times; message bytes are dropped as they go, so memory does not follow
        the file's size). ``_messages`` streams the file again when it is read."""
        from mcap.reader import NonSeekingReader
        from mcap.records import Statistics
        from mcap.summary import Summary

        self._file.seek(0)
        reader = NonSeekingReader(self._file, validate_crcs=True, record_size_limit=self._size)
        summary = Summary()
        times: dict[int, list[int]] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None:
                summary.schemas[schema.id] = schema
            summary.channels[channel.id] = channel
            times.setdefault(channel.id, []).append(int(message.log_time))
        every = [t for v in times.values() for t in v]
        summary.statistics = Statistics(
            message_count=len(every),
            schema_count=len(summary.schemas),
            channel_count=len(summary.channels),
            attachment_count=0,
            metadata_count=0,
            chunk_count=0,
            message_start_time=min(every, default=0),
            message_end_time=max(every, default=0),
            channel_message_counts={k: len(v) for k, v in times.items()},
        )
        self._sequential = times
        return summary

    def _topics(self, counts: Mapping[int, int] | None) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for cid in sorted(self._channels):
            ch = self._channels[cid]
            schema = self._summary.schemas.get(ch.schema_id) if ch.schema_id else None
            kind = ros2_type(schema.name) if schema is not None and schema.name else ch.message_encoding
            n = None if counts is None else int(counts.get(cid, 0))
            prev = topics.get(ch.topic)
            if prev is not None:
                n = None if n is None or prev.count is None else n + prev.count
                kind = prev.type
            topics[ch.topic] = TopicInfo(ch.topic, kind, n, ch.message_encoding)
        return topics

    def _decoder(self, channel: Any) -> Callable[[bytes], Any]:
        schema = self._summary.schemas.get(channel.schema_id) if channel.schema_id else None
        for factory in self._reader._decoder_factories:
            try:
                decoder = factory.decoder_for(channel.message_encoding, schema)
            except Exception as err:
                raise self._fail(f"{channel.topic}: cannot parse its schema", err) from None
            if decoder is not None:
                return decoder
        what = f"schema encoding {schema.encoding!r}" if schema is not None else "no schema"
        raise RecordingError(
            self.path,
            f"{channel.topic}: no decoder for message encoding {channel.message_encoding!r} ({what})",
        )

    def _messages(self) -> Any:
        """(channel id, log time, buffer, start, end) of every message, in file order; the
        message's bytes are ``buffer[start:end]``, sliced only for the topics that are decoded."""
        if self._sequential is not None:
            yield from self._stream_messages()
            return
        for index in sorted(self._summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            data = self._chunk_records(index)
            n, pos = len(data), 0
            while pos < n:
                op, length = _RECORD.unpack_from(data, pos)
                body, pos = pos + 9, pos + 9 + length
                if pos > n:
                    raise RecordingError(self.path, "corrupt MCAP: a record runs past the end of its chunk")
                if op == 0x05:  # Message: channel u16, sequence u32, log_time u64, publish_time u64
                    cid, _seq, log_ns = _MESSAGE.unpack_from(data, body)
                    yield cid, log_ns, data, body + 22, pos

    def _stream_messages(self) -> Any:
        """An unindexed file's messages, read front to back again (one message in memory)."""
        from mcap.reader import NonSeekingReader

        self._file.seek(0)
        reader = NonSeekingReader(self._file, validate_crcs=True, record_size_limit=self._size)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            data = message.data
            yield channel.id, int(message.log_time), data, 0, len(data)

    def index_times(self, topic: str) -> list[int] | None:
        """Log times of ``topic``'s messages from the file's message indexes (no chunk is
        decompressed, no payload read); from the scan of an unindexed file."""
        cids = [cid for cid, ch in self._channels.items() if ch.topic == topic]
        if self._sequential is not None:
            return [t for cid in cids for t in self._sequential.get(cid, ())]
        out: list[int] = []
        for index in self._summary.chunk_indexes:
            for cid in cids:
                offset = index.message_index_offsets.get(cid)
                if offset is not None:
                    out.extend(self._message_index_times(offset))
        return out

    def _message_index_times(self, offset: int) -> list[int]:
        """The log times of one MessageIndex record (op 0x07: channel u16, then a u32-prefixed
        array of (log_time u64, offset u64))."""
        self._file.seek(offset)
        head = self._file.read(9 + 2 + 4)
        if len(head) != 15 or head[0] != 0x07:
            raise RecordingError(self.path, f"corrupt MCAP: no message index at byte {offset}")
        (length,) = struct.unpack_from("<I", head, 11)
        body = self._file.read(length)
        if len(body) != length or length % 16:
            raise RecordingError(self.path, f"corrupt MCAP: short message index at byte {offset}")
        return [t for t, _ in struct.iter_unpack("<QQ", body)]

    def _chunk_records(self, index: Any) -> bytes:
        """The decompressed, CRC-checked records of one chunk (the mcap reader parses every
        message into an object; this loop only slices the ones that are decoded)."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk
        from mcap.stream_reader import get_chunk_data_stream

        # Read no more than the (CRC-protected) index says the chunk holds, so a damaged length
        # inside the chunk cannot make us read or allocate past it.
        self._file.seek(index.chunk_start_offset)
        raw = self._file.read(index.chunk_length)
        if len(raw) != index.chunk_length or raw[:1] != b"\x06":
            raise RecordingError(self.path, f"corrupt MCAP: no chunk at byte {index.chunk_start_offset}")
        chunk = Chunk.read(ReadDataStream(io.BytesIO(raw[9:])))
        if chunk.uncompressed_size != index.uncompressed_size or chunk.compression != index.compression:
            raise RecordingError(self.path, f"corrupt MCAP: chunk at byte {index.chunk_start_offset} disagrees with its index")
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        return stream.read(size)

    def read(self, handlers: Mapping[str, Handler]) -> None:
        """Decode the topics in ``handlers``; also counts every topic (exact, even without stats)."""
        live = {cid: handlers[ch.topic] for cid, ch in self._channels.items() if ch.topic in handlers}
        decoders: dict[int, Callable[[bytes], Any]] = {}
        counts: dict[int, int] = {}
        try:
            for cid, log_ns, buf, start, end in self._messages():
                counts[cid] = counts.get(cid, 0) + 1
                handler = live.get(cid)
                if handler is None:
                    continue
                data = buf[start:end]
                decode = decoders.get(cid)
                if decode is None:
                    decode = decoders[cid] = self._decoder(self._channels[cid])
                try:
                    msg = decode(data)
                except Exception as err:
                    topic = self._channels[cid].topic
                    raise self._fail(f"{topic}: cannot decode message", err) from None
                if handler(int(log_ns), msg):
                    del live[cid]
        except SketchifyError:
            raise
        except Exception as err:
            raise self._fail("corrupt MCAP", err) from None
        self.topics = self._topics(counts)

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            f.close()

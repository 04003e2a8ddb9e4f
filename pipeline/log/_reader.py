"""Reading run logs back: complete files through the ``mcap`` reader, the rest salvaged.

:func:`open_run` opens a log and returns a :class:`Run`.  A complete file
(with its summary and footer) is read through :mod:`mcap`'s seeking reader,
which uses the chunk index to read only the chunks holding the topics asked
for.  A file without a valid footer (a killed process, a full disk) is
*salvaged*: its records are read in order, every chunk whose length fits in
the file and whose CRC matches is used, a chunk that fails its CRC is
skipped (and named in :attr:`Run.problems`), and reading stops at the first
record that runs past the end of the file; :attr:`Run.salvage` says how many
messages were recovered and the byte offset where reading stopped.  Chunk
CRCs are checked on both paths; a damaged chunk met in a complete file is
reported and reading goes on past it in the same way.

Times: the writer logs each step at ``log_time = time_base_ns + t_ns``
(:class:`pipeline.log.RunWriter`, *Log times*) and records ``time_base_ns`` in
the metadata; :class:`Run` gives every time as the step's own ``t_ns`` (log
time minus the base: a log without a recorded base, written before there was
one or by another program, has base 0) and takes time windows in the same
terms.  Only :meth:`Run.raw_messages` hands out the records' own log times.

Decoded messages: images (``foxglove.RawImage``, or ``foxglove.CompressedImage`` of a
recording's PNG frames) become 2-D ``uint8`` /
``uint16`` arrays, bit-exactly; the pipeline's JSON messages become their
:mod:`pipeline.messages` classes; overlays and scenes become the protobuf
messages of :mod:`mcap_protobuf`.  A message that does not decode is skipped
and described in :attr:`Run.problems`; every other message is kept.
"""

from __future__ import annotations

import bisect
import json
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, SeekingReader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap_protobuf.decoder import DecoderFactory

from microservo.errors import (
    EmptyLogError,
    LogError,
    MessageError,
    MissingTopicError,
    NotMcapError,
    TruncatedLogError,
    UnknownSchemaError,
)
from pipeline.log._topics import TOPICS
from pipeline.log._writer import METADATA_NAME
from pipeline.loop import Step
from pipeline.messages import MESSAGE_TYPES, Record

__all__ = ["Run", "Salvage", "TopicInfo", "LoggedMessage", "open_run"]

_MAGIC = b"\x89MCAP0\r\n"
#: What the ``mcap`` package's readers raise on damaged bytes (a MemoryError: it reads a damaged length's worth at once)
_DAMAGE = (McapError, struct.error, ValueError, EOFError, MemoryError)
#: The smallest file with a footer: both magics around it (mcap's get_summary seeks this far back from the end)
_MIN_COMPLETE = 2 * len(_MAGIC) + FOOTER_SIZE
_PROTOBUF_SCHEMAS = {"foxglove.RawImage", "foxglove.CompressedImage", "foxglove.ImageAnnotations", "foxglove.SceneUpdate",
                     "foxglove.FrameTransforms"}
_IMAGE_DTYPES = {"mono8": np.dtype(np.uint8), "8UC1": np.dtype(np.uint8), "mono16": np.dtype("<u2"), "16UC1": np.dtype("<u2")}


@dataclass(frozen=True)
class TopicInfo:
    """A topic as logged: its schema, encodings and message count."""

    name: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    count: int
    schema_data: bytes = field(default=b"", repr=False)


@dataclass(frozen=True)
class Salvage:
    """What reading a file without a valid footer recovered.

    Attributes
    ----------
    messages : int
        Messages recovered.
    chunks : int
        Complete chunks read.
    stopped_at : int
        Byte offset of the first record that could not be used.
    size : int
        File size in bytes.
    reason : str
        Why reading stopped there.
    """

    messages: int
    chunks: int
    stopped_at: int
    size: int
    reason: str

    def __str__(self) -> str:
        return (f"no valid footer: salvaged {self.messages} messages from {self.chunks} complete chunks; "
                f"stopped at byte {self.stopped_at} of {self.size}: {self.reason}")


class LoggedMessage(NamedTuple):
    """One decoded message: its topic, log time (ns) and value."""

    topic: str
    t_ns: int
    message: object


class Run:
    """An opened run log (see :func:`open_run`).

    Attributes
    ----------
    path : Path
    topics : dict[str, TopicInfo]
        Every topic in the log.
    metadata : dict[str, dict[str, str]]
        Metadata records, name -> key/value strings.
    attachments : dict[str, bytes]
        Attachments, name -> content.
    salvage : Salvage or None
        None for a complete file.
    start_ns, end_ns : int
        ``t_ns`` of the first and the last message (log time minus :attr:`time_base_ns`).
    time_base_ns : int
        Log time of ``t_ns = 0``, from the metadata (0 when not recorded).
    problems : list[str]
        Messages skipped because they did not decode, filled while iterating.
    """

    def __init__(self, path: Path, topics, metadata, attachments, salvage, start_log_time, end_log_time):
        self.path = path
        self.topics: dict[str, TopicInfo] = topics
        self.metadata: dict[str, dict[str, str]] = metadata
        self.attachments: dict[str, bytes] = attachments
        self.salvage: Salvage | None = salvage
        self.time_base_ns: int = _time_base(path, metadata)
        self.start_ns: int = start_log_time - self.time_base_ns
        self.end_ns: int = end_log_time - self.time_base_ns
        self.problems: list[str] = []
        self._decoders: dict[int, object] = {}  # channel id -> decode
        self._protobuf = DecoderFactory()

    def __repr__(self) -> str:
        state = "complete" if self.salvage is None else "salvaged"
        return f"Run({str(self.path)!r}, {state}, {sum(t.count for t in self.topics.values())} messages)"

    @property
    def config(self) -> dict:
        """The run configuration recorded in the metadata (empty when absent)."""
        text = self.metadata.get(METADATA_NAME, {}).get("config", "")
        return json.loads(text) if text else {}

    @property
    def calibration(self) -> dict | None:
        """The calibration recorded in the metadata, or None."""
        text = self.metadata.get(METADATA_NAME, {}).get("calibration", "")
        return json.loads(text) if text else None

    # -- messages ---------------------------------------------------------------------

    def check_topics(self, topics: Iterable[str]) -> list[str]:
        """``topics`` as a list after checking each is in the log and decodable.

        Raises
        ------
        MissingTopicError
            Naming the first topic that is not in the log and the topics that are.
        UnknownSchemaError
            If a topic's schema is not one microservo decodes.
        """
        topics = list(topics)
        for name in topics:
            if name not in self.topics:
                raise MissingTopicError(self.path, f"no topic {name!r} (the log has {', '.join(self.topics) or 'no topics'})")
            info = self.topics[name]
            if not _decodable(info.schema_name, info.schema_encoding, info.message_encoding):
                raise UnknownSchemaError(self.path, f"topic {name!r} has schema {info.schema_name!r} "
                                         f"({info.schema_encoding}/{info.message_encoding}), which microservo does not decode")
        return topics

    def decodable_topics(self) -> list[str]:
        """The topics whose schema microservo decodes, in the topic table's order, then the others."""
        names = [n for n, t in self.topics.items() if _decodable(t.schema_name, t.schema_encoding, t.message_encoding)]
        order = list(TOPICS)
        return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))

    def raw_messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """``(schema, channel, message)`` records in log-time order, undecoded (``message.log_time`` is the record's own).

        ``topics`` None means every topic; ``start_ns`` (inclusive) and ``end_ns``
        (exclusive) are step times ``t_ns``, like every time of :class:`Run` but the records'.
        """
        wanted = None if topics is None else set(topics)
        base = self.time_base_ns
        start_ns = None if start_ns is None else start_ns + base
        end_ns = None if end_ns is None else end_ns + base
        last, seen = None, set()  # log time of the last message yielded, (channel, sequence) yielded at it
        known: tuple = ()  # the summary's schemas, channels and record offsets: a damaged chunk may hold a channel's only
        # other definition, a damaged record's length may hide where the next one starts
        if self.salvage is None:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True)
                try:
                    for schema, channel, message in reader.iter_messages(topics=wanted, starting_at=start_ns, ending_before=end_ns):
                        if message.log_time != last:
                            last, seen = message.log_time, set()
                        seen.add((message.channel_id, message.sequence))
                        yield schema, channel, message
                    return
                except (*_DAMAGE, zstandard.ZstdError) as exc:
                    self.problems.append(f"{self.path}: damaged chunk ({exc or type(exc).__name__}); reading on past it record by record")
                    known = _summary_definitions(self.path)
        scan = _Scan(self.path, *known)
        for schema, channel, message in scan.messages():
            if wanted is not None and channel.topic not in wanted:
                continue
            if (start_ns is not None and message.log_time < start_ns) or (end_ns is not None and message.log_time >= end_ns):
                continue
            if last is not None and (message.log_time < last or (message.log_time == last and (message.channel_id, message.sequence) in seen)):
                continue  # yielded before the damage was met
            yield schema, channel, message
        if self.salvage is None:
            self.problems.extend(scan.damaged)

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[LoggedMessage]:
        """Decoded messages in log-time order.

        ``topics`` None means every decodable topic; named topics are checked
        with :meth:`check_topics`.  A message that does not decode is skipped
        and described in :attr:`problems`.
        """
        topics = self.decodable_topics() if topics is None else self.check_topics(topics)
        base = self.time_base_ns
        for schema, channel, message in self.raw_messages(topics, start_ns, end_ns):
            try:
                value = self._decode(schema, channel, message)
            except (MessageError, McapError, ValueError, DecodeError) as exc:
                self.problems.append(f"{self.path}: {channel.topic} at log time {message.log_time} ns skipped: {exc}")
                continue
            yield LoggedMessage(channel.topic, message.log_time - base, value)

    def steps(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
              end_ns: int | None = None) -> Iterator[Step]:
        """The log as :class:`~pipeline.loop.Step` s: the messages sharing a log time form one step.

        A step's frame is the ``frame`` of its JSON messages; a step holding
        only images is numbered one after the previous step.
        """
        group: list[LoggedMessage] = []
        frame = -1
        for logged in self.messages(topics, start_ns, end_ns):
            if group and logged.t_ns != group[0].t_ns:
                frame = _frame_of(group, frame)
                yield Step(frame, group[0].t_ns, {m.topic: m.message for m in group})
                group = []
            group.append(logged)
        if group:
            yield Step(_frame_of(group, frame), group[0].t_ns, {m.topic: m.message for m in group})

    def _decode(self, schema: Schema | None, channel: Channel, message: Message):
        decode = self._decoders.get(channel.id)
        if decode is None:
            decode = self._decoders[channel.id] = self._decoder_for(schema, channel)
        return decode(message.data)

    def _decoder_for(self, schema: Schema | None, channel: Channel):
        name = schema.name if schema else ""
        encoding = schema.encoding if schema else ""
        if not _decodable(name, encoding, channel.message_encoding):
            raise UnknownSchemaError(self.path, f"topic {channel.topic!r} has schema {name!r}, which microservo does not decode")
        if name in MESSAGE_TYPES:
            record = MESSAGE_TYPES[name]
            return lambda data: record.from_json(json.loads(data), path=f"{channel.topic}")
        try:
            protobuf = self._protobuf.decoder_for(channel.message_encoding, schema)
        except (DecodeError, TypeError, KeyError) as exc:  # mcap_protobuf's errors for a descriptor set that does not load
            raise UnknownSchemaError(self.path, f"topic {channel.topic!r}: schema {name!r} does not load (damaged?): {exc}") from None
        if name == "foxglove.RawImage":
            return lambda data: _image(protobuf(data))
        if name == "foxglove.CompressedImage":
            return lambda data: _compressed_image(protobuf(data), channel.topic)
        return protobuf


def _time_base(path: Path, metadata: dict[str, dict[str, str]]) -> int:
    """The log's ``time_base_ns`` (0 when the metadata has none)."""
    text = metadata.get(METADATA_NAME, {}).get("time_base_ns")
    if text is None:
        return 0
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise LogError(path, f"metadata {METADATA_NAME}.time_base_ns: expected an integer >= 0 (Unix ns), found {text!r}")
    return value


def _decodable(schema_name: str, schema_encoding: str, message_encoding: str) -> bool:
    if schema_name in MESSAGE_TYPES:
        return schema_encoding == "jsonschema" and message_encoding == "json"
    return schema_name in _PROTOBUF_SCHEMAS and schema_encoding == "protobuf" and message_encoding == "protobuf"


def _compressed_image(msg, topic: str) -> np.ndarray:
    """The pixels of a decoded ``foxglove.CompressedImage``, as a read-only 2-D array."""
    import cv2

    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2:
        raise ValueError(f"{topic}: a {msg.format} image that does not decode to a grey 2-D array")
    img.setflags(write=False)
    return img


def _image(msg) -> np.ndarray:
    """The pixels of a decoded ``foxglove.RawImage``, as a read-only 2-D array."""
    dtype = _IMAGE_DTYPES.get(msg.encoding)
    if dtype is None:
        raise ValueError(f"image encoding: expected one of {', '.join(_IMAGE_DTYPES)}, found {msg.encoding!r}")
    row = msg.width * dtype.itemsize
    if msg.step < row or len(msg.data) != msg.step * msg.height:
        raise ValueError(f"image of {msg.width}x{msg.height} {msg.encoding}: expected {msg.height} rows of "
                         f"step >= {row} bytes, found step {msg.step} and {len(msg.data)} bytes")
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, :row]
    return rows.view(dtype).reshape(msg.height, msg.width)


def _frame_of(group: list[LoggedMessage], previous: int) -> int:
    for m in group:
        if isinstance(m.message, Record):
            return m.message.frame
    return previous + 1


# ---------------------------------------------------------------------------
# Opening: complete files through the summary, the rest by a salvaging scan
# ---------------------------------------------------------------------------


def open_run(path) -> Run:
    """Open a run log.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Run
        ``run.salvage`` is None when the file is complete, else says what was recovered.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    EmptyLogError
        If the file is empty or holds no message.
    NotMcapError
        If it does not start with the MCAP magic.
    TruncatedLogError
        If it has no valid footer and not one complete message.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise EmptyLogError(path, "empty file (0 bytes), expected an MCAP log")
    with open(path, "rb") as f:
        magic = f.read(len(_MAGIC))
    if magic != _MAGIC:
        raise NotMcapError(path, f"not an MCAP file: starts with {magic!r}, expected {_MAGIC!r}")
    run = _open_complete(path)
    if run is None:
        run = _open_salvaged(path, size)
    if not run.topics or not any(t.count for t in run.topics.values()):
        raise EmptyLogError(path, "the log holds no message")
    return run


def _open_complete(path: Path) -> Run | None:
    """The run read through its summary, or None when the footer or summary is missing or damaged."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, 2) < _MIN_COMPLETE:  # a file cut right after its magic ends in the magic too
                return None
            f.seek(-len(_MAGIC), 2)
            if f.read() != _MAGIC:
                return None
            f.seek(0)
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            stats = summary.statistics
            topics = {}
            for cid, channel in sorted(summary.channels.items()):
                schema = summary.schemas.get(channel.schema_id)
                topics[channel.topic] = _topic_info(schema, channel, stats.channel_message_counts.get(cid, 0))
            metadata, attachments, damaged = {}, {}, []
            # a damaged metadata record or attachment (the first bytes after the header) costs itself, not the messages
            for kind, records, into in (("metadata", reader.iter_metadata, metadata), ("attachment", reader.iter_attachments, attachments)):
                try:
                    into.update((r.name, dict(r.metadata) if kind == "metadata" else r.data) for r in records())
                except _DAMAGE as exc:
                    damaged.append(f"{path}: {kind} record damaged: it and those after it were skipped: {exc}")
            run = Run(path, topics, metadata, attachments, None, stats.message_start_time, stats.message_end_time)
            run.problems.extend(damaged)
            return run
    except _DAMAGE:
        return None


def _summary_definitions(path: Path) -> tuple[dict, dict, tuple[int, ...]]:
    """A complete file's schemas and channels by id and the offsets of its indexed records (chunks, attachments,
    metadata), in order, from its summary (empty for a file without a valid one)."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, 2) < _MIN_COMPLETE:
                return {}, {}, ()
            f.seek(0)
            summary = SeekingReader(f).get_summary()
    except _DAMAGE:
        return {}, {}, ()
    if summary is None:
        return {}, {}, ()
    offsets = [c.chunk_start_offset for c in summary.chunk_indexes]
    offsets += [a.offset for a in summary.attachment_indexes] + [m.offset for m in summary.metadata_indexes]
    return summary.schemas, summary.channels, tuple(sorted(set(offsets)))


def _topic_info(schema: Schema | None, channel: Channel, count: int) -> TopicInfo:
    if schema is None:
        return TopicInfo(channel.topic, "", "", channel.message_encoding, count)
    return TopicInfo(channel.topic, schema.name, schema.encoding, channel.message_encoding, count, schema.data)


def _open_salvaged(path: Path, size: int) -> Run:
    scan = _Scan(path)
    counts: Counter = Counter()
    channels: dict[str, tuple[Schema | None, Channel]] = {}
    start_ns = end_ns = None
    for schema, channel, message in scan.messages():
        counts[channel.topic] += 1
        channels.setdefault(channel.topic, (schema, channel))
        start_ns = message.log_time if start_ns is None else min(start_ns, message.log_time)
        end_ns = message.log_time if end_ns is None else max(end_ns, message.log_time)
    if not counts:
        raise TruncatedLogError(path, f"no valid footer and no complete message: stopped at byte {scan.stopped_at} "
                                      f"of {size}: {scan.reason}")
    topics = {name: _topic_info(s, c, counts[name]) for name, (s, c) in channels.items()}
    salvage = Salvage(sum(counts.values()), scan.chunks, scan.stopped_at, size, scan.reason)
    run = Run(path, topics, scan.metadata, scan.attachments, salvage, start_ns, end_ns)
    run.problems.extend(scan.damaged)
    return run


class _Scan:
    """A linear pass over a file's records, stopping at the first one that cannot be used.

    A record whose frame (opcode and length) fits in the file but whose body
    does not parse (a chunk failing its CRC) is skipped and described in
    :attr:`damaged`.  After :meth:`messages` is exhausted, :attr:`stopped_at`
    and :attr:`reason` say where and why reading ended, :attr:`chunks` how
    many chunks were read, and :attr:`metadata` / :attr:`attachments` hold the
    records met on the way (:attr:`attachment_records` the whole records),
    :attr:`header` the file's header and :attr:`schemas` / :attr:`channels`
    every definition read, by id (starting from ``schemas`` and ``channels``
    when given: a complete file's summary).  With ``indexed``, the sorted
    offsets of the records a complete file's summary indexes (chunks,
    attachments, metadata), a record frame of opcode 0 (none of MCAP's) or one
    that would overlap the start of the next of them is damaged bytes read as
    a frame (zeros over an attachment, a flipped length): the pass goes on at
    that indexed record, and the bytes skipped are named in :attr:`damaged`.
    """

    def __init__(self, path: Path, schemas: dict | None = None, channels: dict | None = None, indexed: tuple[int, ...] = ()):
        self.path = path
        self.indexed = indexed
        self.stopped_at = 0
        self.reason = ""
        self.chunks = 0
        self.damaged: list[str] = []
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = dict(schemas or {})
        self.channels: dict[int, Channel] = dict(channels or {})
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.attachment_records: list[Attachment] = []

    def messages(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        schemas, channels = self.schemas, self.channels
        orphans: Counter = Counter()
        try:
            yield from self._messages(schemas, channels, orphans)
        finally:
            for cid, n in sorted(orphans.items()):
                self.damaged.append(f"{self.path}: {n} messages on channel {cid} skipped: its definition was in a damaged record")

    def _messages(self, schemas, channels, orphans):
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            offset = f.seek(len(_MAGIC))
            while True:
                self.stopped_at = offset
                head = f.read(9)
                if len(head) < 9:
                    self.reason = "the file ends without a footer" if not head else "the file ends inside a record header"
                    return
                opcode, length = struct.unpack("<BQ", head)
                name = _opcode_name(opcode)
                k = bisect.bisect_right(self.indexed, offset)
                if k < len(self.indexed) and (opcode == 0 or offset + 9 + length > self.indexed[k]):
                    # opcode 0 is none of MCAP's, and no record overlaps the start of one the summary indexes: damaged
                    # bytes read as a record's frame
                    self.damaged.append(f"{self.path}: bytes {offset} to {self.indexed[k]} are damaged (their first read as: "
                                        f"{name} record, {length} bytes) and were skipped up to the record the summary "
                                        f"indexes there")
                    offset = f.seek(self.indexed[k])
                    continue
                if offset + 9 + length > size:
                    self.reason = f"{name} record of {length} bytes runs past the end of the file"
                    return
                body = f.read(length)
                try:
                    records = _parse(opcode, body)
                except (McapError, zstandard.ZstdError, struct.error, ValueError, UnicodeDecodeError, EOFError) as exc:
                    if isinstance(exc, EOFError) and offset + 9 + length == size:
                        # the file's last record, being written when it ended: a length inside it not yet filled in
                        self.reason = f"{name} record at byte {offset} (the last) holds a length that runs past the end of the file"
                        return
                    self.damaged.append(f"{self.path}: {name} record at byte {offset} is damaged and was skipped: "
                                        f"{exc or type(exc).__name__}")
                    records = []
                if opcode == Opcode.CHUNK and records:
                    self.chunks += 1
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is None:
                            orphans[record.channel_id] += 1
                        else:
                            yield schemas.get(channel.schema_id), channel, record
                    elif isinstance(record, Metadata):
                        self.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Attachment):
                        self.attachments[record.name] = record.data
                        self.attachment_records.append(record)
                    elif isinstance(record, Header):
                        self.header = record
                    elif isinstance(record, (DataEnd, Footer)):
                        self.stopped_at = offset
                        self.reason = "the data section is complete but the summary or footer is damaged"
                        return
                offset += 9 + length


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (opcode {opcode:#x})"


def _parse(opcode: int, body: bytes) -> list:
    """The records in one top-level record's body (a chunk's, after its CRC check)."""
    stream = ReadDataStream(_Bytes(body))
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(stream), validate_crc=True)
    readers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.METADATA: Metadata.read,
               Opcode.ATTACHMENT: Attachment.read, Opcode.DATA_END: DataEnd.read, Opcode.FOOTER: Footer.read,
               Opcode.HEADER: Header.read}
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    if opcode in readers:
        return [readers[opcode](stream)]
    return []


class _Bytes:
    """A minimal read-only stream over bytes that fails on short reads (mcap's stream returns them short)."""

    def __init__(self, data: bytes):
        self._view = memoryview(data)
        self._pos = 0

    def read(self, n: int) -> bytes:
        if self._pos + n > len(self._view):
            raise EOFError(f"record body ends after {len(self._view) - self._pos} of {n} bytes")
        out = self._view[self._pos : self._pos + n].tobytes()
        self._pos += n
        return out

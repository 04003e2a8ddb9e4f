"""An MCAP file written record by record (the MCAP format, version 0: https://mcap.dev/spec).

What :class:`pipeline.log.RunWriter` writes, in file order: the magic, the
header, attachments, metadata records, then chunks, each followed by its
message index records (a chunk holds one or more messages and, before a
channel's first message, the schema and channel records it needs), the data
end record with the data section's CRC, the summary (every schema and channel,
the statistics, the chunk, attachment and metadata indexes, the summary
offsets), the footer and the magic again.

A chunk's records are gathered in a :class:`Chunk` by the caller;
:meth:`Chunk.compress` (zstd through ``zstandard``, or none) may run on another
thread: it touches nothing but the chunk and the compressor it is given, and
releases the GIL while it computes the CRC and compresses.
:meth:`McapFile.write_chunk` then writes the chunks in the order it is given
them.  The records written once per file or channel are the ``mcap``
package's record classes; those written for every chunk and message (message,
chunk, message index and chunk index records) are packed here with
:mod:`struct`, field by field as the specification lists them and as the
``mcap`` package's classes write them (those build each record through a
stream, a call per field, too slow for a record per message of a log without
images), and without copying a message's bytes more than once (when its
chunk is joined).
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MAGIC", "Buffer", "Chunk", "McapFile"]

#: A piece of a message's bytes.
Buffer = bytes | memoryview

MAGIC = b"\x89MCAP0\r\n"
_OP_MESSAGE, _OP_CHUNK = int(Opcode.MESSAGE), int(Opcode.CHUNK)
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX = int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK_INDEX)
#: Message record up to its data: opcode, record length, channel_id, sequence, log_time, publish_time.
_MESSAGE = struct.Struct("<BQHIQQ")
#: Message index record of one message: opcode, record length, channel_id, the entries' length (16), log_time, offset.
_MESSAGE_INDEX = struct.Struct("<BQHIQQ")
#: Chunk record up to its compression: opcode, record length, message_start_time, message_end_time, uncompressed_size,
#: uncompressed_crc; then compression (a length-prefixed string) and the records (a length-prefixed byte array).
_CHUNK = struct.Struct("<BQQQQI")
#: Chunk index record up to its message index offsets: opcode, record length, message_start_time, message_end_time,
#: chunk_start_offset, chunk_length, the offsets' length; each offset channel_id, offset; then message_index_length,
#: compression (a length-prefixed string), compressed_size, uncompressed_size.
_CHUNK_INDEX = struct.Struct("<BQQQQQI")
_CHUNK_INDEX_OFFSET = struct.Struct("<HQ")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_U64_U64 = struct.Struct("<QQ")


class Chunk:
    """The records of one chunk, at most one message per channel (a step's): gathered with :meth:`McapFile.add`,
    then compressed, then written.

    Attributes
    ----------
    size : int
        Uncompressed bytes of the records.
    index : dict[int, tuple[int, int]]
        Channel id -> (log time, offset in the records) of its message (the message index).
    start, end : int
        The earliest and the latest log time.
    crc : int
        CRC-32 of the uncompressed records, set by :meth:`compress`.
    data : bytes
        The records, compressed, set by :meth:`compress`.
    compression : str
        ``"zstd"`` or ``""`` (none), set by :meth:`compress`.
    """

    __slots__ = ("_parts", "size", "index", "start", "end", "crc", "data", "compression")

    def __init__(self) -> None:
        self._parts: list[Buffer] = []
        self.size = 0
        self.index: dict[int, tuple[int, int]] = {}
        self.start = 2**64
        self.end = 0
        self.crc = 0
        self.data = b""
        self.compression = ""

    def __bool__(self) -> bool:
        return bool(self.index)

    def _append(self, definitions: bytes | None, channel_id: int, sequence: int, log_time: int, data: Sequence[Buffer]) -> None:
        if channel_id in self.index:
            raise ValueError(f"channel {channel_id}: a chunk holds one message per channel")
        if definitions:
            self._parts.append(definitions)
            self.size += len(definitions)
        self.index[channel_id] = (log_time, self.size)
        length = sum(map(len, data))
        self._parts.append(_MESSAGE.pack(_OP_MESSAGE, 22 + length, channel_id, sequence, log_time, log_time))
        self._parts += data
        self.size += _MESSAGE.size + length
        self.start = min(self.start, log_time)
        self.end = max(self.end, log_time)

    def compress(self, compressor: zstandard.ZstdCompressor | None) -> Chunk:
        """Join the records, take their CRC-32 and compress them with ``compressor`` (None: leave them uncompressed).

        Thread-safe as long as no other thread uses the chunk or the compressor; returns the chunk.
        """
        records = b"".join(self._parts)
        self._parts = []
        self.crc = crc32(records)
        self.data = records if compressor is None else compressor.compress(records)
        self.compression = "" if compressor is None else "zstd"
        return self


class McapFile:
    """An MCAP file being written: the magic and header at once, the rest as the methods are called.

    Parameters
    ----------
    path : Path
        The file to create.
    overwrite : bool
        Replace an existing file (else :class:`FileExistsError`).
    library : str
        The header's ``library``.
    """

    def __init__(self, path: Path, *, overwrite: bool, library: str):
        self._file = open(path, "wb" if overwrite else "xb")  # noqa: SIM115 (closed by close())
        self._offset = 0
        self._crc = 0  # of the data section so far (the data end record's)
        self._schemas: dict[tuple[str, str, bytes], Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._undefined: dict[int, bytes] = {}  # channel id -> its schema and channel records, until its first message
        self._sequences: dict[int, int] = {}  # channel id -> the last message's sequence number
        self._messages: Counter = Counter()  # channel id -> messages written
        self._chunk_indexes = bytearray()  # the summary's chunk index records
        self._chunks = 0
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._start: int | None = None  # the earliest and the latest log time written
        self._end: int | None = None
        self._write(MAGIC, _records(Header(profile="", library=library)))

    # -- definitions, attachments, metadata -------------------------------------------

    def channel(self, topic: str, message_encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes) -> int:
        """Register a channel (and its schema, unless an earlier channel has the same); its id.

        The records are written in the chunk that holds the channel's first message.
        """
        key = (schema_name, schema_encoding, schema_data)
        schema = self._schemas.get(key)
        definitions = []
        if schema is None:
            schema = self._schemas[key] = Schema(id=len(self._schemas) + 1, name=schema_name, encoding=schema_encoding, data=schema_data)
            definitions.append(schema)
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, metadata={}, schema_id=schema.id)
        self._channels[channel.id] = channel
        self._undefined[channel.id] = _records(*definitions, channel)
        return channel.id

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        """Write an attachment (log and create time 0) and index it."""
        record = _records(Attachment(create_time=0, log_time=0, name=name, media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(offset=self._offset, length=len(record), log_time=0, create_time=0,
                                                        data_size=len(data), name=name, media_type=media_type))
        self._write(record)

    def add_metadata(self, name: str, fields: dict[str, str]) -> None:
        """Write a metadata record and index it."""
        record = _records(Metadata(name=name, metadata=fields))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record), name=name))
        self._write(record)

    # -- messages ---------------------------------------------------------------------

    def add(self, chunk: Chunk, channel_id: int, log_time: int, data: Sequence[Buffer]) -> None:
        """Put the channel's next message into ``chunk`` (publish time = log time; sequence 1, 2, ... per channel).

        ``data`` is the message's bytes in pieces (bytes, or byte-format memoryviews), joined when the chunk is compressed.
        """
        sequence = self._sequences[channel_id] = self._sequences.get(channel_id, 0) + 1
        chunk._append(self._undefined.pop(channel_id, None), channel_id, sequence, log_time, data)

    def write_chunk(self, chunk: Chunk) -> None:
        """Write a compressed chunk and its message index records, and index it."""
        compression = chunk.compression.encode()
        compressed = len(chunk.data)
        head = (_CHUNK.pack(_OP_CHUNK, 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + compressed, chunk.start, chunk.end, chunk.size, chunk.crc)
                + _U32.pack(len(compression)) + compression + _U64.pack(compressed))
        chunk_offset = self._offset
        chunk_length = len(head) + compressed
        offset = chunk_offset + chunk_length
        indexes, offsets = [], []
        for channel_id, (log_time, position) in chunk.index.items():
            indexes.append(_MESSAGE_INDEX.pack(_OP_MESSAGE_INDEX, 2 + 4 + 16, channel_id, 16, log_time, position))
            offsets.append(_CHUNK_INDEX_OFFSET.pack(channel_id, offset))
            offset += _MESSAGE_INDEX.size
            self._messages[channel_id] += 1
        self._write(head, chunk.data, b"".join(indexes))
        offsets_field = b"".join(offsets)
        self._chunk_indexes += _CHUNK_INDEX.pack(
            _OP_CHUNK_INDEX, 8 * 4 + 4 + len(offsets_field) + 8 + 4 + len(compression) + 8 + 8, chunk.start, chunk.end, chunk_offset,
            chunk_length, len(offsets_field))
        self._chunk_indexes += offsets_field + _U64.pack(_MESSAGE_INDEX.size * len(indexes)) + _U32.pack(len(compression)) + compression
        self._chunk_indexes += _U64_U64.pack(compressed, chunk.size)
        self._chunks += 1
        self._start = chunk.start if self._start is None else min(chunk.start, self._start)
        self._end = chunk.end if self._end is None else max(chunk.end, self._end)

    def flush(self) -> None:
        """Hand everything written so far to the operating system (no fsync)."""
        self._file.flush()

    # -- the end ----------------------------------------------------------------------

    def close(self) -> None:
        """Write the data end record, the summary, the footer and the magic, and close the file."""
        try:
            self._write(_records(DataEnd(data_section_crc=self._crc)))
            summary_start = self._offset
            builder = RecordBuilder()
            groups: list[SummaryOffset] = []
            start, end = (self._start, self._end) if self._start is not None and self._end is not None else (0, 0)
            statistics = Statistics(
                message_count=sum(self._messages.values()), schema_count=len(self._schemas), channel_count=len(self._channels),
                attachment_count=len(self._attachment_indexes), metadata_count=len(self._metadata_indexes),
                chunk_count=self._chunks, message_start_time=start, message_end_time=end,
                channel_message_counts={cid: self._messages[cid] for cid in self._channels if self._messages[cid]},
            )
            for opcode, records in ((Opcode.SCHEMA, _records(*self._schemas.values())), (Opcode.CHANNEL, _records(*self._channels.values())),
                                    (Opcode.STATISTICS, _records(statistics)), (Opcode.CHUNK_INDEX, bytes(self._chunk_indexes)),
                                    (Opcode.ATTACHMENT_INDEX, _records(*self._attachment_indexes)),
                                    (Opcode.METADATA_INDEX, _records(*self._metadata_indexes))):
                if records:
                    groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + builder.count, group_length=len(records)))
                    builder.write(records)
            summary_offset_start = summary_start + builder.count
            for group in groups:
                group.write(builder)
            summary = builder.end()
            # the footer's CRC covers the summary and the footer's own fields before it (MCAP spec, Footer)
            footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
            footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                            summary_crc=crc32(footer_head, crc32(summary)))
            self._file.write(summary + _records(footer) + MAGIC)
        finally:
            self._file.close()

    def _write(self, *parts: bytes) -> None:
        for part in parts:
            self._file.write(part)
            self._crc = crc32(part, self._crc)
            self._offset += len(part)


def _records(*records: McapRecord) -> bytes:
    """The bytes of records, as the ``mcap`` package's classes write them."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()

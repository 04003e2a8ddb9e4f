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
them.  The records written once per file are the ``mcap`` package's record
classes; those written for every message (message, chunk and message index
records) are packed here with :mod:`struct`, field by field as the
specification lists them and as the ``mcap`` package's classes write them,
without copying the messages' bytes more than once.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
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

__all__ = ["MAGIC", "Chunk", "McapFile"]

MAGIC = b"\x89MCAP0\r\n"
#: Message record up to its data: opcode, record length, channel_id, sequence, log_time, publish_time.
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
#: Message index record up to its entries: opcode, record length, channel_id, entries' length; each entry log_time, offset.
_MESSAGE_INDEX = struct.Struct("<BQHI")
_MESSAGE_INDEX_ENTRY = 16
#: Chunk record up to its compression: opcode, record length, message_start_time, message_end_time, uncompressed_size,
#: uncompressed_crc; then compression (a length-prefixed string) and the records (a length-prefixed byte array).
_CHUNK = struct.Struct("<BQQQQI")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class Chunk:
    """The records of one chunk: gathered with :meth:`McapFile.add`, then compressed, then written.

    Attributes
    ----------
    size : int
        Uncompressed bytes of the records.
    index : dict[int, list[tuple[int, int]]]
        Channel id -> (log time, offset in the records) of each of its messages (the message index).
    crc : int
        CRC-32 of the uncompressed records, set by :meth:`compress`.
    data : bytes
        The records, compressed, set by :meth:`compress`.
    """

    __slots__ = ("_parts", "size", "index", "crc", "data", "compression")

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self.size = 0
        self.index: dict[int, list[tuple[int, int]]] = {}
        self.crc = 0
        self.data = b""
        self.compression = ""

    def __bool__(self) -> bool:
        return bool(self.index)

    def _append(self, definitions: bytes, channel_id: int, sequence: int, log_time: int, data: bytes) -> None:
        if definitions:
            self._parts.append(definitions)
            self.size += len(definitions)
        self.index.setdefault(channel_id, []).append((log_time, self.size))
        self._parts += (_MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, log_time), data)
        self.size += _MESSAGE.size + len(data)

    def compress(self, compressor: zstandard.ZstdCompressor | None) -> Chunk:
        """Join the records, take their CRC-32 and compress them with ``compressor`` (None: leave them uncompressed).

        Thread-safe as long as no other thread uses the chunk or the compressor; returns the chunk.
        """
        records = b"".join(self._parts)
        self._parts = []
        self.crc = zlib.crc32(records)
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
        self._sequences: Counter = Counter()
        self._messages: Counter = Counter()  # channel id -> messages written
        self._chunk_indexes: list[ChunkIndex] = []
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

    def add(self, chunk: Chunk, channel_id: int, log_time: int, data: bytes) -> None:
        """Put the channel's next message into ``chunk`` (publish time = log time; sequence 1, 2, ... per channel)."""
        self._sequences[channel_id] += 1
        chunk._append(self._undefined.pop(channel_id, b""), channel_id, self._sequences[channel_id], log_time, data)

    def write_chunk(self, chunk: Chunk) -> None:
        """Write a compressed chunk and its message index records, and index it."""
        times = [t for entries in chunk.index.values() for t, _ in entries]
        start, end = min(times), max(times)
        compression = chunk.compression.encode()
        head = (_CHUNK.pack(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(chunk.data), start, end, chunk.size, chunk.crc)
                + _U32.pack(len(compression)) + compression + _U64.pack(len(chunk.data)))
        chunk_offset = self._offset
        index_offset = chunk_offset + len(head) + len(chunk.data)
        offsets, indexes = {}, []
        for channel_id, entries in chunk.index.items():
            offsets[channel_id] = index_offset + sum(map(len, indexes))
            flat = [v for entry in entries for v in entry]
            indexes.append(_MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 2 + 4 + _MESSAGE_INDEX_ENTRY * len(entries), channel_id,
                                               _MESSAGE_INDEX_ENTRY * len(entries)) + struct.pack(f"<{len(flat)}Q", *flat))
            self._messages[channel_id] += len(entries)
        message_indexes = b"".join(indexes)
        self._write(head, chunk.data, message_indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset, chunk_length=len(head) + len(chunk.data),
            message_index_offsets=offsets, message_index_length=len(message_indexes), compression=chunk.compression,
            compressed_size=len(chunk.data), uncompressed_size=chunk.size,
        ))
        self._start = start if self._start is None else min(start, self._start)
        self._end = end if self._end is None else max(end, self._end)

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
                chunk_count=len(self._chunk_indexes), message_start_time=start, message_end_time=end,
                channel_message_counts={cid: self._messages[cid] for cid in self._channels if self._messages[cid]},
            )
            for opcode, records in ((Opcode.SCHEMA, list(self._schemas.values())), (Opcode.CHANNEL, list(self._channels.values())),
                                    (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                                    (Opcode.ATTACHMENT_INDEX, self._attachment_indexes), (Opcode.METADATA_INDEX, self._metadata_indexes)):
                if records:
                    group_start = builder.count
                    for record in records:
                        record.write(builder)
                    groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                                group_length=builder.count - group_start))
            summary_offset_start = summary_start + builder.count
            for group in groups:
                group.write(builder)
            summary = builder.end()
            # the footer's CRC covers the summary and the footer's own fields before it (MCAP spec, Footer)
            footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
            footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                            summary_crc=zlib.crc32(footer_head, zlib.crc32(summary)))
            self._file.write(summary + _records(footer) + MAGIC)
        finally:
            self._file.close()

    def _write(self, *parts: bytes) -> None:
        for part in parts:
            self._file.write(part)
            self._crc = zlib.crc32(part, self._crc)
            self._offset += len(part)


def _records(*records: McapRecord) -> bytes:
    """The bytes of records, as the ``mcap`` package's classes write them."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()

"""Recovering a damaged or unfinished run log into a complete, indexed one (like ``mcap recover``).

A run killed with SIGKILL, or a full disk, leaves a file without a summary,
an index or a footer, often with a last chunk cut short.  :func:`open_run`
reads such a file by salvaging it, but the ``mcap`` package's indexed reader
refuses it and viewers open it only as an unindexed file (Foxglove Studio's
3-D panel stays empty).  :func:`recover` reads every usable record in file
order (the salvaging scan of :mod:`pipeline.log._reader`: complete chunks
whose CRC matches, stopping at the first record cut off by the end of the
file) and writes them with the ``mcap`` package's writer as a complete log:
the header's profile, every schema and channel (channels without a message
too), every message with its log and publish times and sequence number, the
metadata records and the attachments, zstd chunks with message indexes, the
chunk index, statistics, summary offsets and the footer.  Damaged chunks are
skipped and named; nothing else is changed (messages are not decoded).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

import pipeline
from pipeline.log._reader import _Scan, _summary_definitions, open_run

__all__ = ["Recovery", "recover"]


@dataclass(frozen=True)
class Recovery:
    """What :func:`recover` wrote.

    Attributes
    ----------
    messages : int
        Messages written.
    topics : int
        Channels written.
    chunks : int
        Complete chunks read from the source.
    complete : bool
        True when the source already had its summary and footer (it is re-indexed all the same).
    stopped_at, size : int
        Byte offset where reading the source stopped, and its size.
    reason : str
        Why reading stopped there.
    damaged : tuple of str
        Records that were skipped (a chunk failing its CRC, messages whose channel was in one).
    """

    messages: int
    topics: int
    chunks: int
    complete: bool
    stopped_at: int
    size: int
    reason: str
    damaged: tuple[str, ...]


def recover(path, out, *, overwrite: bool = False) -> Recovery:
    """Write the usable records of the log ``path`` as a complete, indexed log ``out``.

    Parameters
    ----------
    path : str or Path
        The log to recover (complete, truncated or damaged).
    out : str or Path
        The log to write; it is written beside its final name and renamed
        when complete, so an interrupted recovery leaves no half file there.
    overwrite : bool
        Replace ``out`` if it exists.

    Raises
    ------
    FileNotFoundError, NotMcapError, EmptyLogError, TruncatedLogError
        As :func:`pipeline.log.open_run`: when ``path`` is missing, not MCAP,
        empty, or holds not one complete message.
    ValueError
        If ``out`` is ``path`` itself.
    FileExistsError
        If ``out`` exists and ``overwrite`` is False.
    """
    path, out = Path(path), Path(out)
    run = open_run(path)  # the errors every reader gives: not MCAP, empty, nothing to salvage
    if out.resolve() == path.resolve():
        raise ValueError(f"--out: expected a new file, not the log being recovered ({path})")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: exists; pass --force to replace it")
    partial = out.with_name(out.name + ".partial")
    scan = _Scan(path, *_summary_definitions(path))  # a complete file's channels, also those defined in a damaged chunk
    try:
        count = _write(scan, partial)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, out)
    return Recovery(count, len(scan.channels), scan.chunks, run.salvage is None, scan.stopped_at, path.stat().st_size,
                    scan.reason, tuple(scan.damaged))


def _write(scan: _Scan, out: Path) -> int:
    """Copy every usable record that ``scan`` reads into a new, indexed log ``out``; the number of messages."""
    count = 0
    with open(out, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}

        def channel_id(cid: int) -> int:
            if cid not in channel_ids:
                channel = scan.channels[cid]
                schema = scan.schemas.get(channel.schema_id)
                if schema is not None and schema.id not in schema_ids:
                    schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                sid = schema_ids[schema.id] if schema is not None else 0
                channel_ids[cid] = writer.register_channel(channel.topic, channel.message_encoding, sid, dict(channel.metadata))
            return channel_ids[cid]

        messages = scan.messages()
        first = next(messages, None)  # the header is the file's first record: read before any message
        header = scan.header
        library = f"{header.library}; " if header is not None and header.library else ""
        writer.start(profile=header.profile if header is not None else "", library=f"{library}microservo {pipeline.__version__} recover")
        for _, channel, message in itertools.chain([first] if first is not None else [], messages):
            writer.add_message(channel_id(channel.id), message.log_time, message.data, message.publish_time, message.sequence)
            count += 1
        for cid in sorted(scan.channels):
            channel_id(cid)
        for name, fields in scan.metadata.items():
            writer.add_metadata(name, fields)
        for a in scan.attachment_records:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
    return count


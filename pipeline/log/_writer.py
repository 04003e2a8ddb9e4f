"""The run log writer: one MCAP file per run, written record by record (:mod:`pipeline.log._mcap`).

A run log holds

* one message per topic and step (DESIGN.md's topic table,
  :data:`pipeline.log.TOPICS`) at ``log_time`` = the log's time base + the
  step's ``t_ns`` (see *Log times*); images as
  ``foxglove.RawImage`` (``mono8`` / ``mono16``, 16-bit little-endian), or,
  for a recording's PNG frames (:class:`~pipeline.log.EncodedImage`), as
  ``foxglove.CompressedImage`` holding the file's own bytes,
  the overlays of a camera (drawn from its features) only at the steps that
  log its image, so that a viewer never draws one step's overlay on another
  step's image, the 3-D scene drawn from the step's messages, the frame
  transforms ``/tf`` once at the first step (:mod:`pipeline.log._scene`),
  the pipeline's messages as JSON with a JSON Schema per type;
* a metadata record ``microservo`` with the run configuration (JSON), the
  calibration (JSON), the versions of microservo and its key dependencies
  (``version.<package>``), the command line, the creation time and the time
  base (``time_base_ns``), plus any further records the caller passes (e.g.
  ``microservo.rerun``);
* attachments: the calibration file, the scenario, and whatever else the
  caller passes, plus the Foxglove layout (:mod:`pipeline.log._layout`).

Log times
---------
Messages keep ``t_ns`` relative to the run's start (the first step is at 0
for a synthetic run), but a viewer shows MCAP log times as dates, so the log
time of a step is ``time_base_ns + t_ns`` with ``time_base_ns`` the wall
clock (Unix ns) when the writer was created: the viewer's clock reads the
day and hour of the run.  A source whose times are already Unix times (a
first ``t_ns`` at or after :data:`UNIX_TIME_FROM_NS`, 2001-09-09, e.g. a rig's
camera clock) keeps them: the time base is then 0.  The base is recorded in
the metadata and :func:`pipeline.log.open_run` subtracts it, so every reader
of ours sees the messages' own ``t_ns``; logs written before there was a base
have none and read as base 0.  The metadata record is therefore written at
the first step, once the base is known.

Crash safety
------------
Each step is written as a chunk of its small messages (JSON, overlays,
scene), then a chunk per image, and flushed to the operating system before
:meth:`RunWriter.write_step` returns.  A process killed with SIGKILL
therefore leaves every step before the one being written intact;
:func:`pipeline.log.open_run` salvages them from a file without a footer.
Keeping images out of the small chunks lets readers of the JSON topics
(``replay``'s summary, ``export``) skip the image chunks through the chunk
index, and a reader of one camera the other's.  Inside ``with RunWriter(...)``
SIGINT and SIGTERM raise :class:`~microservo.errors.RunInterrupted`, so the
block unwinds and the file is closed with its summary and footer; a signal
that arrives while a step is being written is raised once the step is
written, so the file never ends in half a record.  The previous handlers are
restored on exit (only in the main thread, where Python delivers signals).

Writing the file: records of our own, images compressed on worker threads
-------------------------------------------------------------------------
The writer writes every record itself (:mod:`pipeline.log._mcap`: the header,
attachments, metadata, chunks with their message indexes, the data end, the
summary with schemas, channels, statistics, chunk, attachment and metadata
indexes and summary offsets, the footer), not through foxglove-sdk's MCAP
writer, which it was built on until the two cameras' 500 MB/s were measured
out of its reach (0.85-0.94x of the scaled target): the SDK holds the GIL
while it compresses (its Python bindings call its Rust writer without
releasing it), and its ``compression_threads`` gave nothing reliable.  Now
each image is a chunk of its own, compressed by ``zstandard`` at the same zstd
level on its camera's worker thread (one per image topic, started at its first
image; ``zstandard`` and ISA-L's CRC-32, zlib's checksum at a third of its
cost, release the GIL), while the caller's thread
builds, compresses and writes the step's small chunk; the chunks are written
in that order, the small one first.  Decisions:

* *The messages are the SDK's.*  Protobuf messages are encoded by
  foxglove-sdk's message classes and described by their own schemas; a raw
  image is ``RawImage``'s other fields, encoded by the SDK, around the pixels
  themselves (protobuf writes the fields in the order of their numbers, so the
  bytes are those of the whole message, without copying the pixels); a JSON
  topic's schema is its record's JSON Schema, serialised as the SDK serialised
  it.  ``tests/pipeline/log/test_mcap.py`` compares every message with the
  logs the SDK-based writer wrote for the same steps: the same bytes.
* *A step is on disk before write_step returns.*  Compressing a step's
  images while the caller goes on to the next step would hide the log's cost
  in a real run, but the step the caller has just counted would still be in
  memory when the process is killed: ``test_crash.py`` and ``test_kill.py``
  require every reported step complete, so the caller waits for its step.
* *One writer per file.*  Keeping the SDK for the small messages would leave
  two writers, each with its own summary, for one file.
* *The same level.*  ``compression_level`` is zstd's level through
  ``zstandard`` as it was through the SDK (the same ratio on the rig's
  images); finer zstd parameters that compress these images faster at the
  same ratio (``FAST_ZSTD_PARAMS`` of ``microservo bench log``) are not a
  level; they are the next step should the target need a margin.

Compression is zstd at level :data:`DEFAULT_COMPRESSION_LEVEL` (1): 1.15-1.9x
foxglove-sdk's writer in the same rounds, 0.95-2.7x the 500 MB/s two 50 Hz
cameras need scaled by the Canny yardstick (met in five runs of six of
``microservo bench log`` on a shared machine; 572 MB/s with both cores free:
docs/logs.md), while zstd's default level 3 reaches about a fifth of that for
a few percent better ratio.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import signal
import sys
import threading
import time
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import orjson
import zstandard
from foxglove.messages import CompressedImage, RawImage

import pipeline
from microservo.errors import RunInterrupted
from pipeline.log._images import EncodedImage, pixels_of
from pipeline.log._layout import LAYOUT_NAME, foxglove_layout
from pipeline.log._mcap import Buffer, Chunk, McapFile
from pipeline.log._scene import frame_transforms, image_annotations, scene_update, timestamp
from pipeline.log._topics import DERIVED_TOPICS, IMAGE_TOPICS, TOPICS
from pipeline.loop import Step
from pipeline.messages import Record

__all__ = ["RunWriter", "DEFAULT_COMPRESSION_LEVEL", "METADATA_NAME", "UNIX_TIME_FROM_NS", "versions"]

#: zstd level of the chunks (see the module docstring for the trade-off).
DEFAULT_COMPRESSION_LEVEL = 1
#: zstd's highest level.
MAX_COMPRESSION_LEVEL = 22
#: Name of the run's metadata record.
METADATA_NAME = "microservo"
#: A first ``t_ns`` at or after this (2001-09-09T01:46:40Z in Unix ns) is taken as a Unix time: time base 0.
UNIX_TIME_FROM_NS = 10**18

_VERSIONED = ("numpy", "scipy", "opencv-python-headless", "filterpy", "numba", "foxglove-sdk", "mcap", "mcap-protobuf-support")
_MEDIA_TYPES = {".json": "application/json", ".toml": "application/toml", ".csv": "text/csv", ".txt": "text/plain"}
_IMAGE_ENCODINGS = {np.dtype(np.uint8): "mono8", np.dtype(np.uint16): "mono16"}
#: ``foxglove.RawImage``'s ``data``: field 6, a length-delimited field (protobuf's wire type 2).
_RAW_IMAGE_DATA_TAG = bytes([6 << 3 | 2])
#: A camera's features topic -> (the overlay drawn from them, the image it is drawn on).
_OVERLAYS = {f"/cam_{c}/features": (f"/cam_{c}/annotations", f"/cam_{c}/image") for c in IMAGE_TOPICS.values()}


def versions() -> dict[str, str]:
    """Versions of Python, microservo and its key dependencies (``"not installed"`` when absent)."""
    out = {"python": sys.version.split()[0], "microservo": pipeline.__version__}
    for dist in _VERSIONED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _json_text(value, name: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected JSON-serialisable data (tables, lists, strings, finite numbers), got {exc}") from None


class RunWriter:
    """Write one run's log.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create.
    config : Mapping
        The run configuration (JSON-serialisable); recorded in the metadata.
    calibration : Mapping, optional
        The calibration (calibration.json's content); recorded in the metadata.
    attachments : Mapping[str, bytes], optional
        File name -> content, e.g. ``{"calibration.json": ..., "scenario.toml": ...}``;
        the media type follows the suffix.  The Foxglove layout is added unless given.
    metadata : Mapping[str, Mapping[str, str]], optional
        Further metadata records, name -> string pairs.
    overwrite : bool
        Replace an existing file (default: refuse).
    time_base_ns : int, optional
        Log time of ``t_ns = 0`` (see *Log times* in the module docstring);
        default: the wall clock now, or 0 for a source already in Unix time.
        A re-run passes its source's, so both logs share one clock.
    compression_level : int
        zstd level of the chunks, 1 to 22; 0 writes them uncompressed.  A
        chunk per step (crash safety) costs more with zstd than without,
        which matters for logs without images (``servo --geometry-only``),
        whose small messages compress little anyway.

    Examples
    --------
    >>> with RunWriter("run.mcap", config=cfg) as log:          # doctest: +SKIP
    ...     for step in steps:
    ...         log.write_step(step)
    """

    def __init__(
        self,
        path,
        *,
        config: Mapping,
        calibration: Mapping | None = None,
        attachments: Mapping[str, bytes] | None = None,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        overwrite: bool = False,
        compression_level: int = DEFAULT_COMPRESSION_LEVEL,
        time_base_ns: int | None = None,
    ):
        if not (isinstance(compression_level, int) and 0 <= compression_level <= MAX_COMPRESSION_LEVEL):
            raise ValueError(f"compression_level: expected an integer from 0 (uncompressed) to {MAX_COMPRESSION_LEVEL} "
                             f"(zstd's highest), got {compression_level!r}")
        if time_base_ns is not None and not (isinstance(time_base_ns, int) and time_base_ns >= 0):
            raise ValueError(f"time_base_ns: expected an integer >= 0 (Unix ns), got {time_base_ns!r}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: exists; pass overwrite=True (--force) to replace it")
        created_ns = time.time_ns()
        self._record = {
            "config": _json_text(config, "config"),
            "calibration": _json_text(calibration, "calibration") if calibration is not None else "",
            "command": " ".join(sys.argv),
            "created_utc": _dt.datetime.fromtimestamp(created_ns / 1e9, _dt.UTC).isoformat(timespec="seconds"),
            **{f"version.{k}": v for k, v in versions().items()},
        }
        self._level = compression_level
        self._compressor = self._new_compressor()  # the small messages' (the caller's thread)
        self._cameras: dict[str, tuple[ThreadPoolExecutor, zstandard.ZstdCompressor | None]] = {}  # image topic -> its worker
        self._channels: dict[str, int] = {}
        self._image_kinds: dict[str, str] = {}
        self._last_t_ns: int | None = None
        self._closing = False
        self._writing = False  # inside write_step: a signal waits for the step to be written
        self._signal: int | None = None
        self._saved_handlers: dict[int, object] = {}
        self._calibration = calibration
        self._metadata = {name: dict(fields) for name, fields in (metadata or {}).items()}
        self._wall_start_ns = created_ns
        #: Log time of ``t_ns = 0``; None until the first step (or :meth:`close`) decides it.
        self.time_base_ns: int | None = time_base_ns
        self._mcap = McapFile(self.path, overwrite=overwrite, library=f"microservo {pipeline.__version__}")
        attachments = {LAYOUT_NAME: foxglove_layout(), **(attachments or {})}
        for name, data in attachments.items():
            self._mcap.attach(name, _MEDIA_TYPES.get(Path(name).suffix, "application/octet-stream"), bytes(data))
        self._mcap.flush()

    # -- context manager and signals ------------------------------------------------

    def __enter__(self) -> RunWriter:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._saved_handlers[signum] = signal.signal(signum, self._on_signal)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.close()
        finally:
            for signum, handler in self._saved_handlers.items():
                signal.signal(signum, handler)
            self._saved_handlers.clear()

    def _on_signal(self, signum, frame) -> None:
        if self._closing:
            return
        if self._writing:
            self._signal = signum  # raised once the step is written: the file never holds half a record
            return
        raise RunInterrupted(signum)

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closing:
            return
        self._closing = True
        try:
            for worker, _ in self._cameras.values():
                worker.shutdown()
            if self._last_t_ns is None:
                self._write_metadata(self._wall_start_ns if self.time_base_ns is None else self.time_base_ns)
        finally:
            self._mcap.close()

    def _write_metadata(self, time_base_ns: int) -> None:
        self.time_base_ns = time_base_ns
        self._mcap.add_metadata(METADATA_NAME, {**self._record, "time_base_ns": str(time_base_ns)})
        for name, fields in self._metadata.items():
            self._mcap.add_metadata(name, fields)

    def _new_compressor(self) -> zstandard.ZstdCompressor | None:
        return zstandard.ZstdCompressor(level=self._level) if self._level else None

    # -- writing ----------------------------------------------------------------------

    def write_step(self, step: Step) -> None:
        """Log every message of ``step`` at ``log_time = time_base_ns + step.t_ns``, draw the overlays and the scene, flush.

        The first step also writes the metadata record and the frame transforms
        ``/tf``.  The small messages form one chunk, each image one more,
        compressed on its camera's worker thread while the small chunk is
        compressed and written; the chunks are written in that order and
        flushed before this returns.  SIGINT / SIGTERM arriving meanwhile
        raise :class:`~microservo.errors.RunInterrupted` once the step is written.

        Raises
        ------
        ValueError
            If a topic is unknown or derived, a message is not of its topic's
            type, a JSON message's ``t_ns`` / ``frame`` differ from the step's,
            an image is not a 2-D uint8 / uint16 array, or ``t_ns`` does not
            increase from step to step.
        """
        if self._closing:
            raise ValueError(f"{self.path}: the writer is closed")
        t_ns = step.t_ns
        if not isinstance(t_ns, int) or t_ns < 0:
            raise ValueError(f"step.t_ns: expected an integer >= 0, got {t_ns!r}")
        if self._last_t_ns is not None and t_ns <= self._last_t_ns:
            raise ValueError(f"step.t_ns: expected a time after the previous step's {self._last_t_ns}, got {t_ns}")
        unknown = [t for t in step.messages if t not in TOPICS or t in DERIVED_TOPICS]
        if unknown:
            raise ValueError(f"step.messages: topic {unknown[0]!r} is not one a stage writes (expected some of "
                             f"{', '.join(t for t in TOPICS if t not in DERIVED_TOPICS)})")
        first = self._last_t_ns is None
        base = self.time_base_ns
        if base is None:
            base = 0 if t_ns >= UNIX_TIME_FROM_NS else self._wall_start_ns
        log_time = base + t_ns
        if log_time >= 2**64:
            raise ValueError(f"step.t_ns: {t_ns} ns after the time base {base} ns is past MCAP's 64-bit log time")
        # the step is checked before anything is written
        small = _small_messages(step, base)
        images = [(t, self._image(t, m, log_time)) for t, m in step.messages.items() if t in IMAGE_TOPICS]
        self._writing = True
        try:
            if first:
                self._write_metadata(base)
                transforms = frame_transforms(self._calibration, log_time)
                if transforms is not None:
                    small.insert(0, ("/tf", transforms))
            chunk = self._chunk(small, log_time)
            compressing: list[Future[Chunk]] = []
            for topic, image in images:
                worker, compressor = self._camera(topic)
                compressing.append(worker.submit(self._chunk([(topic, image)], log_time).compress, compressor))
            if chunk:
                self._mcap.write_chunk(chunk.compress(self._compressor))
            for future in compressing:
                self._mcap.write_chunk(future.result())
            self._mcap.flush()
            self._last_t_ns = t_ns
        finally:
            self._writing = False
            signum, self._signal = self._signal, None
            if signum is not None:
                raise RunInterrupted(signum)

    def _camera(self, topic: str) -> tuple[ThreadPoolExecutor, zstandard.ZstdCompressor | None]:
        """The image topic's worker thread and its compressor, started at its first image."""
        if topic not in self._cameras:
            self._cameras[topic] = (ThreadPoolExecutor(1, thread_name_prefix=f"log-{topic}"), self._new_compressor())
        return self._cameras[topic]

    def _chunk(self, messages: list[tuple[str, object]], log_time_ns: int) -> Chunk:
        """A chunk of the messages, each encoded on its topic's channel (registered at its first message)."""
        chunk = Chunk()
        for topic, message in messages:
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._channels[topic] = self._mcap.channel(topic, *_schema(topic, message))
            self._mcap.add(chunk, channel, log_time_ns, _payload(message))
        return chunk

    def _image(self, topic: str, image, log_time_ns: int):
        """``foxglove.CompressedImage`` of an :class:`EncodedImage` (its own bytes), ``RawImage`` of an array.

        One topic keeps one kind for the whole log.
        """
        kind = self._image_kinds.setdefault(topic, "compressed" if isinstance(image, EncodedImage) else "raw")
        if kind == "raw":
            return _raw_image(topic, pixels_of(image), log_time_ns)
        if not isinstance(image, EncodedImage):
            # a frame that came without its PNG (e.g. converted from colour) on a PNG topic: encode it, losslessly
            import cv2

            _, png = cv2.imencode(".png", _raw_pixels(topic, image))
            image = EncodedImage(image, png.tobytes())
        return CompressedImage(timestamp=timestamp(log_time_ns), frame_id=f"cam_{IMAGE_TOPICS[topic]}", data=image.data, format=image.format)


# -- what a step's messages become (also the payloads ``microservo bench log`` times) --------


def _small_messages(step: Step, time_base_ns: int = 0) -> list[tuple[str, object]]:
    """The step's JSON messages, checked against the step, and the overlays and scene drawn from them, in the topic table's order.

    A camera's overlay is drawn only when the step holds its image; the drawn
    messages are stamped with the step's log time, ``time_base_ns + step.t_ns``.
    """
    small = {t: m for t, m in step.messages.items() if t not in IMAGE_TOPICS}
    for topic, message in small.items():
        record = TOPICS[topic].record
        if not isinstance(message, record):
            raise ValueError(f"step.messages[{topic!r}]: expected a {record.__name__}, got {type(message).__name__}")
        if message.t_ns != step.t_ns or message.frame != step.frame:
            raise ValueError(f"step.messages[{topic!r}]: expected t_ns={step.t_ns}, frame={step.frame} as its step, "
                             f"got t_ns={message.t_ns}, frame={message.frame}")
    m = step.messages
    log_time = time_base_ns + step.t_ns
    small.update((annotations, image_annotations(m[features], log_time))
                 for features, (annotations, image) in _OVERLAYS.items() if features in m and image in m)
    poses = m.get("/pose/filtered") or m.get("/truth") or m.get("/pose/raw")
    if poses is not None or "/collision" in m or "/control" in m:
        small["/scene"] = scene_update(poses, m.get("/collision"), m.get("/control"), log_time)
    return [(topic, small[topic]) for topic in TOPICS if topic in small]


def _payload(message) -> tuple[Buffer, ...]:
    """A message's bytes, in pieces: a record's JSON, a Foxglove message's protobuf encoding, a raw image's three pieces."""
    # records hold finite numbers only (checked when built), so orjson's NaN -> null never happens
    if isinstance(message, Record):
        return (orjson.dumps(message.to_json()),)
    if isinstance(message, _RawImage):
        return message.head, message.pixels, message.tail
    return (message.encode(),)


def _schema(topic: str, message) -> tuple[str, str, str, bytes]:
    """The message encoding and the schema (name, encoding, data) of a topic's channel, from its first message.

    A JSON topic's schema is its record's JSON Schema, named by its title and
    serialised as foxglove-sdk serialises a channel's JSON Schema
    (``json.dumps``); a Foxglove message's is its type's protobuf descriptor set.
    """
    record = TOPICS[topic].record
    if record is not None:
        schema = record.json_schema()
        return "json", schema["title"], "jsonschema", json.dumps(schema).encode()
    definition = (RawImage if isinstance(message, _RawImage) else type(message)).get_schema()
    return "protobuf", definition.name, definition.encoding, definition.data


def _raw_pixels(topic: str, pixels) -> np.ndarray:
    if not isinstance(pixels, np.ndarray) or pixels.ndim != 2 or pixels.dtype not in _IMAGE_ENCODINGS:
        what = f"{pixels.dtype} array of shape {pixels.shape}" if isinstance(pixels, np.ndarray) else type(pixels).__name__
        raise ValueError(f"step.messages[{topic!r}]: expected a 2-D uint8 or uint16 array, got {what}")
    return pixels


@dataclass(frozen=True)
class _RawImage:
    """A ``foxglove.RawImage`` as the three pieces of its protobuf encoding, the pixels not copied.

    ``head`` holds the fields before ``data`` and ``data``'s tag and length,
    ``tail`` the one after it (``frame_id``): protobuf writes the fields in
    the order of their numbers, so ``head + pixels + tail`` is the very
    encoding of the whole message (``RawImage(..., data=pixels).encode()``).
    """

    head: bytes
    pixels: memoryview
    tail: bytes


def _raw_image(topic: str, pixels, log_time_ns: int) -> _RawImage:
    pixels = _raw_pixels(topic, pixels)
    height, width = pixels.shape
    data = memoryview(np.ascontiguousarray(pixels, dtype=pixels.dtype.newbyteorder("<"))).cast("B")
    fields = RawImage(timestamp=timestamp(log_time_ns), width=width, height=height, encoding=_IMAGE_ENCODINGS[pixels.dtype],
                      step=width * pixels.itemsize).encode()
    return _RawImage(fields + _RAW_IMAGE_DATA_TAG + _varint(len(data)), data, RawImage(frame_id=f"cam_{IMAGE_TOPICS[topic]}").encode())


def _varint(value: int) -> bytes:
    """Protobuf's base-128 varint of an integer >= 0."""
    out = bytearray()
    while value >= 0x80:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)

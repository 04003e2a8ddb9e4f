"""ROS 2 bags (``rosbags``) and plain MCAP files (``mcap``): two image topics, paired by header stamp.

A rosbag2 folder (``metadata.yaml`` with sqlite3 or MCAP storage) is read
with ``rosbags``' ``AnyReader``; a plain ``.mcap`` file with the ``mcap``
reader, decoding ROS 2 messages (CDR, ``mcap-ros2-support``), protobuf
(``mcap-protobuf-support``) and JSON.  Each camera is a topic of one of
:data:`IMAGE_TYPES`.

Frame times are the messages' own stamps (``header.stamp``, ``timestamp``),
not the times the recorder received them.  The stamps are read in a first
pass (from the CDR bytes directly: a ``std_msgs/Header`` opens both ROS
image types), the cameras' frames are paired by
:func:`pipeline.sources._pairing.pair_by_stamp`, and the images are decoded
in a second pass, in time order.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zstandard

from microservo.errors import SourceError
from microservo.recording_format import MAX_T_NS
from pipeline.sources._images import ImageProblem, SizeCheck, decode_image_bytes, raw_to_grey
from pipeline.sources._pairing import Slot, pair_by_stamp
from pipeline.sources._protocol import CAMERAS, CameraDescription, ClosingSource, Frame, SourceDescription

__all__ = ["IMAGE_TYPES", "BagSource", "McapSource"]

#: The image message types a camera topic may have.
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "foxglove.RawImage", "foxglove.CompressedImage")
#: What decoding a damaged or unexpected message raises (the message's frame gets it as its detail).
_DECODE_ERRORS = (ImageProblem, ValueError, TypeError, AttributeError, KeyError, struct.error)
_ROS_NAMES = {"sensor_msgs/Image": "sensor_msgs/msg/Image", "sensor_msgs/CompressedImage": "sensor_msgs/msg/CompressedImage"}


def _topic_listing(topics: dict[str, tuple[str, int | None, str]]) -> str:
    """``ros2 bag info``-like lines: topic, type, encoding, message count."""
    if not topics:
        return "  (no topics)"
    width = max(len(t) for t in topics)
    rows = []
    for name, (kind, count, encoding) in sorted(topics.items()):
        mark = "" if _normal(kind) in IMAGE_TYPES else "   (not an image type)"
        rows.append(f"  {name:<{width}}  {kind} [{encoding}]  {count if count is not None else '?'} messages{mark}")
    return "\n".join(rows)


def _normal(kind: str) -> str:
    return _ROS_NAMES.get(kind, kind)


def _cdr_stamp(raw) -> int:
    """``header.stamp`` of a CDR-serialised message that starts with a ``std_msgs/Header``, ns."""
    head = bytes(raw[:12])
    if len(head) < 12:
        raise ImageProblem(f"{len(head)} bytes: too short for a ROS message with a header")
    sec, nanosec = struct.unpack("<iI" if head[1] == 1 else ">iI", head[4:12])
    return sec * 1_000_000_000 + nanosec


def _message_stamp(msg) -> int:
    """A decoded image message's own time (ns): ROS ``header.stamp``, Foxglove ``timestamp`` (protobuf, or JSON ``{sec, nsec}``)."""
    if isinstance(msg, dict):
        ts = msg.get("timestamp") or {}
        return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))
    if hasattr(msg, "header"):
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos


def _image(kind: str, msg) -> tuple[np.ndarray, bytes | None, int]:
    """Grey image, the PNG bytes when they decode to it unchanged, and the bit depth, of a decoded message."""
    if kind == "sensor_msgs/msg/Image":
        image, bits = raw_to_grey(msg.data, msg.encoding, msg.width, msg.height, msg.step, bool(msg.is_bigendian))
        return image, None, bits
    if kind == "sensor_msgs/msg/CompressedImage":
        return _compressed(bytes(msg.data), msg.format)
    if isinstance(msg, dict):  # foxglove JSON: bytes as base64
        data = base64.b64decode(msg.get("data", ""))
        if kind == "foxglove.RawImage":
            image, bits = raw_to_grey(
                data, str(msg.get("encoding", "")), int(msg.get("width", 0)), int(msg.get("height", 0)), int(msg.get("step", 0))
            )
            return image, None, bits
        return _compressed(data, str(msg.get("format", "")))
    if kind == "foxglove.RawImage":
        image, bits = raw_to_grey(msg.data, msg.encoding, msg.width, msg.height, msg.step)
        return image, None, bits
    return _compressed(msg.data, msg.format)


def _compressed(data: bytes, fmt: str) -> tuple[np.ndarray, bytes | None, int]:
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise ImageProblem(f"format {fmt!r}: a compressed depth image, not a camera image")
    try:
        image, png = decode_image_bytes(data)
    except ImageProblem as exc:
        raise ImageProblem(f"format {fmt!r}: {exc}") from None
    return image, png, 8 * image.itemsize


class _PairedTopics(ClosingSource):
    """What both readers share: topics checked, stamps paired in a first pass, images decoded in time order."""

    kind = ""

    def _setup(self, path: Path, topics: dict, topic_i: str | None, topic_j: str | None, calibration) -> None:
        self.path, self.calibration = path, calibration
        wanted = {"i": topic_i, "j": topic_j}
        missing = [f"--topic-{cam}" for cam, t in wanted.items() if not t]
        if missing:
            raise SourceError(f"{path}: name each camera's image topic with {' and '.join(missing)}; it holds:\n{_topic_listing(topics)}")
        for cam, topic in wanted.items():
            if topic not in topics:
                raise SourceError(f"{path}: --topic-{cam} {topic}: no such topic; it holds:\n{_topic_listing(topics)}")
            kind = _normal(topics[topic][0])
            if kind not in IMAGE_TYPES:
                raise SourceError(f"{path}: --topic-{cam} {topic}: type {topics[topic][0]}, expected one of {', '.join(IMAGE_TYPES)}")
        if topic_i == topic_j:
            raise SourceError(f"{path}: --topic-i and --topic-j name the same topic {topic_i}; expected one per camera")
        self.topics: dict[str, str] = {cam: str(wanted[cam]) for cam in CAMERAS}
        self.types = {cam: _normal(topics[t][0]) for cam, t in self.topics.items()}
        self.counts = {cam: topics[t][1] for cam, t in self.topics.items()}
        stamps: dict[str, list] = {cam: [] for cam in CAMERAS}
        self.bits: dict[str, int | None] = dict.fromkeys(CAMERAS)
        cam_of = {t: cam for cam, t in self.topics.items()}
        for topic, payload in self._messages():
            cam = cam_of[topic]
            try:
                t_ns = self._stamp(cam, payload)
                stamps[cam].append(t_ns if 0 <= t_ns <= MAX_T_NS else None)
            except _DECODE_ERRORS:
                stamps[cam].append(None)  # reported as the frame's status
            if self.bits[cam] is None and stamps[cam][-1] is not None:
                try:
                    self.bits[cam] = _image(self.types[cam], self._decode(cam, payload))[2]
                except _DECODE_ERRORS:
                    pass  # the second pass reports the message; a later one gives the bit depth
        self.slots, self.interval_s = pair_by_stamp(stamps, self.topics)
        self.counts = {cam: len(stamps[cam]) for cam in CAMERAS}

    def _messages(self) -> Iterator[tuple[str, object]]:
        """``(topic, payload)`` of the two topics' messages from the start, in the container's order."""
        raise NotImplementedError

    def _stamp(self, cam: str, payload) -> int:
        """A message's own stamp (ns)."""
        raise NotImplementedError

    def _decode(self, cam: str, payload):
        """A message decoded (a message object, or a dict for JSON)."""
        raise NotImplementedError

    def describe(self) -> SourceDescription:
        cameras = {
            cam: CameraDescription(f"{self.topics[cam]} ({self.types[cam]}, {self.counts[cam]} messages)", self.counts[cam], self.bits[cam])
            for cam in CAMERAS
        }
        pairs = sum(1 for s in self.slots if s.status == "ok")
        unpaired = {cam: sum(1 for s in self.slots if s.status == "unpaired" and cam in s.members) for cam in CAMERAS}
        return SourceDescription(self.kind, str(self.path), cameras, "header stamps", self.interval_s, pairs, unpaired, self.calibration)

    def frames(self) -> Iterator[Frame]:
        """Every slot in time order: pairs decoded, single frames with their status."""
        needed = {(cam, k): n for n, s in enumerate(self.slots) if s.status == "ok" for cam, k in s.members.items()}
        decoded: dict[int, dict] = {}
        sizes = SizeCheck(self.calibration)
        cam_of = {t: cam for cam, t in self.topics.items()}
        position = dict.fromkeys(CAMERAS, 0)
        nxt = 0
        for topic, payload in self._messages():
            cam = cam_of[topic]
            k = position[cam]
            position[cam] += 1
            n = needed.get((cam, k))
            if n is None:
                continue
            try:
                decoded.setdefault(n, {})[cam] = _image(self.types[cam], self._decode(cam, payload))
            except _DECODE_ERRORS as exc:
                decoded.setdefault(n, {})[cam] = f"{topic} message {k}: {exc}"
            while nxt < len(self.slots) and (self.slots[nxt].status != "ok" or len(decoded.get(nxt, ())) == 2):
                yield self._frame(nxt, decoded.pop(nxt, {}), sizes)
                nxt += 1
        while nxt < len(self.slots):  # the file ended before some messages of the first pass (it changed meanwhile)
            yield self._frame(nxt, decoded.pop(nxt, {}), sizes)
            nxt += 1

    def _frame(self, n: int, got: dict, sizes: SizeCheck) -> Frame:
        slot: Slot = self.slots[n]
        if slot.status != "ok":
            return Frame(n, slot.t_ns, status=slot.status, detail=slot.detail)
        for cam in CAMERAS:
            item = got.get(cam)
            if not isinstance(item, tuple):
                return Frame(n, slot.t_ns, status="unreadable_image", detail=item or f"{self.topics[cam]}: message {slot.members[cam]} not read")
        for cam in CAMERAS:
            wrong = sizes.problem(cam, got[cam][0])
            if wrong:
                return Frame(n, slot.t_ns, status="wrong_size", detail=f"{self.topics[cam]} message {slot.members[cam]}: {wrong}")
        return Frame(n, slot.t_ns, got["i"][0], got["j"][0], png_i=got["i"][1], png_j=got["j"][1])


class BagSource(_PairedTopics):
    """A rosbag2 folder (sqlite3 or MCAP storage) as a :class:`pipeline.sources.FrameSource` (see the module docstring).

    Parameters
    ----------
    path : path
        The bag's folder (with ``metadata.yaml``).
    topic_i, topic_j : str or None
        The cameras' image topics; None lists what the bag holds in the error.
    calibration : calibration.Calibration, optional
        Image sizes are checked against it.

    Raises
    ------
    SourceError
        If rosbags cannot open the bag, a topic is not named or not there, or
        is not an image type; the message lists the bag's topics.
    """

    kind = "rosbag2"

    def __init__(self, path, topic_i: str | None, topic_j: str | None, *, calibration=None):
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.rosbag2 import ReaderError
        from rosbags.typesys import Stores, get_typestore

        path = Path(path)
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        # rosbags takes metadata.yaml's fields as they come: a field of the wrong type fails later, in its own code
        damaged = (AnyReaderError, ReaderError, OSError, ValueError, KeyError, TypeError, AttributeError)
        try:
            self._reader.open()
        except damaged as exc:
            raise SourceError(f"{path}: rosbags cannot open the bag: {' '.join(str(exc).split())}") from None  # YAML's errors span lines
        self._open = True
        try:
            try:
                topics = {t: (info.msgtype or "?", info.msgcount, "cdr") for t, info in self._reader.topics.items()}
            except damaged as exc:
                raise SourceError(f"{path}: rosbags cannot list the bag's topics (metadata.yaml damaged?): {exc}") from None
            self._setup(path, topics, topic_i, topic_j, calibration)
        except BaseException:
            self.close()
            raise

    def _messages(self) -> Iterator[tuple[str, object]]:
        wanted = set(self.topics.values())
        connections = [c for c in self._reader.connections if c.topic in wanted]
        for connection, _, raw in self._reader.messages(connections=connections):
            yield connection.topic, (raw, connection.msgtype)

    def _stamp(self, cam: str, payload) -> int:
        return _cdr_stamp(payload[0])

    def _decode(self, cam: str, payload):
        raw, msgtype = payload
        return self._reader.deserialize(raw, msgtype)

    def close(self) -> None:
        if getattr(self, "_open", False):
            self._reader.close()
            self._open = False


class McapSource(_PairedTopics):
    """A plain MCAP file as a :class:`pipeline.sources.FrameSource`: ROS 2 (CDR), protobuf or JSON image messages.

    Parameters and errors as :class:`BagSource`, ``path`` being the ``.mcap`` file.
    """

    kind = "mcap"

    def __init__(self, path, topic_i: str | None, topic_j: str | None, *, calibration=None):
        from mcap.exceptions import McapError
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        path = Path(path)
        self._file = open(path, "rb")
        # (a MemoryError: mcap's reader reads a damaged length's worth at once)
        self._errors = (McapError, struct.error, ValueError, EOFError, MemoryError, zstandard.ZstdError)
        self._factories = [Ros2Decoders(), ProtobufDecoders()]
        self._decoders: dict = {}
        try:
            topics = self._topics()
            self._setup(path, topics, topic_i, topic_j, calibration)
        except SourceError:
            self.close()
            raise
        except self._errors as exc:
            self.close()
            raise SourceError(f"{path}: not a readable MCAP file: {exc}") from None
        except BaseException:
            self.close()
            raise

    def _topics(self) -> dict:
        """Topic -> (schema name, message count, encoding): from the summary, or by reading a file without a usable one."""
        from mcap.reader import FOOTER_SIZE, MAGIC_SIZE, make_reader

        try:
            # a file too short for a footer (cut right after its magic) would make the reader seek before its start
            short = self._file.seek(0, 2) < 2 * MAGIC_SIZE + FOOTER_SIZE
            self._file.seek(0)
            summary = None if short else make_reader(self._file).get_summary()
        except self._errors:
            summary = None  # no footer (an interrupted recording): read from the start instead
        self._seekable = summary is not None
        if summary is None:
            counts: dict = {}
            for schema, channel, _ in self._iter(None):
                c = counts.setdefault(channel.topic, [schema.name if schema is not None else "?", 0, channel.message_encoding])
                c[1] += 1
            if not counts:
                raise SourceError(f"{self._file.name}: not a readable MCAP file: no message could be read")
            return {t: (k, n, e) for t, (k, n, e) in counts.items()}
        stats = summary.statistics.channel_message_counts if summary.statistics is not None else {}
        return {
            ch.topic: (summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "?", stats.get(cid), ch.message_encoding)
            for cid, ch in summary.channels.items()
        }

    def _iter(self, topics: list[str] | None):
        """``(schema, channel, message)`` from the start, in log-time order; a damaged end stops it quietly (what came before is kept)."""
        from mcap.reader import NonSeekingReader, make_reader

        self._file.seek(0)
        try:
            if getattr(self, "_seekable", False):
                yield from make_reader(self._file).iter_messages(topics=topics, log_time_order=True)
            else:
                yield from NonSeekingReader(self._file).iter_messages(topics=topics, log_time_order=False)  # (True reads it all first)
        except self._errors:
            return

    def _messages(self) -> Iterator[tuple[str, object]]:
        for schema, channel, message in self._iter(list(self.topics.values())):
            yield channel.topic, (schema, channel, message)

    def _stamp(self, cam: str, payload) -> int:
        schema, channel, message = payload
        if channel.message_encoding == "cdr":
            return _cdr_stamp(message.data)
        return _message_stamp(self._decode(cam, payload))

    def _decode(self, cam: str, payload):
        schema, channel, message = payload
        if channel.message_encoding == "json":
            return json.loads(message.data)
        key = (channel.message_encoding, schema.id if schema is not None else None)
        if key not in self._decoders:
            decoder = None
            for factory in self._factories:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is not None:
                    break
            if decoder is None:
                raise ImageProblem(f"message encoding {channel.message_encoding!r} of schema {schema.name if schema else None!r} cannot be decoded")
            self._decoders[key] = decoder
        return self._decoders[key](message.data)

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

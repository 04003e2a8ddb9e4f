"""The MCAP file RunWriter writes record by record: read by the ``mcap`` package's readers, CRCs checked, and holding
the very messages foxglove-sdk's writer wrote for the same steps (the logs in ``data/``, written before)."""

import os
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest
from google.protobuf.json_format import MessageToDict
from google.protobuf.message import Message as ProtobufMessage
from mcap.reader import NonSeekingReader, SeekingReader

from microservo.errors import RunInterrupted
from pipeline.log import EncodedImage, RunWriter, open_run
from pipeline.loop import Step
from tests.pipeline.log.conftest import CALIBRATION, CONFIG, full_step

DATA = Path(__file__).with_name("data")
IMAGES = ("/cam_i/image", "/cam_j/image")
#: The metadata fields that differ from run to run (or between the versions writing the logs).
_VARYING = ("command", "created_utc")


def _write_like_the_data(name, path):
    """Write the steps of ``data/<name>`` as data/README.md says they were written, with today's RunWriter."""
    steps = [full_step(k) for k in range(6)]
    if name == "sdk-writer.mcap":
        with RunWriter(path, config=CONFIG, calibration=CALIBRATION,
                       attachments={"calibration.json": b'{"units": "um"}\n', "scenario.toml": b'name = "test"\n'},
                       metadata={"microservo.extra": {"key": "value"}}) as log:
            for k, step in enumerate(steps):
                log.write_step(step if k % 3 == 0 else step.without(IMAGES))
    else:
        with RunWriter(path, config=CONFIG, compression_level=0) as log:
            for step in steps[:3]:
                pixels = step.messages["/cam_i/image"]
                png = EncodedImage(pixels, cv2.imencode(".png", pixels)[1].tobytes())
                log.write_step(Step(step.frame, step.t_ns, {**step.messages, "/cam_i/image": png}))


def _records(path):
    """Every message as (topic, log time, publish time, sequence, channel id, message encoding, schema id, name, encoding,
    data, the message's bytes), the metadata and the attachments, read with mcap's indexed reader, CRCs checked."""
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        messages = [(c.topic, m.log_time, m.publish_time, m.sequence, c.id, c.message_encoding, s.id, s.name, s.encoding, s.data, m.data)
                    for s, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.log_time, a.create_time, a.data) for a in reader.iter_attachments()}
    return messages, metadata, attachments


def _same(a, b):
    """Equal values: arrays bit for bit, protobuf messages field by field (each reader has its own message classes)."""
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, ProtobufMessage):
        return MessageToDict(a) == MessageToDict(b)
    return a == b


@pytest.mark.parametrize("name", ["sdk-writer.mcap", "sdk-writer-png.mcap"])
def test_the_messages_are_the_ones_foxglove_sdk_wrote(tmp_path, name):
    path = tmp_path / name
    _write_like_the_data(name, path)
    before, before_metadata, before_attachments = _records(DATA / name)
    after, after_metadata, after_attachments = _records(path)
    assert len(after) == len(before) > 0
    for b, a in zip(before, after, strict=True):
        assert a == b, f"{b[0]} at {b[1]}: {a[:9]} != {b[:9]}"  # every field and the message's bytes
    for fields in (*before_metadata.values(), *after_metadata.values()):
        for key in [k for k in fields if k in _VARYING or k.startswith("version.")]:
            del fields[key]
    assert after_metadata == before_metadata
    assert after_attachments == before_attachments
    # and decoded by our reader: the same topics, times and values
    old, new = open_run(DATA / name), open_run(path)
    assert {t: (i.schema_name, i.count) for t, i in new.topics.items()} == {t: (i.schema_name, i.count) for t, i in old.topics.items()}
    for b, a in zip(old.messages(), new.messages(), strict=True):
        assert (a.topic, a.t_ns) == (b.topic, b.t_ns) and _same(a.message, b.message), (b.topic, b.t_ns)


def test_the_summary_and_every_crc_check_with_both_readers(full_log):
    path, steps = full_log
    with open(path, "rb") as f:
        seeking = SeekingReader(f, validate_crcs=True)
        summary = seeking.get_summary()
        indexed = [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in seeking.iter_messages()]
    with open(path, "rb") as f:  # the streaming reader checks every chunk's CRC and the data section's
        streamed = [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert streamed == indexed
    stats = summary.statistics
    assert stats.message_count == len(indexed) == sum(stats.channel_message_counts.values())
    assert (stats.message_start_time, stats.message_end_time) == (steps[0].t_ns, steps[-1].t_ns)
    assert (stats.channel_count, stats.schema_count, stats.attachment_count, stats.metadata_count) == (14, 9, 3, 1)
    assert stats.chunk_count == len(summary.chunk_indexes) == 3 * len(steps)
    with open(path, "rb") as f:
        data = f.read()
    for index in summary.chunk_indexes:  # each index points at its chunk and at its message index records
        assert data[index.chunk_start_offset] == 0x06
        assert all(data[offset] == 0x07 for offset in index.message_index_offsets.values())
    footer = len(data) - 8 - 29  # the footer record (opcode, length, summary_start, summary_offset_start, crc), the magic
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    assert data[footer] == 0x02 and data[summary_start - 13] == 0x0F  # the data end record (opcode, length, crc) before the summary


def test_a_damaged_chunk_fails_its_crc(full_log, tmp_path):
    path, _ = full_log
    with open(path, "rb") as f:
        index = SeekingReader(f).get_summary().chunk_indexes[1]  # step 0's image of camera i
    data = bytearray(path.read_bytes())
    data[index.chunk_start_offset + index.chunk_length - 10] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    run = open_run(damaged)
    assert len(list(run.messages(["/cam_i/image"]))) == 4  # the other steps' images
    assert any("damaged chunk" in p for p in run.problems)


def test_a_signal_during_a_step_is_raised_once_the_step_is_written(tmp_path):
    path = tmp_path / "signalled.mcap"
    steps = [full_step(k) for k in range(3)]
    with pytest.raises(RunInterrupted) as info:
        with RunWriter(path, config={}) as log:
            log.write_step(steps[0])
            write_chunk = log._mcap.write_chunk

            def signalled(chunk):  # SIGTERM arrives between the step's small chunk and its images
                write_chunk(chunk)
                os.kill(os.getpid(), signal.SIGTERM)

            log._mcap.write_chunk = signalled
            log.write_step(steps[1])
            log.write_step(steps[2])  # never reached
    assert info.value.signum == signal.SIGTERM
    run = open_run(path)
    assert run.salvage is None
    written = list(run.steps())
    assert [s.t_ns for s in written] == [steps[0].t_ns, steps[1].t_ns]
    assert set(written[1].messages) >= set(steps[1].messages)  # the whole step, images included

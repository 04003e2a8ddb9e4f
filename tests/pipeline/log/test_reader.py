"""Reading logs back: complete files, salvage of files without a footer, bad input."""

import json

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from microservo.errors import EmptyLogError, MissingTopicError, NotMcapError, TruncatedLogError, UnknownSchemaError
from pipeline.log import open_run
from pipeline.messages import PosesMessage


def test_complete_log_reads_back_as_written(full_log):
    path, steps = full_log
    run = open_run(path)
    assert run.salvage is None
    assert (run.start_ns, run.end_ns) == (steps[0].t_ns, steps[-1].t_ns)
    assert run.config["scenario"] == "test" and run.calibration["units"] == "um"
    assert set(run.attachments) == {"calibration.json", "scenario.toml", "microservo.foxglove-layout.json"}
    back = list(run.steps())
    assert [s.frame for s in back] == [s.frame for s in steps]
    for written, read in zip(steps, back):
        assert read.t_ns == written.t_ns
        for topic, message in written.messages.items():
            if isinstance(message, np.ndarray):
                np.testing.assert_array_equal(read.messages[topic], message)
            else:
                assert read.messages[topic] == message
        assert {"/scene", "/cam_i/annotations", "/cam_j/annotations"} <= set(read.messages)


def test_time_window_and_topics(full_log):
    path, steps = full_log
    run = open_run(path)
    got = list(run.messages(["/collision"], start_ns=steps[1].t_ns, end_ns=steps[3].t_ns))
    assert [m.t_ns for m in got] == [steps[1].t_ns, steps[2].t_ns]  # start inclusive, end exclusive
    assert {m.topic for m in got} == {"/collision"}


def _chunk_ends(path):
    """(start offset, end offset, message count) of each chunk of a complete file, by mcap's own index and chunk parser."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)  # past the opcode and length
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, sum(isinstance(r, Message) for r in records)))
    return out


def test_salvage_keeps_every_complete_chunk_at_any_cut(full_log, tmp_path):
    path, steps = full_log
    data = path.read_bytes()
    chunks = _chunk_ends(path)
    cut_file = tmp_path / "cut.mcap"
    for cut in range(chunks[0][1], len(data), 397):  # every 397 bytes from the end of the first chunk on
        cut_file.write_bytes(data[:cut])
        run = open_run(cut_file)
        complete = [(end, n) for _, end, n in chunks if end <= cut]
        assert run.salvage is not None and run.salvage.size == cut
        assert run.salvage.messages == sum(n for _, n in complete) == sum(t.count for t in run.topics.values())
        assert run.salvage.chunks == len(complete)
        assert complete[-1][0] <= run.salvage.stopped_at <= cut
        # the steps read are the first ones written, each message as written
        read = list(run.steps(["/collision", "/truth"]))
        assert len(read) >= len(complete) // 3  # a step: its small messages' chunk, then a chunk per image
        for got, written in zip(read, steps):
            assert got.messages["/truth"] == written.messages["/truth"]


def test_salvage_reports_where_and_why(full_log, tmp_path):
    path, steps = full_log
    data = path.read_bytes()
    # cut in the middle of the middle chunk (the metadata's time and command line make
    # the file's size vary from run to run, so a fixed fraction could land between records)
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    mid = chunks[len(chunks) // 2]
    at = mid.chunk_start_offset + mid.chunk_length // 2
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:at])
    run = open_run(cut)
    text = str(run.salvage)
    assert f"of {at}" in text and "runs past the end of the file" in text
    assert run.metadata["microservo"]["config"]  # metadata and attachments come before the data
    assert set(run.attachments) == {"calibration.json", "scenario.toml", "microservo.foxglove-layout.json"}


def test_damaged_chunk_is_skipped_and_the_rest_salvaged(full_log, tmp_path):
    path, steps = full_log
    data = bytearray(path.read_bytes())
    chunks = _chunk_ends(path)
    data[(chunks[4][0] + chunks[4][1]) // 2] ^= 0xFF  # a bit error in the middle of step 1's image of camera i
    data = data[: chunks[8][1]]  # and no footer: three steps' chunks
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    run = open_run(bad)
    assert run.salvage.messages == sum(n for k, (_, _, n) in enumerate(chunks[:9]) if k != 4)
    assert run.salvage.chunks == 8 and run.salvage.stopped_at == chunks[8][1]
    (problem,) = run.problems
    assert f"bad.mcap: chunk record at byte {chunks[4][0]} is damaged and was skipped: crc validation failed" in problem
    read = list(run.steps(["/truth", "/cam_i/image"]))
    assert [sorted(s.messages) for s in read] == [["/cam_i/image", "/truth"], ["/truth"], ["/cam_i/image", "/truth"]]
    np.testing.assert_array_equal(read[2].messages["/cam_i/image"], steps[2].messages["/cam_i/image"])


def test_a_channel_defined_in_a_damaged_chunk_is_named(full_log, tmp_path):
    path, _ = full_log
    data = bytearray(path.read_bytes())
    chunks = _chunk_ends(path)
    for k in (1, 2):  # step 0's images, a chunk each: where the image channels are defined
        data[(chunks[k][0] + chunks[k][1]) // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[: chunks[5][1]]))  # and step 1's
    run = open_run(bad)
    assert "/cam_i/image" not in run.topics and "/cam_j/image" not in run.topics and "/truth" in run.topics
    assert sum("messages on channel" in p and "its definition was in a damaged record" in p for p in run.problems) == 2


def test_not_mcap_empty_and_nothing_salvageable(tmp_path, full_log):
    text = tmp_path / "notes.mcap"
    text.write_text("t_ns,cam_i,cam_j\n")
    with pytest.raises(NotMcapError, match=r"notes.mcap: not an MCAP file: starts with b't_ns,cam'"):
        open_run(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(EmptyLogError, match=r"empty.mcap: empty file \(0 bytes\)"):
        open_run(empty)
    head = tmp_path / "head.mcap"
    head.write_bytes(full_log[0].read_bytes()[:300])
    with pytest.raises(TruncatedLogError, match=r"head.mcap: no valid footer and no complete message: stopped at byte \d+ of 300"):
        open_run(head)
    with pytest.raises(FileNotFoundError):
        open_run(tmp_path / "absent.mcap")


_TRUTH = PosesMessage(10, 0, {n: {"end_center_um": [0, 0, 0], "axis": [0, 0, 1], "diameter_um": 1.0, "status": "ok"} for n in "ab"})


def _truth_channel(w: Writer) -> int:
    """The ``/truth`` channel (its JSON Schema) registered on mcap's own writer."""
    poses = w.register_schema("microservo.PosesMessage", "jsonschema", json.dumps(PosesMessage.json_schema()).encode())
    return w.register_channel("/truth", "json", poses)


def _truth_json(k: int) -> dict:
    """Frame k's ``/truth`` (at t_ns 10 + k) as JSON."""
    return _TRUTH.to_json() | {"t_ns": 10 + k, "frame": k}


def _foreign_log(path, bad_json=False):
    """A log written with mcap's own writer: a topic of an unknown schema, and /truth messages."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        other = w.register_schema("acme.Thing", "jsonschema", b"{}")
        c_other = w.register_channel("/acme/thing", "json", other)
        c_truth = _truth_channel(w)
        for k in range(3):
            d = _truth_json(k)
            if bad_json and k == 1:
                del d["objects"]["b"]["axis"]
            w.add_message(c_truth, 10 + k, json.dumps(d).encode(), 10 + k)
            w.add_message(c_other, 10 + k, b'{"x": 1}', 10 + k)
        w.finish()


def test_unknown_schema_is_skipped_and_named_when_asked_for(tmp_path):
    path = tmp_path / "foreign.mcap"
    _foreign_log(path)
    run = open_run(path)
    assert run.decodable_topics() == ["/truth"]
    assert [m.topic for m in run.messages()] == ["/truth"] * 3
    with pytest.raises(UnknownSchemaError, match=r"foreign.mcap: topic '/acme/thing' has schema 'acme.Thing'"):
        list(run.messages(["/acme/thing"]))
    with pytest.raises(MissingTopicError, match=r"foreign.mcap: no topic '/collision' \(the log has /acme/thing, /truth\)"):
        list(run.messages(["/collision"]))


def test_a_bad_message_is_skipped_and_reported_the_rest_kept(tmp_path):
    path = tmp_path / "badmsg.mcap"
    _foreign_log(path, bad_json=True)
    run = open_run(path)
    frames = [m.message.frame for m in run.messages(["/truth"])]
    assert frames == [0, 2]
    (problem,) = run.problems
    assert "badmsg.mcap: /truth at log time 11 ns skipped: /truth.objects.b.axis: expected a value when status is 'ok', found no value" in problem


def test_damaged_chunk_in_a_complete_file_is_reported_and_read_past(full_log, tmp_path):
    path, steps = full_log
    data = bytearray(path.read_bytes())
    start, end, _ = _chunk_ends(path)[3]  # step 1's small messages
    data[(start + end) // 2] ^= 0xFF  # the footer and summary stay intact
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    run = open_run(bad)
    assert run.salvage is None
    read = list(run.steps(["/truth", "/cam_j/image"]))
    assert [s.frame for s in read if "/truth" in s.messages] == [0, 2, 3, 4]
    assert all("/cam_j/image" in s.messages for s in read)  # every image chunk, before and after the damage
    assert len(read) == len(steps)
    assert any("damaged chunk" in p for p in run.problems)
    assert any(f"chunk record at byte {start} is damaged and was skipped" in p for p in run.problems)


def test_a_damaged_first_chunk_of_a_complete_file_loses_only_its_messages(full_log, tmp_path):
    path, steps = full_log
    data = bytearray(path.read_bytes())
    chunks = _chunk_ends(path)
    data[(chunks[0][0] + chunks[0][1]) // 2] ^= 0xFF  # step 0's small messages: where their channels are first defined
    bad = tmp_path / "first.mcap"
    bad.write_bytes(bytes(data))
    run = open_run(bad)
    assert run.salvage is None
    # the summary defines every channel: the later chunks' messages are all read
    assert [m.message.frame for m in run.messages(["/truth"])] == [1, 2, 3, 4]
    assert not any("its definition was in a damaged record" in p for p in run.problems)


def test_a_protobuf_schema_that_does_not_load_is_named_and_the_rest_kept(tmp_path):
    path = tmp_path / "schema.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        damaged = w.register_schema("foxglove.SceneUpdate", "protobuf", b"\x0a\x03abc\x12")  # a descriptor set cut short
        c_scene, c_truth = w.register_channel("/scene", "protobuf", damaged), _truth_channel(w)
        for k in range(2):
            w.add_message(c_scene, 10 + k, b"", 10 + k)
            w.add_message(c_truth, 10 + k, json.dumps(_truth_json(k)).encode(), 10 + k)
        w.finish()
    run = open_run(path)
    assert [m.topic for m in run.messages()] == ["/truth", "/truth"]
    assert len(run.problems) == 2 and all("topic '/scene': schema 'foxglove.SceneUpdate' does not load (damaged?)" in p for p in run.problems)


@pytest.mark.parametrize("cut", [8, 16])
def test_a_log_cut_within_its_first_bytes_is_named(tmp_path, cut):
    # a writer killed right after its magic (or one whose header was cut) leaves a file that ends in the magic too:
    # mcap's summary reader seeked before the file's start and the error was "[Errno 22] Invalid argument", naming nothing
    path = tmp_path / "cut.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    data = path.read_bytes()
    path.write_bytes(data[:8] * (cut // 8))
    with pytest.raises(TruncatedLogError, match=rf"cut.mcap: no valid footer and no complete message: stopped at byte \d+ of {cut}"):
        open_run(path)


def test_a_damaged_attachment_of_a_complete_file_costs_no_message(tmp_path):
    # a complete log whose first bytes after the header (the calibration attachment) were zeroed: the summary read gave
    # up and the record-by-record pass stopped at the zeros, so every intact message was lost (exit 2)
    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_attachment(0, 0, "calibration.json", "application/json", b"{}" * 100)
        channel = _truth_channel(w)
        for k in range(3):
            w.add_message(channel, 10 + k, json.dumps(_truth_json(k)).encode(), 10 + k)
        w.finish()
    with open(path, "rb") as f:
        index = make_reader(f).get_summary().attachment_indexes[0]
    data = bytearray(path.read_bytes())
    data[index.offset : index.offset + index.length] = bytes(index.length)
    path.write_bytes(bytes(data))
    run = open_run(path)
    assert [m.message.frame for m in run.messages(["/truth"])] == [0, 1, 2] and run.attachments == {}
    assert any("attachment record damaged" in p for p in run.problems)


def test_a_chunk_whose_data_length_is_damaged_costs_that_chunk_alone(tmp_path):
    # a bit flip in a chunk's records length (2^58 bytes): mcap's indexed reader read that many bytes at once and the
    # MemoryError ended export with a traceback
    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=64)  # a chunk per message
        w.start()
        channel = _truth_channel(w)
        for k in range(5):
            w.add_message(channel, 10 + k, json.dumps(_truth_json(k)).encode(), 10 + k)
        w.finish()
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(path.read_bytes())
    third = chunks[2]
    field = third.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(third.compression)  # the records' length (MCAP spec, Chunk)
    data[field : field + 8] = (2**58).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    run = open_run(path)
    frames = [m.message.frame for m in run.messages(["/truth"])]
    assert frames == [0, 1, 3, 4] and any("damaged chunk" in p for p in run.problems)

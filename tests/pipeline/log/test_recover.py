"""``microservo recover``: a killed or damaged log rewritten as a complete, indexed log, read back by the plain ``mcap`` reader."""

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import SeekingReader

from pipeline.log import open_run, recover


def _indexed(path):
    """Everything the ``mcap`` package's indexed reader finds through the summary: refuses a file without one."""
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, f"{path}: no summary or chunk index"
        messages = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for _, c, m in reader.iter_messages()]
        schemas = {(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        channels = {(c.topic, c.message_encoding, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    return messages, schemas, channels, metadata, attachments, counts, summary.statistics.message_count


@pytest.mark.parametrize("fraction", [0.35, 0.6, 0.9, 0.999])
def test_a_truncated_log_becomes_an_indexed_one_with_every_salvaged_message(full_log, tmp_path, fraction):
    path, _ = full_log
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises((McapError, AssertionError)):
        _indexed(cut)  # what a killed run leaves: the indexed reader has nothing to go by
    fixed = tmp_path / "fixed.mcap"
    result = recover(cut, fixed)
    messages, schemas, channels, metadata, attachments, counts, total = _indexed(fixed)
    salvaged = open_run(cut).salvage
    assert (result.messages, result.complete, total) == (salvaged.messages, False, salvaged.messages)
    original = _indexed(path)
    assert messages == original[0][: len(messages)]  # the same records, bytes, times and sequence numbers, in order
    assert schemas <= original[1] and channels == {c for c in original[2] if c[0] in counts}
    assert metadata == original[3] and attachments == original[4]  # the run configuration, time base, layout, files
    assert sum(counts.values()) == total == len(messages)


def test_a_damaged_chunk_is_skipped_and_named(full_log, tmp_path):
    path, steps = full_log
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    middle = chunks[4].chunk_start_offset + chunks[4].chunk_length // 2  # step 1's image of camera i
    data[middle] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    result = recover(bad, tmp_path / "fixed.mcap")
    (problem,) = result.damaged
    assert f"chunk record at byte {chunks[4].chunk_start_offset} is damaged and was skipped" in problem
    run = open_run(tmp_path / "fixed.mcap")
    assert run.salvage is None
    images = [m.t_ns for m in run.messages(["/cam_i/image"])]
    assert images == [steps[k].t_ns for k in (0, 2, 3, 4)]  # all but the damaged step's images
    np.testing.assert_array_equal(next(iter(run.steps(["/cam_i/image"], start_ns=steps[2].t_ns))).messages["/cam_i/image"],
                                  steps[2].messages["/cam_i/image"])


def test_a_complete_log_is_copied_whole(full_log, tmp_path):
    path, _ = full_log
    result = recover(path, tmp_path / "copy.mcap")
    assert result.complete and not result.damaged
    assert _indexed(tmp_path / "copy.mcap")[:5] == _indexed(path)[:5]


def test_the_command(run_cli, full_log, tmp_path):
    path, _ = full_log
    data = path.read_bytes()
    with open(path, "rb") as f:  # the middle chunk, by mcap's own index: the cut lands inside a chunk record
        chunks = sorted(SeekingReader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: middle.chunk_start_offset + middle.chunk_length // 2])
    code, out, err = run_cli("replay", cut)
    assert code == 0 and "`microservo recover" in out and "--out FIXED.mcap` writes it as a complete, indexed log" in out
    code, out, err = run_cli("recover", cut, "--out", tmp_path / "fixed.mcap")
    assert code == 0 and err == ""
    assert out.startswith("recovered ") and "killed.mcap had no valid footer: read " in out and "runs past the end of the file" in out
    code, out, _ = run_cli("replay", tmp_path / "fixed.mcap")
    assert code == 0 and ": complete, " in out
    code, _, err = run_cli("recover", cut, "--out", tmp_path / "fixed.mcap")
    assert code == 2 and "fixed.mcap: exists; pass --force to replace it" in err
    code, _, err = run_cli("recover", cut, "--out", cut, "--force")
    assert code == 2 and "expected a new file, not the log being recovered" in err
    text = tmp_path / "notes.mcap"
    text.write_text("t_ns,cam_i,cam_j\n")
    code, _, err = run_cli("recover", text, "--out", tmp_path / "x.mcap")
    assert code == 2 and "notes.mcap: not an MCAP file" in err and not (tmp_path / "x.mcap").exists()
    assert not list(tmp_path.glob("*.partial"))


def test_a_complete_log_whose_first_records_are_zeroed_keeps_every_intact_record(full_log, tmp_path):
    # zeros over the attachments after the header (a disk's lost block): read as records, they ended the pass at the
    # first of them, and recover wrote 0 messages of a log whose every chunk was intact
    path, _ = full_log
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    first = min(a.offset for a in summary.attachment_indexes)
    second = min(a.offset for a in summary.attachment_indexes if a.offset > first)
    data[first:second] = bytes(second - first)
    bad = tmp_path / "zeroed.mcap"
    bad.write_bytes(bytes(data))
    result = recover(bad, tmp_path / "fixed.mcap")
    fixed, original = _indexed(tmp_path / "fixed.mcap"), _indexed(path)
    assert result.messages == original[6] and fixed[0] == original[0]  # every message, bytes, times and sequence numbers
    lost = {name for name in original[4] if name not in fixed[4]}
    assert len(lost) == 1 and fixed[3] == original[3]  # the zeroed attachment alone is gone; the metadata are whole
    (problem,) = result.damaged
    assert f"bytes {first} to {second} are damaged" in problem

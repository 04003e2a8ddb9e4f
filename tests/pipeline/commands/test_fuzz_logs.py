"""Fuzzing run logs handed to ``replay`` (summary, ``--step``, ``--rerun-from``), ``export``, ``report`` and ``recover``.

The logs are the ones ``servo --geometry-only`` and ``process`` write
(conftest's ``run_logs``), cut at every chunk boundary and at seeded random
bytes, with bits flipped inside chunks and anywhere, and foreign logs with
schemas microservo does not decode.  What must survive is counted with
mcap's own chunk parser: every message of a chunk the damage left whole.
"""

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from pipeline.messages import PosesMessage

from .fuzzing import bit_flipped, outcome, truncated

#: log kind -> the JSON topic whose messages export writes, one row each
EXPORTED = {"geometry": "/collision", "process": "/pose/raw"}


def chunks_of(path):
    """(start, end, {topic: messages}) of each chunk of a complete log, by mcap's own index and chunk parser."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)  # past the opcode and the record length
            counts: dict = {}
            for r in breakup_chunk(Chunk.read(ReadDataStream(f))):
                if isinstance(r, Message):
                    counts[topics[r.channel_id]] = counts.get(topics[r.channel_id], 0) + 1
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, counts))
    return out


def exported_rows(run_cli, kind, log, tmp: Path, how: str) -> int | None:
    """``export --topic T --csv`` on ``log``: the rows written (None on exit 2)."""
    csv = tmp / "out.csv"
    code = outcome("export", how, run_cli("export", log, "--topic", EXPORTED[kind], "--csv", csv), log.name)
    return int(csv.read_text().count("\n") - 1) if code == 0 else None


def every_reader(run_cli, kind, log, tmp: Path, how: str, heavy: bool = False) -> None:
    """``replay`` (summary and ``--step``), ``recover``, and with ``heavy`` ``replay --rerun-from`` and ``report``, through the oracle."""
    outcome("replay", how, run_cli("replay", log), log.name)
    outcome("replay --step", how, run_cli("replay", log, "--step"), log.name)
    outcome("recover", how, run_cli("recover", log, "--out", tmp / "fixed.mcap", "--force"), log.name)
    if heavy:
        outcome("replay --rerun-from", how, run_cli("replay", log, "--rerun-from", "track", "--diff"), log.name, also=(1,))
        if kind == "geometry":
            outcome("report", how, run_cli("report", log, "--out", tmp / "report"), log.name)


def check_cuts(run_cli, run_logs, kind: str, cuts: list[int], how: str) -> None:
    """The log cut at each offset: export keeps every message of the chunks that end before the cut; every reader passes."""
    path = run_logs(kind)
    data = path.read_bytes()
    chunks = chunks_of(path)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cut = tmp / "cut.mcap"
        for n, at in enumerate(cuts):
            cut.write_bytes(data[:at])
            whole = sum(c.get(EXPORTED[kind], 0) for _, end, c in chunks if end <= at)
            assert exported_rows(run_cli, kind, cut, tmp, how) == (whole if whole else None), at
            every_reader(run_cli, kind, cut, tmp, how, heavy=n % 25 == 1)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["geometry", "process"])
def test_cut_at_every_chunk_boundary_keeps_every_whole_chunk(run_cli, run_logs, kind):
    # before each chunk, right after it, one byte into the next record
    cuts = [at for start, end, _ in chunks_of(run_logs(kind)) for at in (start, end, end + 1)]
    check_cuts(run_cli, run_logs, kind, cuts, "cut at a chunk boundary")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["geometry", "process"])
def test_cut_at_random_bytes(run_cli, run_logs, kind):
    size = run_logs(kind).stat().st_size
    check_cuts(run_cli, run_logs, kind, [int(at) for at in np.random.default_rng(11).integers(0, size, 40)], "cut at a random byte")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["geometry", "process"])
def test_bit_flips_inside_chunks_lose_only_their_chunk(run_cli, run_logs, kind):
    path = run_logs(kind)
    data = path.read_bytes()
    chunks = chunks_of(path)
    rng = np.random.default_rng(12)
    topic = EXPORTED[kind]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bad = tmp / "flipped.mcap"
        for n in range(40):
            hit = sorted(set(int(k) for k in rng.integers(0, len(chunks), int(rng.integers(1, 4)))))
            damaged = data
            for k in hit:
                start, end, _ = chunks[k]
                damaged = bit_flipped(damaged, rng, flips=int(rng.integers(1, 4)), start=start, end=end)
            bad.write_bytes(damaged)
            kept = sum(c.get(topic, 0) for k, (_, _, c) in enumerate(chunks) if k not in hit)
            rows = exported_rows(run_cli, kind, bad, tmp, "bit flips inside chunks")
            # a flip in a chunk's header fields (times, sizes) may spare its records, so more may survive, never fewer
            assert rows is None and kept == 0 or kept <= rows <= kept + sum(chunks[k][2].get(topic, 0) for k in hit), hit
            every_reader(run_cli, kind, bad, tmp, "bit flips inside chunks", heavy=n % 10 == 0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["geometry", "process"])
def test_bit_flips_anywhere_and_random_cuts_of_flipped_logs(run_cli, run_logs, kind):
    data = run_logs(kind).read_bytes()
    rng = np.random.default_rng(13)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bad = tmp / "flipped.mcap"
        for n in range(40):
            damaged = bit_flipped(data, rng, flips=int(rng.integers(1, 6)))
            bad.write_bytes(truncated(damaged, rng) if n % 2 else damaged)
            exported_rows(run_cli, kind, bad, tmp, "bit flips anywhere")
            every_reader(run_cli, kind, bad, tmp, "bit flips anywhere", heavy=n % 10 == 0)


def foreign_log(path: Path, variant: str) -> int:
    """A log of mcap's own writer with a /truth topic that decodes and one topic microservo does not; the /truth messages written."""
    truth = PosesMessage(10, 0, {n: {"end_center_um": [0, 0, 0], "axis": [0, 0, 1], "diameter_um": 1.0, "status": "ok"} for n in "ab"})
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        poses = w.register_schema("microservo.PosesMessage", "jsonschema", json.dumps(PosesMessage.json_schema()).encode())
        other = {"unknown schema": ("acme.Thing", "jsonschema", "json"), "ros2 schema": ("sensor_msgs/msg/Image", "ros2msg", "cdr"),
                 "protobuf schema": ("acme.Proto", "protobuf", "protobuf"), "no schema": None,
                 "our topic, other schema": ("acme.Collision", "jsonschema", "json"),
                 "our schema, other encoding": ("microservo.CollisionMessage", "jsonschema", "cbor")}[variant]
        topic = "/collision" if variant.startswith("our") else "/acme/thing"
        sid = 0 if other is None else w.register_schema(other[0], other[1], b"{}")
        c_other = w.register_channel(topic, "json" if other is None else other[2], sid)
        c_truth = w.register_channel("/truth", "json", poses)
        for k in range(3):
            w.add_message(c_truth, 10 + k, json.dumps(truth.to_json() | {"t_ns": 10 + k, "frame": k}).encode(), 10 + k)
            w.add_message(c_other, 10 + k, b'{"x": 1}', 10 + k)
        w.finish()
    return 3


@pytest.mark.parametrize("variant", ["unknown schema", "ros2 schema", "protobuf schema", "no schema", "our topic, other schema",
                                     "our schema, other encoding"])
def test_unknown_schemas_are_skipped_and_the_rest_kept(run_cli, tmp_path, variant):
    log = tmp_path / "foreign.mcap"
    written = foreign_log(log, variant)
    code = outcome("export", "unknown schemas", run_cli("export", log, "--topic", "/truth", "--csv", tmp_path / "t.csv"), log.name)
    assert code == 0 and (tmp_path / "t.csv").read_text().count("\n") - 1 == written
    code, out, err = run_cli("replay", log)
    assert outcome("replay", "unknown schemas", (code, out, err), log.name) == 0
    assert "/truth" in out and "(not decoded)" in out
    outcome("replay --step", "unknown schemas", run_cli("replay", log, "--step"), log.name)
    outcome("recover", "unknown schemas", run_cli("recover", log, "--out", tmp_path / "fixed.mcap"), log.name)
    outcome("report", "unknown schemas", run_cli("report", log, "--out", tmp_path / "report"), log.name)
    outcome("replay --rerun-from", "unknown schemas", run_cli("replay", log, "--rerun-from", "track", "--diff"), log.name, also=(1,))

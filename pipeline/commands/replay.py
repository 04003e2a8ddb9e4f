"""``microservo replay RUN.mcap``: inspect, step through, serve or re-run a run log.

Modes (one at a time):

* default: a summary — topics with schema, encoding and count; frames and
  time range; the frames in contact; each stage's status counts;
* ``--step``: frame by frame, printing every message of each step; waits for
  Enter between frames when stdin is a terminal, prints straight through otherwise;
* ``--serve [--rate R] [--port P]``: a Foxglove WebSocket server on
  127.0.0.1 playing the log with playback controls (play, pause, speed, seek);
* ``--rerun-from STAGE {--out NEW.mcap, --diff}``: today's stages from STAGE
  on, fed with the log's messages; ``--out`` writes the re-run as a new log,
  ``--diff`` lists the frames and fields where the re-run differs from the log
  (tolerances in :mod:`pipeline.log._replay`); ``--set STAGE.KEY=VALUE``
  changes a stage parameter of the logged configuration first (a sub-table's
  key as ``STAGE.TABLE.KEY``: ``extract.measure.search_px``).  What a stage
  reads from the previous step is the logged previous step (open loop); a
  stage that cannot run at a frame (extract where the log holds no images)
  keeps its logged output there, and the command says at how many.

``--topics`` and ``--start`` / ``--end`` (seconds from the first message)
restrict every mode.  Exit codes: 0; 1 when ``--diff`` finds differences;
2 when the log is unusable (salvaged data is used, with a warning).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

HELP = "summarise, step through, serve (Foxglove) or re-run a run log (.mcap)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="RUN.mcap", help="the run log")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    parser.add_argument("--start", type=float, metavar="SEC", help="start this many seconds after the first message")
    parser.add_argument("--end", type=float, metavar="SEC", help="end this many seconds after the first message (inclusive)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--step", action="store_true", help="advance frame by frame, printing each stage's output")
    mode.add_argument("--serve", action="store_true", help="serve the log to the Foxglove app over WebSocket (127.0.0.1)")
    mode.add_argument("--rerun-from", metavar="STAGE", help="re-run today's stages from STAGE on the logged inputs")
    parser.add_argument("--rate", type=float, metavar="R", help="with --serve: playback speed factor (default 1)")
    parser.add_argument("--port", type=int, default=8765, help="with --serve: port (default 8765, 0 = any free port)")
    parser.add_argument("--out", metavar="NEW.mcap", help="with --rerun-from: write the re-run as a new log")
    parser.add_argument("--force", action="store_true", help="with --out: replace an existing file")
    parser.add_argument("--diff", action="store_true", help="with --rerun-from: list frames and fields that differ from the log")
    parser.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=VALUE",
                        help="with --rerun-from: change a stage parameter of the logged configuration (repeatable)")


def run(args) -> int:
    from pipeline.log import open_run

    _check_combination(args)
    run_log = open_run(args.log)
    if run_log.salvage is not None:
        _warn(f"{run_log.path}: {run_log.salvage}")
    start_ns, end_ns = _window(run_log, args.start, args.end)
    try:
        if args.rerun_from:
            return _rerun(run_log, args, start_ns, end_ns)
        topics = _select_topics(run_log, args.topics)
        if args.step:
            return _step(run_log, topics, start_ns, end_ns)
        if args.serve:
            return _serve(run_log, topics, start_ns, end_ns, args.rate or 1.0, args.port)
        return _summary(run_log, topics, start_ns, end_ns, restricted=args.topics is not None)
    finally:
        for problem in run_log.problems:
            _warn(problem)


def _check_combination(args) -> None:
    if args.rate is not None and not args.serve:
        raise ValueError("--rate: only with --serve")
    if args.rate is not None and not args.rate > 0:
        raise ValueError(f"--rate: expected a speed factor > 0, got {args.rate}")
    if (args.out or args.diff or args.set or args.force) and not args.rerun_from:
        raise ValueError("--out, --diff, --set and --force: only with --rerun-from")
    if args.rerun_from and not (args.out or args.diff):
        raise ValueError("--rerun-from: expected --out NEW.mcap and/or --diff")
    if args.rerun_from and args.topics:
        raise ValueError("--topics: not with --rerun-from (the stages choose their inputs)")


def _warn(text: str) -> None:
    print(f"microservo replay: warning: {text}", file=sys.stderr)


def _window(run_log, start_s: float | None, end_s: float | None) -> tuple[int | None, int | None]:
    """Absolute [start_ns, end_ns) of a window given in seconds from the first message."""
    start_ns = None if start_s is None else run_log.start_ns + round(start_s * 1e9)
    end_ns = None if end_s is None else run_log.start_ns + round(end_s * 1e9) + 1
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise ValueError(f"--end: expected a time after --start ({start_s} s), got {end_s} s")
    return start_ns, end_ns


def _select_topics(run_log, requested: list[str] | None) -> list[str]:
    """The requested topics that the log has and microservo decodes (warning about the others)."""
    from microservo.errors import LogError

    if requested is None:
        decodable = run_log.decodable_topics()
        for name, info in run_log.topics.items():
            if name not in decodable:
                _warn(f"{run_log.path}: topic {name!r} has schema {info.schema_name!r}, which microservo does not decode; skipped")
        return decodable
    usable, last_error = [], None
    for name in dict.fromkeys(requested):
        try:
            usable += run_log.check_topics([name])
        except LogError as exc:
            _warn(str(exc))
            last_error = exc
    if not usable:
        raise last_error
    return usable


def _seconds(run_log, t_ns: int) -> str:
    return f"{(t_ns - run_log.start_ns) / 1e9:.3f} s"


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------


def _summary(run_log, topics: list[str], start_ns, end_ns, *, restricted: bool) -> int:
    from pipeline.log import TOPICS
    from pipeline.messages import CollisionMessage

    state = "complete" if run_log.salvage is None else "salvaged (no valid footer)"
    total = sum(t.count for t in run_log.topics.values())
    print(f"{run_log.path}: {state}, {total} messages, {_seconds(run_log, run_log.end_ns)} long "
          f"(t_ns {run_log.start_ns} .. {run_log.end_ns})")
    if run_log.salvage is not None:
        print(f"  not indexed: `microservo recover {run_log.path} --out FIXED.mcap` writes it as a complete, indexed log "
              "for viewers and indexed readers")
    shown = [run_log.topics[t] for t in topics] if restricted else list(run_log.topics.values())
    width = max(len(t.name) for t in shown)
    decodable = run_log.decodable_topics()
    print("topics (whole file):")
    for t in shown:
        note = "" if t.name in decodable else "  (not decoded)"
        print(f"  {t.name:<{width}}  {t.schema_name:<28} {t.message_encoding:<9} {t.count:>7}{note}")
    json_topics = [t for t in topics if TOPICS.get(t) is not None and TOPICS[t].record is not None]
    if not json_topics:
        return 0
    frames, contact, status = set(), [], {}
    for logged in run_log.messages(json_topics, start_ns, end_ns):
        m = logged.message
        frames.add(m.frame)
        if isinstance(m, CollisionMessage) and m.contact:
            contact.append(m.frame)
        for key, word in _statuses(logged.topic, m):
            status.setdefault(key, Counter())[word] += 1
    window = "" if start_ns is None and end_ns is None else " in the window"
    if frames:
        print(f"frames{window}: {len(frames)} ({min(frames)} .. {max(frames)})")
    if "/collision" in json_topics:
        print(f"frames in contact (/collision): {len(contact)}{': ' + _ranges(contact) if contact else ''}")
    if status:
        print("status counts:")
        width = max(len(k) for k in status)
        for key, counts in status.items():
            print(f"  {key:<{width}}  " + ", ".join(f"{word} {n}" for word, n in counts.most_common()))
    return 0


def _statuses(topic: str, m):
    """``(key, status word)`` pairs of one JSON message: per object for poses and features, the mode of control."""
    from pipeline.messages import ControlMessage

    if isinstance(m, ControlMessage):
        yield f"{topic} mode", m.mode
        return
    objects = getattr(m, "objects", None)
    if objects is not None:
        for name, item in objects.items():
            yield f"{topic} {name}", item.status
    elif hasattr(m, "status"):
        yield topic, m.status


def _ranges(frames: list[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    frames = sorted(set(frames))
    spans, first, prev = [], frames[0], frames[0]
    for cur in frames[1:]:
        if cur != prev + 1:
            spans.append((first, prev))
            first = cur
        prev = cur
    spans.append((first, prev))
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


# ---------------------------------------------------------------------------
# Step
# ---------------------------------------------------------------------------


def _step(run_log, topics: list[str], start_ns, end_ns) -> int:
    import numpy as np

    from pipeline.messages import Record

    interactive = sys.stdin.isatty()
    for step in run_log.steps(topics, start_ns, end_ns):
        print(f"frame {step.frame}  t = {_seconds(run_log, step.t_ns)}  (t_ns {step.t_ns})")
        for topic, m in step.messages.items():
            if isinstance(m, Record):
                text = json.dumps(m.to_json(), separators=(", ", ": "))
            elif isinstance(m, np.ndarray):
                text = f"image {m.shape[1]}x{m.shape[0]} {m.dtype}, min {m.min()}, mean {m.mean():.1f}, max {m.max()}"
            else:
                parts = (f"{len(getattr(m, f))} {f}" for f in ("entities", "points", "circles", "texts") if hasattr(m, f))
                text = f"{type(m).__name__}: " + ", ".join(parts)
            print(f"  {topic}  {text}")
        if interactive:
            try:
                if input("[Enter] next frame, q quits: ").strip().lower() == "q":
                    break
            except EOFError:
                break
    return 0


# ---------------------------------------------------------------------------
# Serve
# ---------------------------------------------------------------------------


def _serve(run_log, topics: list[str], start_ns, end_ns, rate: float, port: int) -> int:
    import foxglove
    from foxglove.websocket import Capability

    from pipeline.log._serve import Player

    first = run_log.start_ns if start_ns is None else start_ns
    last = run_log.end_ns if end_ns is None else end_ns - 1
    player = Player(run_log, topics, first, last, rate)
    server = foxglove.start_server(
        name=f"microservo replay {run_log.path.name}",
        host="127.0.0.1",
        port=port,
        capabilities=[Capability.Time, Capability.PlaybackControl],
        server_listener=player,
        playback_time_range=player.time_range,
        context=player.context,
    )
    print(f"serving {run_log.path} on ws://127.0.0.1:{server.port} (open it in the Foxglove app: Open connection); Ctrl-C stops", flush=True)
    try:
        player.play(server)
    finally:
        server.stop()
    return 0


# ---------------------------------------------------------------------------
# Re-run and diff
# ---------------------------------------------------------------------------


def _rerun(run_log, args, start_ns, end_ns) -> int:
    from pathlib import Path

    from pipeline.log._replay import ATOL, RTOL, rerun
    from pipeline.loop import effective_config, stage

    stage(args.rerun_from)
    config = run_log.config  # parsed from the metadata afresh: ours to edit
    for item in args.set:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if not (section and name and _):
            raise ValueError(f"--set: expected STAGE.KEY=VALUE, got {item!r}")
        stage(section)  # a stage's parameters only (the source and the plant are not re-run)
        table = config.setdefault(section, {})
        *path, leaf = name.split(".")  # a sub-table's key: extract.measure.search_px
        for part in path:
            table = table.setdefault(part, {})
        table[leaf] = _parse_value(value)
    config = effective_config(config)
    out = Path(args.out) if args.out else None
    result = rerun(
        run_log,
        args.rerun_from,
        config=config,
        out=out,
        overwrite=args.force,
        start_ns=start_ns,
        end_ns=end_ns,
        compare=args.diff,
        note={"set": json.dumps(args.set)},
    )
    if out is not None:
        print(f"re-ran from {args.rerun_from}: wrote {out}")
    for name, count in result.not_rerun.items():
        if count:
            print(f"  stage {name}: {count} of {result.steps} frames not re-run (none of its inputs in the log there: its logged outputs kept)")
    if not args.diff:
        return 0
    print(f"diff of the re-run from {args.rerun_from} against the log (numbers equal within {ATOL:g} + {RTOL:g}*|logged|, everything else exactly):")
    if not result.differences:
        print("  no differences")
        return 0
    by_stage: dict[tuple[str, str], list] = {}
    for d in result.differences:
        by_stage.setdefault((d.stage, d.topic), []).append(d)
    for (name, topic), frames in by_stage.items():
        print(f"  stage {name} ({topic}): {len(frames)} frames differ: {_ranges([d.frame for d in frames])}")
        for d in frames:
            fields = "; ".join(f"{f.path} {_show(f.logged)} -> {_show(f.rerun)}" for f in d.fields)
            print(f"    frame {d.frame} (t = {_seconds(run_log, d.t_ns)}): {fields}")
    return 1


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _show(value) -> str:
    from pipeline.log import ABSENT

    if value == ABSENT:
        return value
    return json.dumps(value) if value is None or isinstance(value, (bool, str)) else repr(value)

"""``microservo export RUN.mcap``: write a run log's messages as CSV.

``--csv poses.csv`` writes DESIGN.md's poses.csv from ``/pose/filtered`` (the
smoothed values) and ``/pose/raw`` (the ``raw_*`` columns and the status);
``--topic T --csv F`` writes any JSON topic, one row per message and one
column per field (Foxglove-style paths such as ``objects.a.end_center_um[0]``).
``--layout FILE`` writes the Foxglove layout of run logs (the one attached to
every log written today), the file the app's *Import layout* takes.
"""

from __future__ import annotations

import argparse
import sys

HELP = "export a run log as CSV (poses.csv, or any JSON topic flattened to columns) and its Foxglove layout"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="RUN.mcap", help="the run log")
    parser.add_argument("--csv", metavar="FILE", help="the CSV file to write")
    parser.add_argument("--topic", metavar="T", help="a JSON topic to flatten (default: poses.csv from /pose/filtered and /pose/raw)")
    parser.add_argument("--layout", metavar="FILE", help="write the log's Foxglove layout (Layouts, Import layout in the app)")


def run(args) -> int:
    from microservo.errors import MissingTopicError
    from pipeline.log import TOPICS, open_run
    from pipeline.log._export import write_poses_csv, write_topic_csv

    if args.csv is None and args.layout is None:
        raise ValueError("expected --csv FILE and/or --layout FILE")
    if args.topic is not None and args.csv is None:
        raise ValueError("--topic: only with --csv FILE")
    log = open_run(args.log)
    if log.salvage is not None:
        print(f"microservo export: warning: {log.path}: {log.salvage}", file=sys.stderr)
    if args.layout is not None:
        _write_layout(args.layout)
    if args.csv is None:
        return 0
    if args.topic is not None:
        topic = TOPICS.get(args.topic)
        if topic is not None and topic.record is None:
            raise ValueError(f"--topic: expected a JSON topic, got {args.topic!r} ({topic.schema_name})")
        log.check_topics([args.topic])
        rows = write_topic_csv(args.csv, (m.message for m in log.messages([args.topic])))
    else:
        present = [t for t in ("/pose/filtered", "/pose/raw") if t in log.topics]
        if not present:
            hint = "; --topic /truth --csv FILE writes the ground truth" if "/truth" in log.topics else ""
            raise MissingTopicError(log.path, f"no /pose/filtered or /pose/raw topic to write poses.csv from "
                                              f"(the log has {', '.join(log.topics)}){hint}")
        poses = {t: [] for t in ("/pose/filtered", "/pose/raw")}
        for m in log.messages(present):
            poses[m.topic].append(m.message)
        rows = write_poses_csv(args.csv, poses["/pose/filtered"], poses["/pose/raw"])
    for problem in log.problems:
        print(f"microservo export: warning: {problem}", file=sys.stderr)
    print(f"wrote {rows} rows to {args.csv}")
    return 0


def _write_layout(path) -> None:
    """Write today's layout (logs written before it carry a layout in foxglove-sdk's form, which Studio does not import)."""
    from pathlib import Path

    from pipeline.log import foxglove_layout

    Path(path).write_bytes(foxglove_layout())
    print(f"wrote {path}: the Foxglove layout of run logs; in the app: Layouts, Import layout (the file icon)")

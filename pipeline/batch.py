"""``process`` on many sources: one Ray task per source, outputs and a summary written by the driver.

:func:`process_source` is the one place that couples batch to ``process``: it
builds ``process``'s own arguments with ``pipeline.commands.process``'s
argument parser (its ``add_arguments``), adds the process options batch was
given (whatever options ``process`` has, they pass through unchanged) and
calls its ``run(args)`` into a temporary folder; the task returns the files
and what ``process`` printed, and the driver writes them under
``DIR/<name>/``:

==================  ================================================================
``run.mcap``        the run log
``poses.csv``       the poses (RTS-smoothed, ``raw_*`` per frame, status)
``process.txt``     what ``process`` printed (its summary, problem frames, warnings)
``result.json``     written last: the source, the content hash of its inputs and the
                    configuration (:func:`source_digest`), the sizes of the files
                    above, and the summary row (a failed source: its error and the
                    worker's traceback)
==================  ================================================================

A source whose ``result.json`` is complete (its files there with their sizes,
its hash equal to the hash of the source and configuration now) is skipped on
the next run; a failed one is run again.  The summary row
(:data:`SUMMARY_COLUMNS`) comes from ``poses.csv`` (frames, the pose statuses,
the measured diameters) and the run log's ``/truth`` (the RMS errors of the
smoothed poses, where the source has a truth).
"""

from __future__ import annotations

import csv
import glob
import hashlib
import html
import io
import json
import math
import os
import statistics
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.engine import TaskFailed

__all__ = [
    "OUTPUT_FILES",
    "SUMMARY_COLUMNS",
    "SourceResult",
    "completed_row",
    "expand_sources",
    "output_names",
    "process_arguments",
    "process_source",
    "source_digest",
    "write_outputs",
    "write_summary",
]

#: The files ``process`` writes for a source, kept under ``DIR/<name>/``.
OUTPUT_FILES = ("run.mcap", "poses.csv")
#: The columns of ``summary.csv``.
SUMMARY_COLUMNS = (
    "source", "name", "status", "frames", "statuses_a", "statuses_b", "diameter_a_um", "diameter_b_um",
    "position_rms_a_um", "position_rms_b_um", "axis_rms_a_deg", "axis_rms_b_deg", "wall_s", "error",
)
#: Characters that make a source a shell-style pattern, expanded by :func:`expand_sources`.
_GLOB = set("*?[")


@dataclass(frozen=True)
class SourceResult:
    """What :func:`process_source` returns to the driver.

    Attributes
    ----------
    files : dict of str to bytes
        :data:`OUTPUT_FILES` -> content.
    printed : str
        ``process``'s standard output.
    row : dict
        The summary row's measured columns (frames, statuses, diameters, RMS errors, wall time).
    """

    files: dict
    printed: str
    row: dict = field(default_factory=dict)


def process_arguments(source: str, out_dir: Path | str, process_argv: Sequence[str] = ()):
    """``process``'s parsed arguments for one source, writing into ``out_dir``.

    Built with ``pipeline.commands.process.add_arguments``: ``process_argv``
    holds any of its options (``--track-accel 5``, ...); batch sets the source,
    ``--out``, ``--csv``, ``--force`` and ``--quiet``.  A wrong option exits
    with argparse's usage message (exit code 2), as ``process`` itself would.
    """
    import argparse

    from pipeline.commands import process

    parser = argparse.ArgumentParser(prog="microservo batch (process options)")
    process.add_arguments(parser)
    out, csv_path = str(Path(out_dir) / "run.mcap"), str(Path(out_dir) / "poses.csv")
    args = parser.parse_args([str(source), "--out", out, "--csv", csv_path, "--force", "--quiet", *process_argv])
    if (args.out, args.csv) != (out, csv_path):
        raise ValueError(f"process options {' '.join(process_argv)}: batch writes run.mcap and poses.csv itself "
                         "(DIR/NAME/); leave out --out and --csv")
    return args


def process_source(source: str, process_argv: Sequence[str] = ()) -> SourceResult:
    """Run ``process`` on one source into a temporary folder; return its files, what it printed and the summary row.

    Raises what ``process`` raises for a source it cannot use (the
    driver's row then holds the error).
    """
    import contextlib

    from pipeline.commands import process

    with tempfile.TemporaryDirectory(prefix="microservo-batch-") as tmp:
        args = process_arguments(source, tmp, process_argv)
        printed = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(printed):
            process.run(args)
        wall_s = time.perf_counter() - t0
        files = {name: (Path(tmp) / name).read_bytes() for name in OUTPUT_FILES}
        row = _measures(files["poses.csv"], Path(tmp) / "run.mcap") | {"wall_s": round(wall_s, 3)}
    return SourceResult(files, printed.getvalue(), row)


def _measures(poses_csv: bytes, log: Path) -> dict:
    """Frames, pose statuses, measured diameters and, against the log's ``/truth``, the RMS errors."""
    from pipeline.log import open_run
    from pipeline.messages import PosesMessage

    rows = list(csv.DictReader(io.StringIO(poses_csv.decode())))
    run = open_run(log)
    truth: dict = {}
    if "/truth" in run.topics:
        for m in run.messages(["/truth"]):
            if isinstance(m.message, PosesMessage):
                for name, known in m.message.objects.items():
                    truth[(m.t_ns, name)] = known
    out: dict = {"frames": len({r["t_ns"] for r in rows})}
    for name in ("a", "b"):
        mine = [r for r in rows if r["object"] == name]
        out[f"statuses_{name}"] = "; ".join(f"{s} {n}" for s, n in Counter(r["status"] for r in mine).most_common())
        diameters = [float(r["diameter_um"]) for r in mine if r["diameter_um"]]
        out[f"diameter_{name}_um"] = round(statistics.median(diameters), 3) if diameters else ""
        position, angle = [], []
        for r in mine:
            pose = truth.get((int(r["t_ns"]), name))
            if pose is None or not r["x_um"]:
                continue
            p = np.array([float(r[c]) for c in ("x_um", "y_um", "z_um")])
            d = np.array([float(r[c]) for c in ("axis_x", "axis_y", "axis_z")])
            position.append(float(np.linalg.norm(p - np.asarray(pose.end_center_um))))
            angle.append(math.degrees(math.acos(min(1.0, abs(float(d @ np.asarray(pose.axis)))))))
        out[f"position_rms_{name}_um"] = round(math.sqrt(np.mean(np.square(position))), 4) if position else ""
        out[f"axis_rms_{name}_deg"] = round(math.sqrt(np.mean(np.square(angle))), 5) if angle else ""
    return out


def expand_sources(specs: Sequence[str]) -> list[str]:
    """The sources named on the command line, in order, each once.

    A ``.txt`` file is a list of sources, one a line (blank lines and ``#``
    comments skipped; relative paths are relative to the list's folder); a
    name with ``* ? [`` that is not itself a path is a pattern (``glob``, for
    patterns the shell did not expand, sorted); anything else is a source
    as it is (a missing one fails in its own row).
    """
    out: list[str] = []
    for spec in specs:
        path = Path(spec)
        if path.suffix == ".txt" and path.is_file():
            lines = [line.split("#", 1)[0].strip() for line in path.read_text(encoding="utf-8").splitlines()]
            named = [str(path.parent / line) if not Path(line).is_absolute() else line for line in lines if line]
        else:
            named = [spec]
        for name in named:
            matches = sorted(glob.glob(name)) if _GLOB & set(name) and not Path(name).exists() else []
            out.extend(matches or [name])
    unique: dict[str, str] = {}
    for s in out:
        unique.setdefault(os.path.abspath(s), s)
    return list(unique.values())


def output_names(sources: Sequence[str], out_dir: Path | None = None) -> list[str]:
    """Each source's folder name under ``out_dir``: its own name, plus a short hash of its full path where that name is
    another source's (another source of the list, or the source whose outputs ``out_dir`` already holds under it)."""
    paths = [os.path.abspath(s) for s in sources]
    names = [Path(p).name or "source" for p in paths]
    counts = Counter(names)

    def taken(name: str, path: str) -> bool:
        if out_dir is None:
            return False
        try:
            return json.loads((out_dir / name / "result.json").read_text())["path"] != path
        except (OSError, ValueError, KeyError, TypeError):
            return False

    short = [hashlib.sha256(p.encode()).hexdigest()[:8] for p in paths]
    return [n if counts[n] == 1 and not taken(n, p) else f"{n}-{h}" for n, p, h in zip(names, paths, short)]


def source_digest(source: str, process_argv: Sequence[str]) -> str | None:
    """SHA-256 of the source's content (every file under a folder, by relative path) and the configuration.

    The configuration is microservo's version and the process options.
    None when the source cannot be read (it is then never complete).
    """
    from microservo import __version__

    digest = hashlib.sha256(json.dumps({"version": __version__, "process": list(process_argv)}).encode())
    root = Path(source)
    try:
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
        for path in files:
            name = path.relative_to(root).as_posix() if root.is_dir() else root.name
            digest.update(f"\0{name}\0{path.stat().st_size}\0".encode())
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def _write(path: Path, data: bytes) -> None:
    """Write a file whole or not at all (a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_outputs(folder: Path, source: str, digest: str | None, result: SourceResult | TaskFailed) -> dict:
    """Write one source's outputs, ``result.json`` last (a failure: its error, and the worker's traceback). Returns the summary row."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "result.json").unlink(missing_ok=True)
    row = {c: "" for c in SUMMARY_COLUMNS} | {"source": source, "name": folder.name}
    sizes = {}
    record: dict = {"source": source, "path": os.path.abspath(source), "digest": digest}
    if isinstance(result, TaskFailed):
        row |= {"status": "failed", "error": result.error}
        record["traceback"] = result.traceback
    else:
        for name, data in result.files.items():
            _write(folder / name, data)
            sizes[name] = len(data)
        _write(folder / "process.txt", result.printed.encode())
        row |= result.row | {"status": "ok"}
    _write(folder / "result.json", json.dumps(record | {"sizes": sizes, "row": row}, indent=1).encode())
    return row


def completed_row(folder: Path, digest: str | None) -> dict | None:
    """The summary row of a source already processed with this digest whose files are all there, else None."""
    try:
        record = json.loads((folder / "result.json").read_text())
        sizes = record["sizes"]
        complete = (digest is not None and record["digest"] == digest and record["row"]["status"] == "ok"
                    and set(sizes) == set(OUTPUT_FILES) and all((folder / n).stat().st_size == sizes[n] for n in sizes))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return record["row"] if complete else None


def write_summary(out_dir: Path, rows: Sequence[dict]) -> None:
    """``summary.csv`` and ``index.html`` of the rows (one per source, in the command line's order)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({c: r.get(c, "") for c in SUMMARY_COLUMNS} for r in rows)
    _write(out_dir / "summary.csv", text.getvalue().encode())
    counts = Counter(r["status"] for r in rows)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in SUMMARY_COLUMNS)
    body = []
    for r in rows:
        cells = []
        for c in SUMMARY_COLUMNS:
            value = html.escape(str(r.get(c, "")))
            if c == "name" and r["status"] == "ok":
                value = f'<a href="{html.escape(r["name"])}/process.txt">{value}</a>'
            cells.append(f"<td>{value}</td>")
        body.append(f'<tr class="{html.escape(r["status"])}">{"".join(cells)}</tr>')
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>microservo batch</title>
<style>body{{font-family:sans-serif}} table{{border-collapse:collapse;font-size:13px}}
td,th{{border:1px solid #ccc;padding:2px 6px}} tr.failed{{background:#fdd}} tr.cancelled{{background:#eee}}</style></head>
<body><h1>microservo batch: {len(rows)} sources</h1>
<p>{html.escape(", ".join(f"{n} {s}" for s, n in counts.most_common()))}. Per source: <code>NAME/run.mcap</code>,
<code>NAME/poses.csv</code>, <code>NAME/process.txt</code>; position and axis errors are the RMS of the smoothed poses
against the source's truth, where it has one.</p>
<table><tr>{head}</tr>
{chr(10).join(body)}
</table></body></html>
"""
    _write(out_dir / "index.html", page.encode())

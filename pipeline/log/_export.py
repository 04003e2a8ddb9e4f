"""CSV export of run logs: DESIGN.md's poses.csv and any JSON topic flattened to columns."""

from __future__ import annotations

import csv
import functools
from collections.abc import Iterable
from pathlib import Path

from microservo.recording_format import TRUTH_COLUMNS
from pipeline.messages import OBJECTS, PosesMessage, Record

__all__ = ["POSES_COLUMNS", "flatten", "write_poses_csv", "write_topic_csv"]

#: DESIGN.md's poses.csv header: the filtered pose in truth.csv's columns, then the raw pose and the status.
POSES_COLUMNS = TRUTH_COLUMNS + ("raw_x_um", "raw_y_um", "raw_z_um", "raw_axis_x", "raw_axis_y", "raw_axis_z", "status")


def flatten(value, prefix: str = "", schema: dict | None = None) -> dict[str, object]:
    """A JSON value as ``{path: scalar}``, with Foxglove-style paths.

    Object keys join with ``.``, array elements get ``[i]``:
    ``{"objects": {"a": {"axis": [0, 0, 1]}}}`` gives ``objects.a.axis[0]`` ... ``objects.a.axis[2]``.
    A record (:mod:`pipeline.messages`) is flattened through its JSON Schema,
    so that a null fixed-length vector still gives its ``[i]`` columns (empty)
    and every message of a type has the same columns, variable-length arrays
    (``edges``) aside.  An empty array or object is one column holding it.
    """
    if isinstance(value, Record):
        value, schema = value.to_json(), _schema_of(type(value))
    kind = (schema or {}).get("type")
    if kind == "object" and (isinstance(value, dict) or value is None):
        properties = schema["properties"]
        out = {}
        for k in properties if value is None else dict.fromkeys([*properties, *value]):
            out.update(flatten(None if value is None else value.get(k), f"{prefix}.{k}" if prefix else k, properties.get(k)))
        return out
    if kind == "array" and value is None and "maxItems" in schema:
        return {f"{prefix}[{i}]": None for i in range(schema["maxItems"])}
    if isinstance(value, dict) and value:
        out = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list) and value:
        item = (schema or {}).get("items")
        out = {}
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}[{i}]", item))
        return out
    return {prefix: value}


@functools.cache
def _schema_of(record: type[Record]) -> dict:
    """A record type's JSON Schema, built once per type (it is only read here), not once per message flattened."""
    return record.json_schema()


def _cell(value) -> object:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return value


def write_topic_csv(path, messages: Iterable[Record]) -> int:
    """Write JSON messages as CSV rows, one column per flattened field (:func:`flatten`).

    Columns appear in the order first met; a field a message lacks is an
    empty cell, as is null.  Floats are written with all their digits.

    Returns
    -------
    int
        The number of rows written.
    """
    rows = [flatten(m) for m in messages]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(Path(path), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])
    return len(rows)


def write_poses_csv(path, filtered: Iterable[PosesMessage], raw: Iterable[PosesMessage]) -> int:
    """Write DESIGN.md's poses.csv: one row per frame and object.

    Parameters
    ----------
    path : str or Path
    filtered : iterable of PosesMessage
        The smoothed / filtered poses (``/pose/filtered``), written first;
        may be empty (the columns are then empty).
    raw : iterable of PosesMessage
        The per-frame reconstructions (``/pose/raw``), written as ``raw_*``; may be empty.

    Notes
    -----
    Rows follow ``t_ns``; a frame present in either input gets its rows.
    ``status`` is the raw measurement's status (``ok`` or why the frame has no
    measurement), or the filter's when there is no raw pose.  ``diameter_um``
    is the filtered value, else the raw one.

    Returns
    -------
    int
        The number of rows written.
    """
    by_time: dict[int, dict[str, PosesMessage]] = {}
    for kind, messages in (("filtered", filtered), ("raw", raw)):
        for m in messages:
            by_time.setdefault(m.t_ns, {})[kind] = m
    count = 0
    with open(Path(path), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(POSES_COLUMNS)
        for t_ns in sorted(by_time):
            pair = by_time[t_ns]
            for name in OBJECTS:
                fp = pair["filtered"].objects[name] if "filtered" in pair else None
                rp = pair["raw"].objects[name] if "raw" in pair else None
                diameter = fp.diameter_um if fp is not None and fp.diameter_um is not None else (rp.diameter_um if rp else None)
                status = rp.status if rp is not None else fp.status
                writer.writerow([_cell(c) for c in (t_ns, name, *_geometry(fp), diameter, *_geometry(rp), status)])
                count += 1
    return count


def _geometry(pose) -> list:
    if pose is None or pose.end_center_um is None or pose.axis is None:
        return [None] * 6
    return [*pose.end_center_um, *pose.axis]

"""Stage positions for a calibration from a CSV file: ``frame`` or ``t_ns``, and ``stage_x_um, stage_y_um, stage_z_um``."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from microservo.errors import SourceError
from microservo.recording_format import MAX_STAGE_POSITION_UM, MAX_T_NS

__all__ = ["StageTable", "read_stage_csv"]

_STAGE_COLUMNS = ("stage_x_um", "stage_y_um", "stage_z_um")


@dataclass(frozen=True, eq=False)
class StageTable:
    """b's end centre as the stage held it (µm, world = stage frame), per frame index or per time.

    Attributes
    ----------
    path : str
    key : str
        ``frame`` (the source's frame index) or ``t_ns`` (a frame's time).
    keys : ndarray (N,) int64
    positions_um : ndarray (N, 3)
    skipped : tuple of str
        Rows that could not be read, each with why.
    """

    path: str
    key: str
    keys: np.ndarray
    positions_um: np.ndarray
    skipped: tuple[str, ...] = ()

    def position_um(self, index: int, t_ns: int | None, interval_s: float | None) -> np.ndarray | None:
        """The stage position of the frame ``index`` at ``t_ns``: by index, or the row nearest in time within half a frame interval."""
        if self.key == "frame":
            hit = np.flatnonzero(self.keys == index)
            return self.positions_um[hit[0]] if hit.size else None
        if t_ns is None or not self.keys.size:
            return None
        k = int(np.argmin(np.abs(self.keys - t_ns)))
        tolerance_ns = 0.5 * interval_s * 1e9 if interval_s else 0.0
        return self.positions_um[k] if abs(int(self.keys[k]) - t_ns) <= tolerance_ns else None


def read_stage_csv(path) -> StageTable:
    """Read a stage CSV (a header with ``frame`` or ``t_ns`` and the three stage columns).

    Rows whose numbers do not parse are skipped and listed in
    :attr:`StageTable.skipped`.

    Raises
    ------
    SourceError
        If the file cannot be read or its header lacks the columns.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:  # -sig: a spreadsheet's byte order mark is no part of the header
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SourceError(f"{path}: cannot be read: {exc}") from None
    header = [h.strip() for h in rows[0]] if rows else []
    key = next((k for k in ("frame", "t_ns") if k in header), None)
    missing = [c for c in _STAGE_COLUMNS if c not in header]
    if key is None or missing:
        raise SourceError(f"{path}: expected a header with frame or t_ns and {', '.join(_STAGE_COLUMNS)}, got {','.join(header) or 'nothing'}")
    cols = [header.index(c) for c in (key, *_STAGE_COLUMNS)]
    keys, positions, skipped = [], [], []
    for n, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        try:
            k = int(row[cols[0]])
            p = [float(row[c]) for c in cols[1:]]
        except (IndexError, ValueError):
            skipped.append(f"row {n}: {','.join(row)!r} is not {key} and three numbers")
            continue
        if not 0 <= k <= MAX_T_NS:
            skipped.append(f"row {n}: {key} {k} is not from 0 to 2^63 - 1")
            continue
        if not np.all(np.isfinite(p)):
            skipped.append(f"row {n}: a stage position that is not finite")
            continue
        if np.abs(p).max() > MAX_STAGE_POSITION_UM:
            skipped.append(f"row {n}: a stage position beyond {MAX_STAGE_POSITION_UM:g} um: {', '.join(row[c] for c in cols[1:])}")
            continue
        keys.append(k)
        positions.append(p)
    return StageTable(str(path), key, np.array(keys, dtype=np.int64), np.array(positions, dtype=float).reshape(-1, 3), tuple(skipped))

"""Reading recording folders (DESIGN.md's format), frame by frame, losing nothing.

A recording is a folder::

    calibration.json
    frames.csv        t_ns,cam_i,cam_j[,stage_x_um,stage_y_um,stage_z_um[,stage_tilt_x_rad,stage_tilt_y_rad]]
                      (paths relative to the folder)
    cam_i/*.png|tif   8- or 16-bit grey (colour is converted)
    cam_j/*.png|tif
    meta.json         optional: {"objects": {"a": {"diameter_um": ...}, "b": {...}}}
    truth.csv         optional: t_ns,object,x_um,y_um,z_um,axis_x,axis_y,axis_z,diameter_um

:func:`open_recording` checks the folder: without a readable
``calibration.json`` or a ``frames.csv`` with the columns ``t_ns, cam_i,
cam_j`` the folder is unusable (:class:`~microservo.errors.RecordingError`).
Everything else is judged frame by frame: each :class:`FrameEntry` carries a
status word, ``ok`` or the first problem found:

================================  =============================================
``bad_row``                        the row has too few fields or t_ns is not an integer from 0 to 2^63 - 1
``missing_image``                  a listed image file does not exist
``non_increasing_time``            t_ns is not after the last good frame's
``unreadable_image``               OpenCV cannot decode an image, or it is not 8/16-bit
``wrong_size``                     an image's size differs from its camera's in the calibration
================================  =============================================

The first three are found when the folder is opened, the last two when a
frame's images are decoded (:func:`read_frame`, :func:`iter_frames`), so
opening a long recording stays fast.  :class:`RecordingSource` is this
folder as a :class:`pipeline.sources.FrameSource` (what ``process``,
``calibrate`` and ``import`` read), decoding frames ahead on a thread pool;
a calibration kept elsewhere replaces (or stands in for a missing)
``calibration.json`` with ``open_recording(path, calibration=...)``.  A frame whose status is not ``ok``
keeps its row, its timestamp (where readable) and its reason; good frames
around it are unaffected.  A broken optional file (``meta.json``,
``truth.csv``) is reported in :attr:`Recording.warnings` and ignored.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration import Calibration, load_calibration
from microservo.errors import CalibrationError, RecordingError
from microservo.recording_format import FRAMES_COLUMNS, MAX_STAGE_POSITION_UM, MAX_T_NS, STAGE_COLUMNS, STAGE_TILT_COLUMNS, TRUTH_COLUMNS
from pipeline.sources._images import ImageProblem, SizeCheck, decode_ahead, decode_image_bytes
from pipeline.sources._protocol import STATUSES, CameraDescription, ClosingSource, Frame, SourceDescription

__all__ = [
    "STATUSES",
    "FRAMES_COLUMNS",
    "STAGE_COLUMNS",
    "STAGE_TILT_COLUMNS",
    "TRUTH_COLUMNS",
    "FrameEntry",
    "Frame",
    "TruthPose",
    "Recording",
    "RecordingSource",
    "open_recording",
    "read_frame",
    "iter_frames",
]

#: The columns ``frames.csv`` must have, the optional stage columns, and ``truth.csv``'s columns.


@dataclass(frozen=True, eq=False)
class FrameEntry:
    """One row of ``frames.csv``, checked.

    Attributes
    ----------
    index : int
        Position among the data rows (0 is the row after the header).
    t_ns : int or None
        None when unreadable.
    cam_i, cam_j : Path or None
        Absolute image paths (None when the row is too short).
    stage_um : ndarray (3,) or None
        The stage columns, when the file has them and they parse.
    stage_tilt_rad : ndarray (2,) or None
        The stage's tilt columns, when the file has them and they parse.
    status : str
        ``ok`` or one of :data:`STATUSES`.
    detail : str
        Why, for a status other than ``ok`` (names the file or value).
    """

    index: int
    t_ns: int | None
    cam_i: Path | None
    cam_j: Path | None
    stage_um: np.ndarray | None
    status: str
    detail: str = ""
    stage_tilt_rad: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TruthPose:
    """One row of ``truth.csv``: a part's exact pose at ``t_ns``."""

    t_ns: int
    object: str
    end_center_um: np.ndarray
    axis: np.ndarray
    diameter_um: float


@dataclass(frozen=True, eq=False)
class Recording:
    """A checked recording folder.

    Attributes
    ----------
    root : Path
    calibration : Calibration
    frames : tuple of FrameEntry
        Every data row of ``frames.csv``, in file order.
    has_stage : bool
        Whether ``frames.csv`` has the stage columns.
    has_stage_tilt : bool
        Whether it also has the stage's tilt columns.
    meta : dict or None
        ``meta.json``, when present and valid.
    truth : tuple of TruthPose
        ``truth.csv`` rows (empty when absent).
    warnings : tuple of str
        Problems with optional files.
    """

    root: Path
    calibration: Calibration
    frames: tuple[FrameEntry, ...]
    has_stage: bool
    meta: dict | None
    truth: tuple[TruthPose, ...]
    warnings: tuple[str, ...]
    has_stage_tilt: bool = False

    @property
    def good_frames(self) -> tuple[FrameEntry, ...]:
        """The entries whose status is ``ok`` so far (decoding may still find problems)."""
        return tuple(f for f in self.frames if f.status == "ok")

    def diameter_um(self, name: str) -> float | None:
        """Diameter of object ``name`` from ``meta.json``, or None (also for one that is no diameter: see :func:`_meta_diameter`)."""
        return _meta_diameter(self.meta, name)[0]


def _meta_diameter(meta: dict | None, name: str) -> tuple[float | None, str]:
    """``meta.json``'s diameter of object ``name`` (µm) and "", or None and what is wrong with a value that is there.

    A diameter is a finite number > 0 (or its text); NaN, inf, 0, a negative number or ``true`` is none.
    """
    try:
        value = meta["objects"][name]["diameter_um"]  # type: ignore[index]
    except (TypeError, KeyError, IndexError):
        return None, ""
    try:
        d = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        d = math.nan
    if 0 < d < math.inf:
        return d, ""
    return None, f"objects.{name}.diameter_um: expected a diameter > 0 um, got {value!r}; measured from the images instead"


def _csv_rows(f) -> list[list[str] | str]:
    """Every row of a CSV file; for a row the csv module cannot read (a field beyond its limit: a stray quote's), why.

    The csv reader goes on with the next line after such a row, so the rows after it are kept.
    """
    reader = csv.reader(f)
    rows: list[list[str] | str] = []
    while True:
        line = reader.line_num
        try:
            rows.append(next(reader))
        except StopIteration:
            return rows
        except csv.Error as exc:
            if reader.line_num == line:  # nothing read: the reader cannot go on
                return rows
            rows.append(str(exc))


def _parse_t_ns(text: str) -> int | None:
    """A ``t_ns`` cell as an integer from 0 to :data:`~microservo.recording_format.MAX_T_NS`, or None."""
    try:
        t_ns = int(text.strip())
    except ValueError:
        return None
    return t_ns if 0 <= t_ns <= MAX_T_NS else None


def open_recording(path, *, calibration: Calibration | None = None) -> Recording:
    """Open and check a recording folder.

    Parameters
    ----------
    path : path
        The folder.
    calibration : Calibration, optional
        Use this calibration instead of the folder's ``calibration.json``
        (which may then be missing).

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        If the folder is missing, has no valid ``calibration.json`` (and no
        ``calibration`` is given), or its ``frames.csv`` is missing, lacks
        the columns ``t_ns, cam_i, cam_j`` or has no data rows.
    """
    root = Path(path)
    if not root.is_dir():
        raise RecordingError(f"{root}: not a recording folder (no such directory)")
    if calibration is None:
        cal_path = root / "calibration.json"
        if not cal_path.is_file():
            raise RecordingError(f"{root}: missing calibration.json (or name one kept elsewhere with --calibration FILE)")
        try:
            calibration = load_calibration(cal_path)
        except (CalibrationError, OSError) as exc:
            raise RecordingError(f"{root}: unusable calibration: {exc}") from None
    frames_path = root / "frames.csv"
    if not frames_path.is_file():
        raise RecordingError(f"{root}: missing frames.csv")
    try:
        with open(frames_path, newline="", encoding="utf-8-sig") as f:  # -sig: a spreadsheet's byte order mark is no part of the header
            rows = _csv_rows(f)
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{frames_path}: cannot be read: {exc}") from None
    if not rows:
        raise RecordingError(f"{frames_path}: empty (expected the header t_ns,cam_i,cam_j)")
    if isinstance(rows[0], str):
        raise RecordingError(f"{frames_path}: the header cannot be read: {rows[0]}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in FRAMES_COLUMNS if c not in header]
    if missing:
        raise RecordingError(f"{frames_path}: header lacks column(s) {', '.join(missing)}; expected t_ns,cam_i,cam_j, got {','.join(header)}")
    col = {name: header.index(name) for name in header}
    has_stage = all(c in col for c in STAGE_COLUMNS)
    has_tilt = has_stage and all(c in col for c in STAGE_TILT_COLUMNS)
    stage_columns = STAGE_COLUMNS + STAGE_TILT_COLUMNS if has_tilt else STAGE_COLUMNS if has_stage else ()
    data = [r for r in rows[1:] if isinstance(r, str) or any(cell.strip() for cell in r)]
    if not data:
        raise RecordingError(f"{frames_path}: no frames (only a header)")

    entries = []
    last_t = None
    need = max(col[c] for c in FRAMES_COLUMNS + stage_columns) + 1
    for k, row in enumerate(data):
        if isinstance(row, str):
            entries.append(FrameEntry(k, None, None, None, None, "bad_row", f"row {k + 2}: cannot be read: {row}"))
            continue
        if len(row) < need:
            entries.append(FrameEntry(k, None, None, None, None, "bad_row", f"row {k + 2}: {len(row)} fields, expected {need}"))
            continue
        t_ns = _parse_t_ns(row[col["t_ns"]])
        cam_i, cam_j = (root / row[col[c]].strip() for c in ("cam_i", "cam_j"))
        stage, tilt, stage_problem = _stage_of([row[col[c]] for c in stage_columns], has_tilt) if has_stage else (None, None, "")
        if t_ns is None:
            detail = f"row {k + 2}: t_ns {row[col['t_ns']]!r} is not an integer from 0 to 2^63 - 1"
            entries.append(FrameEntry(k, None, cam_i, cam_j, stage, "bad_row", detail, tilt))
            continue
        if last_t is not None and t_ns <= last_t:
            entries.append(FrameEntry(k, t_ns, cam_i, cam_j, stage, "non_increasing_time", f"t_ns {t_ns} is not after {last_t}", tilt))
            continue
        lost = [p for p in (cam_i, cam_j) if not p.is_file()]
        if lost:
            entries.append(FrameEntry(k, t_ns, cam_i, cam_j, stage, "missing_image", f"{lost[0]} does not exist", tilt))
            continue
        if stage_problem:
            entries.append(FrameEntry(k, t_ns, cam_i, cam_j, None, "bad_row", f"row {k + 2}: stage columns {stage_problem}"))
            continue
        last_t = t_ns
        entries.append(FrameEntry(k, t_ns, cam_i, cam_j, stage, "ok", stage_tilt_rad=tilt))

    warnings = []
    meta = None
    meta_path = root / "meta.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            if not isinstance(meta, dict):
                raise ValueError(f"expected a JSON object, got {type(meta).__name__}")
        except (OSError, ValueError, RecursionError) as exc:
            warnings.append(f"{meta_path}: ignored: {exc}")
            meta = None
    warnings += [f"{meta_path}: {problem}" for name in ("a", "b") if (problem := _meta_diameter(meta, name)[1])]
    truth = ()
    truth_path = root / "truth.csv"
    if truth_path.is_file():
        truth, problem = _read_truth(truth_path)
        if problem:
            warnings.append(problem)
    return Recording(root, calibration, tuple(entries), has_stage, meta, truth, tuple(warnings), has_tilt)


#: The largest stage position (µm: 1 km, beyond any stage) and tilt (rad) a row may hold: a rate from two frames'
#: values stays a finite number
_STAGE_LIMITS = (MAX_STAGE_POSITION_UM, math.pi)


def _stage_of(cells: list[str], has_tilt: bool) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """A row's stage position and tilts (None without the tilt columns), or (None, None, what is wrong with them)."""
    try:
        values = np.array([float(c) for c in cells])
    except ValueError:
        return None, None, "are not finite numbers"
    if not np.isfinite(values).all():  # "nan", "inf": numbers to float(), no position
        return None, None, "are not finite numbers"
    stage, tilt = values[:3], values[3:] if has_tilt else None
    if np.abs(stage).max() > _STAGE_LIMITS[0] or (tilt is not None and np.abs(tilt).max() > _STAGE_LIMITS[1]):
        return None, None, f"are out of range (|position| <= {_STAGE_LIMITS[0]:g} um, |tilt| <= pi rad): {', '.join(cells)}"
    return stage, tilt, ""


def _read_truth(path: Path) -> tuple[tuple[TruthPose, ...], str]:
    out = []
    bad = 0
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or any(k not in reader.fieldnames for k in TRUTH_COLUMNS):
                return (), f"{path}: ignored: expected the columns {','.join(TRUTH_COLUMNS)}, got {','.join(reader.fieldnames or [])}"
            for row in reader:
                try:
                    pose = TruthPose(
                        int(row["t_ns"]),
                        row["object"],
                        np.array([float(row[k]) for k in ("x_um", "y_um", "z_um")]),
                        np.array([float(row[k]) for k in ("axis_x", "axis_y", "axis_z")]),
                        float(row["diameter_um"]),
                    )
                except (TypeError, ValueError):
                    bad += 1
                    continue
                if np.isfinite([*pose.end_center_um, *pose.axis, pose.diameter_um]).all():  # "nan", "inf": numbers to float(), no pose
                    out.append(pose)
                else:
                    bad += 1
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        return (), f"{path}: ignored: {exc}"
    return tuple(out), (f"{path}: {bad} unreadable row(s) skipped" if bad else "")


def read_frame(recording: Recording, entry: FrameEntry) -> Frame:
    """Decode one frame's two images and check their sizes against the calibration.

    Entries whose status is not ``ok`` are returned as they are, without images.
    """
    stage = {"stage_um": entry.stage_um, "stage_tilt_rad": entry.stage_tilt_rad}
    if entry.status != "ok":
        return Frame(entry.index, entry.t_ns, status=entry.status, detail=entry.detail, **stage)
    images, pngs = [], []
    sizes = SizeCheck(recording.calibration)
    for cam, path in (("i", entry.cam_i), ("j", entry.cam_j)):
        try:
            img, png = decode_image_bytes(path.read_bytes())
        except (ImageProblem, OSError) as exc:
            return Frame(entry.index, entry.t_ns, status="unreadable_image", detail=f"{path}: {exc}", **stage)
        wrong = sizes.problem(cam, img)
        if wrong:
            return Frame(entry.index, entry.t_ns, status="wrong_size", detail=f"{path}: {wrong}", **stage)
        images.append(img)
        pngs.append(png)
    return Frame(entry.index, entry.t_ns, images[0], images[1], png_i=pngs[0], png_j=pngs[1], **stage)


def iter_frames(recording: Recording) -> Iterator[Frame]:
    """Every frame of the recording in file order, decoded (bad ones with their status)."""
    for entry in recording.frames:
        yield read_frame(recording, entry)


class RecordingSource(ClosingSource):
    """A recording folder as a :class:`pipeline.sources.FrameSource`: its frames decoded ahead on a thread pool.

    Parameters
    ----------
    recording : Recording
    workers : int, optional
        Decoding threads (default: the machine's cores).
    """

    def __init__(self, recording: Recording, *, workers: int | None = None):
        self.recording = recording
        self.workers = workers or os.cpu_count() or 1

    def describe(self) -> SourceDescription:
        rec = self.recording
        times = np.array([f.t_ns for f in rec.good_frames], dtype=np.int64)
        interval = float(np.median(np.diff(times))) * 1e-9 if len(times) > 1 else None
        bits = (rec.meta or {}).get("bit_depth")  # one for both cameras (a render), or per camera (an import)
        bits = bits if isinstance(bits, dict) else dict.fromkeys("ij", bits)
        cameras = {
            cam: CameraDescription(
                f"cam_{cam}/ ({len(rec.frames)} rows of frames.csv)", len(rec.frames), b if isinstance(b := bits.get(cam), int) else None
            )
            for cam in ("i", "j")
        }
        return SourceDescription(
            "recording",
            str(rec.root),
            cameras,
            "frames.csv t_ns",
            interval,
            len(rec.frames),
            calibration=rec.calibration,
            diameters_um={n: d for n in ("a", "b") if (d := rec.diameter_um(n))},
            truth=rec.truth,
            has_stage=rec.has_stage,
            has_stage_tilt=rec.has_stage_tilt,
            warnings=rec.warnings,
        )

    def frames(self) -> Iterator[Frame]:
        return decode_ahead(self.recording.frames, lambda entry: read_frame(self.recording, entry), self.workers)

    def close(self) -> None:
        """Nothing to release: each image file is read and closed as it is decoded."""

"""A folder with one path per camera: image sub-folders, globs, TIFF stacks or video files.

``FilesSource(root, "left", "right")`` pairs the two cameras' frames in
order (the k-th of camera i with the k-th of camera j).  Each camera is

* a sub-folder of images (PNG, TIFF, BMP, JPEG; any names, in natural order
  so that ``img_2`` comes before ``img_10``),
* a glob relative to the folder (``left/*.png``), in the same order,
* a TIFF file: one frame per page (a multi-page stack; :mod:`._tiff`),
* a video file OpenCV opens (:mod:`._video`).

Frame times are ``k / fps`` with ``fps`` given; otherwise the files' own:
a video's timestamps, a TIFF's tags (:mod:`._tiff`); a pair takes camera
i's time (camera j's when camera i's frames carry none).  Without either the
folder is refused with a request for ``--fps``.  When the cameras hold
different numbers of frames the extra ones are ``unpaired`` frames, counted
and reported.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from microservo.errors import SourceError
from pipeline.sources._images import IMAGE_SUFFIXES, ImageProblem, SizeCheck, decode_ahead, decode_image_bytes, natural_key, png_significant_bits
from pipeline.sources._protocol import CAMERAS, CameraDescription, ClosingSource, Frame, SourceDescription
from pipeline.sources._tiff import TIFF_SUFFIXES, TiffPages
from pipeline.sources._video import VIDEO_SUFFIXES, VideoStream

__all__ = ["FilesSource", "folder_holdings"]

_LISTED = 24  # entries of a folder listed in an error


def folder_holdings(root: Path) -> str:
    """What a folder holds, for an error message: sub-folders with their image counts, then files."""
    try:
        entries = sorted(root.iterdir(), key=lambda p: natural_key(p.name))
    except OSError as exc:
        return f"(cannot list it: {exc})"
    lines = []
    for p in entries:
        if p.is_dir():
            images = [q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES]
            kinds = sorted({q.suffix.lower().lstrip(".").upper() for q in images})
            lines.append(f"  {p.name}/ ({len(images)} image files{': ' + ', '.join(kinds) if kinds else ''})")
        elif p.suffix.lower() in TIFF_SUFFIXES:
            lines.append(f"  {p.name} (TIFF)")
        elif p.suffix.lower() in VIDEO_SUFFIXES:
            lines.append(f"  {p.name} (video)")
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            lines.append(f"  {p.name} (image)")
        else:
            lines.append(f"  {p.name}")
    more = [f"  ... and {len(lines) - _LISTED} more"] if len(lines) > _LISTED else []
    return "\n".join(lines[:_LISTED] + more) if lines else "  (nothing)"


class _Files:
    """Single image files, one frame each."""

    def __init__(self, paths: list[Path], origin: str, label: str):
        self.paths, self.origin, self.label, self.count = paths, origin, label, len(paths)
        self.times_ns, self.time_base, self.time_problem = None, "", ""
        if all(p.suffix.lower() in TIFF_SUFFIXES for p in paths):
            times = [_first_page_time(p, label) for p in paths]
            if all(t is not None for t in times):
                self.times_ns, self.time_base = times, "MicroManager ElapsedTime-ms"
        self.bit_depth = _file_bits(paths[0], label)
        self.interval_s = None

    def items(self, workers: int) -> Iterator[tuple]:
        return decode_ahead(range(self.count), self._decode, workers)

    def _decode(self, k: int) -> tuple:
        path = self.paths[k]
        t_ns = self.times_ns[k] if self.times_ns is not None else None
        try:
            if path.suffix.lower() in TIFF_SUFFIXES:
                return t_ns, _tiff_image(path, self.label), "", None, str(path)
            image, png = decode_image_bytes(path.read_bytes())
            return t_ns, image, "", png, str(path)
        except (ImageProblem, OSError) as exc:
            return t_ns, None, f"{path}: {exc}", None, str(path)

    def close(self) -> None:
        """Nothing stays open."""


class _Stack:
    """A multi-page TIFF file, one frame per page."""

    def __init__(self, path: Path, spec: str, label: str):
        self.pages = TiffPages(path, label)
        self.path, self.count = path, self.pages.count
        self.origin = f"{spec} (TIFF, {self.count} page{'s' if self.count != 1 else ''})"
        self.times_ns, self.time_base, self.bit_depth = self.pages.times_ns, self.pages.time_base, self.pages.bit_depth
        self.time_problem = self.pages.time_problem
        self.interval_s = None

    def items(self, workers: int) -> Iterator[tuple]:
        for k in range(self.count):
            t_ns = self.times_ns[k] if self.times_ns is not None else None
            try:
                yield t_ns, self.pages.image(k), "", None, f"{self.path} page {k}"
            except ImageProblem as exc:
                yield t_ns, None, f"{self.path}: {exc}", None, f"{self.path} page {k}"

    def close(self) -> None:
        self.pages.close()


class _Video:
    """A video file, one frame per video frame, with the video's timestamps."""

    def __init__(self, path: Path, spec: str, label: str):
        self.stream = VideoStream(str(path), label)
        self.path, self.label, self.count = path, label, self.stream.count
        rate = f" at {self.stream.fps:g} fps" if self.stream.fps else ""
        self.origin = f"{spec} (video, {self.count if self.count is not None else 'unknown number of'} frames{rate})"
        self.times_ns, self.time_base, self.bit_depth = "stream", "video timestamps", 8
        self.time_problem = ""
        self.interval_s = 1.0 / self.stream.fps if self.stream.fps else None

    def items(self, workers: int) -> Iterator[tuple]:
        if self.stream.read:  # read again from the start
            self.stream.close()
            self.stream = VideoStream(str(self.path), self.label)
        for k, (t_ns, image, problem) in enumerate(self.stream.frames()):
            yield t_ns, image, f"{self.path}: {problem}" if problem else "", None, f"{self.path} frame {k}"

    def close(self) -> None:
        self.stream.close()


def _first_page_time(path: Path, label: str) -> int | None:
    try:
        pages = TiffPages(path, label)
    except SourceError:
        return None
    try:
        return pages.times_ns[0] if pages.times_ns is not None and pages.time_base.startswith("MicroManager") else None
    finally:
        pages.close()


def _tiff_image(path: Path, label: str) -> np.ndarray:
    try:
        pages = TiffPages(path, label)
    except SourceError as exc:
        raise ImageProblem(str(exc).removeprefix(f"{label}: ")) from None
    try:
        return pages.image(0)
    finally:
        pages.close()


def _file_bits(path: Path, label: str) -> int | None:
    """The first image's bit depth: a TIFF's tags, a PNG's sBIT or its container's, 8 for the rest."""
    try:
        if path.suffix.lower() in TIFF_SUFFIXES:
            pages = TiffPages(path, label)
            pages.close()
            return pages.bit_depth
        raw = path.read_bytes()
        bits = png_significant_bits(raw)
        if bits:
            return bits
        image, _ = decode_image_bytes(raw)
        return 8 * image.itemsize
    except (SourceError, ImageProblem, OSError):
        return None


def _open_camera(root: Path, spec: str, option: str):
    """One camera's frames as ``--cam-x SPEC`` names them, relative to ``root``."""
    label = f"{option} {spec}"
    named = f"{root}: {label}"  # how the readers' errors name it
    path = root / spec
    if any(c in spec for c in "*?["):
        paths = [Path(p) for p in glob.glob(str(path), recursive=True)]
        # every entry with an image's name is a frame, an unreadable one too (a folder named 4.png): dropping it would pair
        # every later frame of this camera with the other camera's next
        paths = sorted((p for p in paths if p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: natural_key(str(p)))
        if not paths:
            raise SourceError(f"{root}: {label}: no image file matches; the folder holds:\n{folder_holdings(root)}")
        return _Files(paths, f"{spec} ({len(paths)} files)", named)
    if path.is_dir():
        paths = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: natural_key(p.name))
        if not paths:
            raise SourceError(f"{root}: {label}: no image files (PNG, TIFF, BMP, JPEG) in {path}; it holds:\n{folder_holdings(path)}")
        kinds = ", ".join(sorted({p.suffix.lower().lstrip(".").upper() for p in paths}))
        return _Files(paths, f"{spec.rstrip('/')}/ ({len(paths)} {kinds} files)", named)
    if not path.is_file():
        raise SourceError(f"{root}: {label}: no such file or folder; the folder holds:\n{folder_holdings(root)}")
    if path.suffix.lower() in TIFF_SUFFIXES:
        return _Stack(path, spec, named)
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return _Files([path], f"{spec} (1 image)", named)
    return _Video(path, spec, named)


class FilesSource(ClosingSource):
    """A folder plus one path per camera, as a :class:`pipeline.sources.FrameSource` (see the module docstring).

    Parameters
    ----------
    root : path
        The folder the camera paths are relative to.
    cam_i, cam_j : str
        Each camera's sub-folder, glob, TIFF file or video file.
    fps : float, optional
        Frame rate: times ``k / fps`` (overrides the files' own times).
    calibration : calibration.Calibration, optional
        Image sizes are checked against it (else against each camera's first frame).
    workers : int, optional
        Threads decoding image files ahead (default: the machine's cores).

    Raises
    ------
    SourceError
        If a camera's path names nothing readable (the error lists what the
        folder holds), or neither ``fps`` nor the files give frame times.
    """

    def __init__(self, root, cam_i: str, cam_j: str, *, fps: float | None = None, calibration=None, workers: int | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise SourceError(f"{self.root}: no such folder")
        self.fps, self.calibration = fps, calibration
        self.workers = workers or os.cpu_count() or 1
        self._cams: dict = {}
        try:
            for cam, spec in zip(CAMERAS, (cam_i, cam_j)):
                self._cams[cam] = _open_camera(self.root, spec, f"--cam-{cam}")
        except SourceError:
            self.close()
            raise
        timed = [cam for cam in CAMERAS if self._cams[cam].times_ns is not None]
        if fps is not None:
            self.time_base = f"--fps {fps:g}"
        elif timed:
            self.time_base = f"camera {timed[0]}'s {self._cams[timed[0]].time_base}"
        else:
            self.close()
            why = "; ".join(c.time_problem for c in self._cams.values() if c.time_problem) or "image files have none"
            raise SourceError(f"{self.root}: the frames carry no times ({why}): pass --fps HZ, the cameras' frame rate")
        self._clock = None if fps is not None else timed[0]

    def describe(self) -> SourceDescription:
        cams = self._cams
        counts = {cam: c.count for cam, c in cams.items()}
        known = all(n is not None for n in counts.values())
        pairs = min(counts.values()) if known else None
        unpaired = {cam: (n - pairs if known else 0) for cam, n in counts.items()}
        if self.fps is not None:
            interval = 1.0 / self.fps
        else:
            clock = cams[self._clock]
            times = clock.times_ns if isinstance(clock.times_ns, list) else None
            interval = float(np.median(np.diff(times))) * 1e-9 if times is not None and len(times) > 1 else clock.interval_s
        cameras = {cam: CameraDescription(c.origin, c.count, c.bit_depth) for cam, c in cams.items()}
        return SourceDescription("files", str(self.root), cameras, self.time_base, interval, pairs, unpaired, self.calibration)

    def frames(self) -> Iterator[Frame]:
        """The pairs in order; the frames after the shorter camera's last are ``unpaired``."""
        sizes = SizeCheck(self.calibration)
        streams = {cam: self._cams[cam].items(self.workers) for cam in CAMERAS}
        last_t = None
        k = 0
        while True:
            got: dict = {cam: next(streams[cam], None) for cam in CAMERAS}
            if all(item is None for item in got.values()):
                return
            if any(item is None for item in got.values()):
                cam, item = next((c, got[c]) for c in CAMERAS if got[c] is not None)
                other = self._cams["j" if cam == "i" else "i"]
                ended = f" ({other.stream.truncated})" if isinstance(other, _Video) and other.stream.truncated else ""
                yield Frame(k, self._time(k, got), status="unpaired",
                            detail=f"{item[4]}: camera {cam}'s frame {k} has no frame of the other camera{ended}")
                k += 1
                continue
            t_ns = self._time(k, got)
            frame = self._frame(k, t_ns, got, sizes, last_t)
            if frame.status == "ok":
                last_t = t_ns
            yield frame
            k += 1

    def _time(self, k: int, got: dict) -> int | None:
        if self.fps is not None:
            return int(round(k * 1e9 / self.fps))
        item = got[self._clock] or next(item for item in got.values() if item is not None)
        return item[0]

    def _frame(self, k: int, t_ns, got: dict, sizes: SizeCheck, last_t) -> Frame:
        for cam in CAMERAS:
            if got[cam][1] is None:
                return Frame(k, t_ns, status="unreadable_image", detail=got[cam][2])
        for cam in CAMERAS:
            wrong = sizes.problem(cam, got[cam][1])
            if wrong:
                return Frame(k, t_ns, status="wrong_size", detail=f"{got[cam][4]}: {wrong}")
        if last_t is not None and t_ns <= last_t:
            return Frame(k, t_ns, status="non_increasing_time", detail=f"{got[self._clock][4]}: t_ns {t_ns} is not after {last_t}")
        return Frame(k, t_ns, got["i"][1], got["j"][1], png_i=got["i"][3], png_j=got["j"][3])

    def close(self) -> None:
        for cam in self._cams.values():
            cam.close()

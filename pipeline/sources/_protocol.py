"""The frame-source protocol: what every reader of frame pairs, and a live camera driver, implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["STATUSES", "FEATURE_STATUSES", "CAMERAS", "Frame", "CameraDescription", "SourceDescription", "FrameSource", "ClosingSource"]

#: Every status word a frame can carry: ``ok`` or the first problem found.
STATUSES = ("ok", "bad_row", "missing_image", "non_increasing_time", "unreadable_image", "wrong_size", "unpaired")
#: The status that the features (and poses) of a frame with a time but unusable images carry.  The others
#: (``bad_row``, ``non_increasing_time``, ``unpaired``) cannot be placed in a run: no usable time, or one camera only.
FEATURE_STATUSES = {"missing_image": "missing_frame", "unreadable_image": "corrupt_frame", "wrong_size": "wrong_size"}
#: The two microscopes.
CAMERAS = ("i", "j")


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame pair as a source yields it.

    Attributes
    ----------
    index : int
        Position in the source's sequence (a native recording: the row of
        ``frames.csv``; other sources: the pair's place in time order, unpaired
        single frames counted too).
    t_ns : int or None
        Time of the pair, integer ns (camera i's time where the cameras'
        differ); None when the source has no usable time for it.
    image_i, image_j : ndarray (H, W) uint8 or uint16, or None
        Grey images (colour and Bayer data converted); None unless ``status``
        is ``ok``.
    status : str
        ``ok`` or one of :data:`STATUSES`.
    detail : str
        Why, for a status other than ``ok``: names the file, page, message or
        value.
    png_i, png_j : bytes or None
        The source's own bytes when they are a PNG that decodes to the image
        unchanged (a log keeps them instead of compressing the pixels again).
    stage_um : ndarray (3,) or None
        The stage's position of b's end centre (µm, world) when the source
        records it (a calibration recording).
    stage_tilt_rad : ndarray (2,) or None
        The stage's tilts (theta_x, theta_y) of b's axis (rad,
        :mod:`pipeline.motion_stage`) when the source records them.
    """

    index: int
    t_ns: int | None
    image_i: np.ndarray | None = None
    image_j: np.ndarray | None = None
    status: str = "ok"
    detail: str = ""
    png_i: bytes | None = None
    png_j: bytes | None = None
    stage_um: np.ndarray | None = None
    stage_tilt_rad: np.ndarray | None = None


@dataclass(frozen=True)
class CameraDescription:
    """What a source holds for one camera.

    Attributes
    ----------
    origin : str
        Where its frames come from, for people: ``left/ (12 TIFF files)``,
        ``/left/image_raw (sensor_msgs/msg/Image, 120 messages)``.
    frames : int or None
        How many frames it holds (None: unknown, a live camera).
    bit_depth : int or None
        Significant bits per pixel where the source says so (OME
        ``SignificantBits``, MicroManager ``BitDepth``, a PNG's ``sBIT``),
        else the container's (8 or 16: ``mono16``, a TIFF's
        ``BitsPerSample``); None before any frame was read.
    """

    origin: str
    frames: int | None = None
    bit_depth: int | None = None


@dataclass(frozen=True)
class SourceDescription:
    """What a source holds, as its reader found it when opening it.

    Attributes
    ----------
    kind : str
        ``recording`` (the native folder), ``files`` (image folders, globs,
        TIFF stacks, videos), ``rosbag2``, ``mcap`` or ``capture``.
    path : str
        The source as given.
    cameras : dict of str to CameraDescription
        ``"i"`` and ``"j"``.
    time_base : str
        Where the frame times come from (``frames.csv``, ``--fps 20``,
        ``MicroManager ElapsedTime-ms``, ``header stamps``, ...).
    frame_interval_s : float or None
        The median interval between frames (None: unknown, e.g. one frame).
    pairs : int or None
        Frame pairs the source will yield (None: unknown, a live camera).
    unpaired : dict of str to int
        Frames of each camera without a partner of the other camera.
    calibration : calibration.Calibration or None
        The calibration that the source holds (a recording's
        ``calibration.json``) or that it was opened with.
    diameters_um : dict of str to float
        The parts' diameters the source records (``meta.json``), by object.
    truth : tuple
        Exact poses (:class:`pipeline.recording.TruthPose`, synthetic
        recordings only).
    has_stage : bool
        Whether the frames carry stage positions (:attr:`Frame.stage_um`).
    has_stage_tilt : bool
        Whether they also carry the stage's tilts (:attr:`Frame.stage_tilt_rad`).
    warnings : tuple of str
        Problems that cost no frame (a broken optional file, a clock that
        disagrees).
    """

    kind: str
    path: str
    cameras: dict[str, CameraDescription]
    time_base: str
    frame_interval_s: float | None = None
    pairs: int | None = None
    unpaired: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CAMERAS, 0))
    calibration: object = None
    diameters_um: dict[str, float] = field(default_factory=dict)
    truth: tuple = ()
    has_stage: bool = False
    has_stage_tilt: bool = False
    warnings: tuple[str, ...] = ()

    def lines(self) -> list[str]:
        """The description for people, one line per camera and one for the times."""
        out = [f"camera {cam}: {c.origin}" + (f", {c.bit_depth}-bit" if c.bit_depth else "") for cam, c in self.cameras.items()]
        interval = f", {self.frame_interval_s * 1e3:.4g} ms apart" if self.frame_interval_s else ""
        out.append(f"times: {self.time_base}{interval}")
        unpaired = {cam: n for cam, n in self.unpaired.items() if n}
        if unpaired:
            out.append("unpaired frames: " + ", ".join(f"camera {cam} {n}" for cam, n in unpaired.items()))
        return out

    def to_config(self) -> dict:
        """The description as the run configuration records it (JSON values)."""
        return {
            "kind": self.kind,
            "path": self.path,
            "time_base": self.time_base,
            "frame_interval_s": self.frame_interval_s,
            "cameras": {cam: {"origin": c.origin, "frames": c.frames, "bit_depth": c.bit_depth} for cam, c in self.cameras.items()},
            "unpaired": dict(self.unpaired),
        }


@runtime_checkable
class FrameSource(Protocol):
    """What a source of frame pairs implements: a recording's reader or a live camera's driver.

    ``describe()`` says what the source holds (it is known once the source is
    open, before any frame is read); ``frames()`` yields every frame pair in
    time order, good or not: a frame that cannot be used carries its status
    and detail and costs no other frame; ``close()`` releases files and
    devices (every source is also a context manager).  A recording's
    ``frames()`` may be called again to read it from the start; a live
    camera's runs until ``close()``.
    """

    def describe(self) -> SourceDescription: ...

    def frames(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


class ClosingSource:
    """Base of the readers: a source is a context manager that closes itself on leaving the ``with`` block."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""One camera through OpenCV's ``VideoCapture``: a video file, a device index or a stream URL."""

from __future__ import annotations

import os
import time

import cv2
import numpy as np

from microservo.errors import SourceError
from pipeline.sources._images import ImageProblem, to_grey

__all__ = ["VIDEO_SUFFIXES", "VideoStream"]

_SKIP_GRABS = 8  # consecutive frames that fail to grab before a file counts as ending there

#: File names read as videos in a folder's listing (any other file OpenCV opens works too).
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".m4v", ".mpg", ".mpeg", ".webm", ".wmv", ".mj2")


class VideoStream:
    """One camera's frames from ``cv2.VideoCapture``.

    Parameters
    ----------
    target : str or int
        A video file, a device index (``0``) or a stream URL (``rtsp://...``).
    label : str
        How errors name it.

    Attributes
    ----------
    live : bool
        A device or a stream: frame times are the host's clock at each grab
        (ns since the first), the length is unknown.  A file's frame times
        are its own timestamps (``CAP_PROP_POS_MSEC``).
    count : int or None
        The file's frame count as its container states it.
    fps : float or None
        The frame rate the file or device states.
    read : int
        Frames decoded so far.

    Raises
    ------
    SourceError
        If OpenCV cannot open it.
    """

    def __init__(self, target: str | int, label: str):
        # FFmpeg's own messages about damaged data go quiet: the damage becomes frame statuses instead
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
        self.label = label
        self.live = isinstance(target, int) or "://" in str(target)
        # a file goes to FFmpeg alone: OpenCV's own AVI parser prints its complaints about a damaged file on stderr
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            self._cap = cv2.VideoCapture(target) if self.live else cv2.VideoCapture(str(target), cv2.CAP_FFMPEG)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(f"{label}: OpenCV cannot open it as a video{'' if self.live else ' (not a video file, or damaged)'}")
        count = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.count = int(count) if count > 0 and not self.live else None
        self.fps = float(fps) if fps > 0 else None
        self.read = 0
        self._t0: int | None = None
        self._stamp: int | None = None

    def grab(self) -> bool:
        """Take the next frame (without decoding it); False at the end or when the camera stops."""
        ok = self._cap.grab()
        if ok:
            now = time.monotonic_ns()
            if self.live:
                self._t0 = now if self._t0 is None else self._t0
                self._stamp = now - self._t0
            else:
                self._stamp = int(round(self._cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
        return ok

    def retrieve(self) -> tuple[int | None, np.ndarray]:
        """The grabbed frame's time (ns) and grey image.

        Raises
        ------
        ImageProblem
            If it cannot be decoded.
        """
        ok, image = self._cap.retrieve()
        if not ok or image is None:
            raise ImageProblem(f"frame {self.read}: OpenCV cannot decode it")
        self.read += 1
        return self._stamp, to_grey(image, "bgr")

    def frames(self):
        """Every frame as ``(t_ns, image, problem)``: ``(t_ns, None, why)`` for one that does not decode.

        A frame that cannot even be grabbed is skipped over when one of the
        next few grabs succeeds (it is reported as ``(None, None, why)``);
        otherwise the stream ends there, and :attr:`truncated` says so when
        the container stated more frames.
        """
        while True:
            failed = 0
            while not self.grab():
                failed += 1
                if self.count is None or self.read + failed >= self.count or failed > _SKIP_GRABS:
                    return
            for k in range(failed):
                yield None, None, f"frame {self.read + k}: cannot be read (damaged)"
            self.read += failed
            try:
                yield (*self.retrieve(), "")
            except ImageProblem as exc:
                self.read += 1
                yield self._stamp, None, str(exc)

    @property
    def truncated(self) -> str:
        """Why the file ended early ("" when it did not)."""
        if self.count is not None and self.read < self.count:
            return f"{self.label}: the video ends after {self.read} of the {self.count} frames its container states (truncated or damaged)"
        return ""

    def close(self) -> None:
        self._cap.release()

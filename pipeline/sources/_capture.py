"""Live cameras through OpenCV's ``VideoCapture``: the frame source a rig's camera driver looks like."""

from __future__ import annotations

from collections.abc import Iterator

from pipeline.sources._images import ImageProblem, SizeCheck
from pipeline.sources._protocol import CAMERAS, CameraDescription, ClosingSource, Frame, SourceDescription
from pipeline.sources._video import VideoStream

__all__ = ["CaptureSource"]


class CaptureSource(ClosingSource):
    """Two ``cv2.VideoCapture`` cameras as a :class:`pipeline.sources.FrameSource`.

    Each step grabs both cameras first and decodes them after, so that the
    two exposures are as close in time as the devices allow (OpenCV's way of
    syncing several cameras).  A pair's time is camera i's: a device's or a
    stream's is the host's monotonic clock at the grab (ns since the first);
    a video file's is its own timestamp (a file stands in for a camera in
    tests and demos).  The source ends when either camera stops delivering.

    Parameters
    ----------
    cam_i, cam_j : int or str
        A device index, a stream URL or a video file.
    calibration : calibration.Calibration, optional
        Image sizes are checked against it.

    Raises
    ------
    SourceError
        If OpenCV cannot open a camera.
    """

    def __init__(self, cam_i: int | str, cam_j: int | str, *, calibration=None):
        self.targets = {"i": cam_i, "j": cam_j}
        self.calibration = calibration
        self._streams: dict[str, VideoStream] = {}
        try:
            for cam, target in self.targets.items():
                self._streams[cam] = VideoStream(target, f"camera {cam} ({target!r})")
        except BaseException:
            self.close()
            raise
        self.stopped = ""

    def describe(self) -> SourceDescription:
        cameras = {}
        for cam, s in self._streams.items():
            what = f"device {self.targets[cam]}" if isinstance(self.targets[cam], int) else str(self.targets[cam])
            rate = f" at {s.fps:g} fps" if s.fps else ""
            cameras[cam] = CameraDescription(f"{what} (OpenCV VideoCapture{rate})", s.count, 8)
        clock = "host clock at each grab" if self._streams["i"].live else "video timestamps"
        fps = self._streams["i"].fps
        counts = [s.count for s in self._streams.values() if s.count is not None]
        pairs = min(counts) if len(counts) == 2 else None
        return SourceDescription("capture", f"{self.targets['i']!r}, {self.targets['j']!r}", cameras, clock, 1.0 / fps if fps else None,
                                 pairs, calibration=self.calibration)

    def frames(self) -> Iterator[Frame]:
        """Pairs as the cameras deliver them, until one stops (:attr:`stopped` then says which)."""
        sizes = SizeCheck(self.calibration)
        k = 0
        while True:
            grabbed = {cam: s.grab() for cam, s in self._streams.items()}
            if not all(grabbed.values()):
                self.stopped = ", ".join(f"camera {cam} delivered no frame after {self._streams[cam].read}" for cam, ok in grabbed.items() if not ok)
                return
            images, t_ns, status, detail = {}, None, "ok", ""
            for cam in CAMERAS:
                try:
                    t, images[cam] = self._streams[cam].retrieve()
                except ImageProblem as exc:
                    self._streams[cam].read += 1
                    status, detail = ("unreadable_image", f"camera {cam}: {exc}") if status == "ok" else (status, detail)
                    continue
                t_ns = t if cam == "i" else t_ns
                wrong = sizes.problem(cam, images[cam])
                if wrong and status == "ok":
                    status, detail = "wrong_size", f"camera {cam}: {wrong}"
            if status == "ok":
                yield Frame(k, t_ns, images["i"], images["j"])
            else:
                yield Frame(k, t_ns, status=status, detail=detail)
            k += 1

    def close(self) -> None:
        for s in self._streams.values():
            s.close()

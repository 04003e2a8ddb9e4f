"""One entry point for every layout: :func:`open_source` looks at what SOURCE is and opens its reader."""

from __future__ import annotations

from pathlib import Path

from microservo.errors import CalibrationError, SourceError
from pipeline.sources._bags import BagSource, McapSource
from pipeline.sources._files import FilesSource, folder_holdings
from pipeline.sources._protocol import FrameSource

__all__ = ["open_source"]


def open_source(
    path,
    *,
    cam_i: str | None = None,
    cam_j: str | None = None,
    topic_i: str | None = None,
    topic_j: str | None = None,
    fps: float | None = None,
    calibration=None,
    workers: int | None = None,
) -> FrameSource:
    """Open a recording of frame pairs in any of the layouts microservo reads.

    ==========================================  ====================================  ==========================
    SOURCE                                      cameras named by                      frame times
    ==========================================  ====================================  ==========================
    a recording folder (``frames.csv``)         its ``cam_i``/``cam_j`` columns       ``frames.csv``
    a folder of images, stacks or videos        ``cam_i``, ``cam_j`` (relative)       ``fps``, or the files'
    a rosbag2 folder (``metadata.yaml``)        ``topic_i``, ``topic_j``              header stamps
    a plain ``.mcap`` file                      ``topic_i``, ``topic_j``              header stamps
    ==========================================  ====================================  ==========================

    Parameters
    ----------
    path : path
        SOURCE.
    cam_i, cam_j : str, optional
        Each camera's sub-folder, glob, TIFF stack or video, relative to SOURCE.
    topic_i, topic_j : str, optional
        Each camera's image topic in a bag or an MCAP file.
    fps : float, optional
        Frame rate for image files without times (overrides the files' own times).
    calibration : calibration.Calibration, optional
        The rig's calibration; image sizes are checked against it.  Without
        it a recording folder's ``calibration.json`` is used, and a folder of
        camera files' ``calibration.json`` when it holds one.
    workers : int, optional
        Threads decoding image files ahead (default: the machine's cores).

    Returns
    -------
    FrameSource
        :class:`pipeline.recording.RecordingSource`,
        :class:`~pipeline.sources.FilesSource`,
        :class:`~pipeline.sources.BagSource` or
        :class:`~pipeline.sources.McapSource`.

    Raises
    ------
    SourceError
        If SOURCE is none of these, an option does not fit it, or a camera or
        topic is not named (the message lists what SOURCE holds).
    """
    from pipeline.recording import RecordingSource, open_recording

    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: no such file or folder")
    bag = path.is_dir() and (path / "metadata.yaml").is_file()
    mcap = path.is_file() and path.suffix.lower() == ".mcap"
    cams = [f"--cam-{c}" for c, v in (("i", cam_i), ("j", cam_j)) if v]
    topics = [f"--topic-{c}" for c, v in (("i", topic_i), ("j", topic_j)) if v]
    if bag or mcap:
        what = "a ROS 2 bag" if bag else "an MCAP file"
        if cams:
            raise SourceError(f"{path}: {' and '.join(cams)}: {what} holds topics; name the cameras with --topic-i and --topic-j")
        if fps is not None:
            raise SourceError(f"{path}: --fps: {what}'s frame times are its messages' header stamps")
        return (BagSource if bag else McapSource)(path, topic_i, topic_j, calibration=calibration)
    if topics:
        raise SourceError(f"{path}: {' and '.join(topics)} name the topics of a ROS 2 bag (a folder with metadata.yaml) or an .mcap file; "
                          "this is neither")
    if path.is_file():
        hint = " (a rosbag2 storage file: pass the bag's folder)" if path.suffix.lower() == ".db3" else ""
        raise SourceError(f"{path}: expected a folder (a recording, or camera files with --cam-i/--cam-j), a ROS 2 bag folder "
                          f"or an .mcap file{hint}")
    if cams:
        if cam_i is None or cam_j is None:
            raise SourceError(f"{path}: name both cameras: --cam-i PATH --cam-j PATH (relative to the folder)")
        if calibration is None and (path / "calibration.json").is_file():
            from calibration import load_calibration

            try:
                calibration = load_calibration(path / "calibration.json")
            except (CalibrationError, OSError) as exc:
                raise SourceError(f"{path}: unusable calibration: {exc}") from None
        return FilesSource(path, cam_i, cam_j, fps=fps, calibration=calibration, workers=workers)
    if (path / "frames.csv").is_file():
        if fps is not None:
            raise SourceError(f"{path}: --fps: a recording folder's frame times are frames.csv's t_ns")
        return RecordingSource(open_recording(path, calibration=calibration), workers=workers)
    raise SourceError(f"{path}: not a recording folder (no frames.csv): name each camera's images with --cam-i PATH --cam-j PATH "
                      f"(relative to the folder); it holds:\n{folder_holdings(path)}")

"""The options every command that reads frames shares (``process``, ``calibrate``, ``import``): SOURCE and how to read it."""

from __future__ import annotations

import math

SOURCE_HELP = ("a recording folder (frames.csv), a folder of camera files (with --cam-i/--cam-j), "
               "a ROS 2 bag folder or an .mcap file (with --topic-i/--topic-j)")

#: ``--fps``'s range: frame times are integer ns, so at most 1e9 frames per second (faster, two frames share a time); at
#: least one per 1e6 s (11.6 days, slower than any time-lapse), so that the track's sample time and its square stay finite
MIN_FPS, MAX_FPS = 1e-6, 1e9


def add_source_arguments(parser) -> None:
    """SOURCE and the options that say how to read it, the calibration and the parts' diameters."""
    parser.add_argument("source", metavar="SOURCE", help=SOURCE_HELP)
    g = parser.add_argument_group("reading SOURCE (see the README's 'Your rig's data')")
    g.add_argument("--cam-i", metavar="PATH", help="camera i's images relative to SOURCE: a sub-folder, a glob, a TIFF stack or a video")
    g.add_argument("--cam-j", metavar="PATH", help="camera j's, likewise")
    g.add_argument("--topic-i", metavar="TOPIC", help="camera i's image topic in a ROS 2 bag or an MCAP file")
    g.add_argument("--topic-j", metavar="TOPIC", help="camera j's image topic")
    g.add_argument("--fps", type=float, metavar="HZ", help="frame rate of image files without times (frame k at k/HZ; overrides the files' times)")
    g.add_argument("--calibration", metavar="FILE", help="the rig's calibration.json (default: SOURCE's calibration.json)")
    g.add_argument("--diameter-a", type=float, metavar="UM", help="a's diameter, µm (default: meta.json's, else measured from the images)")
    g.add_argument("--diameter-b", type=float, metavar="UM", help="b's diameter, µm (likewise)")


def open_source_of(args, *, calibration=None, workers: int | None = None):
    """The frame source ``args`` name, opened with ``--calibration`` (or ``calibration``) when given.

    Raises
    ------
    SourceError, CalibrationError, ValueError
        For a bad option or a source that cannot be read (one line naming it).
    """
    from calibration import load_calibration
    from pipeline.sources import open_source

    for name in ("fps", "diameter_a", "diameter_b"):
        value = getattr(args, name)
        if value is not None and not 0 < value < math.inf:
            raise ValueError(f"--{name.replace('_', '-')}: expected a finite number > 0, got {value}")
    if args.fps is not None and not MIN_FPS <= args.fps <= MAX_FPS:
        raise ValueError(f"--fps: expected a frame rate from {MIN_FPS:g} to {MAX_FPS:g} Hz (frames 1 ns to 11.6 days apart), got {args.fps:g}")
    if args.calibration is not None:
        calibration = load_calibration(args.calibration)
    return open_source(args.source, cam_i=args.cam_i, cam_j=args.cam_j, topic_i=args.topic_i, topic_j=args.topic_j, fps=args.fps,
                       calibration=calibration, workers=workers)


def required_calibration(args, description):
    """The calibration to measure with: ``--calibration``'s or the source's; a clear error without one."""
    from microservo.errors import SourceError

    if description.calibration is None:
        raise SourceError(f"{args.source}: no calibration: pass --calibration FILE (a calibration.json; "
                          "`microservo calibrate` makes one from frames of known stage moves)")
    return description.calibration


def given_diameters(args, description) -> dict[str, tuple[float, str]]:
    """The diameters known before any image is measured: ``--diameter-x``, else the source's (meta.json), by object."""
    out = {}
    for name in ("a", "b"):
        option = getattr(args, f"diameter_{name}")
        if option is not None:
            out[name] = (float(option), f"--diameter-{name}")
        elif name in description.diameters_um:
            out[name] = (float(description.diameters_um[name]), "meta.json")
    return out


def nothing_usable(source, frames: int, problems: list) -> str:
    """The one line saying that no frame of ``source`` could be used, with the first problem."""
    if not frames:
        return f"{source}: no frame pairs"
    counts: dict[str, int] = {}
    for _, status, _ in problems:
        counts[status] = counts.get(status, 0) + 1
    summary = ", ".join(f"{n} {status}" for status, n in sorted(counts.items(), key=lambda kv: -kv[1]))
    first = f" (first: {problems[0][2]})" if problems else ""
    return f"{source}: no usable frame of {frames}: {summary}{first}"

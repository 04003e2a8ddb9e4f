"""``microservo process SOURCE --out run.mcap [--csv poses.csv]``: a rig's frames through the vision pipeline.

SOURCE is any frame source :func:`pipeline.sources.open_source` reads: the
native recording folder (DESIGN.md's format), a folder of camera files
(``--cam-i``/``--cam-j``), a ROS 2 bag or an MCAP file
(``--topic-i``/``--topic-j``); ``--calibration FILE`` names the rig's
calibration when SOURCE does not hold one.  The parts' diameters are
``--diameter-a``/``--diameter-b``, else the recording's ``meta.json``, else
measured from the images (:func:`measure_diameters`: the median over the
first good frames); the summary says which, and the run configuration
records them, so a replay uses the same.

Every frame pair is decoded — image files on a pool of threads, one frame
per thread, ahead of the pipeline; OpenCV's decoder releases the GIL — and
goes through the shared loop's stages
``extract`` (both cameras' features), ``reconstruct`` (``/pose/raw``),
``track`` (``/pose/filtered``, the online filter) and ``collision`` (a and b,
every frame).  The log holds each stage's output, the images, the overlays
drawn from the features and the 3-D scene, plus ``/truth`` when the
recording has ``truth.csv`` (a synthetic one).  The run configuration in the
log carries the calibration and every stage's parameters, so ``replay
--rerun-from`` re-runs it.

``--csv`` writes poses.csv: the main columns are the RTS-smoothed poses
(filterpy's smoother over the whole run, per object; the diameter is the
median of the measured ones), the ``raw_*`` columns the per-frame
reconstruction, ``status`` the per-frame status (``ok`` or why there is no
measurement).  The track's sample time is the recording's frame interval;
b's filter takes the recorded stage positions where frames.csv has them
(:mod:`pipeline.track`, ``driven="stage_position"``; with the tilt columns
too, ``"stage_pose"``; each such frame's step carries them as a ``/stage``
message with status ``recorded``), the IMM from the images alone otherwise.  ``--image-every N`` logs the
images of every N-th frame only (all frames are extracted from).

Bad frames lose nothing else: a missing image file (``missing_frame``), an
undecodable one (``corrupt_frame``), one of another size than the
calibration's (``wrong_size``), a blank one (``all_white`` /
``all_black``) or an object out of view get their status on the feature and
pose topics and in poses.csv, and processing goes on; frames without a
usable time (``bad_row``, ``non_increasing_time``) or without a partner of
the other camera (``unpaired``) cannot be placed in the log and are listed in
the summary.  The command exits 0 when some frame gave a pose.  A SOURCE that
cannot be read, a calibration that cannot recover 3-D, or a source in which
no frame gave a pose is an error (exit 2).
"""

from __future__ import annotations

import itertools
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

HELP = "run a rig's frames (any source) through extraction, reconstruction, tracking and collision detection into a run log"

#: The last stage ``process`` runs (the graph's stages up to the collision detector; there is no plant to control).
LAST_STAGE = "collision"
_LISTED = 20  # problem frames listed one by one in the summary
#: Good frames over which unknown diameters are measured (their median): the first detections settle within a few.
DIAMETER_FRAMES = 10


def add_arguments(parser) -> None:
    from pipeline.commands._sources import add_source_arguments

    add_source_arguments(parser)
    parser.add_argument("--out", required=True, metavar="RUN.mcap", help="the run log to write")
    parser.add_argument("--csv", metavar="POSES.csv", help="also write poses.csv (RTS-smoothed poses, raw_* per frame, status)")
    parser.add_argument("--force", action="store_true", help="replace an existing run log")
    parser.add_argument("--workers", type=int, default=None, help="decoding threads (default: the machine's cores)")
    parser.add_argument("--image-every", type=int, default=1, metavar="N",
                        help="log the images of every N-th frame only (default 1: all; SOURCE keeps them all)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def process_config(description, calibration, diameters_um: dict) -> dict:
    """The run configuration of a source: its calibration, the parts' diameters and the frame interval in the stages.

    ``description`` is the source's :class:`~pipeline.sources.SourceDescription`
    (recorded as the configuration's ``source``), ``diameters_um`` the
    diameters by object (an unknown one left out).  The track's sample time
    is the source's frame interval; b's filter is driven by the recorded
    stage positions (and tilts) when the frames carry them.
    """
    from calibration import calibration_to_dict
    from pipeline.loop import effective_config

    cal = calibration_to_dict(calibration)
    diameters = {f"diameter_{name}_um": diameters_um.get(name) or 0.0 for name in ("a", "b")}
    dt_s = frame_interval_s(description)
    driven = "stage_pose" if description.has_stage_tilt else "stage_position" if description.has_stage else "none"
    return effective_config({
        "source": description.to_config(),
        "extract": {"calibration": cal, **diameters},
        "reconstruct": {"calibration": cal, **diameters},
        "track": {"dt_s": dt_s, "keep_history": True, "driven": driven},
    })


def frame_interval_s(description) -> float:
    """The track's sample time for a source: its frame interval, else the track's default."""
    from pipeline.track import TrackParams

    return description.frame_interval_s or TrackParams.dt_s


def measure_diameters(frames, calibration, dt_s: float) -> tuple[dict[str, tuple[float, int]], list]:
    """The parts' diameters measured from the images: the median over the first good frames.

    The first :data:`DIAMETER_FRAMES` good frames go through the vision
    stages (extract, reconstruct, track: the extract stage predicts from the
    track, whose sample time is ``dt_s``) with the diameters unknown (first
    detections of both parts); each part's diameter is the median of the
    frames that measured it, robust to a first detection that went wrong.

    Parameters
    ----------
    frames : iterator of pipeline.sources.Frame
        Read up to the last frame measured (and no further).
    calibration : calibration.Calibration

    Returns
    -------
    diameters : dict of str to (float, int)
        Object -> (diameter µm, number of frames it was measured in); a part
        measured in no frame is left out.
    read : list of Frame
        The frames taken from ``frames``, to be processed like the rest.
    """
    import numpy as np

    from calibration import calibration_to_dict
    from pipeline.loop import Step, build_stages, effective_config
    from pipeline.loop import run as run_loop
    from pipeline.reconstruct import MEASURED

    cal = calibration_to_dict(calibration)
    config = effective_config({"extract": {"calibration": cal}, "reconstruct": {"calibration": cal}, "track": {"dt_s": dt_s}})
    stages = build_stages(config, stop="track")
    read: list = []
    values: dict[str, list[float]] = {"a": [], "b": []}

    def good_frames():
        good = 0
        for frame in frames:
            read.append(frame)
            if frame.status == "ok":
                yield Step(frame.index, frame.t_ns, {"/cam_i/image": frame.image_i, "/cam_j/image": frame.image_j})
                good += 1
                if good == DIAMETER_FRAMES:
                    return

    def sink(step):
        for name, pose in step.messages["/pose/raw"].objects.items():
            if pose.status in MEASURED:
                values[name].append(pose.diameter_um)

    run_loop(good_frames(), stages, sink)
    return {name: (float(np.median(v)), len(v)) for name, v in values.items() if v}, read


def _truth_messages(description) -> dict:
    """``t_ns -> PosesMessage`` objects of the source's exact poses (a synthetic recording's truth.csv)."""
    from pipeline.messages import ObjectPose

    by_time: dict[int, dict] = {}
    for row in description.truth:
        by_time.setdefault(row.t_ns, {})[row.object] = ObjectPose(row.end_center_um, row.axis, row.diameter_um, "ok")
    return {t: objects for t, objects in by_time.items() if set(objects) == {"a", "b"}}


def source_steps(frames, truth: dict, *, skipped: list | None = None):
    """The frames as loop steps: ``(Step, Frame)``.

    A good frame's step holds both images (and ``/truth`` when known); a frame
    whose images cannot be used holds both cameras' features with the frame's
    status, so the stages after extraction still run (and the filter
    predicts).  Frames without a usable time or without a partner are not
    steps: they are appended to ``skipped`` as ``(index, status, detail)``.
    """
    from pipeline.extract import unavailable_features
    from pipeline.log import EncodedImage
    from pipeline.loop import Step
    from pipeline.messages import FeaturesMessage, PosesMessage, StageMessage, StageState
    from pipeline.sources import FEATURE_STATUSES

    for frame in frames:
        if frame.t_ns is None or frame.status not in ("ok", *FEATURE_STATUSES):
            if skipped is not None:
                skipped.append((frame.index, frame.status, frame.detail))
            continue
        t_ns, k = frame.t_ns, frame.index
        if frame.status == "ok":
            # PNG frames keep their own bytes in the log (no re-compression), others their pixels
            messages = {
                f"/cam_{cam}/image": EncodedImage(img, png) if png is not None else img
                for cam, img, png in (("i", frame.image_i, frame.png_i), ("j", frame.image_j, frame.png_j))
            }
        else:
            features = unavailable_features(FEATURE_STATUSES[frame.status])
            messages = {f"/cam_{cam}/features": FeaturesMessage(t_ns, k, features) for cam in ("i", "j")}
        if t_ns in truth:
            messages["/truth"] = PosesMessage(t_ns, k, truth[t_ns])
        if frame.stage_um is not None:  # b's filter takes the recorded stage position and tilts (pipeline.track)
            position = StageState(frame.stage_um, (0.0, 0.0, 0.0), frame.stage_tilt_rad)
            messages["/stage"] = StageMessage(t_ns, k, "recorded", position, position)
        yield Step(k, t_ns, messages), frame


@dataclass
class ProcessSummary:
    """What :func:`process_source` did.

    Attributes
    ----------
    frames : int
        Steps processed (frames with a time and both cameras).
    wall_s : float
    statuses : dict
        Object name -> Counter of its ``/pose/raw`` statuses.
    problems : list of (frame, status, detail)
        Frames whose images could not be used, and frames that could not be placed (no usable time, no partner).
    measured_frames : int
        Frames in which a or b got a pose.
    good_frames : int
        Frames whose images were both usable.
    unplaced : int
        Frames that could not be steps (no usable time, no partner of the other camera).
    diameters : dict of str to (float or None, str)
        Object -> the diameter the stages used (µm; None: unknown) and where it came from.
    raw : list of PosesMessage
        Every step's ``/pose/raw``.
    smoothed : list of PosesMessage
        Every step's RTS-smoothed poses.
    """

    frames: int = 0
    wall_s: float = 0.0
    statuses: dict = field(default_factory=lambda: {name: Counter() for name in ("a", "b")})
    problems: list = field(default_factory=list)
    measured_frames: int = 0
    good_frames: int = 0
    unplaced: int = 0
    diameters: dict = field(default_factory=dict)
    raw: list = field(default_factory=list)
    smoothed: list = field(default_factory=list)


def process_source(
    source, out, *, calibration, diameters: dict | None = None, image_every: int = 1, overwrite: bool = False, progress: bool = True,
) -> ProcessSummary:
    """Run an opened frame source through the stages into the run log ``out`` (see the module docstring).

    Parameters
    ----------
    source : pipeline.sources.FrameSource
    out : path
    calibration : calibration.Calibration
    diameters : dict of str to (float, str), optional
        Known diameters by object with where they come from; the others are
        measured (:func:`measure_diameters`).
    image_every : int
        Every frame's images are extracted from; only every ``image_every``-th
        frame's images are logged (compressing two 5-Mpx images costs about as
        much as decoding one: a long run that does not need them all in the
        log is faster without).
    """
    import json

    from tqdm import tqdm

    from pipeline.log import DEFAULT_COMPRESSION_LEVEL, IMAGE_TOPICS, RunWriter
    from pipeline.loop import build_stages
    from pipeline.loop import run as run_loop
    from pipeline.reconstruct import MEASURED
    from pipeline.sources import FEATURE_STATUSES

    description = source.describe()
    summary = ProcessSummary(diameters=dict(diameters or {}))
    frames = source.frames()
    t0 = time.perf_counter()
    read: list = []
    if any(name not in summary.diameters for name in ("a", "b")):
        measured, read = measure_diameters(frames, calibration, frame_interval_s(description))
        for name in ("a", "b"):
            if name not in summary.diameters:
                d, n = measured.get(name, (None, 0))
                how = f"measured: median of {n} frames" if n else f"unknown: not measured in the first {DIAMETER_FRAMES} good frames"
                summary.diameters[name] = (d, how)
    else:
        read = list(itertools.islice(frames, 1))
    config = process_config(description, calibration, {name: d for name, (d, _) in summary.diameters.items()})
    config["source"]["diameters"] = {name: {"diameter_um": d, "from": where} for name, (d, where) in summary.diameters.items()}
    stages = build_stages(config, stop=LAST_STAGE)
    track = next(fn for s, fn in stages if s.name == "track")
    attachments = {"calibration.json": json.dumps(config["extract"]["calibration"], indent=2).encode()}
    if description.kind == "recording":
        root = description.path
        attachments |= {name: (Path(root) / name).read_bytes() for name in ("frames.csv", "meta.json") if (Path(root) / name).is_file()}
    skipped: list = []
    frames_of = {}
    bar = tqdm(total=description.pairs, unit="frame", desc="process", disable=not progress)
    # PNG frames go into the log as they are (foxglove.CompressedImage): zstd over them would
    # only cost time, so such a log's chunks are written uncompressed
    pngs = any(f.png_i is not None for f in read if f.status == "ok")
    with RunWriter(
        out,
        config=config,
        calibration=config["extract"]["calibration"],
        attachments=attachments,
        overwrite=overwrite,
        compression_level=0 if pngs else DEFAULT_COMPRESSION_LEVEL,
    ) as writer:

        def steps():
            for step, frame in source_steps(itertools.chain(read, frames), _truth_messages(description), skipped=skipped):
                frames_of[step.t_ns] = frame
                yield step

        def sink(step):
            writer.write_step(step if step.frame % image_every == 0 else step.without(IMAGE_TOPICS))
            frame = frames_of.pop(step.t_ns)
            raw = step.messages["/pose/raw"]
            summary.raw.append(raw)
            for name, pose in raw.objects.items():
                summary.statuses[name][pose.status] += 1
            summary.measured_frames += any(p.status in MEASURED for p in raw.objects.values())
            if frame.status != "ok":
                summary.problems.append((step.frame, FEATURE_STATUSES[frame.status], frame.detail))
            else:
                summary.good_frames += 1
            bar.update()

        try:
            summary.frames = run_loop(steps(), stages, sink)
        finally:
            bar.update(len(skipped))
            bar.close()
    summary.wall_s = time.perf_counter() - t0
    summary.problems += skipped
    summary.unplaced = len(skipped)
    summary.problems.sort(key=lambda p: p[0])
    summary.smoothed = track.smoothed()
    return summary


def print_problems(problems: list) -> None:
    """The summary's list of frames with a problem (the first few one by one)."""
    if problems:
        print(f"  frames with a problem: {len(problems)}")
        for frame, status, detail in problems[:_LISTED]:
            print(f"    frame {frame}: {status}: {detail}")
        if len(problems) > _LISTED:
            print(f"    ... and {len(problems) - _LISTED} more")


def run(args) -> int:
    from microservo.errors import SourceError
    from pipeline.commands._sources import given_diameters, nothing_usable, open_source_of, required_calibration
    from pipeline.log import write_poses_csv

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: expected a count >= 1, got {args.workers}")
    if args.image_every < 1:
        raise ValueError(f"--image-every: expected a count >= 1, got {args.image_every}")
    with open_source_of(args, workers=args.workers) as source:
        description = source.describe()
        calibration = required_calibration(args, description)
        s = process_source(
            source,
            args.out,
            calibration=calibration,
            diameters=given_diameters(args, description),
            image_every=args.image_every,
            overwrite=args.force,
            progress=not args.quiet,
        )
    print(f"processed {args.source}: {s.frames} frames in {s.wall_s:.1f} s ({s.frames / max(s.wall_s, 1e-9):.1f} frames/s); wrote {args.out}")
    for line in description.lines():
        print(f"  {line}")
    for name, (d, where) in s.diameters.items():
        print(f"  diameter {name}: " + (f"{d:.3f} µm ({where})" if d else where))
    for name in ("a", "b"):
        counts = ", ".join(f"{status} {n}" for status, n in s.statuses[name].most_common())
        print(f"  /pose/raw {name}: {counts}")
    print_problems(s.problems)
    for warning in description.warnings:
        print(f"  warning: {warning}")
    if s.good_frames == 0:
        raise SourceError(nothing_usable(args.source, s.frames + s.unplaced, s.problems))
    if s.measured_frames == 0:
        raise SourceError(f"{args.source}: no frame gave a pose of a or b (see the statuses above)")
    if args.csv:
        rows = write_poses_csv(args.csv, s.smoothed, s.raw)
        print(f"wrote {args.csv}: {rows} rows (main columns RTS-smoothed, raw_* per frame)")
    return 0

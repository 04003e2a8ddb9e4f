"""``microservo bench process``: whole-run throughput of ``process`` vs decoding the same images alone.

The peer reads the same recording through the same decoding pool
(:meth:`pipeline.recording.RecordingSource.frames`: one frame per thread,
``cv2.imdecode``) and does nothing else; ``process`` decodes the same way and
runs extraction, reconstruction, tracking, collision detection and the run
log on the main thread meanwhile: once logging every frame's images (the
default), once logging one frame's in ten.  The ratio of the frame rates is
the target's measure.  Without ``--recording`` the first frames of
``data/scenarios/clean.toml`` are rendered into a temporary folder.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from pipeline import SCENARIOS_DIR

HELP = "process: whole-run frame rate vs decoding the same recording's images alone (same thread pool)"

TARGET_RATIO = 0.8
#: ``process --image-every`` values measured: all images logged (the default), and one frame in ten.
IMAGE_EVERY = (1, 10)


def add_arguments(parser) -> None:
    parser.add_argument("--recording", metavar="REC/", help="recording folder (default: render --frames of clean.toml)")
    parser.add_argument("--frames", type=int, default=40, help="frames to render without --recording (default 40)")
    parser.add_argument("--workers", type=int, default=None, help="decoding threads (default: the machine's cores)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each (default 3)")


def _render(frames: int, folder: Path) -> Path:
    import dataclasses

    from synth_images import load_scenario, write_recording

    sc = load_scenario(SCENARIOS_DIR / "clean.toml")
    run = dataclasses.replace(sc.run, duration_s=frames / sc.run.frame_rate_hz)
    return write_recording(dataclasses.replace(sc, run=run), folder / "clean", progress=False)


def run(args) -> int:
    from pipeline.bench._timing import print_table
    from pipeline.commands.process import process_source
    from pipeline.recording import RecordingSource, open_recording

    if args.repeat < 1 or args.frames < 2:
        raise ValueError(f"--repeat and --frames: expected >= 1 and >= 2, got {args.repeat} and {args.frames}")
    workers = args.workers or os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="microservo-bench-process-") as tmp:
        root = Path(args.recording) if args.recording else _render(args.frames, Path(tmp))
        recording = open_recording(root)
        source = RecordingSource(recording, workers=workers)
        diameters = {name: (d, "meta.json") for name, d in source.describe().diameters_um.items()}
        n = len(recording.frames)
        decode = []
        process = {every: [] for every in IMAGE_EVERY}
        sizes = {}
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            for _frame in source.frames():
                pass
            decode.append(n / (time.perf_counter() - t0))
            for every in IMAGE_EVERY:
                log = Path(tmp) / f"run-{every}.mcap"
                summary = process_source(source, log, calibration=recording.calibration, diameters=diameters, image_every=every,
                                         overwrite=True, progress=False)
                process[every].append(summary.frames / summary.wall_s)
                sizes[every] = log.stat().st_size / 1e6
    dec = statistics.median(decode)
    print(f"{root}: {n} frame pairs; {workers} decoding threads; median of {args.repeat} runs each; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other work may share them)")
    rows = [["peer: decode the images alone", min(decode), dec, max(decode), 1.0, "", ""]]
    for every, rates in process.items():
        proc = statistics.median(rates)
        what = "every frame's images" if every == 1 else f"every {every}th frame's images"
        rows.append([f"process, logging {what} ({sizes[every]:.0f} MB)", min(rates), proc, max(rates), proc / dec,
                     f">= {TARGET_RATIO:g}", "met" if proc / dec >= TARGET_RATIO else "NOT MET"])
    print_table("whole-run throughput, frame pairs per second", ["run", "min", "median", "max", "ratio", "target", ""], rows)
    return 0

"""``microservo import SOURCE [--cam-i P --cam-j P | --topic-i T --topic-j T] [--fps HZ] --out REC/``: any source as a native recording.

Every usable frame pair of SOURCE (:func:`pipeline.sources.open_source`) is
written in DESIGN.md's layout, so every other command reads it as it is:

* ``cam_i/000000.png``, ``cam_j/...`` — the same pixels, grey, as PNG (a
  16-bit image stays 16-bit; a PNG frame of the source is copied byte for
  byte);
* ``frames.csv`` — ``t_ns,cam_i,cam_j`` with the source's times (and the
  stage columns when its frames carry stage positions);
* ``calibration.json`` — when ``--calibration`` names one or SOURCE holds one;
* ``meta.json`` — the diameters when known (``--diameter-a``/``-b`` or the
  source's), each camera's bit depth, and where the frames came from.

Frames that cannot be written (unreadable, of another size, without a time
or a partner) are listed with their status and detail; the command exits 0
with the count, and 2 when no frame could be written.
"""

from __future__ import annotations

HELP = "write any frame source (image folders, TIFF stacks, videos, ROS 2 bags, MCAP) as a native recording folder"


def add_arguments(parser) -> None:
    from pipeline.commands._sources import add_source_arguments

    add_source_arguments(parser)
    parser.add_argument("--out", required=True, metavar="REC/", help="the recording folder to write (created; must be empty unless --force)")
    parser.add_argument("--force", action="store_true", help="write into an existing non-empty folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    import csv
    import json
    from pathlib import Path

    import cv2
    from tqdm import tqdm

    from calibration import save_calibration
    from microservo import __version__
    from microservo.errors import SourceError
    from microservo.recording_format import FRAMES_COLUMNS, PNG_WRITE_PARAMS, STAGE_COLUMNS, STAGE_TILT_COLUMNS
    from pipeline.commands._sources import given_diameters, nothing_usable, open_source_of
    from pipeline.commands.process import print_problems

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not args.force)):
        raise FileExistsError(f"{out}: exists and is not an empty folder (use --force to write into it)")
    with open_source_of(args) as source:
        description = source.describe()
        for sub in ("cam_i", "cam_j"):
            (out / sub).mkdir(parents=True, exist_ok=True)
        if description.calibration is not None:
            save_calibration(description.calibration, out / "calibration.json")
        digits = max(6, len(str((description.pairs or 1) - 1)))
        problems, written, read = [], 0, 0
        with open(out / "frames.csv", "w", newline="", encoding="utf-8") as f:
            rows = csv.writer(f)
            tilts = description.has_stage_tilt
            rows.writerow(FRAMES_COLUMNS + (STAGE_COLUMNS if description.has_stage else ()) + (STAGE_TILT_COLUMNS if tilts else ()))
            for frame in tqdm(source.frames(), total=description.pairs, unit="frame", desc="import", disable=args.quiet):
                read += 1
                if frame.status != "ok":
                    problems.append((frame.index, frame.status, frame.detail))
                    continue
                names = [f"{cam}/{written:0{digits}d}.png" for cam in ("cam_i", "cam_j")]
                for name, image, png in zip(names, (frame.image_i, frame.image_j), (frame.png_i, frame.png_j)):
                    if png is not None:
                        (out / name).write_bytes(png)
                    elif not cv2.imwrite(str(out / name), image, list(PNG_WRITE_PARAMS)):
                        raise OSError(f"{out / name}: could not be written")
                stage = [repr(float(c)) for c in frame.stage_um] if description.has_stage else []
                stage += [repr(float(c)) for c in frame.stage_tilt_rad] if tilts else []
                rows.writerow([frame.t_ns, *names, *stage])
                written += 1
        diameters = {name: d for name, (d, _) in given_diameters(args, description).items()}
        meta = {
            "objects": {name: {"diameter_um": d} for name, d in diameters.items()},
            "frames": written,
            "frame_rate_hz": 1.0 / description.frame_interval_s if description.frame_interval_s else None,
            "bit_depth": {cam: c.bit_depth for cam, c in description.cameras.items()},
            "imported_from": description.to_config(),
            "generator": f"microservo import {__version__}",
        }
        (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    print(f"imported {args.source}: {written} of {read} frames -> {out}")
    for line in description.lines():
        print(f"  {line}")
    if description.calibration is None:
        print("  no calibration given: pass --calibration FILE to process it, or add calibration.json to the folder")
    print_problems(problems)
    if written == 0:
        raise SourceError(nothing_usable(args.source, read, problems))
    return 0

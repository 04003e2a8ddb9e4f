"""Writing a scenario as a recording folder (DESIGN.md's format).

::

    calibration.json   the scenario's calibration
    frames.csv         t_ns,cam_i,cam_j[,stage_x_um,stage_y_um,stage_z_um[,stage_tilt_x_rad,stage_tilt_y_rad]]
    cam_i/000000.png   8- or 16-bit grey (a 12-bit sensor: 0..4095 in 16 bits); .jpg with ``[output] format = "jpeg"``
    cam_j/000000.png
    meta.json          objects' diameters and lengths, scenario, frame rate, image size
    truth.csv          t_ns,object,x_um,y_um,z_um,axis_x,axis_y,axis_z,diameter_um
    truth_views.csv    per frame, camera and object: the exact image features (synthetic extra)

Rows are appended and flushed frame by frame, each after both of its images
are on disk, so an interrupted render leaves a valid, shorter recording.
"""

from __future__ import annotations

import csv
import json
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
from tqdm import tqdm

from calibration import save_calibration
from microservo import __version__
from microservo.recording_format import FRAMES_COLUMNS, PNG_WRITE_PARAMS, STAGE_COLUMNS, STAGE_TILT_COLUMNS, TRUTH_COLUMNS, tilts_of_axis
from synth_images._render import CAMERAS, render_pair
from synth_images._scenario import Scenario

__all__ = ["TRUTH_VIEWS_HEADER", "write_recording"]

TRUTH_VIEWS_HEADER = [
    "t_ns", "camera", "object", "end_u_px", "end_v_px", "axis_u", "axis_v", "phi_rad", "diameter_px",
    "limb_left_a", "limb_left_b", "limb_left_c", "limb_right_a", "limb_right_b", "limb_right_c",
    "sigma_px", "in_view", "end_in_view", "end_blocked_by", "blocked_by", "visible_fraction",
]


def _num(x) -> str:
    return repr(float(x))


def _views_rows(t_ns: int, pair) -> list[list]:
    rows = []
    for camera in CAMERAS:
        for name, v in pair.views[camera].items():
            limbs = [_num(c) for limb in v.limbs for c in limb.coeffs] if v.limbs is not None else [""] * 6
            rows.append(
                [t_ns, camera, name, *map(_num, v.end_point_px), *map(_num, v.axis_px), _num(v.phi_rad), _num(v.diameter_px)]
                + limbs
                + [_num(v.sigma_px), int(v.in_view), int(v.end_in_view), "|".join(v.end_blocked_by), "|".join(v.blocked_by), _num(v.visible_fraction)]
            )
    return rows


def write_recording(scenario: Scenario, out_dir, *, force: bool = False, progress: bool = True) -> Path:
    """Render every frame of ``scenario`` into the folder ``out_dir``.

    Parameters
    ----------
    scenario : Scenario
    out_dir : path
        Created if missing; an existing non-empty folder is refused unless
        ``force`` (then its recording files are overwritten).
    force : bool
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    FileExistsError
        If ``out_dir`` is a non-empty folder and ``force`` is false.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out}: folder exists and is not empty (use --force to overwrite it)")
    for sub in ("cam_i", "cam_j"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    save_calibration(scenario.calibration, out / "calibration.json")
    run = scenario.run
    meta = {
        "objects": {
            name: {"diameter_um": part.diameter_um, "length_um": part.length_um} for name, part in (("a", scenario.a), ("b", scenario.b))
        },
        "scenario": {"name": run.name, "description": run.description, "file": scenario.path.name, "seed": run.seed},
        "frames": run.n_frames,
        "frame_rate_hz": run.frame_rate_hz,
        "image_size_px": list(run.image_size_px),
        "bit_depth": scenario.sensor.bit_depth,
        "exposure_s": scenario.sensor.exposure_s,
        "generator": f"microservo render {__version__}",
        "synthetic": True,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")

    stage = scenario.trajectory.record_stage
    # the tilt stage holds an axis pointing up (and so does every slerp between two such waypoints)
    tilts = stage and all(w.axis[2] > 0 for w in scenario.trajectory.waypoints)
    output = scenario.output
    params = [cv2.IMWRITE_JPEG_QUALITY, output.jpeg_quality] if output.format == "jpeg" else list(PNG_WRITE_PARAMS)
    times = run.frame_times_ns()
    digits = max(6, len(str(run.n_frames - 1)))
    with (
        open(out / "frames.csv", "w", newline="", encoding="utf-8") as f_frames,
        open(out / "truth.csv", "w", newline="", encoding="utf-8") as f_truth,
        open(out / "truth_views.csv", "w", newline="", encoding="utf-8") as f_views,
        ThreadPoolExecutor(max_workers=2, thread_name_prefix="png") as writers,
    ):
        w_frames, w_truth, w_views = csv.writer(f_frames), csv.writer(f_truth), csv.writer(f_views)
        w_frames.writerow(FRAMES_COLUMNS + (STAGE_COLUMNS if stage else ()) + (STAGE_TILT_COLUMNS if tilts else ()))
        w_truth.writerow(TRUTH_COLUMNS)
        w_views.writerow(TRUTH_VIEWS_HEADER)
        pending = deque()

        def finish_oldest():
            futures, rows = pending.popleft()
            for fut in futures:
                if not fut.result():
                    raise OSError(f"{out}: could not write {rows[0][1]} or {rows[0][2]}")
            frame_row, truth_rows, view_rows = rows
            w_frames.writerow(frame_row)
            w_truth.writerows(truth_rows)
            w_views.writerows(view_rows)
            for f in (f_frames, f_truth, f_views):
                f.flush()

        for k in tqdm(range(run.n_frames), desc=f"render {run.name}", unit="frame", disable=not progress):
            scene, commanded = scenario.scene(k)
            pair = render_pair(scene, scenario.frame_rng(k, "noise"))
            t_ns = int(times[k])
            names = [f"{cam}/{k:0{digits}d}{output.extension}" for cam in ("cam_i", "cam_j")]
            futures = [
                writers.submit(cv2.imwrite, str(out / name), img, params)
                for name, img in zip(names, (pair.image_i, pair.image_j))
            ]
            frame_row = [t_ns, *names] + ([_num(c) for c in commanded] if stage else [])
            if tilts:
                frame_row += [_num(c) for c in tilts_of_axis(scenario.commanded(k)[1])]
            truth_rows = [
                [t_ns, name, *map(_num, part.end_center_um), *map(_num, part.axis), _num(part.diameter_um)]
                for name, part in (("a", scene.a), ("b", scene.b))
            ]
            pending.append((futures, (frame_row, truth_rows, _views_rows(t_ns, pair))))
            while len(pending) > 4:
                finish_oldest()
        while pending:
            finish_oldest()
    return out

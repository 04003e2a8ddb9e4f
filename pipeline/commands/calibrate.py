"""``microservo calibrate SOURCE --out calibration.json``: fit both cameras from frames of known stage moves.

A calibration recording shows object b held in the gripper and moved by
known stage steps, one frame per position (the renderer's
``calibration.toml`` scenario).  SOURCE is any frame source
(:func:`pipeline.sources.open_source`); each frame's stage position (b's end
centre, µm, world = stage frame, up to a constant the origin absorbs) comes
from the native recording's ``frames.csv`` stage columns
``stage_x_um, stage_y_um, stage_z_um``, or from ``--stage-csv FILE``
(:func:`pipeline.sources.read_stage_csv`: a ``frame`` column with the
source's frame index, or a ``t_ns`` column matched to the nearest frame
within half a frame interval, plus the three stage columns), which any
source can take (a bag's stage topic exported to CSV, a stage controller's
log).

b's end point is found in both views of every frame
(:func:`pipeline.extract.measure_view` with a first detection, then
:func:`pipeline.extract.finish_view`), and each camera's Jacobian and origin
are fitted to the (stage position, image point) pairs with outlier rejection
(:func:`calibration.estimate_camera`).  Two passes: the first places the end
points with a flat end cap (b only translates, so the point is rigidly
attached to it and the fitted Jacobians are right, but the origins carry the
cap's offset); the second places them with the end ellipse of b's 3-D tilt,
computed with the first pass's Jacobians, and refits, which removes that
offset.  Until the first fit, an ideal rig of the given magnification tells
the extraction which way is up.

The command prints each camera's residuals (px), inliers and the condition
number of the stage moves, and the condition number of the stacked
Jacobian; when SOURCE holds a ``calibration.json`` (a synthetic recording),
or ``--calibration`` names an earlier one, it is compared with the fit.
Moves that cannot determine J (fewer than 5 frames with b found, or
positions that do not span x, y and z), frames without stage positions, and
a pair of cameras that cannot recover 3-D, are refused: a clear error and
exit code 2.

A calibration recording made before there is a calibration may leave
``calibration.json`` out: the ideal rig's calibration of the first frame's
image size stands in for it (the fit does not use it).
"""

from __future__ import annotations

HELP = "fit both cameras' Jacobians and origins from frames of b stepped by known stage moves (any source)"


def add_arguments(parser) -> None:
    from pipeline.commands._sources import add_source_arguments

    add_source_arguments(parser)
    parser.add_argument("--out", required=True, metavar="calibration.json", help="the calibration file to write")
    parser.add_argument("--stage-csv", metavar="FILE",
                        help="each frame's stage position: a frame (index) or t_ns column and stage_x_um, stage_y_um, stage_z_um "
                             "(default: frames.csv's stage columns)")
    parser.add_argument("--magnification", type=float, default=1.0, help="nominal magnification of both microscopes (default 1)")
    parser.add_argument("--pixel-pitch-um", type=float, default=3.45, help="sensor pixel pitch, µm (default 3.45)")
    parser.add_argument("--inlier-px", type=float, default=1.0, help="a frame whose residual exceeds this is an outlier (default 1 px)")
    parser.add_argument("--force", action="store_true", help="replace an existing calibration file")


def _open(args):
    """The source and the calibration to compare the fit with (None: none).

    A native recording without calibration.json (and without --calibration)
    is opened with the ideal rig of its first image's size in its place.
    """
    from pathlib import Path

    import cv2

    from calibration import rig_calibration
    from microservo.errors import RecordingError
    from pipeline.commands._sources import open_source_of

    root = Path(args.source)
    native = not (args.cam_i or args.cam_j or args.topic_i or args.topic_j) and (root / "frames.csv").is_file()
    if not native or args.calibration is not None or (root / "calibration.json").is_file():
        source = open_source_of(args)
        return source, source.describe().calibration
    first = next((p for p in sorted(root.glob("cam_i/*")) if p.suffix.lower() in (".png", ".tif", ".tiff")), None)
    image = cv2.imread(str(first), cv2.IMREAD_UNCHANGED) if first is not None else None
    if image is None:
        raise RecordingError(f"{root}: no readable image under cam_i/ to take the image size from")
    nominal = rig_calibration(args.magnification, pixel_pitch_um=args.pixel_pitch_um, image_size_px=(image.shape[1], image.shape[0]))
    return open_source_of(args, calibration=nominal), None


def _end_points(source, calibration, diameters_um: dict, tilt: bool, stage_of):
    """b's end point in each view of every good frame with a stage position: ``[(stage_um, q_i or None, q_j or None, index)]``."""
    import numpy as np

    from pipeline.extract import ExtractParams, cap_matrix, finish_view, measure_view
    from pipeline.reconstruct import axis_from_angles, diameter_from_views

    params = ExtractParams()
    out = []
    for frame in source.frames():
        stage_um = stage_of(frame)
        if frame.status != "ok" or stage_um is None:
            continue
        images = {"i": frame.image_i, "j": frame.image_j}
        measured = {cam: measure_view(images[cam], calibration.cameras[cam], None, diameters_um=diameters_um, params=params)
                    for cam in images}
        caps = {cam: {} for cam in images}
        li, lj = measured["i"]["b"].limbs, measured["j"]["b"].limbs
        if tilt and li is not None and lj is not None:
            axis = axis_from_angles(calibration, li.phi_rad, lj.phi_rad)[0]
            views = {cam: (lb.phi_rad, 2 * lb.half_width_px, lb.half_width_std_px) for cam, lb in (("i", li), ("j", lj))}
            d = diameters_um.get("b") or (diameter_from_views(calibration, axis, views) or (None,))[0]
            if d:
                caps = {cam: {"b": cap_matrix(calibration.cameras[cam], axis, d)} for cam in images}
        points = {}
        for cam in images:
            feats = finish_view(images[cam], calibration.cameras[cam], measured[cam], caps[cam], params=params)["b"]
            points[cam] = None if feats.end_point_px is None else np.array(feats.end_point_px)
        out.append((stage_um, points["i"], points["j"], frame.index))
    return out


def _fit(points, calibration, threshold_px: float, source: str):
    """Each camera fitted to the frames where b's end point was found in it."""
    import numpy as np

    from calibration import Calibration, estimate_camera
    from microservo.errors import CalibrationError

    fits = {}
    for k, cam in enumerate(("i", "j")):
        rows = [(p[0], p[1 + k]) for p in points if p[1 + k] is not None]
        if len(rows) < 5:
            raise CalibrationError(f"{source}: the moves cannot determine J of camera {cam}: b's end point was found in "
                                   f"{len(rows)} frames, at least 5 are needed")
        stage = np.array([r[0] for r in rows])
        image = np.array([r[1] for r in rows])
        try:
            fits[cam] = estimate_camera(stage, image, calibration.cameras[cam].image_size_px, inlier_threshold_px=threshold_px)
        except ValueError as exc:
            raise CalibrationError(f"{source}: the moves cannot determine J of camera {cam}: {exc}") from None
    try:
        pair = Calibration(fits["i"].camera, fits["j"].camera)
    except ValueError as exc:
        raise CalibrationError(f"{source}: the fitted cameras cannot recover 3-D: {exc}") from None
    return pair, fits


def _stage_positions(args, description):
    """``frame -> stage position (µm) or None``: from --stage-csv, else the frames' own (frames.csv's stage columns)."""
    from microservo.errors import SourceError
    from pipeline.sources import read_stage_csv

    if args.stage_csv is None:
        if not description.has_stage:
            where = (
                "frames.csv has no stage columns stage_x_um, stage_y_um, stage_z_um" if description.kind == "recording" else "the frames carry none"
            )
            raise SourceError(
                f"{args.source}: no stage positions: {where} (not a calibration recording); "
                "pass --stage-csv FILE with frame or t_ns and stage_x_um, stage_y_um, stage_z_um"
            )
        return lambda frame: frame.stage_um, []
    table = read_stage_csv(args.stage_csv)
    return (lambda frame: table.position_um(frame.index, frame.t_ns, description.frame_interval_s)), list(table.skipped)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    from calibration import rig_calibration, save_calibration
    from microservo.errors import SourceError
    from pipeline.commands._sources import given_diameters

    out = Path(args.out)
    if out.exists() and not args.force:
        raise FileExistsError(f"{out}: exists; pass --force to replace it")
    source, reference = _open(args)
    with source:
        description = source.describe()
        stage_of, skipped = _stage_positions(args, description)
        first = next((f for f in source.frames() if f.status == "ok"), None)
        if first is None:
            raise SourceError(f"{args.source}: no usable frame (every frame has a problem)")
        h, w = first.image_i.shape
        nominal = rig_calibration(args.magnification, pixel_pitch_um=args.pixel_pitch_um, image_size_px=(w, h))
        diameters = {name: d for name, (d, _) in given_diameters(args, description).items()}
        label = args.stage_csv or args.source
        rough, _ = _fit(_end_points(source, nominal, diameters, False, stage_of), nominal, args.inlier_px, label)
        points = _end_points(source, rough, diameters, True, stage_of)
        fitted, fits = _fit(points, rough, args.inlier_px, label)
    print(f"calibrate {args.source}: {description.pairs} frames, {len(points)} with stage positions and images")
    for line in skipped:
        print(f"  {args.stage_csv}: skipped {line}")
    for cam, fit in fits.items():
        print(
            f"  camera {cam}: b found in {len(fit.inliers)} frames; residuals rms {fit.rms_px:.4f} px, "
            f"max {fit.residuals_px[fit.inliers].max():.4f} px; "
            f"{int(fit.inliers.sum())}/{len(fit.inliers)} inliers; condition number of the moves {fit.condition_number:.3g}"
        )
        outliers = np.flatnonzero(~fit.inliers)
        if outliers.size:
            print("    outliers (residual px): " + ", ".join(f"{fit.residuals_px[k]:.2f}" for k in outliers))
    print(f"  stereo pair: condition number of [J_i; J_j] {fitted.condition_number:.4g}")
    if reference is not None:
        name = args.calibration or Path(args.source) / "calibration.json"
        for cam in ("i", "j"):
            a, b = fitted.cameras[cam], reference.cameras[cam]
            dj = np.abs(a.jacobian_px_per_um - b.jacobian_px_per_um).max() / np.abs(b.jacobian_px_per_um).max()
            do = np.linalg.norm(a.origin_px - b.origin_px)
            print(f"  vs {name} (camera {cam}): largest Jacobian difference {dj:.2e} of its largest entry, origin {do:.4f} px apart")
    save_calibration(fitted, out)
    print(f"wrote {out}")
    return 0

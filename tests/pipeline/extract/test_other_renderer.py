"""Frames that microservo's renderer did not make: the vision stages on an independent rasteriser's images.

The silhouette of a cylinder under an orthographic camera is the convex hull
of its two end disks' images, so each part is a convex polygon (the hull of
720 points of each projected rim; its chords lie within 0.002 px of the
ellipses).  Each pixel's coverage is its exact area inside that polygon,
from OpenCV's convex polygon intersection (``cv2.intersectConvexConvex``)
for the pixels the outline crosses; the coverage is blurred with
``cv2.GaussianBlur``, lit by a radial vignette, given shot and read noise and
quantised to 8 bits, and the frames are written by ``cv2.imwrite`` into a
folder per camera with no ``frames.csv`` and no ``meta.json``.  ``microservo
process`` reads them with the rig's calibration and measures the diameters;
its log is read with the ``mcap`` package's reader.  Nothing of
``synth_images`` is used.
"""

import json
import math

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from calibration import RigErrors, calibration_to_dict, rig_calibration
from pipeline.cli import main

#: The project's stated accuracy of a pose from one frame pair (the harsh-image targets, docs/harsh-images.md):
#: frames from another renderer are held to the same.
POSITION_UM, AXIS_DEG, DIAMETER_UM = 0.15, 0.005, 0.1
RIM_POINTS = 720
CAL = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.4, skew=0.002, aspect=0.002, cross_coupling=0.003), seed=5)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _silhouette_px(camera, end_um, axis, diameter_um: float, length_um: float) -> np.ndarray:
    """The part's outline in ``camera``: the convex hull of both end rims' images, (N, 2) px."""
    d = _unit(axis)
    e1 = _unit(np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0]))
    e2 = np.cross(d, e1)
    t = np.linspace(0.0, 2.0 * math.pi, RIM_POINTS, endpoint=False)
    rim = 0.5 * diameter_um * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    points = np.vstack([end_um + rim, end_um + length_um * d + rim])
    q = points @ camera.jacobian_px_per_um.T + camera.origin_px
    return cv2.convexHull(q.astype(np.float32))[:, 0, :]


def _coverage(hull: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Each pixel's area inside the convex polygon ``hull`` (pixel k spans [k - 1/2, k + 1/2] on both axes)."""
    fixed = np.round(hull * 256).astype(np.int32)  # 8 fractional bits for OpenCV's drawing
    cover = np.zeros(shape, np.float32)
    cv2.fillPoly(cover, [fixed], 1.0, lineType=cv2.LINE_8, shift=8)  # pixels whose centre is inside
    border = np.zeros(shape, np.uint8)
    cv2.polylines(border, [fixed], True, 1, thickness=4, lineType=cv2.LINE_8, shift=8)  # every pixel the outline crosses
    for y, x in zip(*np.nonzero(border)):
        square = np.array([[x - 0.5, y - 0.5], [x + 0.5, y - 0.5], [x + 0.5, y + 0.5], [x - 0.5, y + 0.5]], np.float32)
        area, _ = cv2.intersectConvexConvex(square, hull)
        cover[y, x] = area if 0.0 <= area <= 1.0 else _sampled_area(hull, x, y)
    return cover


def _sampled_area(hull: np.ndarray, x: int, y: int, n: int = 128) -> float:
    """Pixel (x, y)'s area inside the convex ``hull`` from n x n samples: where OpenCV's intersection fails (it returns
    the hull's own area for an odd pixel now and then)."""
    s = (np.arange(n) + 0.5) / n - 0.5
    px, py = np.meshgrid(x + s, y + s)
    edge = np.roll(hull, -1, axis=0) - hull
    cross = edge[:, 0, None, None] * (py - hull[:, 1, None, None]) - edge[:, 1, None, None] * (px - hull[:, 0, None, None])
    inside = (cross >= 0).all(axis=0) | (cross <= 0).all(axis=0)
    return float(inside.mean())


def _frames(camera, parts, rng, count: int, *, blur_px: float = 1.3) -> list[np.ndarray]:
    """``count`` 8-bit back-lit frames of ``parts`` ((end, axis, diameter, length) each), each with its own noise."""
    w, h = camera.image_size_px
    opaque = np.zeros((h, w), np.float32)
    for part in parts:
        opaque = np.maximum(opaque, _coverage(_silhouette_px(camera, *part), (h, w)))
    opaque = cv2.GaussianBlur(opaque, (0, 0), blur_px)
    yy, xx = np.mgrid[0:h, 0:w]
    vignette = 1.0 - 0.15 * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2)
    signal_e = 14000.0 * vignette * (1.0 - opaque) + 400.0  # a back light and a black level, electrons
    noise_e = np.sqrt(signal_e + 12.0**2)  # shot and read noise
    return [np.clip(np.round((signal_e + noise_e * rng.standard_normal((h, w))) * (255.0 / 16000.0)), 0, 255).astype(np.uint8)
            for _ in range(count)]


#: (a's end centre, a's axis, b's end centre, b's axis): upright, b tilted towards camera i, b tilted in both views.
CASES = {
    "upright": ((0.0, 0.0, -600.0), (0.0, 0.0, -1.0), (150.0, -100.0, 500.0), (0.0, 0.0, 1.0)),
    "b tilted 12 deg": ((0.0, 0.0, -600.0), (0.02, 0.0, -1.0), (200.0, 100.0, 700.0), (0.0, 0.21, 1.0)),
    "b tilted in both views": ((-100.0, 50.0, -700.0), (0.0, -0.03, -1.0), (300.0, 200.0, 800.0), (0.15, -0.12, 1.0)),
    "b 100 um above a": ((0.0, 0.0, -300.0), (0.0, 0.0, -1.0), (0.0, 0.0, -200.0), (0.0, 0.0, 1.0)),
}
DIAMETERS_UM = {"a": 985.0, "b": 760.0}
LENGTHS_UM = {"a": 2700.0, "b": 8000.0}


@pytest.mark.parametrize("case", CASES)
def test_frames_of_an_independent_rasteriser_give_the_true_poses(tmp_path, case):
    a_end, a_axis, b_end, b_axis = CASES[case]
    truth = {"a": (np.asarray(a_end), _unit(a_axis)), "b": (np.asarray(b_end), _unit(b_axis))}
    parts = [(end, axis, DIAMETERS_UM[name], LENGTHS_UM[name]) for name, (end, axis) in truth.items()]
    rng = np.random.default_rng(7)
    frames = 3
    for cam, camera in (("left", CAL.i), ("right", CAL.j)):
        (tmp_path / cam).mkdir()
        for k, frame in enumerate(_frames(camera, parts, rng, frames)):
            assert cv2.imwrite(str(tmp_path / cam / f"frame_{k}.bmp"), frame)
    (tmp_path / "rig.json").write_text(json.dumps(calibration_to_dict(CAL)))
    out = tmp_path / "run.mcap"
    assert main(["process", str(tmp_path), "--cam-i", "left", "--cam-j", "right", "--fps", "20", "--calibration",
                 str(tmp_path / "rig.json"), "--out", str(out), "--quiet"]) == 0
    with open(out, "rb") as f:
        raws = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/pose/raw"])]
    assert len(raws) == frames
    for raw in raws:
        for name, (end, axis) in truth.items():
            pose = raw["objects"][name]
            assert pose["status"] in ("ok", "partly_blocked"), (case, name, pose["status"])
            error_um = float(np.linalg.norm(np.subtract(pose["end_center_um"], end)))
            angle_deg = math.degrees(math.acos(min(1.0, abs(float(np.dot(_unit(pose["axis"]), axis))))))
            assert error_um < POSITION_UM, (case, name, error_um)
            assert angle_deg < AXIS_DEG, (case, name, angle_deg)
            assert abs(pose["diameter_um"] - DIAMETERS_UM[name]) < DIAMETER_UM, (case, name, pose["diameter_um"])

"""Writing a scenario as a recording folder, and the render command."""

import csv
import json

import cv2
import numpy as np
import pytest

from pipeline.cli import main
from synth_images import load_scenario, render_pair

from .test_scenario import TINY


@pytest.fixture
def scenario_path(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_render_command_writes_the_design_folder(scenario_path, tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["render", str(scenario_path), "--out", str(out), "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == {
        "cam_i", "cam_j", "calibration.json", "frames.csv", "meta.json", "truth.csv", "truth_views.csv",
    }
    with open(out / "frames.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_ns", "cam_i", "cam_j", "stage_x_um", "stage_y_um", "stage_z_um", "stage_tilt_x_rad", "stage_tilt_y_rad"]
    assert [int(r[0]) for r in rows[1:]] == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]
    sc = load_scenario(scenario_path)
    for k, row in enumerate(rows[1:]):
        scene, commanded = sc.scene(k)
        assert np.allclose([float(x) for x in row[3:6]], commanded)
        assert [float(x) for x in row[6:]] == [0.0, 0.0]  # b stays upright
        pair = render_pair(scene, sc.frame_rng(k, "noise"))
        for cam, name in zip(("i", "j"), row[1:3]):
            img = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(img, pair.image(cam))  # lossless, and the same render in memory
    meta = json.loads((out / "meta.json").read_text())
    assert meta["objects"]["a"]["diameter_um"] == 985.0 and meta["image_size_px"] == [96, 80]
    with open(out / "truth.csv", newline="") as f:
        truth = list(csv.DictReader(f))
    assert len(truth) == 10 and {r["object"] for r in truth} == {"a", "b"}
    last_b = [r for r in truth if r["object"] == "b"][-1]
    assert np.allclose([float(last_b[k]) for k in ("x_um", "y_um", "z_um")], [0, 0, 300])
    with open(out / "truth_views.csv", newline="") as f:
        views = list(csv.DictReader(f))
    assert len(views) == 5 * 2 * 2
    v0 = render_pair(sc.scene(0)[0], 0).views["j"]["a"]
    row = next(r for r in views if r["t_ns"] == "0" and r["camera"] == "j" and r["object"] == "a")
    assert float(row["end_u_px"]) == v0.end_point_px[0] and float(row["limb_right_c"]) == v0.limbs[1].coeffs[2]


def test_existing_folders_are_not_overwritten_by_accident(scenario_path, tmp_path, capsys):
    out = tmp_path / "rec"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["render", str(scenario_path), "--out", str(out), "--quiet"]) == 2
    assert "not empty (use --force" in capsys.readouterr().err
    assert main(["render", str(scenario_path), "--out", str(out), "--quiet", "--force"]) == 0
    assert (out / "notes.txt").read_text() == "keep me"


def test_bad_scenario_is_one_line_and_exit_code_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(TINY.replace("duration_s = 0.5", "duration_s = 0"))
    assert main(["render", str(path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "scenario.duration_s: expected a number in (0" in err


def _tilted_axis(tilt_x_rad: float, tilt_y_rad: float) -> np.ndarray:
    """R_y(theta_y) R_x(theta_x) z, written out from the two rotations (DESIGN.md's tilt convention)."""
    rx = np.array([[1, 0, 0], [0, np.cos(tilt_x_rad), -np.sin(tilt_x_rad)], [0, np.sin(tilt_x_rad), np.cos(tilt_x_rad)]])
    ry = np.array([[np.cos(tilt_y_rad), 0, np.sin(tilt_y_rad)], [0, 1, 0], [-np.sin(tilt_y_rad), 0, np.cos(tilt_y_rad)]])
    return ry @ rx @ np.array([0.0, 0.0, 1.0])


def test_stage_tilt_columns_hold_b_s_commanded_axis(tmp_path):
    # b turns to a tilted axis; the jitter-free rendering's b is the commanded pose, so truth.csv holds the axis
    text = TINY.replace("end_center_um = [0.0, 0.0, 300.0]\n", "end_center_um = [0.0, 0.0, 300.0]\naxis = [0.3, -0.2, 0.9]\n")
    out = tmp_path / "rec"
    assert main(["render", str(_scenario(tmp_path, text)), "--out", str(out), "--quiet"]) == 0
    with open(out / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(out / "truth.csv", newline="") as f:
        truth = [r for r in csv.DictReader(f) if r["object"] == "b"]
    assert len(rows) == len(truth) == 5
    for row, b in zip(rows, truth):
        axis = _tilted_axis(float(row["stage_tilt_x_rad"]), float(row["stage_tilt_y_rad"]))
        assert np.allclose(axis, [float(b[k]) for k in ("axis_x", "axis_y", "axis_z")], atol=1e-12)  # rounding of a few sines
    assert float(rows[-1]["stage_tilt_x_rad"]) > 0.1  # the last frame is at the tilted waypoint (0.2 / 0.99 of y)


def test_no_stage_tilt_columns_when_the_axis_points_down(tmp_path):
    text = TINY.replace("end_center_um = [0.0, 0.0, 300.0]\n", "end_center_um = [0.0, 0.0, 300.0]\naxis = [0.3, 0.0, -1.0]\n")
    out = tmp_path / "rec"
    assert main(["render", str(_scenario(tmp_path, text)), "--out", str(out), "--quiet"]) == 0
    with open(out / "frames.csv", newline="") as f:
        assert next(csv.reader(f)) == ["t_ns", "cam_i", "cam_j", "stage_x_um", "stage_y_um", "stage_z_um"]


def _scenario(tmp_path, text: str):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path

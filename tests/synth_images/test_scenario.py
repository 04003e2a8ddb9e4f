"""Scenario files: the shipped ones load, every bad field is named, trajectories are smooth."""

from pathlib import Path

import numpy as np
import pytest

from microservo.errors import ScenarioError
from synth_images import load_scenario, minimum_jerk

DATA = Path(__file__).resolve().parents[2] / "data" / "scenarios"

TINY = """
[scenario]
name = "tiny"
seed = 1
frame_rate_hz = 10.0
duration_s = 0.5
image_size_px = [96, 80]

[calibration]
magnification = 0.25
rotation_deg = 0.2

[objects.a]
end_center_um = [0.0, 0.0, -200.0]
axis = [0.0, 0.0, -1.0]
diameter_um = 985.0
length_um = 3000.0

[objects.b]
end_center_um = [-500.0, 300.0, 600.0]
axis = [0.0, 0.0, 1.0]
diameter_um = 985.0
length_um = 3000.0

[trajectory]
record_stage = true
[[trajectory.waypoints]]
t_s = 0.4
end_center_um = [0.0, 0.0, 300.0]
"""


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["clean", "noisy-defocus", "blocking", "calibration", "sample"])
def test_shipped_scenarios_load_and_show_both_parts(name):
    from synth_images import render_pair

    sc = load_scenario(DATA / f"{name}.toml")
    assert sc.run.name == name
    for k in (0, sc.run.n_frames - 1):
        scene, _ = sc.scene(k)
        views = render_pair(scene, 0).views
        for cam in ("i", "j"):
            for part in ("a", "b"):
                assert views[cam][part].end_in_view, (name, k, cam, part)
        if name != "blocking":
            assert scene.b.end_center_um[2] > scene.a.end_center_um[2]  # b above a


def test_calibration_scenario_steps_along_each_axis():
    sc = load_scenario(DATA / "calibration.toml")
    assert sc.trajectory.record_stage and sc.trajectory.motion == "step"
    stage = np.array([sc.scene(k)[1] for k in range(sc.run.n_frames)])
    moves = np.diff(stage, axis=0)
    moved = moves[np.any(moves != 0, axis=1)]
    assert np.all(np.count_nonzero(moved, axis=1) == 1)  # one axis at a time
    assert set(np.flatnonzero(np.any(moved != 0, axis=0))) == {0, 1, 2}  # x, y and z all moved
    assert np.linalg.matrix_rank(stage - stage.mean(axis=0)) == 3


def test_trajectory_is_smooth_and_reaches_its_waypoints(tmp_path):
    sc = load_scenario(_write(tmp_path, TINY))
    start, end = np.array([-500.0, 300.0, 600.0]), np.array([0.0, 0.0, 300.0])
    assert np.allclose(sc.trajectory.pose_at(0.0)[0], start)
    assert np.allclose(sc.trajectory.pose_at(0.4)[0], end)
    assert np.allclose(sc.trajectory.pose_at(10.0)[0], end)  # holds the last waypoint
    h = 1e-5
    for t in (0.0 + h, 0.4 - h):  # at rest at the waypoints
        v = (sc.trajectory.pose_at(t + h)[0] - sc.trajectory.pose_at(t - h)[0]) / (2 * h)
        assert np.linalg.norm(v) < 1e-3 * np.linalg.norm(end - start) / 0.4  # ~ tau^2 close to an end
    tau = np.linspace(0, 1, 101)
    assert np.all(np.diff(minimum_jerk(tau)) >= 0) and minimum_jerk(0.5) == pytest.approx(0.5)
    assert sc.run.n_frames == 5 and list(sc.run.frame_times_ns()) == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]


def test_jitter_is_seeded_per_frame(tmp_path):
    sc = load_scenario(_write(tmp_path, TINY.replace("record_stage = true", "record_stage = true\njitter_um = 2.0")))
    s1, c1 = sc.scene(3)
    s2, c2 = sc.scene(3)
    assert np.array_equal(s1.b.end_center_um, s2.b.end_center_um)  # the same frame, the same jitter
    assert np.array_equal(c1, c2) and not np.allclose(s1.b.end_center_um, c1)  # commanded vs actual
    assert np.linalg.norm(s1.b.end_center_um - c1) < 2.0 * 6  # a few standard deviations


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('name = "tiny"\n', "", r"missing key 'scenario.name' \(expected a string\)"),
        ("frame_rate_hz = 10.0", "frame_rate_hz = -1.0", r"scenario.frame_rate_hz: expected a number in \(0, 100000\], got -1.0"),
        ("frame_rate_hz = 10.0", 'frame_rate_hz = "fast"', "scenario.frame_rate_hz: expected a number"),
        ("seed = 1\n", "seed = 1.5\n", "scenario.seed: expected an integer"),
        ("image_size_px = [96, 80]", "image_size_px = [96]", "scenario.image_size_px: expected"),
        ("magnification = 0.25", "magnification = 0.25\nfile = 'x.json'", "give either 'file' or the rig"),
        ("rotation_deg = 0.2", "rotation_deg = 45.0", r"calibration.rotation_deg: expected a number in \[0, 10\]"),
        ("diameter_um = 985.0\nlength_um = 3000.0\n\n[objects.b]", "diameter_um = 0.0\nlength_um = 3000.0\n\n[objects.b]", "objects.a.diameter_um"),
        ("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 0.0]", "objects.b.axis: expected an array of 3 numbers"),
        ("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 1.0]", "objects.b.axis: expected an array of 3 numbers"),
        ("t_s = 0.4", "t_s = 0.0", r"trajectory.waypoints\[0\].t_s: expected a time after 0 s"),
        ("record_stage = true", 'record_stage = true\nmotion = "jerky"', "trajectory.motion: expected one of 'minimum-jerk', 'linear', 'step'"),
        ("record_stage = true", "record_stage = 1", "trajectory.record_stage: expected true or false"),
        ("record_stage = true", "record_stage = true\nspeed = 3", r"unknown key 'trajectory.speed' in \[trajectory\]"),
        ("[trajectory]", "[sensor]\nbit_depth = 10\n[trajectory]", "sensor.bit_depth: expected 8, 12 or 16, got 10"),
        ("[trajectory]", "[sensor]\nexposure_s = 0.2\n[trajectory]", r"sensor.exposure_s: expected a number in \[0, 0.1\], got 0.2"),
        ("[trajectory]", "[sensor]\nbit_depth = 12\n[output]\nformat = 'jpeg'\n[trajectory]",
         "output.format: expected 'png' for a 12-bit sensor \\(JPEG holds 8 bits\\), got 'jpeg'"),
        ("[trajectory]", "[output]\nformat = 'tiff'\n[trajectory]", "output.format: expected one of 'png', 'jpeg', got 'tiff'"),
        ("[trajectory]", "[output]\njpeg_quality = 0\n[trajectory]", r"output.jpeg_quality: expected an integer in \[1, 100\], got 0"),
        ("[trajectory]", "[optics.illumination]\ngradient = [0.6, 0.5]\n[trajectory]",
         "optics.illumination.gradient, curvature: expected absolute values summing to less than 1"),
        ("[trajectory]", "[optics.illumination]\nflicker = 0.7\n[trajectory]", r"optics.illumination.flicker: expected a number in \[0, 0.5\]"),
        ("[trajectory]", "[optics.illumination]\ncurvature = [0.1, 0.1]\n[trajectory]",
         "optics.illumination.curvature: expected an array of 3 numbers"),
        ("[trajectory]", "[optics.specular]\noffset = 1.0\n[trajectory]", r"optics.specular.offset: expected a number in \[-0.95, 0.95\]"),
        ("[trajectory]", "[optics.specular]\nbrightness = 0.0\n[trajectory]", r"optics.specular.brightness: expected a number in \(0, 2\]"),
        ("[trajectory]", "[optics.specular]\nshine = 1\n[trajectory]", r"unknown key 'optics.specular.shine' in \[optics.specular\]"),
        ("[trajectory]", "[optics]\nvignetting = 0.0\n[trajectory]", r"optics.vignetting: expected a number in \(0, 1\]"),
        ("[trajectory]", "[optics.dust]\nradius_px = [5.0, 2.0]\n[trajectory]", "optics.dust.radius_px: expected min <= max"),
        ("[trajectory]", "[gripper]\ngrip_um = -5.0\n[trajectory]", "gripper.grip_um"),
        ("[trajectory]", "[stages]\nx = 1\n[trajectory]", "unknown key 'stages' in the top level"),
        ("[objects.b]", "[objects.c]\n[objects.b]", r"unknown key 'objects.c' in \[objects\]"),
    ],
)
def test_bad_fields_are_named(tmp_path, old, new, message):
    assert old in TINY
    path = _write(tmp_path, TINY.replace(old, new, 1))
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(path)
    assert str(path) in str(info.value)


def test_bad_toml_and_calibration_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "[scenario\nname="))
    text = TINY.replace("magnification = 0.25\nrotation_deg = 0.2", 'file = "missing.json"')
    with pytest.raises(OSError):
        load_scenario(_write(tmp_path, text))


def test_a_scenario_not_utf8_or_nested_too_deeply_is_named(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'[scenario]\nname = "caf\xe9"\n')
    with pytest.raises(ScenarioError, match=r"bad.toml: expected UTF-8 TOML text, found byte 0xe9 at offset 22"):
        load_scenario(path)
    path.write_text("x = " + "[" * 100_000)
    with pytest.raises(ScenarioError, match=r"bad.toml: expected a scenario, found TOML nested too deeply to read"):
        load_scenario(path)

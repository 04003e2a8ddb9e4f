"""``microservo calibrate`` on rendered calibration recordings: the fitted cameras against the rig that rendered them."""

import csv
import shutil

import numpy as np
import pytest

from calibration import load_calibration, project
from synth_images import load_scenario, write_recording

SCENARIO = """
[scenario]
name = "small-calibration"
seed = 9
frame_rate_hz = 5.0
duration_s = 2.8
image_size_px = [900, 800]

[calibration]
magnification = 1.0
rotation_deg = 0.4
skew = 0.003
aspect = 0.002
cross_coupling = 0.004
seed = 3

[objects.a]
end_center_um = [0.0, 0.0, -750.0]
axis = [0.02, -0.01, -1.0]
diameter_um = 985.0
length_um = 2400.0

[objects.b]
end_center_um = [0.0, 0.0, 150.0]
axis = [0.03, -0.02, 1.0]
diameter_um = 985.0
length_um = 8000.0

[trajectory]
motion = "step"
jitter_um = {jitter}
record_stage = true
{waypoints}

[optics]
sigma0_px = 1.0
defocus_px_per_um = 0.0
background = 0.8
vignetting = 0.92

[sensor]
bit_depth = 8
full_well_e = 20000.0
read_noise_e = 8.0
black_level = 0.02
"""
MOVES = [(-400, 0, 0), (400, 0, 0), (0, 0, 0), (0, -400, 0), (0, 400, 0), (0, 0, 0), (0, 0, -250), (0, 0, 250),
         (-300, 300, 200), (300, -300, -200), (300, 300, 150), (-300, -300, -150), (0, 0, 0)]


def recording(tmp_path, moves=MOVES, jitter_um=0.0):
    waypoints = "\n".join(f"[[trajectory.waypoints]]\nt_s = {0.2 * (k + 1):.1f}\nend_center_um = [{x}.0, {y}.0, {150 + z}.0]\n"
                          for k, (x, y, z) in enumerate(moves))
    path = tmp_path / "cal.toml"
    path.write_text(SCENARIO.replace("{waypoints}", waypoints).replace("{jitter}", repr(float(jitter_um))))
    return write_recording(load_scenario(path), tmp_path / "calrec", progress=False)




def test_fitted_cameras_are_the_rendering_rig(run_cli, tmp_path):
    rec = recording(tmp_path)
    code, out, _ = run_cli("calibrate", rec, "--out", tmp_path / "fit.json")
    assert code == 0, out
    fit, truth = load_calibration(tmp_path / "fit.json"), load_calibration(rec / "calibration.json")
    corners = np.array([[x, y, 150.0 + z] for x in (-400, 400) for y in (-400, 400) for z in (-250, 250)])
    for cam in ("i", "j"):
        a, b = fit.cameras[cam], truth.cameras[cam]
        # b's end point is found to ~0.005 px in each frame (a stage without jitter): over the moves' volume the
        # fitted camera images points to ~0.01 px of the true one; tolerance 5x
        assert np.abs(project(a, corners) - project(b, corners)).max() < 0.05
        assert np.abs(a.jacobian_px_per_um - b.jacobian_px_per_um).max() < 1e-4 * np.abs(b.jacobian_px_per_um).max()
        assert a.image_size_px == b.image_size_px
    assert "residuals rms" in out and "condition number of [J_i; J_j]" in out
    assert all(float(line.split("rms ")[1].split(" px")[0]) < 0.02 for line in out.splitlines() if "residuals rms" in line)
    assert fit.condition_number == pytest.approx(truth.condition_number, rel=0.01)


def test_a_jittering_stage_shows_in_the_residuals(run_cli, tmp_path):
    rec = recording(tmp_path, jitter_um=0.3)
    code, out, _ = run_cli("calibrate", rec, "--out", tmp_path / "fit.json")
    assert code == 0
    # the stage's 0.3 um repeatability is 0.087 px per image axis at 1x: the residuals' RMS (two axes) ~0.12 px
    rms = [float(line.split("rms ")[1].split(" px")[0]) for line in out.splitlines() if "residuals rms" in line]
    assert len(rms) == 2 and all(0.05 < r < 0.2 for r in rms)


def test_moves_that_cannot_determine_j_are_refused(run_cli, tmp_path):
    rec = recording(tmp_path)
    rows = list(csv.reader(open(rec / "frames.csv")))
    planar = tmp_path / "planar"
    shutil.copytree(rec, planar)
    with open(planar / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows([rows[0]] + [r for r in rows[1:] if float(r[5]) == 150.0])  # no move in z
    code, _, err = run_cli("calibrate", planar, "--out", tmp_path / "fit.json")
    assert code == 2 and "cannot determine J" in err and "spanning x, y and z" in err
    assert not (tmp_path / "fit.json").exists()
    few = tmp_path / "few"
    shutil.copytree(rec, few)
    with open(few / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows[:4])
    code, _, err = run_cli("calibrate", few, "--out", tmp_path / "fit.json")
    assert code == 2 and "at least 5 are needed" in err
    nostage = tmp_path / "nostage"
    shutil.copytree(rec, nostage)
    with open(nostage / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows([r[:3] for r in rows])
    code, _, err = run_cli("calibrate", nostage, "--out", tmp_path / "fit.json")
    assert code == 2 and "no stage columns" in err


def test_a_calibration_recording_without_calibration_json(run_cli, tmp_path):
    rec = recording(tmp_path)
    with_file = tmp_path / "with.json"
    assert run_cli("calibrate", rec, "--out", with_file)[0] == 0
    (rec / "calibration.json").rename(tmp_path / "truth.json")
    code, out, _ = run_cli("calibrate", rec, "--out", tmp_path / "without.json")
    assert code == 0, out
    # the folder's calibration is not used by the fit: the same result without it
    a, b = load_calibration(with_file), load_calibration(tmp_path / "without.json")
    for cam in ("i", "j"):
        np.testing.assert_allclose(a.cameras[cam].jacobian_px_per_um, b.cameras[cam].jacobian_px_per_um, rtol=1e-12)
        np.testing.assert_allclose(a.cameras[cam].origin_px, b.cameras[cam].origin_px, rtol=1e-12)


@pytest.mark.parametrize("key", ["frame", "t_ns"])
def test_tiff_stacks_with_a_stage_csv(run_cli, tmp_path, key):
    """A camera program's stacks (tifffile) and the stage controller's log (a CSV), no recording folder."""
    import tifffile

    from synth_images import render_pair

    waypoints = "\n".join(f"[[trajectory.waypoints]]\nt_s = {0.2 * (k + 1):.1f}\nend_center_um = [{x}.0, {y}.0, {150 + z}.0]\n"
                          for k, (x, y, z) in enumerate(MOVES))
    (tmp_path / "cal.toml").write_text(SCENARIO.replace("{waypoints}", waypoints).replace("{jitter}", "0.0"))
    sc = load_scenario(tmp_path / "cal.toml")
    stacks = {"i": [], "j": []}
    stage_rows = []
    for k in range(sc.run.n_frames):
        scene, commanded = sc.scene(k)
        pair = render_pair(scene, sc.frame_rng(k, "noise"))
        for cam in stacks:
            stacks[cam].append(pair.image(cam))
        stage_rows.append([k if key == "frame" else int(sc.run.frame_times_ns()[k]) + 3_000_000, *commanded])  # t_ns: 3 ms off the frames
    data = tmp_path / "run7"
    data.mkdir()
    for cam, images in stacks.items():
        tifffile.imwrite(data / f"{cam}.tif", np.stack(images), photometric="minisblack")
    with open(tmp_path / "stage.csv", "w", newline="") as f:
        csv.writer(f).writerows([[key, "stage_x_um", "stage_y_um", "stage_z_um"], *stage_rows, ["oops", 1, 2]])
    code, out, err = run_cli("calibrate", data, "--cam-i", "i.tif", "--cam-j", "j.tif", "--fps", "5", "--stage-csv", tmp_path / "stage.csv",
                             "--out", tmp_path / "fit.json")
    assert code == 0, err
    assert f"{tmp_path / 'stage.csv'}: skipped row {len(stage_rows) + 2}" in out
    fit, truth = load_calibration(tmp_path / "fit.json"), sc.calibration
    corners = np.array([[x, y, 150.0 + z] for x in (-400, 400) for y in (-400, 400) for z in (-250, 250)])
    for cam in ("i", "j"):  # as test_fitted_cameras_are_the_rendering_rig: the same frames, read from stacks
        assert np.abs(project(fit.cameras[cam], corners) - project(truth.cameras[cam], corners)).max() < 0.05
    code, _, err = run_cli("calibrate", data, "--cam-i", "i.tif", "--cam-j", "j.tif", "--fps", "5", "--out", tmp_path / "fit2.json")
    assert code == 2 and "no stage positions: the frames carry none" in err and "--stage-csv FILE" in err

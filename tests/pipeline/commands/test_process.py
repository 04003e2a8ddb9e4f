"""``microservo process`` on real recording folders: the shipped sample, broken copies of it, and a part leaving the view."""

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.log import open_run
from synth_images import load_scenario, write_recording

ROOT = Path(__file__).resolve().parents[3]
SAMPLE = ROOT / "data" / "sample-recording"
POSITION_TOL_UM = 0.5  # the raw target (the sample's parts are measured to ~0.05 um)




def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def truth_of(folder):
    return {(int(r["t_ns"]), r["object"]): r for r in rows_of(folder / "truth.csv")}


def error_um(row, truth, prefix=""):
    return float(np.linalg.norm([float(row[prefix + k]) - float(truth[k]) for k in ("x_um", "y_um", "z_um")]))


@pytest.fixture
def broken(tmp_path):
    """The sample recording with a corrupt PNG, a missing image, a wrong-sized one, a blank white and a black frame."""
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    (rec / "cam_i" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    (rec / "cam_j" / "000005.png").unlink()
    img = cv2.imread(str(rec / "cam_j" / "000007.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(rec / "cam_j" / "000007.png"), img[:-10, :])
    cv2.imwrite(str(rec / "cam_i" / "000008.png"), np.full_like(img, 250))
    cv2.imwrite(str(rec / "cam_i" / "000009.png"), np.full_like(img, 3))
    frames = (rec / "frames.csv").read_text().splitlines()
    frames.insert(11, "later,cam_i/000010.png,cam_j/000010.png")  # a row without a time: cannot be placed
    (rec / "frames.csv").write_text("\n".join(frames) + "\n")
    return rec


def test_the_sample_gives_every_stage_and_smoothed_poses_near_the_truth(run_cli, tmp_path):
    code, out, _ = run_cli("process", SAMPLE, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0
    assert "12 frames" in out and "/pose/raw a: ok 12" in out and "/pose/raw b: ok 12" in out
    run = open_run(tmp_path / "run.mcap")
    for topic in ("/cam_i/image", "/cam_j/image", "/cam_i/features", "/cam_j/features", "/cam_i/annotations", "/cam_j/annotations",
                  "/pose/raw", "/pose/filtered", "/truth", "/collision", "/scene"):
        assert run.topics[topic].count == 12, topic
    config = run.config
    assert config["extract"]["calibration"] == json.loads((SAMPLE / "calibration.json").read_text())
    assert config["track"]["dt_s"] == pytest.approx(0.05)  # the recording's 20 Hz
    truth = truth_of(SAMPLE)
    rows = rows_of(tmp_path / "poses.csv")
    assert len(rows) == 24 and all(r["status"] == "ok" for r in rows)
    for r in rows:
        t = truth[(int(r["t_ns"]), r["object"])]
        assert error_um(r, t, "raw_") < POSITION_TOL_UM and error_um(r, t) < POSITION_TOL_UM
    # the collision detector ran on the filtered poses every frame
    collisions = [m.message for m in run.messages(["/collision"])]
    assert all(c.status == "ok" and c.contact is False for c in collisions)


def test_bad_frames_get_their_status_and_every_good_frame_is_kept(run_cli, tmp_path, broken):
    code, out, _ = run_cli("process", broken, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0
    assert "frames with a problem: 4" in out
    for text in ("frame 3: corrupt_frame", "frame 5: missing_frame", "frame 7: wrong_size", "frame 10: bad_row"):
        assert text in out
    rows = rows_of(tmp_path / "poses.csv")
    by_frame = {}
    times = sorted({int(r["t_ns"]) for r in rows})
    for r in rows:
        by_frame.setdefault(times.index(int(r["t_ns"])), []).append(r)
    expected = {3: "corrupt_frame", 5: "missing_frame", 7: "wrong_size", 8: "all_white_i", 9: "all_black_i"}
    truth = truth_of(broken)
    assert len(by_frame) == 12  # thirteen rows in frames.csv, one without a time
    for k, frame_rows in by_frame.items():
        for r in frame_rows:
            t = truth[(int(r["t_ns"]), r["object"])]
            if k in expected:
                assert r["status"] == expected[k] and r["raw_x_um"] == ""
            else:
                assert r["status"] == "ok" and error_um(r, t, "raw_") < POSITION_TOL_UM
            # the smoothed columns have a value every frame (the filter bridges the gaps)
            assert r["x_um"] != ""
    run = open_run(tmp_path / "run.mcap")
    features = {m.message.frame: m.message for m in run.messages(["/cam_i/features"])}
    assert features[3].objects["a"].status == "corrupt_frame" and features[8].objects["b"].status == "all_white"


def test_a_part_leaving_the_view_is_marked_and_the_rest_goes_on(run_cli, tmp_path):
    text = (ROOT / "data" / "scenarios" / "sample.toml").read_text()
    text = text.replace("duration_s = 0.6", "duration_s = 0.4").replace("end_center_um = [0.0, 0.0, 200.0]", "end_center_um = [1900.0, 0.0, 200.0]")
    scenario = tmp_path / "leaving.toml"
    scenario.write_text(text)
    rec = write_recording(load_scenario(scenario), tmp_path / "rec", progress=False)
    code, out, _ = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0
    rows = rows_of(tmp_path / "poses.csv")
    a = [r["status"] for r in rows if r["object"] == "a"]
    b = [r["status"] for r in rows if r["object"] == "b"]
    assert set(a) == {"ok"}
    assert b[0] == "ok" and b[-1] not in ("ok", "partly_out_of_view")  # b ends outside camera i's image
    # camera i says so: out_of_view_i where the prediction (the track's) leaves the image with b, no_edges_i where
    # the track lags behind this 1.9 mm move in 0.4 s (it rejects its fastest frames) and b is no longer at it
    assert b[-1] in ("out_of_view_i", "no_edges_i")
    truth = truth_of(rec)
    for r in rows:  # no pose with values is far off: a status says when there is none
        if r["raw_x_um"]:
            assert error_um(r, truth[(int(r["t_ns"]), r["object"])], "raw_") < POSITION_TOL_UM


def test_a_folder_that_is_not_a_recording_or_a_blind_calibration_is_an_error(run_cli, tmp_path):
    code, _, err = run_cli("process", tmp_path, "--out", tmp_path / "run.mcap")
    assert code == 2 and "not a recording folder (no frames.csv)" in err and "--cam-i PATH --cam-j PATH" in err
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    cal = json.loads((rec / "calibration.json").read_text())
    cal["cameras"]["j"] = cal["cameras"]["i"]  # both cameras look the same way: no depth
    (rec / "calibration.json").write_text(json.dumps(cal))
    code, _, err = run_cli("process", rec, "--out", tmp_path / "run2.mcap")
    assert code == 2 and "cannot recover 3-D" in err
    dark = tmp_path / "dark"
    shutil.copytree(SAMPLE, dark)
    for png in dark.glob("cam_*/*.png"):
        cv2.imwrite(str(png), np.full((512, 640), 2, np.uint8))
    code, _, err = run_cli("process", dark, "--out", tmp_path / "run3.mcap", "--quiet")
    assert code == 2 and "no frame gave a pose" in err


BLOCKING = """
[scenario]
name = "small-blocking"
seed = 12
frame_rate_hz = 50.0
duration_s = 0.48
image_size_px = [1400, 800]

[calibration]
magnification = 1.0
rotation_deg = 0.3
skew = 0.002
aspect = 0.002
cross_coupling = 0.003
seed = 7

[objects.a]
end_center_um = [0.0, 0.0, -200.0]
axis = [0.02, -0.01, -1.0]
diameter_um = 985.0
length_um = 2700.0

[objects.b]
end_center_um = [-1300.0, 1200.0, -650.0]
axis = [0.03, -0.02, 1.0]
diameter_um = 985.0
length_um = 8000.0

[trajectory]
motion = "minimum-jerk"
[[trajectory.waypoints]]
t_s = 0.46
end_center_um = [1300.0, 1200.0, -650.0]

[optics]
sigma0_px = 1.2
defocus_px_per_um = 0.0

[sensor]
bit_depth = 8
full_well_e = 20000.0
read_noise_e = 100.0
"""


def test_mutual_blocking_in_a_recording_is_marked_and_within_three_times_the_target(run_cli, tmp_path):
    scenario = tmp_path / "blocking.toml"
    scenario.write_text(BLOCKING)  # b slides behind a for camera i: their silhouettes overlap in that view
    rec = write_recording(load_scenario(scenario), tmp_path / "rec", progress=False)
    code, out, _ = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0
    truth = truth_of(rec)
    views = {(int(r["t_ns"]), r["camera"], r["object"]): r for r in rows_of(rec / "truth_views.csv")}
    marked = 0
    for r in rows_of(tmp_path / "poses.csv"):
        t_ns, name = int(r["t_ns"]), r["object"]
        other = "b" if name == "a" else "a"
        blocked = any(other in views[(t_ns, cam, name)]["blocked_by"].split("|") + views[(t_ns, cam, name)]["end_blocked_by"].split("|")
                      for cam in ("i", "j"))
        if not blocked:  # (within a few px of the other part's silhouette a part is marked too: scan lines are left out)
            assert r["status"] in ("ok", "partly_blocked") and error_um(r, truth[(t_ns, name)], "raw_") < POSITION_TOL_UM
            continue
        assert r["status"] != "ok"  # never silently: a frame with blocking says so
        marked += 1
        if r["raw_x_um"]:
            assert error_um(r, truth[(t_ns, name)], "raw_") < 3 * POSITION_TOL_UM
    assert marked >= 10


def _tilts_of(axis) -> tuple[float, float]:
    """The stage's tilts (theta_x, theta_y) holding b's unit axis, R_y(theta_y) R_x(theta_x) z = axis, checked by scipy."""
    from scipy.spatial.transform import Rotation

    tilt_x, tilt_y = -np.arcsin(axis[1]), np.arctan2(axis[0], axis[2])
    np.testing.assert_allclose(Rotation.from_euler("YX", [tilt_y, tilt_x]).apply([0.0, 0.0, 1.0]), axis, atol=1e-12)
    return float(tilt_x), float(tilt_y)


def _axis_rms_deg(rows, truth, prefix=""):
    errors = []
    for r in rows:
        t = truth[(int(r["t_ns"]), r["object"])]
        d = np.array([float(r[prefix + k]) for k in ("axis_x", "axis_y", "axis_z")])
        true = np.array([float(t[k]) for k in ("axis_x", "axis_y", "axis_z")])
        errors.append(np.degrees(np.arccos(min(1.0, abs(d @ true) / np.linalg.norm(d)))))
    return float(np.sqrt(np.mean(np.square(errors))))


def test_stage_tilt_columns_give_b_s_axis_as_the_average_of_every_frame(run_cli, tmp_path):
    # a rig's recording: b turns by 7 degrees on the tilt stage while it moves; frames.csv gets the stage's positions and
    # tilts written here from the truth (the stage reports them exactly), by the tilt convention checked with scipy
    text = (ROOT / "data" / "scenarios" / "sample.toml").read_text().replace("duration_s = 0.6", "duration_s = 1.6")
    text = text.replace("[640, 512]", "[2448, 2048]")  # the whole sensor: the sample's crop leaves too little of b
    text = text.replace("t_s = 0.5\nend_center_um = [0.0, 0.0, 200.0]", "t_s = 1.4\nend_center_um = [0.0, 0.0, 200.0]\naxis = [0.16, -0.05, 1.0]")
    (tmp_path / "turning.toml").write_text(text)
    rec = write_recording(load_scenario(tmp_path / "turning.toml"), tmp_path / "rec", progress=False)
    truth = truth_of(rec)
    frames = rows_of(rec / "frames.csv")
    for with_tilts in (True, False):
        with open(rec / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_ns", "cam_i", "cam_j", "stage_x_um", "stage_y_um", "stage_z_um"]
                       + (["stage_tilt_x_rad", "stage_tilt_y_rad"] if with_tilts else []))
            for r in frames:
                b = truth[(int(r["t_ns"]), "b")]
                axis = np.array([float(b[k]) for k in ("axis_x", "axis_y", "axis_z")])
                w.writerow([r["t_ns"], r["cam_i"], r["cam_j"], b["x_um"], b["y_um"], b["z_um"]]
                           + (list(_tilts_of(axis)) if with_tilts else []))
        name = "tilts" if with_tilts else "positions"
        code, _, _ = run_cli("process", rec, "--out", tmp_path / f"{name}.mcap", "--csv", tmp_path / f"{name}.csv", "--quiet")
        assert code == 0
        assert open_run(tmp_path / f"{name}.mcap").config["track"]["driven"] == ("stage_pose" if with_tilts else "stage_position")
    b_tilts = [r for r in rows_of(tmp_path / "tilts.csv") if r["object"] == "b"]
    b_positions = [r for r in rows_of(tmp_path / "positions.csv") if r["object"] == "b"]
    assert len(b_tilts) == len(b_positions) == 32 and all(r["status"] == "ok" for r in b_tilts)
    raw = _axis_rms_deg(b_tilts, truth, "raw_")
    assert raw < 0.05  # the raw target
    # the best the raw axes allow, knowing the stage's rotations exactly: b's axis in the gripper by least squares (the
    # mean of each raw axis turned back into the gripper), turned by each frame's rotation
    from scipy.spatial.transform import Rotation

    axes = ("axis_x", "axis_y", "axis_z")
    rotations = [Rotation.from_euler("YX", _tilts_of(np.array([float(truth[(int(r["t_ns"]), "b")][k]) for k in axes]))[::-1])
                 for r in b_tilts]
    gripper = np.mean([rot.inv().apply([float(r["raw_" + k]) for k in axes]) for rot, r in zip(rotations, b_tilts)], axis=0)
    best = [{**r, **dict(zip(axes, rot.apply(gripper)))} for rot, r in zip(rotations, b_tilts)]
    assert _axis_rms_deg(b_tilts, truth) <= 0.4 * raw  # issue 12's smoothed target with the stage known
    # 10 %: the smoother lets the axis in the gripper drift (fixed_axis_drift) and weighs the first frames by the tilts'
    # prior error; the least-squares axis takes it as constant and the tilts as exact, which they are here
    assert _axis_rms_deg(b_tilts, truth) <= 1.1 * _axis_rms_deg(best, truth)
    assert _axis_rms_deg(b_tilts, truth) < _axis_rms_deg(b_positions, truth)  # positions alone: the axis from the images
    with open(tmp_path / "tilts.mcap", "rb") as f:  # the log keeps what the stage recorded (read by the mcap package)
        stages = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/stage"])]
    assert len(stages) == 32 and stages[-1]["actual"]["tilt_rad"] == pytest.approx(_tilts_of(
        np.array([float(truth[(int(frames[-1]["t_ns"]), "b")][k]) for k in ("axis_x", "axis_y", "axis_z")])), abs=1e-15)


def test_a_recording_whose_stage_columns_are_mangled_keeps_every_good_frame(run_cli, tmp_path):
    # text, 1e308 (a finite float: the rate from the frame before would overflow), a short row, inf
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    rows = rows_of(rec / "frames.csv")
    bad = {1: ["1", "2", "3", "abc", "0"], 2: ["1", "2", "3", "1e308", "-1e308"], 3: ["1", "2", "3", ""], 4: ["1", "2", "3", "inf", "0"]}
    with open(rec / "frames.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_ns", "cam_i", "cam_j", "stage_x_um", "stage_y_um", "stage_z_um", "stage_tilt_x_rad", "stage_tilt_y_rad"])
        for k, r in enumerate(rows):
            w.writerow([r["t_ns"], r["cam_i"], r["cam_j"], *bad.get(k, ["0", "0", "0", "0.01", "0.02"])])
    code, out, _ = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0
    assert "frame 2: bad_row: row 4: stage columns are out of range" in out and "frame 3: bad_row: row 5: 7 fields, expected 8" in out
    assert len(rows_of(tmp_path / "poses.csv")) == 2 * (len(rows) - 4)  # every other frame, both parts


def test_a_time_before_0_or_beyond_int64_ns_is_a_bad_row_and_every_other_frame_is_kept(run_cli, tmp_path):
    # a first row at -50 ms ended the run at its first step (the log holds no time before 0: exit 2, no frame kept);
    # a row at 10^30 ns an OverflowError traceback (the frame interval's int64 array)
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    rows = list(csv.reader(open(rec / "frames.csv", newline="")))
    rows[1][0], rows[-1][0] = "-50000000", str(10**30)
    with open(rec / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    code, out, _ = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0
    assert "frame 0: bad_row: row 2: t_ns '-50000000' is not an integer from 0 to 2^63 - 1" in out and "frame 11: bad_row: row 13:" in out
    with open(tmp_path / "run.mcap", "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/cam_i/image"])]
    assert len(times) == len(rows) - 3  # the header and the two bad rows


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -985.0, True])
def test_a_meta_json_diameter_that_is_no_diameter_is_a_warning_and_measured(run_cli, tmp_path, value):
    # NaN and inf (json.dump writes them) ended process with an error about the run configuration, naming no file;
    # -985 and true were taken as diameters: a not found in every frame
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    meta = json.loads((rec / "meta.json").read_text())
    meta["objects"]["a"]["diameter_um"] = value
    (rec / "meta.json").write_text(json.dumps(meta))
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert f"warning: {rec / 'meta.json'}: objects.a.diameter_um: expected a diameter > 0 um, got {value!r}" in out
    assert "diameter a: 984.9" in out and "(measured: median of 10 frames)" in out and "/pose/raw a: ok 12" in out
    with open(tmp_path / "run.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/cam_i/image"])) == 12


def test_a_truth_csv_row_of_nan_or_inf_is_skipped_with_a_warning(run_cli, tmp_path):
    # truth.csv is optional: a row of "nan" (a number to float()) ended process with an error naming no file
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    rows = list(csv.reader(open(rec / "truth.csv", newline="")))
    rows[1][2], rows[4][8] = "nan", "inf"
    with open(rec / "truth.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert f"warning: {rec / 'truth.csv'}: 2 unreadable row(s) skipped" in out
    with open(tmp_path / "run.mcap", "rb") as f:
        truth = [m for _, _, m in make_reader(f).iter_messages(topics=["/truth"])]
    assert len(truth) == 10  # both parts' rows at t = 0 and at the second frame are incomplete: no /truth there


def test_a_frames_csv_and_truth_csv_with_a_byte_order_mark_are_read(run_cli, tmp_path):
    # a spreadsheet's "CSV UTF-8" (and pandas' encoding="utf-8-sig") starts with a BOM: the header's first column read
    # as "\ufefft_ns", and the recording was refused with "header lacks column(s) t_ns ... got t_ns,cam_i,cam_j"
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    for name in ("frames.csv", "truth.csv"):
        rows = list(csv.reader(open(rec / name, newline="")))
        with open(rec / name, "w", newline="", encoding="utf-8-sig") as f:
            csv.writer(f).writerows(rows)
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert "warning" not in out
    with open(tmp_path / "run.mcap", "rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages(topics=["/cam_i/image", "/truth"])]
    assert topics.count("/cam_i/image") == 12 and topics.count("/truth") == 12


def test_a_frames_csv_row_beyond_the_csv_field_limit_is_a_bad_row_and_the_rows_after_it_are_kept(run_cli, tmp_path):
    # a cell of 200 000 characters (junk written into the file) stopped the csv reader: the whole recording was refused
    rec = tmp_path / "rec"
    shutil.copytree(SAMPLE, rec)
    rows = list(csv.reader(open(rec / "frames.csv", newline="")))
    rows.insert(4, ["175000000", "x" * 200_000, "cam_j/000003.png"])
    with open(rec / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert "frame 3: bad_row: row 5: cannot be read: field larger than field limit" in out
    with open(tmp_path / "run.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/cam_i/image"])) == 12

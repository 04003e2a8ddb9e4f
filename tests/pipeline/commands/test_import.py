"""``microservo import``: any source as a native recording, read back by the plain OpenCV decoder and by every command."""

import csv

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin

from calibration import load_calibration

from ..sources.writers import T0, Image, raw_errors_um, ros_image, stamps, write_bag, write_layout


def test_a_16_bit_bag_becomes_a_recording_with_the_same_pixels(run_cli, tmp_path, rendered):
    bag, options, _ = write_layout("rosbag2-mcap", tmp_path / "data", rendered)  # camera i mono16, camera j PNG in CompressedImage
    rec = tmp_path / "rec"
    code, out, err = run_cli("import", bag, *options, "--calibration", rendered.calibration, "--out", rec, "--quiet")
    assert code == 0, err
    assert "imported" in out and "8 of 8 frames" in out
    rows = list(csv.DictReader(open(rec / "frames.csv")))
    assert [int(r["t_ns"]) for r in rows] == stamps(rendered)  # the header stamps
    for k, r in enumerate(rows):
        i = cv2.imread(str(rec / r["cam_i"]), cv2.IMREAD_UNCHANGED)
        j = cv2.imread(str(rec / r["cam_j"]), cv2.IMREAD_UNCHANGED)
        assert i.dtype == np.uint16 and np.array_equal(i, rendered.images["i"][k])  # 16-bit stays 16-bit
        assert j.dtype == np.uint8 and np.array_equal(j, rendered.images["j"][k])
    assert load_calibration(rec / "calibration.json").i.image_size_px == (640, 512)
    # every other command takes it as it is
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0, err
    shifted = tmp_path / "shifted.csv"
    lines = list(csv.DictReader(open(tmp_path / "poses.csv")))
    with open(shifted, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=lines[0].keys())
        w.writeheader()
        w.writerows({**r, "t_ns": int(r["t_ns"]) - T0} for r in lines)
    assert max(raw_errors_um(shifted, rendered).values()) < 0.5  # the raw target


def test_frames_that_cannot_be_imported_are_listed_and_given_diameters_kept(run_cli, tmp_path, rendered):
    t = stamps(rendered)
    encodings = ["mono8"] * 3 + ["yuv422"] + ["mono8"] * 4
    streams = {"/l": (Image.__msgtype__, [(s, ros_image(img, s, enc)) for s, img, enc in zip(t, rendered.images["i"], encodings)]),
               "/r": (Image.__msgtype__, [(s, ros_image(img, s)) for s, img in zip(t[:7], rendered.images["j"])])}
    bag = write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, streams)
    code, out, err = run_cli("import", bag, "--topic-i", "/l", "--topic-j", "/r", "--diameter-a", "985", "--out", tmp_path / "rec", "--quiet")
    assert code == 0, err
    assert "6 of 8 frames" in out and "frame 3: unreadable_image: /l message 3: unknown image encoding 'yuv422'" in out
    assert "frame 7: unpaired:" in out and "no calibration given" in out
    assert not (tmp_path / "rec" / "calibration.json").exists()
    import json

    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["objects"] == {"a": {"diameter_um": 985.0}} and meta["bit_depth"] == {"i": 8, "j": 8}
    code, _, err = run_cli("import", bag, "--topic-i", "/l", "--topic-j", "/r", "--out", tmp_path / "rec", "--quiet")
    assert code == 2 and "exists and is not an empty folder" in err


def test_nothing_to_import_is_an_error(run_cli, tmp_path, rendered):
    t = stamps(rendered)
    streams = {cam: (Image.__msgtype__, [(s, ros_image(img, s, "yuv422")) for s, img in zip(t, rendered.images["i"])]) for cam in ("/l", "/r")}
    bag = write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, streams)
    code, _, err = run_cli("import", bag, "--topic-i", "/l", "--topic-j", "/r", "--out", tmp_path / "rec", "--quiet")
    assert code == 2 and "no usable frame of 8: 8 unreadable_image" in err


def test_a_recording_s_stage_positions_and_tilts_are_kept_and_a_row_with_a_bad_tilt_is_listed(run_cli, tmp_path):
    import shutil
    from pathlib import Path

    rec = tmp_path / "rec"
    shutil.copytree(Path(__file__).resolve().parents[3] / "data" / "sample-recording", rec)
    rows = list(csv.DictReader(open(rec / "frames.csv")))
    rng = np.random.default_rng(8)
    stage = rng.normal(0.0, 500.0, (len(rows), 3))
    tilts = rng.normal(0.0, 0.05, (len(rows), 2))
    with open(rec / "frames.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_ns", "cam_i", "cam_j", "stage_x_um", "stage_y_um", "stage_z_um", "stage_tilt_x_rad", "stage_tilt_y_rad"])
        for k, r in enumerate(rows):
            w.writerow([r["t_ns"], r["cam_i"], r["cam_j"], *stage[k], *(["nan", "0.1"] if k == 4 else tilts[k])])
    code, out, err = run_cli("import", rec, "--out", tmp_path / "imported", "--quiet")
    assert code == 0, err
    assert f"{len(rows) - 1} of {len(rows)} frames" in out and "frame 4: bad_row: row 6: stage columns are not finite numbers" in out
    imported = list(csv.DictReader(open(tmp_path / "imported" / "frames.csv")))
    keep = [k for k in range(len(rows)) if k != 4]
    assert [int(r["t_ns"]) for r in imported] == [int(rows[k]["t_ns"]) for k in keep]
    got = np.array([[float(r[c]) for c in ("stage_x_um", "stage_y_um", "stage_z_um", "stage_tilt_x_rad", "stage_tilt_y_rad")]
                    for r in imported])
    np.testing.assert_array_equal(got, np.hstack([stage, tilts])[keep])  # repr round-trips a double exactly

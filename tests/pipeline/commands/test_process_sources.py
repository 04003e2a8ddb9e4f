"""``microservo process`` on every layout a rig writes, scored against the renderer's exact truth; its bad inputs.

The frames are the shipped sample's scene, written by third-party writers
(tests/pipeline/sources/writers.py); none has meta.json, so the diameters
are measured from the images.
"""

import csv
import shutil

import numpy as np
import pytest
import tifffile

from pipeline.log import open_run

from ..sources.writers import LAYOUTS, ROOT, raw_errors_um, write_folders, write_layout, write_video

POSITION_TOL_UM = 0.5  # the raw end-centre target; the sample's parts are measured to ~0.05 µm
DIAMETER_TOL_UM = 0.1  # issue 9's diameter target (RMS) for measured diameters


@pytest.mark.parametrize("kind", LAYOUTS)
def test_every_layout_gives_the_exact_poses_with_measured_diameters(run_cli, tmp_path, rendered, kind):
    source, options, t0 = write_layout(kind, tmp_path / "data", rendered)
    code, out, err = run_cli("process", source, *options, "--calibration", rendered.calibration, "--out", tmp_path / "run.mcap",
                             "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0, err
    assert "/pose/raw a: ok 8" in out and "/pose/raw b: ok 8" in out
    rows = list(csv.DictReader(open(tmp_path / "poses.csv")))
    assert sorted({int(r["t_ns"]) - t0 for r in rows}) == rendered.times_ns  # the source's own times
    for r in rows:
        r["t_ns"] = str(int(r["t_ns"]) - t0)
    with open(tmp_path / "shifted.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=rows[0].keys())
        w.writeheader()
        w.writerows(rows)
    errors = raw_errors_um(tmp_path / "shifted.csv", rendered)
    assert len(errors) == 16 and max(errors.values()) < POSITION_TOL_UM
    config = open_run(tmp_path / "run.mcap").config
    for name in ("a", "b"):
        measured = config["extract"][f"diameter_{name}_um"]
        assert abs(measured - rendered.diameter_um) < DIAMETER_TOL_UM
        assert config["reconstruct"][f"diameter_{name}_um"] == measured  # a replay uses the same
        assert config["source"]["diameters"][name]["from"] == "measured: median of 8 frames"
        assert f"diameter {name}: {measured:.3f} µm (measured: median of 8 frames)" in out
    assert config["source"]["kind"] == {"rosbag2": "rosbag2", "mcap": "mcap"}.get(kind.split("-")[0], "files")


def test_given_diameters_are_used_and_a_12_bit_stack_reports_its_depth(run_cli, tmp_path, rendered):
    source, options, _ = write_layout("tiff-stacks-12-bit", tmp_path / "data", rendered)
    tifffile.imwrite(source / "cam_j.tif", np.stack(rendered.images["j"]).astype(np.uint16) * 16, ome=True,
                     metadata={"axes": "TYX", "SignificantBits": 12, "TimeIncrement": 0.05, "TimeIncrementUnit": "s"})
    code, out, _ = run_cli("process", source, *options, "--calibration", rendered.calibration, "--diameter-a", "985", "--diameter-b", "985",
                           "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0
    assert "diameter a: 985.000 µm (--diameter-a)" in out and "camera j: cam_j.tif (TIFF, 8 pages), 12-bit" in out
    assert open_run(tmp_path / "run.mcap").config["source"]["cameras"]["j"]["bit_depth"] == 12


def test_the_sample_without_meta_json_and_a_frame_missing(run_cli, tmp_path):
    # issue 9: this crashed collision_stage (the filter's prediction had diameter_um=None)
    rec = shutil.copytree(ROOT / "data" / "sample-recording", tmp_path / "rec")
    (rec / "meta.json").unlink()
    (rec / "cam_j" / "000005.png").unlink()
    code, out, err = run_cli("process", rec, "--out", tmp_path / "run.mcap", "--csv", tmp_path / "poses.csv", "--quiet")
    assert code == 0, err
    assert "frame 5: missing_frame" in out and "/pose/raw b: ok 11, missing_frame 1" in out
    collisions = {m.message.frame: m.message for m in open_run(tmp_path / "run.mcap").messages(["/collision"])}
    assert len(collisions) == 12 and all(c.status == "ok" for c in collisions.values())  # the predicted pose has a diameter


def test_bad_frames_are_statuses_and_the_run_goes_on(run_cli, tmp_path, rendered):
    import cv2

    root = write_folders(tmp_path / "data", rendered)
    cv2.imwrite(str(root / "left" / "img_3.png"), rendered.images["i"][2][:-16])  # frames of changing size
    (root / "right" / "img_6.png").write_bytes(b"\x89PNG\r\n\x1a\ntruncated")
    code, out, err = run_cli("process", root, "--cam-i", "left", "--cam-j", "right", "--fps", "20", "--calibration", rendered.calibration,
                             "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert "frames with a problem: 2" in out and "frame 2: wrong_size:" in out and "640x496 px, calibration says 640x512" in out
    assert "frame 5: corrupt_frame:" in out and "/pose/raw a: ok 6, wrong_size 1, corrupt_frame 1" in out


def test_unpaired_frames_are_counted_and_reported(run_cli, tmp_path, rendered):
    root = tmp_path / "data"
    root.mkdir()
    tifffile.imwrite(root / "i.tif", np.stack(rendered.images["i"]), photometric="minisblack")
    tifffile.imwrite(root / "j.tif", np.stack(rendered.images["j"][:6]), photometric="minisblack")  # stacks of different lengths
    write_video(root / "i.avi", rendered.images["i"])
    full = write_video(root / "j.avi", rendered.images["j"]).read_bytes()
    (root / "j.avi").write_bytes(full[: len(full) // 2])  # a truncated video
    for cams in (["i.tif", "j.tif"], ["i.avi", "j.avi"]):
        code, out, err = run_cli("process", root, "--cam-i", cams[0], "--cam-j", cams[1], "--fps", "20", "--calibration", rendered.calibration,
                                 "--out", tmp_path / "run.mcap", "--force", "--quiet")
        assert code == 0, err
        assert ": unpaired: " in out and "has no frame of the other camera" in out
    assert "the video ends after" in out


@pytest.mark.parametrize("damage, message", [
    ("no-fps", "the frames carry no times (image files have none): pass --fps HZ"),
    ("no-calibration", "no calibration: pass --calibration FILE"),
    ("no-cameras", "not a recording folder (no frames.csv): name each camera's images with --cam-i PATH --cam-j PATH"),
    ("bad-video", "--cam-i i.avi: OpenCV cannot open it as a video"),
    ("wrong-topic", "--topic-i /camera/left: no such topic; it holds:"),
    ("unknown-encoding", "no usable frame of 8: 8 corrupt_frame (first: /left message 0: unknown image encoding 'yuv422'"),
    ("unnamed-bayer", "no usable frame of 8: 8 corrupt_frame (first: /left message 0: encoding 'bayer_8': Bayer pattern not named"),
])
def test_nothing_usable_is_one_line_and_exit_2(run_cli_process, tmp_path, rendered, damage, message):
    from rosbags.rosbag2 import StoragePlugin

    from ..sources.writers import Image, ros_image, stamps, write_bag

    root = write_folders(tmp_path / "data", rendered)
    args = [root, "--cam-i", "left", "--cam-j", "right", "--fps", "20", "--calibration", rendered.calibration]
    if damage == "no-fps":
        args.remove("--fps"), args.remove("20")
    elif damage == "no-calibration":
        args = args[:-2]
    elif damage == "no-cameras":
        args = [root, "--calibration", rendered.calibration]
    elif damage == "bad-video":
        (root / "i.avi").write_bytes(b"RIFF\x00\x00\x00\x00AVI garbage" * 50)
        write_video(root / "j.avi", rendered.images["j"])
        args = [root, "--cam-i", "i.avi", "--cam-j", "j.avi", "--calibration", rendered.calibration]
    else:
        encoding = {"wrong-topic": "mono8", "unknown-encoding": "yuv422", "unnamed-bayer": "bayer_8"}[damage]
        t = stamps(rendered)
        streams = {"/left": (Image.__msgtype__, [(s, ros_image(img, s, encoding)) for s, img in zip(t, rendered.images["i"])]),
                   "/right": (Image.__msgtype__, [(s, ros_image(img, s)) for s, img in zip(t, rendered.images["j"])])}
        bag = write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, streams)
        args = [
            bag,
            "--topic-i",
            "/camera/left" if damage == "wrong-topic" else "/left",
            "--topic-j",
            "/right",
            "--calibration",
            rendered.calibration,
        ]
    result = run_cli_process("process", *args, "--out", tmp_path / "run.mcap", "--quiet")
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    first = result.stderr.splitlines()[0]
    assert first.startswith("microservo process: error: ") and message in result.stderr
    assert str(root if damage in ("no-fps", "no-calibration", "no-cameras", "bad-video") else tmp_path / "bag") in first


@pytest.mark.parametrize("option, value", [("--fps", "inf"), ("--fps", "1e300"), ("--fps", "1e10"), ("--fps", "1e-300"),
                                           ("--diameter-a", "inf"), ("--diameter-b", "nan")])
def test_a_rate_or_diameter_beyond_what_a_run_can_hold_is_refused_by_name(run_cli, tmp_path, rendered, option, value):
    # --fps inf gave a KeyError traceback (times all 0: non_increasing_time named the clock of no camera), 1e-300 an
    # OverflowError in the track's dt**2, --diameter-a inf an error about the run configuration naming no option
    root = write_folders(tmp_path / "data", rendered)
    args = {"--fps": "20", "--diameter-a": "985", "--diameter-b": "985", option: value}
    code, _, err = run_cli("process", root, "--cam-i", "left", "--cam-j", "right", "--calibration", rendered.calibration,
                           *[x for kv in args.items() for x in kv], "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 2 and err.startswith(f"microservo process: error: {option}: expected a ") and "Traceback" not in err

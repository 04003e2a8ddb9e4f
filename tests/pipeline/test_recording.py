"""Reading recording folders: per-frame statuses, unusable folders, nothing lost."""

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from microservo.errors import RecordingError
from pipeline.recording import STATUSES, iter_frames, open_recording, read_frame
from synth_images import load_scenario, write_recording

from ..synth_images.test_scenario import TINY


@pytest.fixture(scope="module")
def clean_recording(tmp_path_factory):
    base = tmp_path_factory.mktemp("rec")
    (base / "tiny.toml").write_text(TINY)
    return write_recording(load_scenario(base / "tiny.toml"), base / "clean", progress=False)


@pytest.fixture
def rec(clean_recording, tmp_path):
    return Path(shutil.copytree(clean_recording, tmp_path / "rec"))


def _rows(path):
    with open(path / "frames.csv", newline="") as f:
        return list(csv.reader(f))


def _write_rows(path, rows):
    with open(path / "frames.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)


def _with_cells(path, cells):
    """The recording at ``path`` read again after frames.csv's cells ``{(row, column name): text}`` were rewritten."""
    rows = _rows(path)
    for (k, column), text in cells.items():
        rows[k][rows[0].index(column)] = text
    _write_rows(path, rows)
    return open_recording(path)


def test_a_clean_recording_reads_back(rec):
    r = open_recording(rec)
    assert len(r.frames) == 5 and all(f.status == "ok" for f in r.frames) and r.warnings == ()
    assert r.has_stage and np.allclose(r.frames[-1].stage_um, [0, 0, 300])
    assert r.diameter_um("b") == 985.0
    assert len(r.truth) == 10 and r.truth[0].object == "a"
    frames = list(iter_frames(r))
    assert [f.status for f in frames] == ["ok"] * 5
    assert frames[2].image_i.shape == (80, 96) and frames[2].image_i.dtype == np.uint8
    assert frames[2].t_ns == 200_000_000


def test_the_tilt_columns_come_with_the_stage_columns_or_not_at_all(rec):
    rows = _rows(rec)
    header = rows[0]
    assert header[-2:] == ["stage_tilt_x_rad", "stage_tilt_y_rad"]  # b upright: the renderer writes its zero tilts
    rows[3][header.index("stage_tilt_y_rad")] = "-0.125"
    _write_rows(rec, rows)
    r = open_recording(rec)
    assert r.has_stage_tilt and [f.status for f in r.frames] == ["ok"] * 5
    assert r.frames[2].stage_tilt_rad.tolist() == [0.0, -0.125] and read_frame(r, r.frames[2]).stage_tilt_rad.tolist() == [0.0, -0.125]
    # one tilt column is no tilts: the positions stay
    _write_rows(rec, [row[:-1] for row in rows])
    r = open_recording(rec)
    assert r.has_stage and not r.has_stage_tilt and all(f.stage_tilt_rad is None and f.status == "ok" for f in r.frames)
    # tilt columns without the position columns are no stage
    _write_rows(rec, [row[:3] + row[-2:] for row in rows])
    r = open_recording(rec)
    assert not r.has_stage and not r.has_stage_tilt and all(f.stage_um is None and f.stage_tilt_rad is None for f in r.frames)


def test_a_stage_value_out_of_any_stage_s_range_skips_its_row_and_names_it(rec):
    # 1e308 is a finite float, but the rate from the frame before overflowed and the run ended on a non-finite pose
    r = _with_cells(rec, {(2, "stage_tilt_x_rad"): "1e308", (4, "stage_x_um"): "-2e9"})
    assert [f.status for f in r.frames] == ["ok", "bad_row", "ok", "bad_row", "ok"]
    assert r.frames[1].detail.startswith("row 3: stage columns are out of range") and "1e308" in r.frames[1].detail
    assert r.frames[3].detail.startswith("row 5: stage columns are out of range")


def test_a_stage_cell_that_is_nan_or_text_skips_its_row_and_names_it(rec):
    # a camera program writes "nan" when the stage did not answer; float() takes it, the stage position is none
    r = _with_cells(rec, {(2, "stage_y_um"): "nan", (4, "stage_z_um"): "abc"})
    assert [f.status for f in r.frames] == ["ok", "bad_row", "ok", "bad_row", "ok"]
    assert r.frames[1].detail == "row 3: stage columns are not finite numbers" and r.frames[3].detail.startswith("row 5: ")
    assert all(np.isfinite(f.stage_um).all() for f in r.frames if f.status == "ok")


def test_each_bad_frame_gets_its_own_status(rec):
    rows = _rows(rec)
    (rec / rows[1][1]).unlink()  # frame 0: image missing
    (rec / rows[2][2]).write_bytes(b"not a png at all")  # frame 1: unreadable
    cv2.imwrite(str(rec / rows[3][1]), np.zeros((10, 12), np.uint8))  # frame 2: wrong size
    rows[4][0] = rows[3][0]  # frame 3: same timestamp as frame 2
    rows.append(["abc", *rows[5][1:]])  # frame 5: bad t_ns
    _write_rows(rec, rows)
    r = open_recording(rec)
    statuses = [read_frame(r, e).status for e in r.frames]
    assert statuses == ["missing_image", "unreadable_image", "wrong_size", "non_increasing_time", "ok", "bad_row"]
    assert set(statuses) <= set(STATUSES)
    details = [read_frame(r, e).detail for e in r.frames]
    assert rows[1][1] in details[0] and "cannot decode" in details[1]
    assert "12x10 px, calibration says 96x80 for camera i" in details[2]
    assert f"is not after {rows[3][0]}" in details[3]
    assert "'abc' is not an integer" in details[5]
    good = read_frame(r, r.frames[4])
    assert good.image_i is not None and good.image_j.shape == (80, 96)  # the good frame is kept


def test_colour_and_16_bit_images_are_accepted(rec):
    rows = _rows(rec)
    grey = cv2.imread(str(rec / rows[1][1]), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(rec / rows[1][1]), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    cv2.imwrite(str(rec / rows[1][2]), (grey.astype(np.uint16) * 257))
    f = read_frame(open_recording(rec), open_recording(rec).frames[0])
    assert f.status == "ok" and f.image_i.ndim == 2
    assert np.abs(f.image_i.astype(int) - grey).max() <= 1  # BGR -> grey of a grey image: rounding only
    assert f.image_j.dtype == np.uint16


def test_broken_optional_files_are_warnings(rec):
    (rec / "meta.json").write_text("{broken")
    (rec / "truth.csv").write_text("t_ns,object\n1,a\n")
    r = open_recording(rec)
    assert r.meta is None and r.truth == () and len(r.warnings) == 2
    assert all(f.status == "ok" for f in r.frames)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda p: shutil.rmtree(p), "no such directory"),
        (lambda p: (p / "calibration.json").unlink(), "missing calibration.json"),
        (lambda p: (p / "calibration.json").write_text(json.dumps({"units": "um"})), "unusable calibration: .*cameras"),
        (lambda p: (p / "frames.csv").unlink(), "missing frames.csv"),
        (lambda p: (p / "frames.csv").write_text("time,left,right\n1,a,b\n"), "header lacks column"),
        (lambda p: (p / "frames.csv").write_text("t_ns,cam_i,cam_j\n"), "no frames"),
    ],
)
def test_unusable_folders_raise_a_clear_error(rec, damage, message):
    damage(rec)
    with pytest.raises(RecordingError, match=message) as info:
        open_recording(rec)
    assert str(rec) in str(info.value)


def test_the_shipped_sample_is_what_its_scenario_renders():
    from synth_images import render_pair

    root = Path(__file__).resolve().parents[2] / "data"
    rec = open_recording(root / "sample-recording")
    assert [f.status for f in iter_frames(rec)] == ["ok"] * 12 and rec.warnings == ()
    sc = load_scenario(root / "scenarios" / "sample.toml")
    frame = read_frame(rec, rec.frames[5])
    pair = render_pair(sc.scene(5)[0], sc.frame_rng(5, "noise"))
    # the same render; 1 DN allows another CPU's float rounding in the output pass
    for cam in ("i", "j"):
        got = getattr(frame, f"image_{cam}").astype(int)
        assert np.abs(got - pair.image(cam).astype(int)).max() <= 1

"""``--stage-csv``: b's stage positions per frame index or time, as a stage controller's or a spreadsheet's CSV writes them.

The files are written with the csv module, as such programs write them.
"""

import csv

import numpy as np

from pipeline.sources import read_stage_csv


def test_a_stage_csv_with_a_byte_order_mark_is_read(tmp_path):
    # a spreadsheet's "CSV UTF-8" starts with a BOM: the header's first column read as "\ufeffframe" and the file was refused
    with open(tmp_path / "stage.csv", "w", newline="", encoding="utf-8-sig") as f:
        csv.writer(f).writerows([["frame", "stage_x_um", "stage_y_um", "stage_z_um"], [0, 1.5, 2, 3], [1, -400, 0, 0]])
    table = read_stage_csv(tmp_path / "stage.csv")
    assert table.key == "frame" and table.keys.tolist() == [0, 1] and np.array_equal(table.positions_um, [[1.5, 2, 3], [-400, 0, 0]])


def test_a_row_whose_frame_or_time_is_beyond_int64_is_skipped_and_listed(tmp_path):
    # t_ns 10^30 gave an OverflowError traceback (the keys' int64 array) and calibrate ended without a line naming the file
    with open(tmp_path / "stage.csv", "w", newline="") as f:
        csv.writer(f).writerows([["t_ns", "stage_x_um", "stage_y_um", "stage_z_um"], [0, 1, 2, 3], [10**30, 4, 5, 6], [-5, 7, 8, 9], [100, 0, 0, 1]])
    table = read_stage_csv(tmp_path / "stage.csv")
    assert table.keys.tolist() == [0, 100] and np.array_equal(table.positions_um, [[1, 2, 3], [0, 0, 1]])
    assert table.skipped == (f"row 3: t_ns {10**30} is not from 0 to 2^63 - 1", "row 4: t_ns -5 is not from 0 to 2^63 - 1")


def test_a_stage_position_beyond_1_km_is_skipped_and_listed(tmp_path):
    # a finite 1e308 (as frames.csv's stage columns refuse since they stop at 1 km) was kept: calibrate's moves then
    # spanned one direction only ("positions of rank < 3") and the fit was refused although every other row was good
    with open(tmp_path / "stage.csv", "w", newline="") as f:
        rows = [[0, 1, 2, 3], [1, "1e308", 0, 900], [2, 0, -2e9, 0], [3, 4, 5, 6]]
        csv.writer(f).writerows([["frame", "stage_x_um", "stage_y_um", "stage_z_um"], *rows])
    table = read_stage_csv(tmp_path / "stage.csv")
    assert table.keys.tolist() == [0, 3] and np.array_equal(table.positions_um, [[1, 2, 3], [4, 5, 6]])
    assert table.skipped == ("row 3: a stage position beyond 1e+09 um: 1e308, 0, 900", "row 4: a stage position beyond 1e+09 um: 0, -2000000000.0, 0")

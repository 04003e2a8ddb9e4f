"""The recording folder's CSV columns (``frames.csv``, its stage columns, ``truth.csv``): DESIGN.md's format,
shared by the writer (``synth_images``) and the readers (``pipeline``)."""

import cv2

__all__ = ["FRAMES_COLUMNS", "STAGE_COLUMNS", "STAGE_TILT_COLUMNS", "TRUTH_COLUMNS", "PNG_WRITE_PARAMS"]

FRAMES_COLUMNS = ("t_ns", "cam_i", "cam_j")
STAGE_COLUMNS = ("stage_x_um", "stage_y_um", "stage_z_um")
#: The stage's tilts (theta_x, theta_y) of b's axis (rad, :mod:`pipeline.motion_stage`), optional beside STAGE_COLUMNS
STAGE_TILT_COLUMNS = ("stage_tilt_x_rad", "stage_tilt_y_rad")
TRUTH_COLUMNS = ("t_ns", "object", "x_um", "y_um", "z_um", "axis_x", "axis_y", "axis_z", "diameter_um")
#: How a recording's PNG frames are written (``cv2.imwrite`` flags): zlib level 1, run-length matching, every row
#: filtered against the one above -- lossless like any PNG, about 3x faster to write than level 3 with the default
#: adaptive filters and 12-15 % smaller (docs/speed.md)
PNG_WRITE_PARAMS = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP)

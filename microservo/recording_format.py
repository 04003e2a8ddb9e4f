"""The recording folder's CSV columns (``frames.csv``, its stage columns, ``truth.csv``): DESIGN.md's format,
shared by the writer (``synth_images``) and the readers (``pipeline``)."""

import math

import cv2

__all__ = ["FRAMES_COLUMNS", "STAGE_COLUMNS", "STAGE_TILT_COLUMNS", "TRUTH_COLUMNS", "MAX_STAGE_POSITION_UM", "MAX_T_NS",
           "PNG_WRITE_PARAMS", "tilts_of_axis"]

FRAMES_COLUMNS = ("t_ns", "cam_i", "cam_j")
STAGE_COLUMNS = ("stage_x_um", "stage_y_um", "stage_z_um")
#: The stage's tilts (theta_x, theta_y) of b's axis (rad, :mod:`pipeline.motion_stage`), optional beside STAGE_COLUMNS
STAGE_TILT_COLUMNS = ("stage_tilt_x_rad", "stage_tilt_y_rad")
TRUTH_COLUMNS = ("t_ns", "object", "x_um", "y_um", "z_um", "axis_x", "axis_y", "axis_z", "diameter_um")
#: The largest stage position a row may hold (µm: 1 km, beyond any stage), in frames.csv's stage columns and a
#: --stage-csv: a rate or a fit from a row beyond it overflows or is spoilt
MAX_STAGE_POSITION_UM = 1e9
#: The latest frame time (ns; 2262-04-11 as Unix time): times are int64 ns (numpy's, the run log's); a frame's t_ns,
#: a bag's stamp, a TIFF tag's time or a --stage-csv key beyond it (or before 0) is no time
MAX_T_NS = 2**63 - 1


def tilts_of_axis(axis) -> tuple[float, float]:
    """The stage tilt columns (theta_x, theta_y) (rad) of b's unit axis pointing up: ``R_y(theta_y) R_x(theta_x) z = axis``,
    ``theta_x = -asin(axis_y)``, ``theta_y = atan2(axis_x, axis_z)`` (unchecked: :func:`pipeline.motion_stage.tilt_from_axis` checks)."""
    return -math.asin(max(-1.0, min(1.0, float(axis[1])))), math.atan2(float(axis[0]), float(axis[2]))


#: How a recording's PNG frames are written (``cv2.imwrite`` flags): zlib level 1, run-length matching, every row
#: filtered against the one above -- lossless like any PNG, about 3x faster to write than level 3 with the default
#: adaptive filters and 12-15 % smaller (docs/speed.md)
PNG_WRITE_PARAMS = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP)

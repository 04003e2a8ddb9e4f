"""The recording folder's CSV columns (``frames.csv``, its stage columns, ``truth.csv``): DESIGN.md's format,
shared by the writer (``synth_images``) and the readers (``pipeline``)."""

__all__ = ["FRAMES_COLUMNS", "STAGE_COLUMNS", "TRUTH_COLUMNS"]

FRAMES_COLUMNS = ("t_ns", "cam_i", "cam_j")
STAGE_COLUMNS = ("stage_x_um", "stage_y_um", "stage_z_um")
TRUTH_COLUMNS = ("t_ns", "object", "x_um", "y_um", "z_um", "axis_x", "axis_y", "axis_z", "diameter_um")

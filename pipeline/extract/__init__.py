"""Extraction: from one camera's image to each object's limb lines, image axis angle, end point and diameter.

The pieces, each a pure function on arrays (:mod:`pipeline.extract._view`
composes them per view, :class:`ExtractStage` per step):

* :func:`detect_view` — first detection over a reduced full frame (dark
  silhouettes on the back-lit field, straight edges paired into bodies, the
  rig's up and down telling a from b); :func:`pair_views` (with
  :func:`detect_views`) places an object found in one view in the other
  from that view's dark bands, where touching parts line up into one;
* :func:`measure_limbs` — sub-pixel edge points along scan lines across the
  predicted limbs (the area estimate, exact for blurred straight edges; no
  pixel locking), robust line fits, the axis as their mid-line, its angle
  ``phi`` and the diameter; another object's predicted silhouette is avoided
  (mutual blocking);
* :func:`level_noise` — the image's noise at its dark and bright levels, in
  its own units (the levels' flatness test of every scan line follows it, so
  any bit depth gives the same features);
* :func:`measure_cap` — the end point from the end cap's edge points, fitted
  with the end ellipse that the 3-D tilt implies (so its error does not grow
  with the tilt);
* :func:`extract_view` — all of it in one view, given the predicted poses.

Statuses of an object in a view (:data:`STATUSES`): ``ok``,
``partly_blocked``, ``partly_out_of_view``, ``one_limb``, ``end_not_found``,
``blocked``, ``out_of_view``, ``not_found``, ``no_edges``, ``missing_frame``,
``corrupt_frame``, ``wrong_size``, ``all_white``, ``all_black``.
"""

from pathlib import Path

from microservo._numba_cache import drop_stale_cache

drop_stale_cache(Path(__file__).parent)

from pipeline.extract._find import Band, DetectParams, ViewFinds, detect_view, find_view, pair_views  # noqa: E402  (after the cache check)
from pipeline.extract._fit import LineFit, LocationFit, fit_line, fit_location  # noqa: E402
from pipeline.extract._geometry import (  # noqa: E402
    CapCurve,
    ViewOutline,
    cap_matrix,
    flat_outline,
    view_outline,
)
from pipeline.extract._measure import (  # noqa: E402
    Cap,
    Limb,
    Limbs,
    MeasureParams,
    level_noise,
    measure_cap,
    measure_limbs,
    window_for_blur,
)
from pipeline.extract._stage import ExtractStage, ExtractStageParams, predicted_pose  # noqa: E402
from pipeline.extract._view import (  # noqa: E402
    STATUSES,
    ExtractParams,
    ViewMeasurement,
    detect_views,
    extract_view,
    finish_view,
    image_status,
    measure_view,
    unavailable_features,
)

__all__ = [
    "STATUSES",
    "ExtractStage",
    "ExtractStageParams",
    "predicted_pose",
    "ExtractParams",
    "MeasureParams",
    "DetectParams",
    "ViewOutline",
    "ViewMeasurement",
    "Limb",
    "Limbs",
    "Cap",
    "LineFit",
    "LocationFit",
    "extract_view",
    "measure_view",
    "finish_view",
    "image_status",
    "unavailable_features",
    "detect_view",
    "find_view",
    "pair_views",
    "detect_views",
    "Band",
    "ViewFinds",
    "measure_limbs",
    "measure_cap",
    "window_for_blur",
    "level_noise",
    "fit_line",
    "fit_location",
    "view_outline",
    "flat_outline",
    "cap_matrix",
    "CapCurve",
]

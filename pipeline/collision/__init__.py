"""Collision detection between two cylinders seen by two side-view microscopes.

The paper's projection method (section II; 11 cases, 12 parameters) made
exact: :func:`detect` reports the paper's case and Δ1..Δ12 as diagnostics and
takes contact, clearance and contact point from the exact signed distance of
the two semi-infinite cylinders (:mod:`pipeline.collision._exact`).

Where the paper's steps are approximate or incomplete, exact geometry decides:

* case 6 (Δ6) is a rough bound: the circle is compared with the nearer
  ellipse's *largest* radius, so Δ6 <= 0 says nothing by itself;
* case 7 (Δ8) tests a's centre against the offset of one half-ellipse along
  the ray from its centre: exact for that half only, and the half and the
  ellipse are picked by centre distance (eq. (15)) rather than by the nearest
  point of the contour;
* case 8 (Δ9) leaves out ``ΔC0·d^a in [0, ζ]`` ("we do not discuss"), and its
  intersections (24) carry a stray factor 1/2;
* case 11 (Δ12, eq. (34)) gives the contact point in a's end plane, without
  its depth along a's axis, and applies only to exactly perpendicular axes;
* the non-perpendicular tree (eqs. (5), (13)-(27)) assumes b's body rises
  away from a (Δ1 < 0); for Δ1 > 0 the projection of b is unbounded;
* no case gives a distance; ``clearance_um`` is the exact Euclidean one.

``detect(..., paper_literal=True)`` reports the paper's own contact decision
and contact point for comparison.  :mod:`pipeline.collision.optimization`
holds the paper's optimisation cross-check, eqs. (39)-(41).

References
----------
D. Xing, F. Liu, S. Liu, D. Xu, "Motion Control for Cylindrical Objects in
Microscope's View Using a Projection Method I: Collision Detection and Detach
Control", IEEE Trans. Ind. Electron.
"""

from pathlib import Path

from microservo._numba_cache import drop_stale_cache

drop_stale_cache(Path(__file__).parent)

from pipeline.collision._api import (  # noqa: E402  (after the cache check)
    PERP_TOL,
    TOUCH_TOL_UM,
    BatchReport,
    CollisionReport,
    Cylinder,
    axis_from_image_angles,
    detect,
    detect_batch,
    detect_many,
)
from pipeline.collision._paper import PARAM_NAMES  # noqa: E402

__all__ = [
    "axis_from_image_angles",
    "Cylinder",
    "CollisionReport",
    "BatchReport",
    "detect",
    "detect_batch",
    "detect_many",
    "TOUCH_TOL_UM",
    "PERP_TOL",
    "PARAM_NAMES",
]

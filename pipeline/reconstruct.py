r"""Two-view reconstruction: both views' features of an object -> its 3-D pose on ``/pose/raw``.

For each object, from its :class:`~pipeline.messages.ObjectFeatures` in
cameras i and j (:mod:`pipeline.extract`):

**Axis.**  Each view's image axis, at angle :math:`\varphi_k` (the paper's,
:math:`t_k = (\sin\varphi_k, -\cos\varphi_k)`), back-projects to the plane of
3-D directions :math:`d` with :math:`J_k d \parallel t_k`; the axis is the
two planes' intersection (:func:`calibration.reconstruct_direction`),
oriented into the body as both views see it.

**Diameter.**  A view whose limbs are :math:`D_k` px apart gives
:math:`D = D_k / |(I - d d^T) J_k^T n_k|` (:func:`across_scale`);
both views' values are averaged with inverse-variance weights.

**End centre.**  From both views' end points by least squares over the four
image equations :math:`[J_i; J_j]\, p = [q_i - o_i;\ q_j - o_j]`
(:func:`calibration.reconstruct_point`); the residual says how well the
views agree (both see the height, v ≈ −z, so they must agree on it).  When
one view's end is hidden or out of the image, that view still gives its axis
line, one equation :math:`n_k^T (J_k p + o_k - a_k) = 0` (:math:`a_k` a point
of the line): with the other view's two equations the end centre is solved
by weighted least squares, and the pose's status says so
(``partly_blocked``, ``partly_out_of_view``, ``end_not_found``).

**Covariance** (``cov``, 6x6 over end centre and axis), propagated to first
order from the features' own uncertainties (the fits' residuals): the end
points' 2x2 covariances through the least-squares solution
(:func:`calibration.point_covariance`, or the weighted normal equations),
the angles' variances through the plane intersection (its derivatives by
central differences).  The end centre and the axis are taken as
uncorrelated.  Each end point's covariance gets ``floor_end_px``² px² and
each angle ``floor_phi_rad``² added: the fits' formal errors (thousandths of
a pixel) are far below what the images' systematic errors, and any real
calibration, leave, and a filter fed with them would trust single frames too
much.

A pose has values only when its status is one of :data:`MEASURED`: ``ok``,
or the status of the first view that was not ``ok`` (``partly_blocked``,
``partly_out_of_view``, ``one_limb``, ``end_not_found``).  Otherwise the
status says why there is no pose, as the view's status (``blocked_i`` is
camera i's ``blocked``; a status both views share, e.g. ``missing_frame``,
stands alone), ``no_end`` (neither view measured the end),
``axis_undetermined`` (the two image axes do not fix a 3-D direction),
``end_undetermined`` (one view's end point and the other view's axis line
do not fix the end centre: that line runs along the first view's
unresolved direction) or ``views_disagree`` (the four equations' residual
exceeds ``max_residual_px``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from calibration import calibration_from_dict, point_covariance, reconstruct_direction, reconstruct_point
from microservo.errors import InputError
from pipeline._params import from_section
from pipeline.messages import OBJECTS, ObjectFeatures, ObjectPose, PosesMessage

__all__ = [
    "MEASURED",
    "across_scale",
    "axis_from_angles",
    "diameter_from_views",
    "end_from_point_and_line",
    "reconstruct_object",
    "calibration_param",
    "ReconstructParams",
    "ReconstructStage",
]

#: Pose statuses that carry values.
MEASURED = ("ok", "partly_blocked", "partly_out_of_view", "one_limb", "end_not_found")
#: The one-end normal equations are taken as singular above this condition number (their entries are in
#: px²/µm² per px² of variance: an axis line along the end view's unresolved direction gives ~1e16).
_MAX_COND = 1e10

_CAMERAS = ("i", "j")


@dataclass(frozen=True)
class ReconstructParams:
    """The reconstruct stage's parameters (:func:`reconstruct_object` takes its defaults from here).

    Attributes
    ----------
    calibration : dict
        calibration.json's content (the run configuration carries it, so a
        log re-runs with its own calibration); read on the first step.
        Without one (``{}``, the default) the stage writes nothing.
    floor_end_px, floor_phi_rad : float
        Added in quadrature to each end point's and angle's standard deviation (px, rad).
        0.006 px is the end points' scatter on rendered frames that ``bench accuracy``
        measures: with it the end centre's mean NIS is 2.3-2.5 (3 expected; 0.7-0.84
        with 0.01 px, a covariance 3.5-4 times too large, which made the images-alone
        filter lag an accelerating part).
    max_residual_px : float
        Largest residual of the four image equations for consistent views
        (px; above it the status is ``views_disagree``).
    diameter_a_um, diameter_b_um : float
        Known diameters (0 for unknown), reported when no view measured one.
    """

    calibration: dict = field(default_factory=dict)
    floor_end_px: float = 0.006
    floor_phi_rad: float = 1e-5
    max_residual_px: float = 1.0
    diameter_a_um: float = 0.0
    diameter_b_um: float = 0.0


def _direction(phi: float) -> np.ndarray:
    return np.array([math.sin(phi), -math.cos(phi)])


def across_scale(camera, axis, t) -> float:
    """Pixels per µm of diameter across the image axis: ``|(I - d d^T) J^T n|``.

    A cylinder of diameter ``D`` seen by this camera has limbs ``D * across_scale``
    px apart (``w = (D/2) |(I - d d^T) J^T n|``).
    """
    d = np.asarray(axis, dtype=np.float64)
    d = d / np.linalg.norm(d)
    n = np.array([-t[1], t[0]])
    g = camera.jacobian_px_per_um.T @ n
    return float(np.linalg.norm(g - (g @ d) * d))


def axis_from_angles(calibration, phi_i: float, phi_j: float, std_i: float = 0.0, std_j: float = 0.0):
    """The 3-D axis from the two image angles, and its 3x3 covariance.

    Parameters
    ----------
    calibration : calibration.Calibration
    phi_i, phi_j : float
        The image angles (rad), ``t = (sin phi, -cos phi)`` into the body.
    std_i, std_j : float
        Their standard deviations (rad).

    Returns
    -------
    axis : ndarray, shape (3,)
    cov : ndarray, shape (3, 3)
        ``sum_k std_k^2 g_k g_k^T``, ``g_k = d axis / d phi_k`` (central differences of 1e-6 rad).

    Raises
    ------
    ValueError
        If the two image axes do not determine a 3-D direction.
    """
    h = 1e-6
    pi = np.array([phi_i, phi_i + h, phi_i - h, phi_i, phi_i])
    pj = np.array([phi_j, phi_j, phi_j, phi_j + h, phi_j - h])
    d = reconstruct_direction(calibration, np.stack([np.sin(pi), -np.cos(pi)], 1), np.stack([np.sin(pj), -np.cos(pj)], 1))
    g_i = (d[1] - d[2]) / (2 * h)
    g_j = (d[3] - d[4]) / (2 * h)
    return d[0], std_i**2 * np.outer(g_i, g_i) + std_j**2 * np.outer(g_j, g_j)


def diameter_from_views(calibration, axis, views) -> tuple[float, float] | None:
    """The diameter (µm) and its standard deviation from the views that measured their limbs' distance.

    Parameters
    ----------
    calibration : calibration.Calibration
    axis : array_like, shape (3,)
    views : mapping
        Camera name -> ``(phi_rad, diameter_px, diameter_std_px)``; a view
        with a ``None`` diameter or standard deviation is left out.

    Returns
    -------
    (float, float) or None
        None when no view measured it.
    """
    values, weights = [], []
    for cam, (phi, diameter_px, std_px) in views.items():
        if diameter_px is None or std_px is None:
            continue
        scale = across_scale(calibration.cameras[cam], axis, _direction(phi))
        values.append(diameter_px / scale)
        weights.append((scale / max(std_px, 1e-9)) ** 2)
    if not values:
        return None
    w = np.asarray(weights)
    return float(np.dot(w, values) / w.sum()), float(1.0 / math.sqrt(w.sum()))


def _has_axis(f: ObjectFeatures) -> bool:
    """Whether a view measured the object's axis line (under a status that carries values)."""
    return f.phi_rad is not None and f.axis_point_px is not None and f.status in MEASURED


def _status_of(views: dict[str, ObjectFeatures]) -> str:
    """The status of a pose without values: the views' common status, or the first bad view's with its camera."""
    bad = [(cam, f.status) for cam, f in views.items() if not _has_axis(f)]
    statuses = {f.status for f in views.values()}
    if len(statuses) == 1 and len(bad) == 2:
        return bad[0][1]
    cam, status = bad[0]
    return f"{status}_{cam}"


def reconstruct_object(
    calibration,
    feature_i: ObjectFeatures,
    feature_j: ObjectFeatures,
    *,
    floor_end_px: float = ReconstructParams.floor_end_px,
    floor_phi_rad: float = ReconstructParams.floor_phi_rad,
    max_residual_px: float = ReconstructParams.max_residual_px,
    diameter_um: float | None = None,
) -> ObjectPose:
    """One object's pose from its features in both views (see the module docstring).

    Parameters
    ----------
    calibration : calibration.Calibration
    feature_i, feature_j : ObjectFeatures
    floor_end_px, floor_phi_rad : float
        Added in quadrature to each end point's and angle's standard deviation.
    max_residual_px : float
        Largest residual of the four image equations for consistent views.
    diameter_um : float, optional
        The diameter to report when no view measured it (a known diameter).
    """
    views = {"i": feature_i, "j": feature_j}
    if not all(_has_axis(f) for f in views.values()):
        return ObjectPose(None, None, diameter_um, _status_of(views))
    std = {cam: math.hypot(f.phi_std_rad or 0.0, floor_phi_rad) for cam, f in views.items()}
    try:
        axis, axis_cov = axis_from_angles(calibration, feature_i.phi_rad, feature_j.phi_rad, std["i"], std["j"])
    except ValueError:
        return ObjectPose(None, None, diameter_um, "axis_undetermined")
    measured = diameter_from_views(
        calibration, axis, {cam: (f.phi_rad, f.diameter_px, f.diameter_std_px) for cam, f in views.items()}
    )
    diameter = measured[0] if measured is not None else diameter_um
    ends = [cam for cam, f in views.items() if f.end_point_px is not None]
    floor = floor_end_px**2 * np.eye(2)
    if len(ends) == 2:
        rec = reconstruct_point(calibration, feature_i.end_point_px, feature_j.end_point_px)
        if rec.residual_px > max_residual_px:
            return ObjectPose(None, None, diameter, "views_disagree")
        center = rec.point_um
        cov_p = point_covariance(calibration, _cov2(feature_i) + floor, _cov2(feature_j) + floor)
    elif len(ends) == 1:
        solved = _one_end(calibration, views, ends[0], floor)
        if solved is None:
            return ObjectPose(None, None, diameter, "end_undetermined")
        center, cov_p = solved
    else:
        return ObjectPose(None, None, diameter, "no_end")
    if diameter is None:
        return ObjectPose(None, None, None, "no_diameter")
    cov = np.zeros((6, 6))
    cov[:3, :3] = cov_p
    cov[3:, 3:] = axis_cov
    status = next((f.status for f in views.values() if f.status != "ok"), "ok")
    return ObjectPose(center, axis, diameter, status, cov.ravel())


def _cov2(f: ObjectFeatures) -> np.ndarray:
    return np.reshape(f.end_cov_px, (2, 2)) if f.end_cov_px is not None else np.zeros((2, 2))


def _one_end(calibration, views: dict[str, ObjectFeatures], end_cam: str, floor: np.ndarray):
    """End centre and its covariance from one view's end point and the other view's axis line; None when they do not fix it."""
    f = views[end_cam]
    line_cam = next(cam for cam in views if cam != end_cam)
    g = views[line_cam]
    var = (g.axis_offset_std_px or 0.0) ** 2 + floor[0, 0]
    return end_from_point_and_line(calibration, end_cam, f.end_point_px, _cov2(f) + floor, _direction(g.phi_rad), g.axis_point_px, var)


def end_from_point_and_line(calibration, end_cam: str, end_px, end_cov_px2, line_t, line_point_px, line_var_px2: float):
    r"""A 3-D point from its image in one view and a line through its image in the other (weighted normal equations).

    The end view gives two equations :math:`J_e p = q_e - o_e` (information
    :math:`C_e^{-1}`), the other view one, :math:`n^T (J_l p + o_l - a) = 0`
    with :math:`n` the line's normal and :math:`a` a point of it (variance
    :math:`\sigma^2`); :math:`p = A^{-1} b` with
    :math:`A = J_e^T C_e^{-1} J_e + J_l^T n n^T J_l / \sigma^2`, whose inverse is its covariance.

    Parameters
    ----------
    calibration : calibration.Calibration
    end_cam : str
        The camera ("i" or "j") of the point; the line is in the other one.
    end_px : array_like, shape (2,)
    end_cov_px2 : array_like, shape (2, 2)
        The point's covariance (px²).
    line_t : array_like, shape (2,)
        The line's unit direction in the other view.
    line_point_px : array_like, shape (2,)
    line_var_px2 : float
        The variance of the line's position across it (px²).

    Returns
    -------
    (ndarray (3,), ndarray (3, 3)) or None
        The point (µm) and its covariance (µm²); None when the two views do
        not fix it (the line runs along the end view's unresolved direction).
    """
    line_cam = next(cam for cam in _CAMERAS if cam != end_cam)
    if not np.linalg.cond(end_cov_px2) < _MAX_COND:
        return None
    cam_e, cam_l = calibration.cameras[end_cam], calibration.cameras[line_cam]
    info = np.linalg.inv(end_cov_px2)
    a = cam_e.jacobian_px_per_um.T @ info @ cam_e.jacobian_px_per_um
    b = cam_e.jacobian_px_per_um.T @ info @ (np.asarray(end_px, dtype=np.float64) - cam_e.origin_px)
    n = np.array([-line_t[1], line_t[0]], dtype=np.float64)  # left normal of the line
    g = n @ cam_l.jacobian_px_per_um
    a += np.outer(g, g) / line_var_px2
    b += g * float(n @ (np.asarray(line_point_px, dtype=np.float64) - cam_l.origin_px)) / line_var_px2
    if not np.linalg.cond(a) < _MAX_COND:
        return None
    cov = np.linalg.inv(a)
    return cov @ b, cov


def calibration_param(doc, stage: str):
    """The :class:`calibration.Calibration` of a stage's ``calibration`` parameter (calibration.json's content).

    Raises
    ------
    InputError
        If the parameter is empty (the run configuration gave no calibration) or invalid.
    """
    if not doc:
        raise InputError(f"config[{stage!r}]['calibration']: expected calibration.json's content, got nothing "
                         "(a run on images needs the calibration in its configuration)")
    return calibration_from_dict(doc, f"config[{stage!r}]['calibration']")


class ReconstructStage:
    """The reconstruct stage: ``/cam_i/features`` and ``/cam_j/features`` -> ``/pose/raw``.

    Parameters: the fields of :class:`ReconstructParams`.
    """

    def __init__(self, **params):
        p = from_section(ReconstructParams, params)
        self._doc = p.calibration
        self._calibration = None
        self._options = {"floor_end_px": p.floor_end_px, "floor_phi_rad": p.floor_phi_rad, "max_residual_px": p.max_residual_px}
        self._known = {"a": p.diameter_a_um or None, "b": p.diameter_b_um or None}

    def __call__(self, step) -> PosesMessage | None:
        fi = step.messages.get("/cam_i/features")
        fj = step.messages.get("/cam_j/features")
        if fi is None or fj is None or not self._doc:
            return None
        if self._calibration is None:
            self._calibration = calibration_param(self._doc, "reconstruct")
        objects = {
            name: reconstruct_object(self._calibration, fi.objects[name], fj.objects[name], diameter_um=self._known[name],
                                     **self._options)
            for name in OBJECTS
        }
        return PosesMessage(step.t_ns, step.frame, objects)

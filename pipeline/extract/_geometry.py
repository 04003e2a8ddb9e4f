r"""A cylinder's image in one view: end point, axis direction, limbs and the end ellipse.

A cylinder with end centre :math:`C` (µm), unit axis :math:`d` (into the
body) and diameter :math:`D`, seen by the orthographic camera
:math:`q = o + J p` (DESIGN.md), images as

* the **end point** :math:`e = o + J C` (the image of the end-disk centre);
* the **image axis** :math:`t = J d / |J d|` (unit, into the body) and its left
  normal :math:`n = (-t_v, t_u)`;
* the **end ellipse** :math:`\{e + x : x^T M^{-1} x \le 1\}` with
  :math:`M = (D/2)^2\, J (I - d d^T) J^T` (the disk's image: the rim is
  :math:`C + (D/2)(\cos\theta\, e_1 + \sin\theta\, e_2)` for an orthonormal
  basis :math:`e_1, e_2` of the disk plane, and
  :math:`e_1 e_1^T + e_2 e_2^T = I - d d^T`);
* two straight **limbs**, the tangents of the ellipse parallel to :math:`t`, at
  :math:`\pm w` from the axis line, :math:`w = \sqrt{n^T M n}`.

The silhouette of a semi-infinite cylinder is the ellipse swept along
:math:`+t`.  Its boundary on the end side is the *outer* half of the ellipse,
the cap.  In axis coordinates :math:`x = \lambda t + \mu n` about the end
point, the cap is the curve :math:`\lambda = \alpha(\mu)` for
:math:`|\mu| \le w`,

.. math::

    \alpha(\mu) = \frac{\mu M_{tn} - \sqrt{\det M\, (M_{nn} - \mu^2)}}{M_{nn}},

(the smaller root of :math:`x^T \operatorname{adj}(M)\, x = \det M`), which
stays finite for a flat ellipse (:math:`\det M = 0`, the axis in the image
plane: the cap is then a straight segment).  Its apex lies
:math:`\sqrt{t^T M t}` (the ellipse's support along :math:`-t`) before the end
point: this is how far the tip of a tilted cylinder's silhouette is from the
image of its end-disk centre.  The limbs leave the ellipse at
:math:`\lambda = \pm M_{tn} / w` (the tangent points :math:`\pm M n / w`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from microservo._validation import check_array

__all__ = ["ViewOutline", "CapCurve", "view_outline", "flat_outline", "cap_matrix"]


@dataclass(frozen=True, eq=False)
class ViewOutline:
    """Where a cylinder appears in one view (px).

    Attributes
    ----------
    end_px : ndarray, shape (2,)
        Image of the end-disk centre.
    t : ndarray, shape (2,)
        Unit image direction of the axis, from the end into the body.
    half_width_px : float
        Distance of each limb from the axis line, ``w``.
    cap_px : ndarray, shape (2, 2)
        The end ellipse's matrix ``M`` (px²).
    """

    end_px: np.ndarray
    t: np.ndarray
    half_width_px: float
    cap_px: np.ndarray

    @property
    def n(self) -> np.ndarray:
        """Left normal of ``t``, ``(-t_v, t_u)``."""
        return np.array([-self.t[1], self.t[0]])

    @property
    def cap_depth_px(self) -> float:
        """Distance from the cap's apex to the end point along the axis, ``sqrt(t^T M t)``."""
        return math.sqrt(max(float(self.t @ self.cap_px @ self.t), 0.0))


def cap_matrix(camera, axis, diameter_um: float) -> np.ndarray:
    """``M = (D/2)^2 J (I - d d^T) J^T`` of a disk of diameter ``diameter_um`` and normal ``axis`` (px²)."""
    jac = camera.jacobian_px_per_um
    d = np.asarray(axis, dtype=np.float64)
    d = d / np.linalg.norm(d)
    jp = jac - np.outer(jac @ d, d)  # J (I - d d^T)
    return 0.25 * diameter_um**2 * (jp @ jp.T)


def view_outline(camera, end_center_um, axis, diameter_um: float) -> ViewOutline | None:
    """The outline of a cylinder in ``camera``; None when its axis is seen end-on.

    Parameters
    ----------
    camera : calibration.Camera
    end_center_um : array_like, shape (3,)
    axis : array_like, shape (3,)
        Into the body (normalised here).
    diameter_um : float
    """
    c = check_array(end_center_um, "end_center_um", (3,))
    d = check_array(axis, "axis", (3,))
    d = d / np.linalg.norm(d)
    jac = camera.jacobian_px_per_um
    jd = jac @ d
    length = math.hypot(jd[0], jd[1])
    if not length > 1e-6 * np.linalg.norm(jac):
        return None
    t = jd / length
    m = cap_matrix(camera, d, diameter_um)
    n = np.array([-t[1], t[0]])
    return ViewOutline(camera.origin_px + jac @ c, t, math.sqrt(float(n @ m @ n)), m)


def flat_outline(end_px, t, half_width_px: float) -> ViewOutline:
    """An outline with a flat cap (the axis taken in the image plane), for a first guess without 3-D."""
    t = np.asarray(t, dtype=np.float64) / np.linalg.norm(t)
    n = np.array([-t[1], t[0]])
    return ViewOutline(np.asarray(end_px, dtype=np.float64), t, float(half_width_px), half_width_px**2 * np.outer(n, n))


@dataclass(frozen=True)
class CapCurve:
    """The cap ``lambda = alpha(mu)`` of an end ellipse ``M`` in the axis frame ``(t, n)`` (see the module docstring).

    Attributes
    ----------
    m_tn, m_nn, det : float
        ``t^T M n``, ``n^T M n`` (= ``w^2``) and ``det M`` (px², px², px⁴).
    """

    m_tn: float
    m_nn: float
    det: float

    @classmethod
    def of(cls, cap_px, t, n) -> CapCurve:
        """The cap curve of ``M = cap_px`` for the unit axis ``t`` and its left normal ``n``."""
        m = np.asarray(cap_px, dtype=np.float64)
        det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
        return cls(float(t @ m @ n), float(n @ m @ n), max(float(det), 0.0))

    def offset(self, mu):
        """``alpha(mu)``: along-axis coordinate of the cap at lateral offset ``mu`` (px, from the end point).

        ``|mu|`` beyond the half-width ``w`` is taken at the tangent points.
        """
        mu = np.asarray(mu, dtype=np.float64)
        return (mu * self.m_tn - np.sqrt(self.det * np.maximum(self.m_nn - mu * mu, 0.0))) / self.m_nn

    def slope(self, mu):
        """``d alpha / d mu`` (``|mu| < w``)."""
        mu = np.asarray(mu, dtype=np.float64)
        return (self.m_tn + mu * math.sqrt(self.det) / np.sqrt(np.maximum(self.m_nn - mu * mu, 1e-12))) / self.m_nn

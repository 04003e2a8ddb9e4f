"""A realistic calibration built from a magnification and small rig errors.

The ideal rig (DESIGN.md): camera i looks along world +y with u = +x,
v = -z; camera j looks along world x with u = +y, v = -z; both have the
magnification ``m`` on a sensor of pixel pitch ``pitch_um``, so
``J = (m / pitch_um) P`` with ``P`` the 2x3 axis selection.  A real rig
departs from it a little, which this module models as::

    J_k = (m / pitch_um) * S_k @ P_k @ R_k @ C

* ``R_k``: the camera's mounting rotation, ``rotation_deg`` about a random
  axis (drawn per camera);
* ``S_k = [[1 + a_k/2, s_k], [0, 1 - a_k/2]]``: pixel-axis skew ``s_k`` and
  aspect error ``a_k`` (``+-skew``, ``+-aspect`` with random signs);
* ``C = I + c E``: cross-coupling of the stage axes (a non-orthogonal
  stage), shared by both cameras, with ``E`` off-diagonal entries uniform in
  [-1, 1] and ``c = cross_coupling``.

The world origin images at the centre of each image, ``((W-1)/2, (H-1)/2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration._camera import Calibration, Camera
from microservo._validation import check_nonnegative, check_positive

__all__ = ["PIXEL_PITCH_UM", "RigErrors", "rig_calibration"]

#: Pixel pitch of the paper's cameras (GC2450, PointGrey 50S5M), µm.
PIXEL_PITCH_UM = 3.45

_AXES = {
    "i": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),  # u = +x, v = -z
    "j": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),  # u = +y, v = -z
}


@dataclass(frozen=True)
class RigErrors:
    """Magnitudes of the departures of a real rig from the ideal one.

    Parameters
    ----------
    rotation_deg : float
        Mounting rotation of each camera (degrees, about a random axis).
    skew : float
        Pixel-axis skew (dimensionless shear of u by v).
    aspect : float
        Relative scale difference between the u and v pixel axes.
    cross_coupling : float
        Stage-axis coupling (fraction of a move that leaks into the other
        axes).

    All are >= 0; the signs and axes are drawn from the seed given to
    :func:`rig_calibration`.
    """

    rotation_deg: float = 0.0
    skew: float = 0.0
    aspect: float = 0.0
    cross_coupling: float = 0.0

    def __post_init__(self):
        for name in ("rotation_deg", "skew", "aspect", "cross_coupling"):
            object.__setattr__(self, name, check_nonnegative(getattr(self, name), name))


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * (k @ k)


def rig_calibration(
    magnification: float = 1.0,
    *,
    pixel_pitch_um: float = PIXEL_PITCH_UM,
    image_size_px: tuple[int, int] = (2448, 2048),
    errors: RigErrors = RigErrors(),
    seed: int = 0,
) -> Calibration:
    """Build the calibration of a two-camera rig with small, seeded errors.

    Parameters
    ----------
    magnification : float
        Optical magnification of both microscopes (1.0 gives
        ``1 / 3.45`` px/µm with the default pitch).
    pixel_pitch_um : float
        Sensor pixel pitch (µm).
    image_size_px : (int, int)
        ``(W, H)`` of both cameras.
    errors : RigErrors
        Magnitudes of the rig's errors; ``RigErrors()`` gives the ideal rig.
    seed : int
        Seed of the draws of the error directions and signs.

    Returns
    -------
    Calibration
    """
    scale = check_positive(magnification, "magnification") / check_positive(pixel_pitch_um, "pixel_pitch_um")
    if not isinstance(errors, RigErrors):
        raise ValueError(f"errors: expected a RigErrors, got {type(errors).__name__}")
    rng = np.random.default_rng(seed)
    e = rng.uniform(-1.0, 1.0, (3, 3))
    np.fill_diagonal(e, 0.0)
    coupling = np.eye(3) + errors.cross_coupling * e
    cams = {}
    for name in ("i", "j"):
        axis = rng.normal(size=3)
        rot = _rotation(axis / np.linalg.norm(axis), np.deg2rad(errors.rotation_deg))
        skew, aspect = errors.skew * rng.choice([-1, 1]), errors.aspect * rng.choice([-1, 1])
        s = np.array([[1 + aspect / 2, skew], [0.0, 1 - aspect / 2]])
        jac = scale * s @ _AXES[name] @ rot @ coupling
        w, h = image_size_px
        cams[name] = Camera(jac, np.array([(w - 1) / 2, (h - 1) / 2]), image_size_px)
    return Calibration(cams["i"], cams["j"])

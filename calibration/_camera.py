"""The orthographic camera model and two-view reconstruction.

A telecentric microscope maps a world point ``p_um`` (µm, stage frame) to the
pixel ``q_px = origin_px + J @ p_um``, with ``J`` the 2x3 image Jacobian in
px/µm.  Pixel centres sit at integer coordinates (OpenCV's convention): the
image of width ``W`` spans ``u`` in ``[-0.5, W - 0.5]``.

Two cameras ``i`` and ``j`` that look from different directions recover a
point from its two images by least squares over the four image equations::

    [J_i]          [q_i - origin_i]
    [J_j] p_um  =  [q_j - origin_j]        (G p = b, G is 4x3)

and a direction from its two image directions as the intersection of the two
planes that back-project them.  The condition number of ``G`` (ratio of its
largest to smallest singular value) says how strongly measurement errors are
amplified; a pair whose ``G`` has rank < 3 or a condition number above
:data:`MAX_CONDITION_NUMBER` cannot recover 3-D and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from microservo._validation import check_array, check_vectors, readonly

__all__ = [
    "MAX_CONDITION_NUMBER",
    "Camera",
    "Calibration",
    "PointReconstruction",
    "check_stereo_pair",
    "project",
    "project_direction",
    "reconstruct_point",
    "reconstruct_direction",
    "point_covariance",
]

#: Largest condition number of the stacked 4x3 system ``[J_i; J_j]`` that is
#: accepted.  Two ideal cameras at 90 degrees with equal magnification give
#: sqrt(2); unequal magnifications multiply it by their ratio, and cameras
#: whose viewing directions are theta apart give about 1/sin(theta).  Above
#: 1e3 a 0.1 px image error can move the reconstructed point by more than
#: 100 px-equivalents along the worst direction: such a pair is broken (a
#: swapped axis, a camera fitted from moves in one plane), not just poor.
MAX_CONDITION_NUMBER = 1e3


def _check_image_size(value, name: str) -> tuple[int, int]:
    try:
        w, h = value
        ok = all(float(x) == int(x) and int(x) >= 1 for x in (w, h)) and not isinstance(w, bool)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name}: expected two integers [W, H] >= 1, got {value!r}")
    return int(w), int(h)


@dataclass(frozen=True, eq=False)
class Camera:
    """One orthographic (telecentric) camera: ``q_px = origin_px + J @ p_um``.

    Parameters
    ----------
    jacobian_px_per_um : array_like, shape (2, 3)
        Image Jacobian ``J`` (px/µm); rows are the u (column) and v (row)
        image axes.  Rank 2 is required.
    origin_px : array_like, shape (2,)
        Pixel of the world origin.
    image_size_px : (int, int)
        Image width and height ``(W, H)`` in pixels.

    Notes
    -----
    The arrays are stored as read-only float64 copies.  Equality is identity
    (compare the arrays when you need value equality).
    """

    jacobian_px_per_um: np.ndarray
    origin_px: np.ndarray
    image_size_px: tuple[int, int]
    _viewing_direction: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        jac = check_array(self.jacobian_px_per_um, "jacobian_px_per_um", (2, 3))
        s = np.linalg.svd(jac, compute_uv=False)
        if not s[1] > 1e-12 * s[0]:
            raise ValueError(f"jacobian_px_per_um: expected rank 2, got singular values {s.tolist()}")
        object.__setattr__(self, "jacobian_px_per_um", readonly(jac))
        object.__setattr__(self, "origin_px", readonly(check_array(self.origin_px, "origin_px", (2,))))
        object.__setattr__(self, "image_size_px", _check_image_size(self.image_size_px, "image_size_px"))
        with np.errstate(over="ignore", invalid="ignore"):
            w = np.cross(jac[0], jac[1])
            w = w / np.linalg.norm(w)
        if not np.isfinite(w).all():  # entries near the float range's end (1e300): their products overflow
            raise ValueError(f"jacobian_px_per_um: expected entries whose products are finite, got {jac.tolist()}")
        object.__setattr__(self, "_viewing_direction", readonly(w))

    @property
    def viewing_direction(self) -> np.ndarray:
        """Unit vector along which the camera looks, shape (3,).

        The null space of ``J``, oriented as ``J[0] x J[1]`` (right-handed
        u, v, viewing direction): for the ideal camera i (u = +x, v = -z)
        it is +y, for the ideal camera j (u = +y, v = -z) it is -x.  Points
        that differ only along it have the same image.
        """
        return self._viewing_direction


@dataclass(frozen=True, eq=False)
class Calibration:
    """The two cameras of the rig, ``i`` and ``j``.

    Raises
    ------
    ValueError
        If the pair cannot recover 3-D (see :func:`check_stereo_pair`).
    """

    i: Camera
    j: Camera
    _condition_number: float = field(init=False, repr=False)
    _stacked_jacobian: np.ndarray = field(init=False, repr=False)
    _pinv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        for name in ("i", "j"):
            if not isinstance(getattr(self, name), Camera):
                raise ValueError(f"cameras.{name}: expected a Camera, got {type(getattr(self, name)).__name__}")
        # G, its pseudo-inverse and its condition number are constant: computed once here, not
        # per reconstructed point (each is an SVD of G)
        object.__setattr__(self, "_condition_number", check_stereo_pair(self.i, self.j))
        g = readonly(np.vstack([self.i.jacobian_px_per_um, self.j.jacobian_px_per_um]))
        object.__setattr__(self, "_stacked_jacobian", g)
        object.__setattr__(self, "_pinv", readonly(np.linalg.pinv(g)))

    @property
    def cameras(self) -> dict[str, Camera]:
        """``{"i": camera_i, "j": camera_j}``."""
        return {"i": self.i, "j": self.j}

    @property
    def stacked_jacobian(self) -> np.ndarray:
        """``G = [J_i; J_j]``, shape (4, 3), px/µm (read-only)."""
        return self._stacked_jacobian

    @property
    def condition_number(self) -> float:
        """Condition number of :attr:`stacked_jacobian` (largest / smallest singular value)."""
        return self._condition_number


def check_stereo_pair(camera_i: Camera, camera_j: Camera) -> float:
    """Check that two cameras recover 3-D; return the condition number of ``[J_i; J_j]``.

    Parameters
    ----------
    camera_i, camera_j : Camera

    Raises
    ------
    ValueError
        If the stacked 4x3 Jacobian has rank < 3 (both cameras blind along a
        common direction) or its condition number exceeds
        :data:`MAX_CONDITION_NUMBER`.
    """
    g = np.vstack([camera_i.jacobian_px_per_um, camera_j.jacobian_px_per_um])
    s = np.linalg.svd(g, compute_uv=False)
    if not s[2] > 1e-12 * s[0]:
        blind = np.linalg.svd(g)[2][2]
        raise ValueError(
            f"cameras: the two cameras cannot recover 3-D: [J_i; J_j] has rank < 3 "
            f"(singular values {s.tolist()} px/um; both are blind along {np.round(blind, 6).tolist()})"
        )
    cond = float(s[0] / s[2])
    if cond > MAX_CONDITION_NUMBER:
        raise ValueError(
            f"cameras: the two cameras cannot recover 3-D reliably: condition number of [J_i; J_j] "
            f"is {cond:.4g}, expected <= {MAX_CONDITION_NUMBER:g} (singular values {s.tolist()} px/um)"
        )
    return cond


def project(camera: Camera | Calibration, points_um):
    """Project world points to pixels.

    Parameters
    ----------
    camera : Camera or Calibration
    points_um : array_like, shape (3,) or (N, 3)
        World points (µm).

    Returns
    -------
    ndarray, shape (2,) or (N, 2), or a tuple ``(q_i_px, q_j_px)`` of those
        ``q_px = origin_px + J @ p_um``; a tuple for a :class:`Calibration`.
    """
    if isinstance(camera, Calibration):
        return project(camera.i, points_um), project(camera.j, points_um)
    single = np.ndim(points_um) == 1
    p = check_vectors(points_um, "points_um")
    q = p @ camera.jacobian_px_per_um.T + camera.origin_px
    return q[0] if single else q


def project_direction(camera: Camera | Calibration, directions):
    """Image displacement of a unit step along 3-D directions: ``J @ d`` (px per µm along ``d``).

    Parameters
    ----------
    camera : Camera or Calibration
    directions : array_like, shape (3,) or (N, 3)

    Returns
    -------
    ndarray, shape (2,) or (N, 2), or a tuple of those for a :class:`Calibration`
        Not normalised: its length is the foreshortened magnification along
        ``d`` and is zero for a direction along the viewing direction.
    """
    if isinstance(camera, Calibration):
        return project_direction(camera.i, directions), project_direction(camera.j, directions)
    single = np.ndim(directions) == 1
    d = check_vectors(directions, "directions")
    q = d @ camera.jacobian_px_per_um.T
    return q[0] if single else q


@dataclass(frozen=True)
class PointReconstruction:
    """A point recovered from its two images.

    Attributes
    ----------
    point_um : ndarray, shape (3,) or (N, 3)
        Least-squares solution of ``G p = b``.
    residual_px : float or ndarray, shape (N,)
        Norm of ``G p - b`` (px).  ``G`` has one redundant row, so a
        consistent pair of image points gives 0; a larger value means the two
        views disagree (mostly on the shared vertical coordinate).
    condition_number : float
        Condition number of ``G``.
    """

    point_um: np.ndarray
    residual_px: float | np.ndarray
    condition_number: float


def reconstruct_point(calibration: Calibration, q_i_px, q_j_px) -> PointReconstruction:
    """Recover world points from their images in both cameras.

    Solves ``[J_i; J_j] p = [q_i - origin_i; q_j - origin_j]`` by least
    squares (the pseudo-inverse of the 4x3 stacked Jacobian).

    Parameters
    ----------
    calibration : Calibration
    q_i_px, q_j_px : array_like, shape (2,) or (N, 2)
        Image points (px) in camera i and camera j.

    Returns
    -------
    PointReconstruction
    """
    single = np.ndim(q_i_px) == 1
    qi = check_vectors(q_i_px, "q_i_px", 2)
    qj = check_vectors(q_j_px, "q_j_px", 2)
    if qi.shape != qj.shape:
        raise ValueError(f"q_j_px: expected the shape of q_i_px {qi.shape}, got {qj.shape}")
    g = calibration.stacked_jacobian
    b = np.hstack([qi - calibration.i.origin_px, qj - calibration.j.origin_px])  # (N, 4)
    p = b @ calibration._pinv.T
    res = np.linalg.norm(p @ g.T - b, axis=1)
    if single:
        return PointReconstruction(p[0], float(res[0]), calibration.condition_number)
    return PointReconstruction(p, res, calibration.condition_number)


def reconstruct_direction(calibration: Calibration, dir_i_px, dir_j_px) -> np.ndarray:
    """Recover 3-D directions from their image directions in both cameras.

    In camera ``k`` the image direction ``r`` back-projects to the plane of
    3-D directions ``d`` with ``J_k d`` parallel to ``r``, i.e.
    ``n_k . d = 0`` with ``n_k = J_k^T r_perp`` and ``r_perp = (-r_v, r_u)``;
    that plane contains the viewing direction.  The direction is the
    intersection ``n_i x n_j`` of the two planes, oriented so that its
    images point along the given image directions (along their sum, should
    the two views disagree).

    Parameters
    ----------
    calibration : Calibration
    dir_i_px, dir_j_px : array_like, shape (2,) or (N, 2)
        Image directions (any non-zero length) in camera i and camera j.

    Returns
    -------
    ndarray, shape (3,) or (N, 3)
        Unit direction(s).

    Raises
    ------
    ValueError
        If an image direction is zero, or the two planes coincide: a
        direction in the plane spanned by both viewing directions (the
        horizontal plane for the ideal rig) is not determined by its two
        image directions.
    """
    single = np.ndim(dir_i_px) == 1
    ri = check_vectors(dir_i_px, "dir_i_px", 2)
    rj = check_vectors(dir_j_px, "dir_j_px", 2)
    if ri.shape != rj.shape:
        raise ValueError(f"dir_j_px: expected the shape of dir_i_px {ri.shape}, got {rj.shape}")
    for r, name in ((ri, "dir_i_px"), (rj, "dir_j_px")):
        bad = np.flatnonzero(~(np.linalg.norm(r, axis=1) > 0))
        if bad.size:
            raise ValueError(f"{name}: expected non-zero image directions, got {r[bad[0]].tolist()} at row {bad[0]}")
    ri = ri / np.linalg.norm(ri, axis=1, keepdims=True)
    rj = rj / np.linalg.norm(rj, axis=1, keepdims=True)
    ni = np.stack([-ri[:, 1], ri[:, 0]], axis=1) @ calibration.i.jacobian_px_per_um
    nj = np.stack([-rj[:, 1], rj[:, 0]], axis=1) @ calibration.j.jacobian_px_per_um
    ni /= np.linalg.norm(ni, axis=1, keepdims=True)
    nj /= np.linalg.norm(nj, axis=1, keepdims=True)
    d = np.cross(ni, nj)
    norm = np.linalg.norm(d, axis=1)
    bad = np.flatnonzero(~(norm > 1e-9))
    if bad.size:
        raise ValueError(
            f"dir_i_px, dir_j_px: the back-projected planes of row {bad[0]} coincide "
            f"(sine of their angle {norm[bad[0]]:.3g}); the direction is not determined by these two views"
        )
    d /= norm[:, None]
    along = np.einsum("nk,nk->n", d @ calibration.i.jacobian_px_per_um.T, ri) + np.einsum(
        "nk,nk->n", d @ calibration.j.jacobian_px_per_um.T, rj
    )
    d[along < 0] *= -1.0
    return d[0] if single else d


def point_covariance(calibration: Calibration, cov_i_px, cov_j_px) -> np.ndarray:
    """Covariance of a reconstructed point from the covariances of its two image points.

    First-order propagation through the least-squares solution
    ``p = G^+ b``: ``C_p = G^+ diag(C_i, C_j) G^+^T``.

    Parameters
    ----------
    calibration : Calibration
    cov_i_px, cov_j_px : array_like, shape (2, 2) or (N, 2, 2)
        Covariances of the image points (px^2), symmetric positive
        semi-definite.

    Returns
    -------
    ndarray, shape (3, 3) or (N, 3, 3)
        Covariance of the point (µm^2).
    """
    single = np.ndim(cov_i_px) == 2
    ci = np.asarray(cov_i_px, dtype=np.float64)
    cj = np.asarray(cov_j_px, dtype=np.float64)
    ci = check_array(ci[None] if single else ci, "cov_i_px", (None, 2, 2))
    cj = check_array(cj[None] if np.ndim(cj) == 2 else cj, "cov_j_px", (None, 2, 2))
    if ci.shape != cj.shape:
        raise ValueError(f"cov_j_px: expected the shape of cov_i_px {ci.shape}, got {cj.shape}")
    for c, name in ((ci, "cov_i_px"), (cj, "cov_j_px")):
        if not np.allclose(c, np.swapaxes(c, 1, 2), rtol=1e-9, atol=1e-12):
            raise ValueError(f"{name}: expected symmetric 2x2 covariances, got {c[0].tolist()}")
    cov_b = np.zeros((ci.shape[0], 4, 4))
    cov_b[:, :2, :2] = ci
    cov_b[:, 2:, 2:] = cj
    gp = calibration._pinv  # G^+, (3, 4)
    cov = gp @ cov_b @ gp.T
    return cov[0] if single else cov

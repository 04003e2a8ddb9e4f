"""Fitting a camera from stage moves and the image positions of a tracked feature.

When the stage moves the feature to world positions ``p_k`` (µm) and the
camera sees it at ``q_k`` (px), each pair gives two linear equations in the
eight unknowns of ``J`` and ``origin_px``::

    q_k = origin_px + J @ p_k        i.e.   [p_k^T  1] [J^T; origin^T] = q_k^T

Outliers (a mis-tracked frame, a missed step) are rejected by RANSAC over
minimal sets of four correspondences (four non-coplanar stage positions
determine the 2x4 affine map exactly), scored by MSAC (truncated squared
residuals); the best hypothesis's inliers are then refitted by least
squares and re-classified until the inlier set no longer changes.

The origin found is the pixel of the world point at which the feature sits
when the stage reads zero: with world = stage frame, stage readings are the
feature's world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration._camera import Camera
from microservo._validation import check_positive, check_vectors

__all__ = ["CameraFit", "estimate_camera"]

# A minimal set whose centred stage positions have a condition number above
# this is treated as coplanar and skipped (its solution is meaningless).
_MINIMAL_SET_MAX_COND = 1e6
# Least-squares refits on the re-classified inliers before the fit is taken as it is (a few in practice).
_MAX_REFITS = 20


@dataclass(frozen=True)
class CameraFit:
    """Result of :func:`estimate_camera`.

    Attributes
    ----------
    camera : Camera
        The least-squares fit on the inliers.
    residuals_px : ndarray, shape (N,)
        ``|q_k - origin - J p_k|`` for every correspondence, inliers and
        outliers (px).
    inliers : ndarray of bool, shape (N,)
    rms_px : float
        Root-mean-square residual over the inliers (px).
    condition_number : float
        Condition number of the inliers' centred stage positions (N x 3):
        near 1 when the moves span x, y and z evenly, large when they
        nearly lie in a plane.
    """

    camera: Camera
    residuals_px: np.ndarray
    inliers: np.ndarray
    rms_px: float
    condition_number: float


def _fit(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Least-squares affine map: theta (4, 2) with ``[x 1] theta = q``."""
    a = np.hstack([x, np.ones((len(x), 1))])
    return np.linalg.lstsq(a, q, rcond=None)[0]


def _residuals(theta: np.ndarray, x: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x @ theta[:3] + theta[3] - q, axis=1)


def _centred_cond(x: np.ndarray) -> float:
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    return float(s[0] / s[2]) if s[2] > 0 else float("inf")


def estimate_camera(
    stage_um,
    image_px,
    image_size_px,
    *,
    inlier_threshold_px: float = 1.0,
    iterations: int = 500,
    seed: int = 0,
) -> CameraFit:
    """Fit ``J`` and ``origin_px`` of one camera from correspondences, rejecting outliers.

    Parameters
    ----------
    stage_um : array_like, shape (N, 3)
        World (stage) positions of the tracked feature (µm), N >= 5.
    image_px : array_like, shape (N, 2)
        Its image positions (px).
    image_size_px : (int, int)
        Image ``(W, H)`` of the camera.
    inlier_threshold_px : float
        A correspondence is an inlier when its residual is below this (px).
        The default of 1 px suits features tracked to a few tenths of a
        pixel; outliers are mis-tracks of several pixels or more.
    iterations : int
        Number of random minimal sets tried.
    seed : int
        Seed of the generator drawing the minimal sets.

    Returns
    -------
    CameraFit

    Raises
    ------
    ValueError
        If shapes disagree, fewer than 5 correspondences are given, the stage
        positions do not span 3-D (rank < 3 after removing their mean), or
        fewer than 5 inliers remain.
    """
    x = check_vectors(stage_um, "stage_um", 3)
    q = check_vectors(image_px, "image_px", 2)
    if len(x) != len(q):
        raise ValueError(f"image_px: expected {len(x)} rows (one per stage position), got {len(q)}")
    if len(x) < 5:
        raise ValueError(f"stage_um: expected at least 5 correspondences, got {len(x)}")
    threshold = check_positive(inlier_threshold_px, "inlier_threshold_px")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
    s = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    if not s[2] > 1e-9 * s[0]:
        raise ValueError(
            f"stage_um: expected stage positions spanning x, y and z, got positions of rank < 3 "
            f"(singular values of the centred positions {s.tolist()} um)"
        )

    rng = np.random.default_rng(seed)
    best_theta, best_cost = None, np.inf
    for _ in range(iterations):
        idx = rng.choice(len(x), 4, replace=False)
        if _centred_cond(x[idx]) > _MINIMAL_SET_MAX_COND:
            continue
        theta = np.linalg.solve(np.hstack([x[idx], np.ones((4, 1))]), q[idx])
        cost = np.minimum(_residuals(theta, x, q) ** 2, threshold**2).sum()
        if cost < best_cost:
            best_theta, best_cost = theta, cost
    if best_theta is None:
        best_theta = _fit(x, q)

    candidates = _residuals(best_theta, x, q) < threshold
    for _ in range(_MAX_REFITS):  # re-classify until stable; unsettled, the last fit stands with the set it was fitted to
        if candidates.sum() < 5:
            raise ValueError(
                f"image_px: expected at least 5 correspondences within {threshold} px of a common fit, "
                f"got {int(candidates.sum())} of {len(x)}"
            )
        inliers = candidates
        theta = _fit(x[inliers], q[inliers])
        res = _residuals(theta, x, q)
        candidates = res < threshold
        if np.array_equal(candidates, inliers):
            break
    camera = Camera(theta[:3].T, theta[3], image_size_px)
    return CameraFit(
        camera=camera,
        residuals_px=res,
        inliers=inliers,
        rms_px=float(np.sqrt(np.mean(res[inliers] ** 2))),
        condition_number=_centred_cond(x[inliers]),
    )

"""The camera model: projection, two-view reconstruction, covariance, validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration import (
    MAX_CONDITION_NUMBER,
    Calibration,
    Camera,
    RigErrors,
    check_stereo_pair,
    point_covariance,
    project,
    project_direction,
    reconstruct_direction,
    reconstruct_point,
    rig_calibration,
)

S = 1 / 3.45
IDEAL_I = np.array([[S, 0, 0], [0, 0, -S]])
IDEAL_J = np.array([[0, S, 0], [0, 0, -S]])

rigs = st.builds(
    lambda rot, skew, cc, seed: rig_calibration(1.0, errors=RigErrors(rot, skew, skew, cc), seed=seed),
    st.floats(0, 2), st.floats(0, 0.01), st.floats(0, 0.01), st.integers(0, 2**16),
)
points = st.lists(st.floats(-5000, 5000), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(rigs, points)
def test_project_then_reconstruct_point_round_trip(cal, p):
    q_i, q_j = project(cal, p)
    r = reconstruct_point(cal, q_i, q_j)
    # well-conditioned 4x3 least squares: errors of a few ulps of 5000 um
    assert np.allclose(r.point_um, p, atol=1e-8)
    assert r.residual_px < 1e-8  # consistent views: the redundant row is satisfied
    assert r.condition_number < 2  # two near-ideal cameras at 90 degrees: about sqrt(2)


@settings(max_examples=60, deadline=None)
@given(rigs, st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_project_then_reconstruct_direction_round_trip(cal, d):
    d = np.array(d)
    if np.linalg.norm(d) < 0.1 or abs(d[2]) < 0.1 * np.linalg.norm(d):
        d = d + np.array([0.0, 0.0, 0.5])  # keep away from the horizontal plane, where directions are undetermined
    d /= np.linalg.norm(d)
    di, dj = project_direction(cal, d)
    got = reconstruct_direction(cal, di, dj)
    assert np.allclose(got, d, atol=1e-9)  # exact intersection of two planes, conditioned by |d_z| >= 0.1
    # the sign follows the image directions: reversing both reverses the result
    assert np.allclose(reconstruct_direction(cal, -di, -dj), -d, atol=1e-9)


def test_batch_and_single_shapes_agree():
    cal = rig_calibration(1.0, errors=RigErrors(0.5, 0.002, 0.002, 0.003), seed=4)
    p = np.random.default_rng(0).uniform(-3000, 3000, (7, 3))
    qi, qj = project(cal, p)
    assert qi.shape == (7, 2) and project(cal.i, p[0]).shape == (2,)
    batch = reconstruct_point(cal, qi, qj)
    assert batch.point_um.shape == (7, 3) and batch.residual_px.shape == (7,)
    assert np.allclose(batch.point_um[3], reconstruct_point(cal, qi[3], qj[3]).point_um)
    d = np.array([[0.1, 0.2, 1.0], [0.5, -0.3, 0.8]])
    di, dj = project_direction(cal, d)
    assert reconstruct_direction(cal, di, dj).shape == (2, 3)


def test_ideal_rig_conventions():
    cal = rig_calibration(1.0)
    assert np.allclose(cal.i.jacobian_px_per_um, IDEAL_I) and np.allclose(cal.j.jacobian_px_per_um, IDEAL_J)
    assert np.allclose(cal.i.viewing_direction, [0, 1, 0]) and np.allclose(cal.j.viewing_direction, [-1, 0, 0])
    assert np.allclose(cal.i.origin_px, [1223.5, 1023.5])  # world origin at the image centre
    # a point 345 um above the origin is 100 px higher (smaller v) in both views
    qi, qj = project(cal, [0, 0, 345.0])
    assert np.allclose(qi - cal.i.origin_px, [0, -100]) and np.allclose(qj - cal.j.origin_px, [0, -100])
    assert cal.condition_number == pytest.approx(np.sqrt(2))  # singular values S, S, sqrt(2) S


def test_inconsistent_views_show_in_the_residual():
    cal = rig_calibration(1.0)
    qi, qj = project(cal, [100.0, 200.0, 300.0])
    r = reconstruct_point(cal, qi + [0, 1.0], qj - [0, 1.0])  # the views disagree on height by 2 px
    # both rows measure -z: least squares splits the difference, leaving 1 px in each row
    assert r.residual_px == pytest.approx(np.sqrt(2), rel=1e-9)
    assert r.point_um[2] == pytest.approx(300.0, abs=1e-9)


def test_point_covariance_matches_monte_carlo():
    cal = rig_calibration(1.0, errors=RigErrors(1.0, 0.005, 0.005, 0.005), seed=2)
    rng = np.random.default_rng(3)
    cov_i = np.array([[0.04, 0.01], [0.01, 0.09]])
    cov_j = np.array([[0.02, 0.0], [0.0, 0.05]])
    qi, qj = project(cal, [10.0, -20.0, 30.0])
    n = 20000
    ni = rng.multivariate_normal([0, 0], cov_i, n)
    nj = rng.multivariate_normal([0, 0], cov_j, n)
    pts = reconstruct_point(cal, qi + ni, qj + nj).point_um
    predicted = point_covariance(cal, cov_i, cov_j)
    # the estimator is linear, so the prediction is exact; 20000 samples give
    # variances to about sqrt(2/20000) = 1 %, tested at 5 % of the largest entry
    assert np.allclose(np.cov(pts.T), predicted, atol=0.05 * np.abs(predicted).max())
    assert point_covariance(cal, cov_i[None].repeat(3, 0), cov_j[None].repeat(3, 0)).shape == (3, 3, 3)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"jacobian_px_per_um": np.zeros((3, 3))}, "jacobian_px_per_um"),
        ({"jacobian_px_per_um": [[S, 0, 0], [2 * S, 0, 0]]}, "jacobian_px_per_um"),  # rank 1
        ({"jacobian_px_per_um": [[S, 0, np.nan], [0, 0, -S]]}, "jacobian_px_per_um"),
        ({"origin_px": [1.0, 2.0, 3.0]}, "origin_px"),
        ({"origin_px": [np.inf, 2.0]}, "origin_px"),
        ({"image_size_px": (0, 10)}, "image_size_px"),
        ({"image_size_px": (10.5, 10)}, "image_size_px"),
    ],
)
def test_bad_camera_fields_name_the_key(kwargs, key):
    fields = {"jacobian_px_per_um": IDEAL_I, "origin_px": [0.0, 0.0], "image_size_px": (100, 80)} | kwargs
    with pytest.raises(ValueError, match=key):
        Camera(**fields)


def test_a_pair_that_cannot_recover_3d_is_refused():
    cam = Camera(IDEAL_I, [0, 0], (100, 100))
    with pytest.raises(ValueError, match=r"cameras: .*rank < 3"):
        Calibration(cam, Camera(2 * IDEAL_I, [5, 5], (100, 100)))  # both look along y
    tilt = np.deg2rad(0.03)  # camera j turned to within 0.03 degrees of camera i
    rot = np.array([[np.cos(tilt), -np.sin(tilt), 0], [np.sin(tilt), np.cos(tilt), 0], [0, 0, 1]])
    cam_j = Camera(IDEAL_I @ rot, [0, 0], (100, 100))
    with pytest.raises(ValueError, match=r"condition number of \[J_i; J_j\] is .* expected <= 1000"):
        check_stereo_pair(cam, cam_j)
    assert MAX_CONDITION_NUMBER == 1e3


def test_undetermined_direction_raises():
    cal = rig_calibration(1.0)
    d = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)  # horizontal: horizontal in both images whatever its azimuth
    di, dj = project_direction(cal, d)
    with pytest.raises(ValueError, match="coincide"):
        reconstruct_direction(cal, di, dj)
    with pytest.raises(ValueError, match="dir_i_px"):
        reconstruct_direction(cal, [0.0, 0.0], [1.0, 0.0])

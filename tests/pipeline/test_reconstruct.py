"""Two-view reconstruction: exact features give the exact pose; covariance against Monte Carlo; statuses."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration import RigErrors, calibration_to_dict, rig_calibration
from pipeline.extract import view_outline
from pipeline.loop import Step, effective_config, stage, stage_params
from pipeline.messages import FeaturesMessage, ObjectFeatures
from pipeline.reconstruct import reconstruct_object

RIG = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.5, skew=0.003, aspect=0.003, cross_coupling=0.004), seed=11)
D_UM = 985.0


def features(cam, center, axis, diameter=D_UM, *, end=True, cov=1e-4, phi_std=1e-5) -> ObjectFeatures:
    """The exact features of a cylinder in one view (what a perfect extraction would give), with stated uncertainties."""
    o = view_outline(RIG.cameras[cam], center, axis, diameter)
    phi = math.atan2(o.t[0], -o.t[1])
    return ObjectFeatures(
        "ok" if end else "partly_blocked", (), phi, tuple(o.end_px) if end else None, 2 * o.half_width_px,
        end_cov_px=(cov, 0.0, 0.0, cov), phi_std_rad=phi_std, diameter_std_px=0.01,
        axis_point_px=tuple(o.end_px + 300.0 * o.t), axis_offset_std_px=math.sqrt(cov),
    )


def unit(theta_deg, psi_deg):
    th, ps = math.radians(theta_deg), math.radians(psi_deg)
    return np.array([math.sin(th) * math.cos(ps), math.sin(th) * math.sin(ps), math.cos(th)])


@settings(max_examples=40, deadline=None)
@given(theta=st.floats(0.0, 40.0), psi=st.floats(0.0, 360.0), x=st.floats(-2000, 2000), y=st.floats(-2000, 2000),
       z=st.floats(-1500, 1500), d=st.floats(200.0, 3000.0), down=st.booleans())
def test_exact_features_give_the_exact_pose(theta, psi, x, y, z, d, down):
    axis = unit(theta, psi) * (-1 if down else 1)
    c = np.array([x, y, z])
    pose = reconstruct_object(RIG, features("i", c, axis, d), features("j", c, axis, d))
    assert pose.status == "ok"
    # pure geometry on a skewed, coupled rig: rounding of ~1e3-px quantities through a condition number of ~1.4
    np.testing.assert_allclose(pose.end_center_um, c, atol=1e-7)
    np.testing.assert_allclose(pose.axis, axis, atol=1e-9)
    assert pose.diameter_um == pytest.approx(d, rel=1e-9)
    # one view's end hidden: its axis line and the other view's end point still fix the end centre
    for hidden in ("i", "j"):
        fi = features("i", c, axis, d, end=hidden != "i")
        fj = features("j", c, axis, d, end=hidden != "j")
        pose = reconstruct_object(RIG, fi, fj)
        assert pose.status == "partly_blocked"
        np.testing.assert_allclose(pose.end_center_um, c, atol=1e-6)


def test_covariance_matches_monte_carlo():
    c, axis = np.array([100.0, -200.0, 400.0]), unit(10.0, 30.0)
    fi, fj = features("i", c, axis, cov=0.04, phi_std=2e-4), features("j", c, axis, cov=0.01, phi_std=1e-4)
    pose = reconstruct_object(RIG, fi, fj, floor_end_px=0.0, floor_phi_rad=0.0, max_residual_px=10.0)
    cov = np.reshape(pose.cov, (6, 6))
    rng = np.random.default_rng(7)
    samples = []
    for _ in range(3000):
        ei = np.asarray(fi.end_point_px) + rng.normal(0, 0.2, 2)
        ej = np.asarray(fj.end_point_px) + rng.normal(0, 0.1, 2)
        pi, pj = fi.phi_rad + rng.normal(0, 2e-4), fj.phi_rad + rng.normal(0, 1e-4)
        p = reconstruct_object(RIG, ObjectFeatures("ok", (), pi, tuple(ei), fi.diameter_px, diameter_std_px=0.01, axis_point_px=fi.axis_point_px),
                               ObjectFeatures("ok", (), pj, tuple(ej), fj.diameter_px, diameter_std_px=0.01, axis_point_px=fj.axis_point_px),
                               max_residual_px=10.0)
        samples.append([*p.end_center_um, *p.axis])
    emp = np.cov(np.array(samples).T)
    # 3000 samples: a variance's sampling error is sqrt(2 / 3000) = 2.6 %; 10 % allows for first-order propagation
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.1, atol=1e-14)
    assert abs(np.linalg.norm(cov[3:, 3:] @ axis)) < 1e-12  # no variance along the unit axis itself


def test_statuses_say_why_there_is_no_pose():
    c, axis = np.array([0.0, 0.0, 300.0]), unit(5.0, 0.0)
    good = features("j", c, axis)
    blocked = ObjectFeatures("blocked", (), None, None, None)
    assert reconstruct_object(RIG, blocked, good).status == "blocked_i"
    assert reconstruct_object(RIG, good, blocked).status == "blocked_j"
    missing = ObjectFeatures("missing_frame", (), None, None, None)
    assert reconstruct_object(RIG, missing, missing).status == "missing_frame"
    shifted = features("i", c, axis)
    shifted = ObjectFeatures("ok", (), shifted.phi_rad, (shifted.end_point_px[0], shifted.end_point_px[1] + 5.0), shifted.diameter_px,
                             end_cov_px=shifted.end_cov_px, axis_point_px=shifted.axis_point_px)
    pose = reconstruct_object(RIG, shifted, good)  # 5 px apart in height: the two views disagree
    assert pose.status == "views_disagree" and pose.end_center_um is None
    neither = reconstruct_object(RIG, features("i", c, axis, end=False), features("j", c, axis, end=False))
    assert neither.status == "no_end" and neither.axis is None


def test_the_stage_writes_poses_only_with_a_calibration():
    c, axis = np.array([0.0, 0.0, 300.0]), unit(5.0, 0.0)
    msgs = {f"/cam_{cam}/features": FeaturesMessage(0, 0, {"a": features(cam, c, -axis), "b": features(cam, c + 900, axis)}) for cam in "ij"}
    spec = stage("reconstruct")
    without = spec.factory(**stage_params(effective_config({}), spec))
    assert without(Step(0, 0, msgs)) is None
    with_cal = spec.factory(**stage_params(effective_config({"reconstruct": {"calibration": calibration_to_dict(RIG)}}), spec))
    poses = with_cal(Step(0, 0, msgs))
    assert poses.objects["a"].status == "ok" and poses.objects["b"].status == "ok"
    np.testing.assert_allclose(poses.objects["b"].end_center_um, c + 900, atol=1e-6)


def test_a_view_limited_by_one_limb_or_a_missing_end_gives_its_own_status():
    c, axis = np.array([0.0, 0.0, 300.0]), unit(5.0, 30.0)
    i, j = features("i", c, axis), features("j", c, axis)
    one_limb = ObjectFeatures("one_limb", (), i.phi_rad, i.end_point_px, i.diameter_px, end_cov_px=i.end_cov_px,
                              phi_std_rad=i.phi_std_rad, axis_point_px=i.axis_point_px, axis_offset_std_px=i.axis_offset_std_px)
    no_end = ObjectFeatures("end_not_found", (), j.phi_rad, None, j.diameter_px, phi_std_rad=j.phi_std_rad,
                            axis_point_px=j.axis_point_px, axis_offset_std_px=j.axis_offset_std_px)
    assert reconstruct_object(RIG, one_limb, j).status == "one_limb"
    pose = reconstruct_object(RIG, i, no_end)  # j's end from i's end point and j's axis line
    assert pose.status == "end_not_found"
    np.testing.assert_allclose(pose.end_center_um, c, atol=1e-3)  # exact features: the one-end solution is exact


def test_an_axis_line_along_the_end_views_unresolved_direction_is_a_status_not_an_error():
    """Camera i sees the end; camera j's axis line is horizontal: i cannot resolve y and j's line only fixes z."""
    ideal = rig_calibration(1.0)
    cam_i, cam_j = ideal.cameras["i"], ideal.cameras["j"]
    end_i = tuple(cam_i.origin_px + cam_i.jacobian_px_per_um @ np.array([0.0, 0.0, 300.0]))
    seen = ObjectFeatures("ok", (), 0.1, end_i, 300.0, end_cov_px=(1e-4, 0.0, 0.0, 1e-4), phi_std_rad=1e-5, diameter_std_px=0.01,
                          axis_point_px=end_i, axis_offset_std_px=0.01)
    horizontal = ObjectFeatures("partly_blocked", (), math.pi / 2, None, 300.0, phi_std_rad=1e-5, diameter_std_px=0.01,
                                axis_point_px=tuple(cam_j.origin_px), axis_offset_std_px=0.01)
    pose = reconstruct_object(ideal, seen, horizontal)
    assert pose.status == "end_undetermined" and pose.end_center_um is None


def test_the_pose_covariance_is_the_scatter_of_rendered_frames():
    """The end centre's covariance against its real error on rendered frames: mean NIS near 3 (chi-squared, 3 dof).

    The tracker weighs each frame by this covariance, so one too large makes the
    filter lag a moving part (and one too small makes it jitter).  Each frame a
    fresh scene (a seeded rig, blur, noise, tilt and place) with both parts,
    the gripper and the platform, rendered three times with new noise; the
    second and third frames are measured as the loop measures them (extract
    predicting from the track).
    """
    from pipeline.loop import build_stages
    from pipeline.loop import run as run_loop
    from synth_images import Gripper, Optics, Part, Platform, Scene, Sensor, render_pair

    rng = np.random.default_rng(5)
    nis = []
    for k in range(16):
        cal = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.3, skew=0.002, aspect=0.002, cross_coupling=0.003), seed=k)
        optics = Optics(sigma0_px=float(rng.uniform(1.0, 2.0)), defocus_px_per_um=0.0, background=0.8, vignetting=0.9)
        sensor = Sensor(bit_depth=8, full_well_e=20000.0, read_noise_e=float(rng.uniform(80.0, 160.0)), black_level=0.02)
        a = Part(np.array([rng.uniform(-300, 300), rng.uniform(-300, 300), -600.0]), -unit(rng.uniform(0, 15), rng.uniform(0, 360)), D_UM, 2700.0)
        b = Part(np.array([rng.uniform(-400, 400), rng.uniform(-400, 400), rng.uniform(300, 600)]), unit(rng.uniform(0, 15), rng.uniform(0, 360)),
                 D_UM, 8000.0)
        scene = Scene(cal, a, b, optics, sensor, Gripper(2600.0, 700.0, 6000.0, float(rng.uniform(0, 180))), Platform())
        known = {"calibration": calibration_to_dict(cal), "diameter_a_um": D_UM, "diameter_b_um": D_UM}
        stages = build_stages(effective_config({"extract": known, "reconstruct": known}), stop="track")
        out = []
        frames = ((m, render_pair(scene, np.random.default_rng([5, k, m]))) for m in range(3))
        run_loop((Step(m, m * 20_000_000, {"/cam_i/image": p.image_i, "/cam_j/image": p.image_j}) for m, p in frames), stages,
                 lambda step, out=out: out.append(step.messages["/pose/raw"]))
        for poses in out[1:]:
            for name, part in (("a", a), ("b", b)):
                pose = poses.objects[name]
                assert pose.status == "ok", (k, name, pose.status)
                e = np.subtract(pose.end_center_um, part.end_center_um)
                nis.append(float(e @ np.linalg.solve(np.reshape(pose.cov, (6, 6))[:3, :3], e)))
    # 64 draws of chi-squared(3) (16 scenes: each with its own bias): their mean is 3 +- 0.3 or so; the covariance
    # within -30 % / +50 % of the scatter gives 2.1..4.5
    assert 2.1 < np.mean(nis) < 4.5, np.mean(nis)


def test_one_end_covariance_matches_monte_carlo():
    """Camera j's end hidden: the end centre from camera i's end point and j's axis line, its covariance by Monte Carlo."""
    c, axis = np.array([100.0, -200.0, 400.0]), unit(25.0, 0.0)
    fi, fj = features("i", c, axis, cov=0.04), features("j", c, axis, end=False, cov=0.01)
    pose = reconstruct_object(RIG, fi, fj, floor_end_px=0.0, floor_phi_rad=0.0)
    assert pose.status == "partly_blocked"
    np.testing.assert_allclose(pose.end_center_um, c, atol=1e-6)  # exact features: three equations, three unknowns
    cov = np.reshape(pose.cov, (6, 6))[:3, :3]
    rng = np.random.default_rng(8)
    n_j = np.array([math.cos(fj.phi_rad), math.sin(fj.phi_rad)])  # across j's axis line
    samples = []
    for _ in range(3000):
        ei = np.asarray(fi.end_point_px) + rng.normal(0, 0.2, 2)
        aj = np.asarray(fj.axis_point_px) + rng.normal(0, 0.1) * n_j
        p = reconstruct_object(RIG, ObjectFeatures("ok", (), fi.phi_rad, tuple(ei), fi.diameter_px, axis_point_px=fi.axis_point_px),
                               ObjectFeatures("partly_blocked", (), fj.phi_rad, None, fj.diameter_px, axis_point_px=tuple(aj)),
                               diameter_um=D_UM)
        samples.append(p.end_center_um)
    emp = np.cov(np.array(samples).T)
    # 3000 samples: a variance's sampling error is 2.6 %; the one-end solution is linear in its inputs, so 10 % is ample
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.1)

"""The detach controller, eqs. (35)-(38), and the safety filter."""

import dataclasses

import numpy as np
import pytest

from pipeline.collision import Cylinder, detect
from pipeline.control import ControlConfig, ControlStage, control_step, detach_direction
from pipeline.loop import Step
from pipeline.messages import CollisionMessage, ObjectPose, PosesMessage
from pipeline.motion_stage import axis_from_tilt

DA = np.array([0.0, 0.0, -1.0])  # a stands on the platform, its body below its end disk


def test_detach_direction_follows_fig_6():
    # (a) on the shell, below the disk: radially out of a
    np.testing.assert_allclose(detach_direction((0, 2000, -500), DA, 4000, (0, 0, 1)), (0, 1, 0))
    # (b) on the disk: opposite to d^a, i.e. up
    np.testing.assert_allclose(detach_direction((300, -200, 0), DA, 4000, (0, 0, 1)), (0, 0, 1))
    # (c) on the rim, d^b leaning away from the contact: perpendicular to its projection,
    # which points out of a and up (worked out by hand from (36)-(37))
    c = detach_direction((2000, 0, 0), DA, 4000, np.array([-1.0, 0.0, 1.0]) / np.sqrt(2))
    np.testing.assert_allclose(c, np.array([1.0, 0.0, 1.0]) / np.sqrt(2), atol=1e-12)
    # (c) on the rim, d^b leaning towards the contact: along its projection
    c = detach_direction((2000, 0, 0), DA, 4000, np.array([1.0, 0.5, 1.0]) / 1.5)
    np.testing.assert_allclose(c, np.array([1.0, 0.0, 1.0]) / np.sqrt(2), atol=1e-12)


def test_pd_alone_when_apart_and_detach_scaled_by_the_error_in_contact():
    cfg = ControlConfig()
    desired = np.array([5000.0, 0, 0, 0, 0])
    state = np.array([0.0, 0, 3000, 0, 0])
    apart = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder(state[:3], axis_from_tilt(state[3:]), 5000))
    cmd = control_step(state, np.zeros(5), desired, apart, axis_a=DA, diameter_a_um=4000, config=cfg)
    np.testing.assert_allclose(cmd.u, -0.3 * (state - desired))
    assert not cmd.detach_active
    # b's disk pressed 100 µm into a's disk: detach pushes b up with eps_d |error|
    state = np.array([0.0, 0, -100, 0, 0])
    hit = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder(state[:3], axis_from_tilt(state[3:]), 5000))
    cmd = control_step(state, np.zeros(5), desired, hit, axis_a=DA, diameter_a_um=4000, config=cfg)
    assert cmd.detach_active
    np.testing.assert_allclose(cmd.u_d[:3], 10.0 * np.linalg.norm(state - desired) * np.array([0, 0, 1.0]))
    naive = control_step(state, np.zeros(5), desired, hit, axis_a=DA, diameter_a_um=4000, config=ControlConfig(mode="naive"))
    assert not naive.detach_active and np.all(naive.u_d == 0)


def test_the_barrier_removes_the_approach_and_keeps_the_slide():
    cfg = ControlConfig(mode="avoid", avoid_margin_um=30.0, avoid_rate_per_s=5.0, stage_lag_s=0.0)
    # b beside a, 40 µm clear, the goal through a: only the normal part is cut (a stage without lag)
    state = np.array([4540.0, 0, -1000, 0, 0])
    desired = np.array([-6000.0, 2000, -1000, 0, 0])
    rep = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder(state[:3], axis_from_tilt(state[3:]), 5000))
    assert rep.clearance_um == pytest.approx(40.0)
    cmd = control_step(state, np.zeros(5), desired, rep, axis_a=DA, diameter_a_um=4000, config=cfg)
    assert cmd.barrier_active
    # approach speed along the normal (+x) limited to alpha (h - m) = 5 * 10 µm/s
    assert cmd.u[0] == pytest.approx(-50.0)
    assert cmd.u[1] == pytest.approx(-0.3 * (0 - 2000))


def _control_step_message(a: ObjectPose, b: ObjectPose, collision=None):
    """One step of the control stage on filtered poses (and a collision message)."""
    messages = {"/pose/filtered": PosesMessage(0, 0, {"a": a, "b": b})}
    if collision is not None:
        messages["/collision"] = collision
    stage = ControlStage(desired_end_center_um=(5000.0, 0.0, 0.0), desired_axis=(0.0, 0.0, 1.0))
    return stage(Step(0, 0, messages))


A_POSE = ObjectPose((0, 0, 0), DA, 4000.0, "ok", velocity_um_s=(0, 0, 0), axis_rate_per_s=(0, 0, 0))


def test_an_axis_pointing_down_holds_the_stage_and_says_why():
    # b's estimate with its axis down: no tilt of the stage gives it (tilt_from_axis raised and ended the run)
    b = ObjectPose((0, 0, 3000), (0.6, 0.0, -0.8), 5000.0, "ok", velocity_um_s=(0, 0, 0), axis_rate_per_s=(0, 0, 0))
    msg = _control_step_message(A_POSE, b)
    assert msg.mode == "hold" and msg.hold_reason == "axis_down_b"
    assert np.all(np.asarray(msg.u) == 0) and np.all(np.asarray(msg.u_tilt_rad_s) == 0)


def test_an_unknown_diameter_of_a_holds_the_stage_and_says_why():
    # neither the detector nor a's pose gives a's diameter (it silently became 1 µm)
    a = dataclasses.replace(A_POSE, diameter_um=None, status="predicted")
    b = ObjectPose((0, 0, -100), (0, 0, 1), 5000.0, "ok", velocity_um_s=(0, 0, 0), axis_rate_per_s=(0, 0, 0))
    msg = _control_step_message(a, b)
    assert msg.mode == "hold" and msg.hold_reason == "no_diameter_a" and np.all(np.asarray(msg.u) == 0)


def test_lost_measurements_hold_and_a_measured_contact_detaches():
    b_pose = ObjectPose((0, 0, -100), (0, 0, 1), 5000.0, "ok", velocity_um_s=(0, 0, 0), axis_rate_per_s=(0, 0, 0))
    report = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder((0, 0, -100), (0, 0, 1), 5000))
    collision = CollisionMessage.from_report(report, t_ns=0, frame=0, diameter_a_um=4000.0)
    assert _control_step_message(A_POSE, dataclasses.replace(b_pose, status="lost")).hold_reason == "lost_b"
    assert _control_step_message(A_POSE, ObjectPose(None, None, 5000.0, "no_track")).hold_reason == "no_estimate_b"
    # a pose measured with one view's end hidden, in contact (at the start or lasting): detach, not hold
    for status in ("partly_blocked", "partly_out_of_view", "predicted"):
        msg = _control_step_message(A_POSE, dataclasses.replace(b_pose, status=status), collision)
        assert msg.mode == "detach" and msg.hold_reason is None and msg.detach_active, status
        np.testing.assert_allclose(np.asarray(msg.u_d) / np.linalg.norm(msg.u_d), (0, 0, 1))


def test_the_barrier_plans_through_the_stage_lag():
    # b beside a, 40 µm clear, already approaching at 200 µm/s: with a 0.3 s lag the command must
    # pull back more than without one (the velocity follows it only slowly)
    state = np.array([4540.0, 0, -1000, 0, 0])
    desired = np.array([-6000.0, 2000, -1000, 0, 0])
    rep = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder(state[:3], axis_from_tilt(state[3:]), 5000))
    approaching = np.array([-200.0, 0, 0, 0, 0])
    no_lag = control_step(state, approaching, desired, rep, axis_a=DA, diameter_a_um=4000,
                          config=ControlConfig(mode="avoid", stage_lag_s=0.0))
    lagged = control_step(state, approaching, desired, rep, axis_a=DA, diameter_a_um=4000,
                          config=ControlConfig(mode="avoid", stage_lag_s=0.3))
    assert no_lag.u[0] == pytest.approx(-50.0)  # the lag-free condition: approach at alpha (h - m) = 5 * 10 µm/s
    # through the lag (worked by hand): over tau b moves f_pv v + b_p u along +x; it may use (1 - e^(-alpha tau)) h
    f_pv, b_p = 0.3 * (1 - np.exp(-1.0)), 0.3 * np.exp(-1.0)
    assert lagged.u[0] == pytest.approx((-(1 - np.exp(-1.5)) * 10.0 + f_pv * 200.0) / b_p)
    assert lagged.u[0] > 0 > no_lag.u[0]


def test_config_rejects_bad_fields():
    with pytest.raises(ValueError, match="mode"):
        ControlConfig(mode="fast")
    with pytest.raises(ValueError, match="k_pp"):
        ControlConfig(k_pp=np.ones(4))


def test_the_stage_hands_the_report_apart_to_the_safety_filter_only():
    # b 200 µm above a's end disk, its goal deep inside a: the attraction alone moves it down at 0.3 * 5200 µm/s,
    # past the barrier's -alpha h = -5 * (200 - 30) µm/s, so the avoid mode's filter must act on the report apart,
    # and the detach mode (which reads no report apart) commands the attraction itself
    b = ObjectPose((0, 0, 200), (0, 0, 1), 4000.0, "ok", velocity_um_s=(0, 0, 0), axis_rate_per_s=(0, 0, 0))
    report = detect(Cylinder((0, 0, 0), DA, 4000), Cylinder((0, 0, 200), (0, 0, 1), 4000))
    assert not report.contact
    step = Step(0, 0, {"/pose/filtered": PosesMessage(0, 0, {"a": A_POSE, "b": b}),
                       "/collision": CollisionMessage.from_report(report, t_ns=0, frame=0, diameter_a_um=4000.0)})
    goal = {"desired_end_center_um": (0.0, 0.0, -5000.0), "desired_axis": (0.0, 0.0, 1.0), "stage_lag_s": 0.0,
            "avoid_margin_um": 30.0, "avoid_rate_per_s": 5.0}
    avoid = ControlStage(mode="avoid", **goal)(step)
    assert avoid.barrier_active and avoid.u[2] == pytest.approx(-5.0 * 170.0)  # on the barrier: g . u = -alpha h
    detach = ControlStage(mode="detach", **goal)(step)
    assert not detach.barrier_active and not detach.detach_active and detach.u[2] == pytest.approx(-0.3 * 5200.0)

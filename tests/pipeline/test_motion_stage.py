"""The synthetic 5-DOF stage, its lag model, and a stage driver written against the protocol alone."""

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from pipeline.log import open_run
from pipeline.motion_stage import (
    StageLimits,
    StagePose,
    StageReading,
    SyntheticStage,
    axis_from_tilt,
    axis_jacobian,
    first_order_lag,
    tilt_from_axis,
    tilt_rate_to_omega,
)

SCENARIOS = Path(__file__).parents[2] / "data" / "scenarios"


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2))
def test_tilt_and_axis_round_trip(tx, ty):
    np.testing.assert_allclose(tilt_from_axis(axis_from_tilt((tx, ty))), (tx, ty), atol=1e-12)


def test_tilt_rate_gives_the_axis_velocity():
    # the axis moves at omega x axis: compare with a finite difference of axis_from_tilt
    tilt, rate, h = np.array([0.3, -0.2]), np.array([0.05, 0.11]), 1e-7
    fd = (axis_from_tilt(tilt + h * rate) - axis_from_tilt(tilt)) / h
    omega = tilt_rate_to_omega(tilt, rate)
    np.testing.assert_allclose(np.cross(omega, axis_from_tilt(tilt)), fd, atol=1e-6)
    np.testing.assert_allclose(axis_jacobian(tilt) @ rate, fd, atol=1e-6)


@pytest.mark.parametrize("lag_s", [0.0, 0.005, 0.02, 0.3])
def test_first_order_lag_is_the_exact_zero_order_hold_discretisation(lag_s):
    # reference: the matrix exponential of the continuous system [p, v, u]' = [[0, 1, 0], [0, -1/tau, 1/tau], [0, 0, 0]]
    dt = 0.02
    f_pv, f_vv, b_p, b_v = first_order_lag(dt, lag_s)
    if lag_s == 0:
        assert (f_pv, f_vv, b_p, b_v) == (0.0, 0.0, dt, 1.0)
        return
    a = np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / lag_s, 1.0 / lag_s], [0.0, 0.0, 0.0]])
    m = expm(a * dt)
    np.testing.assert_allclose([f_pv, f_vv, b_p, b_v], [m[0, 1], m[1, 1], m[0, 2], m[1, 2]], rtol=1e-12, atol=1e-15)


def test_first_order_lag_and_resolution():
    stage = SyntheticStage(StagePose((0, 0, 0), (0, 0)), lag_s=0.1)
    stage.command((1000.0, 0, 0), (0, 0))
    for _ in range(50):  # 1 s = 10 time constants, in steps of the clock
        stage.clock.advance(0.02)
        reading = stage.read_state()
    # velocity settles at the command; the reported position is a multiple of the 0.5 µm resolution,
    # the true one is the exact response u (t - tau (1 - e^(-t/tau)))
    assert reading.velocity[0] == pytest.approx(1000.0, rel=1e-4)
    exact = 1000.0 * (1.0 - 0.1 * (1 - math.exp(-10)))
    assert stage.true_pose().position_um[0] == pytest.approx(exact, rel=1e-12)
    x = reading.pose.position_um[0]
    assert abs(x - exact) <= 0.25 and x / 0.5 == round(x / 0.5)


def test_velocity_limits_saturate_and_nan_never_reaches_the_stage():
    stage = SyntheticStage(StagePose((0, 0, 0), (0, 0)), StageLimits(max_speed_um_s=100.0))
    assert stage.command((1e6, 0, 0), (0, 0)).status == "saturated"
    assert stage.command((np.nan, 0, 0), (0, 0)).status == "invalid_command"
    stage.clock.advance(0.02)
    reading = stage.read_state()
    assert np.all(reading.velocity == 0.0) and np.all(reading.pose.position_um == 0.0)


def test_the_force_plant_is_not_clipped():
    # the paper's reading: u is a force, and the detach force's 50 mm/s is not cut to the speed limit
    stage = SyntheticStage(StagePose((0, 0, 0), (0, 0)), StageLimits(max_speed_um_s=100.0), plant="force", lag_s=0.0)
    accepted = stage.command((50_000.0, 0, 0), (0, 0))
    assert accepted.status == "ok" and accepted.velocity[0] == 50_000.0
    stage.clock.advance(0.02)
    assert stage.true_pose().position_um[0] == pytest.approx(1000.0)


def test_travel_limits_stop_the_axis():
    limits = StageLimits(travel_um=np.array([[-10.0, 10.0], [-1e4, 1e4], [-1e4, 1e4]]))
    stage = SyntheticStage(StagePose((0, 0, 0), (0, 0)), limits, lag_s=0.0)
    stage.command((1000.0, 0, 0), (0, 0))
    stage.clock.advance(0.1)
    reading = stage.read_state()
    assert reading.status == "limit" and reading.pose.position_um[0] == 10.0


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="lag_s"):
        SyntheticStage(StagePose((0, 0, 0), (0, 0)), lag_s=-1)
    with pytest.raises(ValueError, match="plant"):
        SyntheticStage(StagePose((0, 0, 0), (0, 0)), plant="magic")
    with pytest.raises(ValueError, match="travel_um"):
        StageLimits(travel_um=np.array([[1.0, 0.0]] * 3))
    with pytest.raises(ValueError, match="axis: expected an axis pointing up"):
        tilt_from_axis((0, 0, -1))


class VendorStage:
    """A stage as a vendor's driver would be: the three protocol calls only, its own clock, a command latency.

    Written against :class:`pipeline.motion_stage.StageDriver` alone: no
    ``advance``, no simulated clock from the loop.  A command takes effect
    ``latency_s`` after it is sent; the position integrates the velocity in
    effect on the driver's own monotonic clock.
    """

    def __init__(self, position_um, tilt_rad, latency_s=0.003):
        self.latency_s = latency_s
        self._x = np.concatenate([np.asarray(position_um, float), np.asarray(tilt_rad, float)])
        self._v = np.zeros(5)
        self._pending = []  # (time it takes effect, velocity)
        self._t = time.monotonic()
        self.commands = 0
        self.stopped = False

    def _catch_up(self):
        now = time.monotonic()
        while True:
            t_next = self._pending[0][0] if self._pending and self._pending[0][0] <= now else now
            self._x = self._x + self._v * (t_next - self._t)
            self._t = t_next
            if t_next == now:
                break
            self._v = self._pending.pop(0)[1]

    def read_state(self):
        self._catch_up()
        return StageReading(StagePose(self._x[:3], self._x[3:]), self._v.copy(), "ok")

    def command(self, velocity_um_s, tilt_rate_rad_s):
        self._catch_up()
        v = np.concatenate([np.asarray(velocity_um_s, float), np.asarray(tilt_rate_rad_s, float)])
        self._pending.append((self._t + self.latency_s, v))
        self.commands += 1
        return StageReading(StagePose(self._x[:3], self._x[3:]), v, "ok")

    def stop(self):
        self._catch_up()
        self._pending.clear()
        self._v = np.zeros(5)
        self.stopped = True


def test_a_driver_written_against_the_protocol_alone_plugs_into_the_loop(tmp_path):
    from pipeline.servo import load_servo_scenario, run_servo

    scenario, _ = load_servo_scenario(SCENARIOS / "paper-experiment.toml")
    scenario = dataclasses.replace(scenario, duration_s=1.0)
    start = scenario.b.end_center_um
    driver = VendorStage(start, tilt_from_axis(scenario.b.axis))
    summary = run_servo(scenario, tmp_path / "vendor.mcap", progress=False, driver=driver)
    assert summary.steps == 50 and driver.commands == 50 and driver.stopped
    run = open_run(tmp_path / "vendor.mcap")
    truth = [m.message.objects["b"].end_center_um for m in run.messages(["/truth"])]
    stage = [m.message for m in run.messages(["/stage"])]
    assert len(stage) == 50 and all(s.status == "ok" for s in stage)
    # the loop read the driver's own positions, and its commands moved b towards the goal (in the driver's time)
    moved = np.subtract(truth[-1], start)
    goal = np.subtract(scenario.desired_end_center_um, start)
    assert moved @ goal / np.linalg.norm(goal) > 1.0


def test_the_plants_message_of_a_synthetic_stage_is_the_checked_one_and_another_drivers_is_checked():
    from pipeline.loop import Step
    from pipeline.messages import StageMessage, StageState
    from pipeline.motion_stage import MotionStageStep

    # the plant reads u and u_tilt_rad_s of /control only; 7000 µm/s and 0.3 rad/s are clipped (saturated)
    control = type("Control", (), {"u": (300.0, -200.0, 7000.0), "u_tilt_rad_s": (0.01, -0.3)})()
    step = Step(3, 60_000_000, {"/control": control})
    stage = SyntheticStage(StagePose(np.array([10.0, 20.0, 30.0]), np.array([0.1, -0.05])), StageLimits(), lag_s=0.02)
    stage.clock.t_s = 0.013
    message = MotionStageStep(stage)(step)
    # the same commands at the same time (the stage does not move between them): the checked construction of its readings
    accepted = stage.command(control.u, control.u_tilt_rad_s)
    reading = stage.read_state()
    checked = StageMessage(step.t_ns, step.frame, accepted.status,
                           StageState(accepted.pose.position_um, accepted.velocity[:3], accepted.pose.tilt_rad, accepted.velocity[3:]),
                           StageState(reading.pose.position_um, reading.velocity[:3], reading.pose.tilt_rad, reading.velocity[3:]))
    assert message.to_json() == checked.to_json() and message.status == "saturated"

    class IntegerStage(VendorStage):
        """A driver that reports its velocity as integers: the message's checks make them floats."""

        def read_state(self):
            return StageReading(StagePose(np.zeros(3), np.zeros(2)), np.arange(5), "ok")

        def command(self, velocity_um_s, tilt_rate_rad_s):
            return self.read_state()

    other = MotionStageStep(IntegerStage((0.0, 0.0, 0.0), (0.0, 0.0)))(step)
    assert other.actual.velocity_um_s == (0.0, 1.0, 2.0) and all(type(v) is float for v in other.commanded.velocity_um_s)


def test_a_poses_axis_is_axis_from_tilt():
    rng = np.random.default_rng(3)
    for tilt in rng.uniform(-0.7, 0.7, (50, 2)):
        assert StagePose(np.zeros(3), tilt).axis.tobytes() == axis_from_tilt(tilt).tobytes()

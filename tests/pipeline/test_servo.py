"""The servo loop on the synthetic stage, judged from the ground truth in its log."""

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from microservo.errors import ScenarioError
from pipeline.log import open_run
from pipeline.report import read_series
from pipeline.servo import load_servo_scenario, run_servo

SCENARIOS = Path(__file__).parents[2] / "data" / "scenarios"


def servo(name, mode, tmp_path, **changes):
    scenario, _ = load_servo_scenario(SCENARIOS / name)
    scenario = dataclasses.replace(scenario, control=dataclasses.replace(scenario.control, mode=mode), **changes)
    out = tmp_path / f"{name}-{mode}.mcap"
    summary = run_servo(scenario, out, progress=False)
    return summary, out


@pytest.fixture(scope="module", params=["paper-sim.toml", "paper-experiment.toml"])
def paper_runs(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("servo")
    return request.param, {mode: servo(request.param, mode, tmp) for mode in ("detach", "naive", "avoid")}


def test_detach_converges_and_every_contact_ends_within_3_steps(paper_runs):
    _, runs = paper_runs
    s, _ = runs["detach"]
    assert s.final_position_error_um <= 1.0 and s.final_angle_error_deg <= 0.01
    assert s.converged_at_s is not None
    assert s.longest_contact_steps <= 3


def test_naive_collides_where_detach_does_not_linger(paper_runs):
    _, runs = paper_runs
    naive, detach = runs["naive"][0], runs["detach"][0]
    assert naive.contact_steps > 3 * max(detach.contact_steps, 1)
    assert naive.longest_contact_steps > 3
    assert naive.max_penetration_um > detach.max_penetration_um


def test_avoid_never_touches_and_is_not_much_slower(paper_runs):
    _, runs = paper_runs
    avoid, detach = runs["avoid"][0], runs["detach"][0]
    assert avoid.contact_steps == 0
    assert avoid.converged_at_s is not None
    assert avoid.converged_at_s <= 1.2 * detach.converged_at_s


def test_the_log_holds_every_stage_and_the_report_recomputes_the_summary(paper_runs):
    _, runs = paper_runs
    summary, path = runs["detach"]
    run = open_run(path)
    assert {"/truth", "/pose/raw", "/pose/filtered", "/collision", "/control", "/stage", "/scene"} <= set(run.topics)
    steps = run.topics["/stage"].count
    assert steps == summary.steps == run.topics["/truth"].count
    series = read_series(path)
    assert series.summary.contact_steps == summary.contact_steps
    assert series.summary.max_penetration_um == pytest.approx(summary.max_penetration_um)
    # the controller acted on estimates, not on the truth: they differ by the noise
    filtered = [m.message.objects["b"].end_center_um for m in run.messages(["/pose/filtered"])]
    assert not np.allclose(np.array(filtered)[-100:], series.b_true_um[-100:], atol=1e-9)


def test_the_papers_plant_gives_the_papers_contacts(paper_runs):
    name, runs = paper_runs
    s, path = runs["detach"]
    assert s.final_position_error_um <= 1.0 and s.final_angle_error_deg <= 0.01
    if name == "paper-sim.toml":
        # section III's force-driven carriage (0.3 s, unclipped): the paper reports seven collisions, two of them
        # at 2.2 s and 7.8 s; the velocity-commanded stage with its 5 mm/s limit had 88
        assert s.contact_events == 7
        starts = contact_starts(path)
        assert min(abs(t - 2.2) for t in starts) < 0.3 and min(abs(t - 7.8) for t in starts) < 0.3
    else:
        # the experiment (Fig. 12): b touches the enlarged a (the detector's 1.5 mm) and detach keeps the real
        # parts apart
        detached = [m.message.t_ns for m in open_run(path).messages(["/control"]) if m.message.detach_active]
        assert s.contact_events == 0 and detached


def test_the_velocity_stage_still_chatters(tmp_path):
    # today's reading, kept as an option: the speed limit cuts each detach push to one 60 µm hop
    scenario, _ = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    limits = dataclasses.replace(scenario.limits, max_speed_um_s=5000.0, max_tilt_rate_rad_s=np.radians(10.0))
    scenario = dataclasses.replace(scenario, stage_plant="velocity", stage_lag_s=0.02, limits=limits, duration_s=12.0)
    summary = run_servo(scenario, tmp_path / "velocity.mcap", progress=False)
    assert summary.contact_events > 30 and summary.longest_contact_steps <= 3


def contact_starts(path) -> list[float]:
    series = read_series(path)
    hit = series.contact_true
    return [float(t) for t, now, before in zip(series.t_s, hit, np.concatenate([[False], hit[:-1]])) if now and not before]


def test_lost_measurements_hold_the_stage_and_brief_gaps_are_bridged(tmp_path):
    summary, path = servo("hard-contact-dropout.toml", "detach", tmp_path)
    # 0.4 s without b (20 steps) holds the stage after the 10 allowed; the 0.1 s gap does not
    assert 5 <= summary.hold_steps <= 20
    held = [m.message for m in open_run(path).messages(["/control"]) if m.message.mode == "hold"]
    assert held and all(np.all(np.asarray(c.u) == 0) for c in held)
    times = [c.t_ns * 1e-9 for c in held]
    assert all(3.0 <= t <= 3.5 for t in times)
    # started in contact: detach separated the parts within 3 steps and the run converged
    assert summary.longest_contact_steps <= 3 and summary.converged_at_s is not None


def test_out_of_range_commands_are_clipped_and_logged(tmp_path):
    scenario, _ = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    limits = dataclasses.replace(scenario.limits, max_speed_um_s=200.0)
    scenario = dataclasses.replace(scenario, limits=limits, duration_s=2.0, stage_plant="velocity")  # a stage that clips
    summary = run_servo(scenario, tmp_path / "clip.mcap", progress=False)
    assert summary.saturated_steps > 0
    stage = [m.message for m in open_run(tmp_path / "clip.mcap").messages(["/stage"])]
    assert max(np.abs(s.commanded.velocity_um_s).max() for s in stage) <= 200.0
    assert {s.status for s in stage} >= {"saturated"}


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[servo]", "[servo_typo]"), "unknown key 'servo_typo'"),
        (('mode = "detach"', 'mode = "fast"'), "servo.mode"),
        (("eps_d = 10.0", 'eps_d = "ten"'), "servo.eps_d"),
        (("desired_axis = [-1.0, -1.0, 3.0]", "desired_axis = [1.0, 0.0]"), "servo.desired_axis"),
        (('plant = "force"', 'plant = "rocket"'), "stage.plant"),
        (("lag_s = 0.3", "lag_s = 0.3\nmax_speed_um_s = 5000.0"), "stage.max_speed_um_s: a force-driven plant"),
    ],
)
def test_a_wrong_scenario_field_is_named(tmp_path, edit, message):
    text = (SCENARIOS / "paper-sim.toml").read_text().replace(*edit)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ScenarioError) as error:
        load_servo_scenario(bad)
    text = str(error.value)
    assert text.startswith(f"{bad}: ") and message in text
    assert text.count(str(bad)) == 1  # the file is named once


def test_a_short_rendered_run_goes_through_every_stage_and_replays_without_a_diff(tmp_path, capsys):
    from pipeline.cli import main

    scenario, render = load_servo_scenario(SCENARIOS / "paper-experiment.toml")
    scenario = dataclasses.replace(scenario, duration_s=0.4, image_every=1)  # 20 frames, all images logged
    log = tmp_path / "rendered.mcap"
    summary = run_servo(scenario, log, render=render, progress=False)
    run = open_run(log)
    for topic in ("/cam_i/image", "/cam_j/image", "/cam_i/features", "/cam_j/features", "/cam_i/annotations",
                  "/pose/raw", "/pose/filtered", "/collision", "/control", "/stage", "/truth", "/scene"):
        assert run.topics[topic].count == summary.steps == 20, topic
    # the vision stages measured b: the raw poses lie within a few µm of the truth
    for step in run.steps(["/pose/raw", "/truth"]):
        raw, truth = step.messages["/pose/raw"].objects["b"], step.messages["/truth"].objects["b"]
        assert raw.end_center_um is not None
        assert np.linalg.norm(np.subtract(raw.end_center_um, truth.end_center_um)) < 5.0  # ~1.5 px at 3.45 µm/px
    capsys.readouterr()
    assert main(["replay", str(log), "--rerun-from", "extract", "--diff"]) == 0
    assert "no differences" in capsys.readouterr().out


class _SlowFirstCommand:
    """A stage driver (the protocol alone) that holds still and takes 0.3 s over its first command."""

    def __init__(self, pose):
        self.pose, self.commands = pose, 0

    def read_state(self):
        from pipeline.motion_stage import StageReading

        return StageReading(self.pose, np.zeros(5), "ok")

    def command(self, velocity_um_s, tilt_rate_rad_s):
        self.commands += 1
        if self.commands == 1:
            time.sleep(0.3)
        return self.read_state()

    def stop(self):
        pass


def test_the_first_steps_wall_time_is_measured_apart(tmp_path):
    from pipeline.motion_stage import StagePose, tilt_from_axis

    scenario, _ = load_servo_scenario(SCENARIOS / "paper-experiment.toml")
    scenario = dataclasses.replace(scenario, duration_s=0.2)
    driver = _SlowFirstCommand(StagePose(scenario.b.end_center_um, tilt_from_axis(scenario.b.axis)))
    t0 = time.perf_counter()
    summary = run_servo(scenario, tmp_path / "run.mcap", progress=False, driver=driver)
    outside_s = time.perf_counter() - t0
    # the first step holds the 0.3 s sleep; the other 9 geometry-only steps take milliseconds, far below 0.3 s
    assert summary.steps == 10 and driver.commands == 10
    assert 0.3 <= summary.first_step_s < summary.wall_s <= outside_s
    assert summary.wall_s - summary.first_step_s < 0.3

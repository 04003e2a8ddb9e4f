"""The rendered servo loop (the full vision pipeline) in contact, judged from the truth: a start with merged silhouettes, paper-sim's landings."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.log import open_run
from pipeline.servo import load_servo_scenario, run_servo

SCENARIOS = Path(__file__).parents[2] / "data" / "scenarios"
POSITION_TOL_UM = 1.5  # as the extraction's blocking tests: what a partly blocked frame may be off


@pytest.mark.slow
def test_a_start_in_contact_with_merged_silhouettes_is_measured_and_detaches_without_holding(tmp_path):
    scenario, render = load_servo_scenario(SCENARIOS / "hard-contact-dropout.toml")
    scenario = dataclasses.replace(scenario, duration_s=0.2)  # 10 steps: the first detection, detach, the parts apart
    log = tmp_path / "start.mcap"
    summary = run_servo(scenario, log, render=render, progress=False)
    steps = list(open_run(log).steps(["/cam_j/features", "/pose/raw", "/control", "/truth"]))
    first = steps[0].messages
    for name in ("a", "b"):
        f = first["/cam_j/features"].objects[name]
        assert f.status == "partly_blocked" and f.end_point_px is None, name  # its end hidden in the bar
        raw, truth = first["/pose/raw"].objects[name], first["/truth"].objects[name]
        assert raw.status == "partly_blocked" and raw.cov is not None, name
        assert np.linalg.norm(np.subtract(raw.end_center_um, truth.end_center_um)) < POSITION_TOL_UM, name
    assert all(s.messages["/control"].mode == "detach" for s in steps)  # acted on from the first step: never held
    assert summary.hold_steps == 0
    # the contact is the start's (23 um deep), and detach ends it within 3 steps
    assert summary.contact_events == 1 and summary.longest_contact_steps <= 3
    assert summary.max_penetration_um > 20.0


@pytest.mark.slow
def test_rendered_paper_sim_detach_ends_each_contact_within_2_steps_and_never_holds(tmp_path):
    scenario, render = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    scenario = dataclasses.replace(scenario, duration_s=2.2)  # the geometry-only run's first three contacts start at 0.50, 1.20, 2.02 s
    summary = run_servo(scenario, tmp_path / "paper-sim.mcap", render=render, progress=False)
    assert summary.hold_steps == 0
    # the paper's plant: b lands on a and is lifted off within 2 steps, no more often than without vision (3 contacts by 2.2 s)
    assert 1 <= summary.contact_events <= 3 and summary.longest_contact_steps <= 2
    assert summary.max_penetration_um < 25.0  # the geometry-only run's deepest is 20.4 um (README)


@pytest.mark.slow
def test_rendered_naive_paper_sim_keeps_a_where_it_stands_while_b_hides_its_end(tmp_path):
    scenario, render = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    # naive drives b into a: from ~2.6 s b's body hides a's end in both views (a's raw pose has no end centre)
    scenario = dataclasses.replace(scenario, duration_s=4.0, control=dataclasses.replace(scenario.control, mode="naive"))
    log = tmp_path / "naive.mcap"
    summary = run_servo(scenario, log, render=render, progress=False)
    steps = list(open_run(log).steps(["/pose/raw", "/pose/filtered", "/truth"]))
    hidden = [s for s in steps if s.messages["/pose/raw"].objects["a"].end_center_um is None]
    assert len(hidden) >= 20  # the case this test is about: a unmeasured for far longer than b's filter may coast
    for s in hidden:
        a, truth = s.messages["/pose/filtered"].objects["a"], s.messages["/truth"].objects["a"]
        assert a.status != "lost" and a.end_center_um is not None
        assert np.linalg.norm(np.subtract(a.end_center_um, truth.end_center_um)) < POSITION_TOL_UM
    assert summary.hold_steps == 0  # a fixed to the platform is not lost: the loop goes on (before: held from 2.6 s)
    assert summary.longest_contact_steps >= 20  # and naive shows why detach is needed: b stays inside a

"""The rendered servo loop started in contact, the two parts lined up into one dark bar in camera j, judged from the truth."""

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

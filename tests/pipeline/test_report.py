"""``microservo report``: figures and a page from a servo run log."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from microservo.errors import MissingTopicError
from pipeline.log import RunWriter
from pipeline.loop import Step
from pipeline.report import contact_events, read_series, write_report
from pipeline.servo import load_servo_scenario, run_servo

SCENARIOS = Path(__file__).parents[2] / "data" / "scenarios"


def test_report_draws_every_figure_and_the_summary(tmp_path):
    scenario, _ = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    scenario = dataclasses.replace(scenario, duration_s=6.0)
    log = tmp_path / "run.mcap"
    summary = run_servo(scenario, log, progress=False)
    page = write_report(log, tmp_path / "report")
    text = page.read_text()
    for name in ("trajectory.png", "error.png", "contact_points.png", "commands.png", "clearance.png", "contacts.png"):
        image = cv2.imread(str(tmp_path / "report" / name))
        assert image is not None and min(image.shape[:2]) > 300
        assert f'src="{name}"' in text
    assert f"{summary.contact_events} ({summary.contact_steps} steps in contact" in text
    series = read_series(log)
    assert len(series.t_s) == summary.steps
    # the true contacts in the series are those the run counted
    assert int(series.contact_true.sum()) == summary.contact_steps


def test_the_contact_timeline_lists_every_event_with_its_detach_command(tmp_path):
    scenario, _ = load_servo_scenario(SCENARIOS / "paper-sim.toml")
    scenario = dataclasses.replace(scenario, duration_s=6.0)
    log = tmp_path / "run.mcap"
    summary = run_servo(scenario, log, progress=False)
    series = read_series(log)
    events = contact_events(series)
    assert summary.contact_events >= 3  # paper-sim's first seconds (0.5, 1.2, 2.0 s, ...)
    assert len(events) == summary.contact_events
    assert sum(e.steps for e in events) == summary.contact_steps
    assert max(e.steps for e in events) == summary.longest_contact_steps
    assert max(e.depth_um for e in events) == pytest.approx(summary.max_penetration_um)
    # read independently from the log: each event starts where /truth's first contact step is,
    # and the controller's detach command was on during it (the estimates saw the contact)
    hit = series.contact_true
    starts = [float(t) for k, t in enumerate(series.t_s) if hit[k] and (k == 0 or not hit[k - 1])]
    assert [e.start_s for e in events] == starts
    assert all(e.detach_steps >= 1 and e.detach_um_s > 0 for e in events)
    text = write_report(log, tmp_path / "report").read_text()
    for e in events:
        assert f"<td>{e.start_s:.2f}</td><td>{e.steps}</td>" in text


def test_a_log_without_ground_truth_is_refused_by_name(tmp_path):
    log = tmp_path / "recorded.mcap"
    with RunWriter(log, config={}) as writer:  # a log of recorded frames: images, no /truth
        writer.write_step(Step(0, 0, {"/cam_i/image": np.zeros((8, 8), np.uint8)}))
    with pytest.raises(MissingTopicError, match="recorded.mcap.*/truth"):
        read_series(log)

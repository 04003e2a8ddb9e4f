"""Crash safety with real processes: SIGKILL loses at most the last step, SIGINT/SIGTERM close the file."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from microservo.errors import RunInterrupted
from pipeline.log import RunWriter, open_run
from pipeline.loop import Step
from pipeline.messages import ObjectPose, PosesMessage

CHILD = Path(__file__).with_name("_writer_child.py")
TOPICS = ("/truth", "/cam_i/image", "/cam_j/image")
ROOT = Path(__file__).resolve().parents[3]


def expected_image(k, shape=(240, 320)):
    return ((np.arange(shape[0] * shape[1]).reshape(shape) * 7 + k) % 256).astype(np.uint8)


def start_child(out):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, str(CHILD), str(out)], stdout=subprocess.PIPE, text=True, env=env)


def wait_for_step(child, k):
    """Read the child's output until it has reported step k; the last reported step."""
    last = -1
    while last < k:
        line = child.stdout.readline()
        assert line, f"the child ended (exit code {child.wait()}) before step {k}"
        last = int(line)
    return last


def finish(child):
    rest = child.stdout.read().split()
    child.wait(timeout=30)
    return rest


def check_steps(run, reported):
    """Every reported step is complete and exact; only the last step read may be incomplete."""
    steps = list(run.steps(TOPICS))
    assert len(steps) >= reported + 1
    for k, step in enumerate(steps):
        assert step.frame == k
        if k == len(steps) - 1 and k > reported:
            continue  # the step being written when the process died
        assert set(step.messages) == set(TOPICS), f"step {k} incomplete"
        assert step.messages["/truth"].objects["b"].end_center_um[2] == float(k)
        np.testing.assert_array_equal(step.messages["/cam_i/image"], expected_image(k))
        np.testing.assert_array_equal(step.messages["/cam_j/image"], expected_image(k + 1))
    return steps


@pytest.mark.parametrize("seed", [0, 1])
def test_sigkill_loses_at_most_the_last_step(tmp_path, seed):
    out = tmp_path / "killed.mcap"
    child = start_child(out)
    reported = wait_for_step(child, 5)
    time.sleep(np.random.default_rng(seed).uniform(0.0, 0.02))  # land anywhere inside a step
    child.send_signal(signal.SIGKILL)
    rest = finish(child)
    assert child.returncode == -signal.SIGKILL
    reported = max([reported, *map(int, rest)])
    run = open_run(out)
    assert run.salvage is not None, "a killed writer cannot have written its footer"
    steps = check_steps(run, reported)
    assert len(steps) <= reported + 2  # nothing beyond the step in progress


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_close_the_log(tmp_path, signum):
    out = tmp_path / "stopped.mcap"
    child = start_child(out)
    reported = wait_for_step(child, 5)
    child.send_signal(signum)
    rest = finish(child)
    assert child.returncode == 128 + signum
    reported = max([reported, *map(int, rest)])
    with open(out, "rb") as f:  # the plain mcap reader finds the summary through the footer
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count >= 3 * (reported + 1)
    run = open_run(out)
    assert run.salvage is None
    steps = check_steps(run, reported)
    assert all(set(s.messages) == set(TOPICS) for s in steps[:-1])


def test_handlers_are_installed_inside_and_restored_after(tmp_path):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    truth = PosesMessage(0, 0, {n: ObjectPose(None, None, None, "missing") for n in "ab"})
    with pytest.raises(RunInterrupted) as info:
        with RunWriter(tmp_path / "x.mcap", config={}) as log:
            assert signal.getsignal(signal.SIGTERM) == log._on_signal
            log.write_step(Step(0, 0, {"/truth": truth}))
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler raises before this returns
    assert info.value.signum == signal.SIGTERM
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    assert open_run(tmp_path / "x.mcap").salvage is None

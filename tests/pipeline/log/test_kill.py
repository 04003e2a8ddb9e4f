"""Killed at any moment (issue 11, section 5): SIGKILL at 20 seeded random moments of ``servo`` (rendered and
geometry-only) and of ``process``.

Each kind runs once to the end (the reference: the runs are seeded, so a killed run writes the same steps) and 20
times killed with SIGKILL at a moment drawn uniformly over its writing: when the log has grown past a seeded random
size, uniform over the reference's data section (its bytes before the summary that closing writes), so the moments
do not depend on how fast the machine is that day.  Every salvaged log must

* stop only at the end of the file (a record cut off there), with no damaged chunk: nothing written is lost;
* hold exactly the reference's steps, every one complete but the last, which may lack what was being written;
* hold at least every step the process had reported done (its progress bar's last count: each step is flushed
  before it is counted), so no step is held back in a buffer;

and ``replay``, ``export`` and ``report`` work on it, and ``recover`` makes it a complete log that the ``mcap``
package's indexed reader opens.  Short runs keep this to a few minutes.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import SeekingReader

from microservo.errors import EmptyLogError, TruncatedLogError
from pipeline.log import DERIVED_TOPICS, open_run, recover

ROOT = Path(__file__).resolve().parents[3]
KILLS = 20
RUNS = {
    "servo": ("servo", "--duration", "0.3"),  # rendered: 15 steps, images at step 0
    "geometry": ("servo", "--geometry-only", "--duration", "1"),  # 50 steps
    "process": ("process", ROOT / "data" / "sample-recording"),  # 12 frames
}
_END_OF_FILE = ("runs past the end of the file", "the file ends inside a record header", "the file ends without a footer")


def _start(kind, out):
    argv = [sys.executable, "-m", "pipeline", *map(str, RUNS[kind]), "--out", str(out), "--force"]
    err = open(out.with_suffix(".err"), "w")
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, env={**os.environ, "PYTHONPATH": str(ROOT)})


def _kill_past(child, out, size):
    """SIGKILL the child as soon as its log holds more than ``size`` bytes (or leave it if it ends first)."""
    while child.poll() is None:
        try:
            if out.stat().st_size > size:
                child.send_signal(signal.SIGKILL)
                break
        except FileNotFoundError:
            pass
        time.sleep(0.0005)
    return child.wait(timeout=60)


def _data_bytes(path):
    """Bytes before the summary section of a complete log (the footer's summary_start; MCAP spec, Footer record)."""
    data = path.read_bytes()
    footer = len(data) - 8 - 29  # the footer record: opcode, length, summary_start, summary_offset_start, crc
    assert data[footer] == 0x02, "the reference log has no footer"
    return int.from_bytes(data[footer + 9 : footer + 17], "little") or footer


def _reported(out):
    """The last step count the progress bar printed (tqdm's ``N/TOTAL``), 0 before the first."""
    counts = re.findall(r"(\d+)/\d+ \[", out.with_suffix(".err").read_text())
    return int(counts[-1]) if counts else 0


def _steps(path):
    """The log's steps on the stages' topics (the drawn ones carry wall-clock stamps and are left out)."""
    run = open_run(path)
    return [s.messages for s in run.steps([t for t in run.decodable_topics() if t not in DERIVED_TOPICS])]


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(RUNS))
def test_a_log_killed_at_any_moment_keeps_all_but_the_last_step(kind, tmp_path, run_cli):
    reference = tmp_path / "reference.mcap"
    child = _start(kind, reference)
    assert child.wait(timeout=600) == 0, reference.with_suffix(".err").read_text()[-2000:]
    expected = _steps(reference)
    moments = np.random.default_rng(11).uniform(0, _data_bytes(reference), KILLS).astype(int)
    killed_mid_run = 0
    for k, moment in enumerate(moments):
        out = tmp_path / f"killed-{k}.mcap"
        code = _kill_past(_start(kind, out), out, moment)
        done = _reported(out)
        where = f"{kind}, kill {k} past {moment} bytes ({done} steps reported)"
        if code == 0:
            continue  # it ended first: a complete log, nothing to salvage
        killed_mid_run += 1
        try:
            run = open_run(out)
        except (EmptyLogError, TruncatedLogError):
            assert done == 0, f"{where}: no message in the log"  # killed before its first step was written
            code, _, err = run_cli("replay", out)
            assert code == 2 and err.count("\n") == 1 and f"{out}: " in err, f"{where}: {err}"  # one line, no traceback
            continue
        if run.salvage is None:  # killed after the log was closed (printing the summary): it must be whole
            steps = _steps(out)
            assert len(steps) == len(expected), where
            assert all(set(s) == set(e) and all(_same(s[t], e[t]) for t in e) for s, e in zip(steps, expected, strict=True)), where
            continue
        assert run.salvage.reason.endswith(_END_OF_FILE), f"{where}: {run.salvage}"
        assert run.problems == [], f"{where}: {run.problems}"
        steps = _steps(out)
        assert 1 <= len(steps) <= len(expected), where
        for j, step in enumerate(steps):
            want = expected[j]
            assert set(step) <= set(want) and all(_same(step[t], want[t]) for t in step), f"{where}: step {j} differs"
            assert j == len(steps) - 1 or set(step) == set(want), f"{where}: step {j} incomplete but not the last"
        complete = len(steps) - (set(steps[-1]) != set(expected[len(steps) - 1]))
        assert complete >= done, f"{where}: {complete} complete steps in the log"
        for argv in (("replay", out), ("export", out, "--csv", tmp_path / "poses.csv"),
                     ("report", out, "--out", tmp_path / f"report-{k}")):
            code, _, err = run_cli(*argv)
            assert code == 0, f"{where}: microservo {argv[0]}: {err}"
        fixed = recover(out, tmp_path / f"fixed-{k}.mcap")
        with open(tmp_path / f"fixed-{k}.mcap", "rb") as f:
            summary = SeekingReader(f).get_summary()
        assert summary.statistics.message_count == fixed.messages == run.salvage.messages, where
    assert killed_mid_run >= KILLS // 2, f"{kind}: only {killed_mid_run} of {KILLS} kills landed before the run ended"

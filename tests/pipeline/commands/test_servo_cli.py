"""``microservo servo`` as a user runs it: a subprocess, a summary, Ctrl-C."""

import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).parents[3]


def test_geometry_only_run_prints_the_summary(tmp_path):
    out = tmp_path / "run.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "pipeline", "servo", "--geometry-only", "--duration", "2", "--quiet", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr
    for word in ("final error", "contact events", "max penetration", "wall time", "real time"):
        assert word in p.stdout
    with open(out, "rb") as fh:
        assert make_reader(fh).get_summary() is not None


def test_ctrl_c_stops_the_stage_and_closes_the_log(tmp_path):
    out = tmp_path / "run.mcap"
    # a run far longer than the wait (a day of simulated time): the signal always arrives while it runs,
    # however fast the machine (the scenario's 60 s finished before the signal on a fast one)
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "servo", "--geometry-only", "--duration", "86400", "--quiet", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    # wait until the run is under way (the log has grown past its header and metadata)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 200_000):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "the stage was stopped" in err
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()  # a complete file: summary and footer written
    assert summary is not None and summary.statistics.message_count > 0


def test_existing_out_is_refused_without_force(tmp_path):
    out = tmp_path / "mine.mcap"
    out.write_bytes(b"keep me")
    p = subprocess.run([sys.executable, "-m", "pipeline", "servo", "--geometry-only", "--duration", "0.1", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and "--force" in p.stderr
    assert out.read_bytes() == b"keep me"

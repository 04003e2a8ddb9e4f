"""Log times: the run's wall-clock start is the time base; messages keep their relative ``t_ns``; old logs still read."""

import csv
import json
import time
from pathlib import Path

from mcap.reader import make_reader

from pipeline.log import RunWriter, open_run
from pipeline.loop import Step
from pipeline.messages import ObjectPose, PosesMessage

OLD_LOG = Path(__file__).with_name("data") / "old-geometry-only.mcap"  # see data/README.md


def _truth(k, t_ns):
    return PosesMessage(t_ns, k, {"a": ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok"),
                                  "b": ObjectPose((0.0, 0.0, 100.0 + k), (0.0, 0.0, 1.0), 5000.0, "ok")})


def test_log_times_start_at_the_wall_clock_and_messages_keep_their_t_ns(tmp_path):
    path = tmp_path / "run.mcap"
    before = time.time_ns()
    with RunWriter(path, config={}) as log:
        for k in range(3):
            log.write_step(Step(k, k * 20_000_000, {"/truth": _truth(k, k * 20_000_000)}))
    after = time.time_ns()
    with open(path, "rb") as f:
        reader = make_reader(f)
        (record,) = [m for m in reader.iter_metadata() if m.name == "microservo"]
        logged = [(m.log_time, json.loads(m.data)["t_ns"]) for _, _, m in reader.iter_messages(topics=["/truth"])]
    base = int(record.metadata["time_base_ns"])
    assert before <= base <= after  # the writer's creation: the run's start on the wall clock
    assert logged == [(base + k * 20_000_000, k * 20_000_000) for k in range(3)]
    run = open_run(path)
    assert (run.time_base_ns, run.start_ns, run.end_ns) == (base, 0, 40_000_000)
    assert [m.t_ns for m in run.messages(["/truth"])] == [0, 20_000_000, 40_000_000]
    assert [s.t_ns for s in run.steps(["/truth"], start_ns=20_000_000)] == [20_000_000, 40_000_000]  # windows in t_ns


def test_a_source_already_in_unix_time_keeps_its_times(tmp_path):
    path = tmp_path / "rig.mcap"
    t0 = 1_765_000_000_000_000_000  # a rig's camera clock (Unix ns, 2025)
    with RunWriter(path, config={}) as log:
        log.write_step(Step(0, t0, {"/truth": _truth(0, t0)}))
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert {m.log_time for _, _, m in reader.iter_messages()} == {t0}  # /truth and the scene drawn from it
        assert [m.metadata["time_base_ns"] for m in reader.iter_metadata() if m.name == "microservo"] == ["0"]


def test_a_rerun_keeps_the_source_time_base(run_logs, run_cli, tmp_path):
    source = run_logs("geometry")
    out = tmp_path / "rerun.mcap"
    code, _, err = run_cli("replay", source, "--rerun-from", "collision", "--out", out)
    assert code == 0, err
    assert open_run(out).time_base_ns == open_run(source).time_base_ns > 0


def test_an_old_zero_based_log_with_nulls_still_replays_exports_and_reports(run_cli, tmp_path):
    run = open_run(OLD_LOG)
    assert run.time_base_ns == 0 and run.start_ns == 0
    collisions = [m.message for m in run.messages(["/collision"])]
    assert len(collisions) == 20 and any(c.contact_point_um is None for c in collisions)  # its nulls read as no value
    code, out, err = run_cli("replay", OLD_LOG)
    assert code == 0 and "frames: 20 (0 .. 19)" in out and "0.380 s long (t_ns 0 .. 380000000)" in out, err
    code, out, err = run_cli("replay", OLD_LOG, "--rerun-from", "collision", "--diff")
    assert code == 0 and "no differences" in out, out + err  # today's detector and messages reproduce the old log
    code, out, err = run_cli("export", OLD_LOG, "--topic", "/collision", "--csv", tmp_path / "c.csv")
    assert code == 0, err
    with open(tmp_path / "c.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 20 and rows[0]["t_ns"] == "0"
    code, out, err = run_cli("report", OLD_LOG, "--out", tmp_path / "report")
    assert code == 0 and (tmp_path / "report" / "index.html").is_file(), err

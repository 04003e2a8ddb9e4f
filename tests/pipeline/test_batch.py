"""``microservo batch`` on real recording folders (rendered with synth_images, and the shipped sample) on a local Ray cluster."""

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pipeline import SCENARIOS_DIR
from pipeline.batch import expand_sources, output_names
from synth_images import load_scenario, write_recording

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "data" / "sample-recording"
DIAMETER_UM = 985.0  # sample.toml's parts
POSITION_TOL_UM = 0.5  # the raw target of README's accuracy table (these renders are measured to ~0.05 um)


def summary_of(out):
    with open(out / "summary.csv", newline="") as f:
        return {r["name"]: r for r in csv.DictReader(f)}


def copies_of_the_sample(folder, n):
    """``n`` copies of the shipped sample recording, ``folder/s0`` ... (content-equal: each is its own source)."""
    for k in range(n):
        shutil.copytree(SAMPLE, folder / f"s{k}")
    return [folder / f"s{k}" for k in range(n)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Three small recordings of sample.toml (640x512 px), other seeds and lengths: 6, 8 and 10 frames."""
    root = tmp_path_factory.mktemp("recordings")
    sc = load_scenario(SCENARIOS_DIR / "sample.toml")
    out = []
    for k, frames in enumerate((6, 8, 10)):
        run = dataclasses.replace(sc.run, seed=sc.run.seed + k, duration_s=frames / sc.run.frame_rate_hz)
        out.append(write_recording(dataclasses.replace(sc, run=run), root / f"rec{k}", progress=False))
    return out


def test_batch_over_three_recordings_equals_three_process_runs(ray_cluster, run_cli, recordings, tmp_path):
    # a process option (not batch's) goes to every source's run: the same poses as process given it
    code, out, err = run_cli("batch", *recordings, "--out", tmp_path / "batch", "--quiet", "--image-every", "3")
    assert code == 0, err
    assert "3 ok, 0 failed, 0 cancelled" in out
    summary = summary_of(tmp_path / "batch")
    for rec in recordings:
        code, _, err = run_cli("process", rec, "--out", tmp_path / f"{rec.name}.mcap", "--csv", tmp_path / f"{rec.name}.csv",
                               "--quiet", "--image-every", "3")
        assert code == 0, err
        assert (tmp_path / "batch" / rec.name / "poses.csv").read_bytes() == (tmp_path / f"{rec.name}.csv").read_bytes()
        row = summary[rec.name]
        frames = len({line.split(",")[0] for line in (rec / "truth.csv").read_text().splitlines()[1:]})
        assert row["status"] == "ok" and int(row["frames"]) == frames
        assert row["statuses_a"] == f"ok {frames}" and row["statuses_b"] == f"ok {frames}"
        for name in ("a", "b"):
            assert abs(float(row[f"diameter_{name}_um"]) - DIAMETER_UM) < POSITION_TOL_UM
            assert 0 < float(row[f"position_rms_{name}_um"]) < POSITION_TOL_UM
            assert 0 < float(row[f"axis_rms_{name}_deg"]) < 0.05  # README's axis target
        assert "processed" in (tmp_path / "batch" / rec.name / "process.txt").read_text()
        # the option reached process: the log holds every third frame's images (read with the mcap package)
        with open(tmp_path / "batch" / rec.name / "run.mcap", "rb") as f:
            images = sum(1 for _, channel, _ in make_reader(f).iter_messages(topics=["/cam_i/image"]))
        assert images == -(-frames // 3)
    page = (tmp_path / "batch" / "index.html").read_text()
    assert all(f">{rec.name}</a>" in page for rec in recordings)


def test_a_rerun_skips_complete_sources_and_redoes_changed_or_incomplete_ones(ray_cluster, run_cli, tmp_path):
    recs = copies_of_the_sample(tmp_path, 3)
    out = tmp_path / "out"
    assert run_cli("batch", *recs, "--out", out, "--quiet")[0] == 0
    stamps = {r.name: (out / r.name / "result.json").stat().st_mtime_ns for r in recs}
    code, text, _ = run_cli("batch", *recs, "--out", out, "--quiet")
    assert code == 0 and "3 sources, 3 already done" in text
    assert {r.name: (out / r.name / "result.json").stat().st_mtime_ns for r in recs} == stamps
    # s0's input changes (the same calibration, written differently), s1's poses.csv is lost: both run again
    cal = json.loads((recs[0] / "calibration.json").read_text())
    (recs[0] / "calibration.json").write_text(json.dumps(cal, indent=4))
    (out / "s1" / "poses.csv").unlink()
    code, text, _ = run_cli("batch", *recs, "--out", out, "--quiet")
    assert code == 0 and "3 sources, 1 already done" in text
    assert (out / "s2" / "result.json").stat().st_mtime_ns == stamps["s2"]
    assert (out / "s0" / "result.json").stat().st_mtime_ns != stamps["s0"] and (out / "s1" / "poses.csv").is_file()
    # other process options are another configuration: everything runs again
    code, text, _ = run_cli("batch", *recs, "--out", out, "--quiet", "--image-every", "4")
    assert code == 0 and "3 sources, 0 already done" in text
    assert set(summary_of(out)) == {"s0", "s1", "s2"}


def test_failing_sources_fill_their_rows_and_the_others_complete(ray_cluster, run_cli, tmp_path):
    not_a_recording = tmp_path / "empty"
    not_a_recording.mkdir()
    blind = tmp_path / "blind"  # every image unreadable: process finds no pose
    shutil.copytree(SAMPLE, blind)
    for png in (blind / "cam_i").glob("*.png"):
        png.write_bytes(b"not a png")
    out = tmp_path / "out"
    code, text, err = run_cli("batch", SAMPLE, not_a_recording, tmp_path / "missing", blind, "--out", out, "--quiet")
    assert code == 0 and "1 ok, 3 failed" in text
    rows = summary_of(out)
    assert rows["sample-recording"]["status"] == "ok" and (out / "sample-recording" / "poses.csv").is_file()
    assert rows["empty"]["status"] == "failed" and "not a recording folder" in rows["empty"]["error"]
    assert str(not_a_recording) in rows["empty"]["error"]
    assert "no such file or folder" in rows["missing"]["error"]
    assert "no usable frame of 12" in rows["blind"]["error"]
    assert "SourceError" in json.loads((out / "empty" / "result.json").read_text())["traceback"]  # the worker's, for a bug report
    assert "Traceback" not in err
    # nothing usable: exit 2, and failed sources are tried again
    code, text, _ = run_cli("batch", not_a_recording, "--out", tmp_path / "out2", "--quiet")
    assert code == 2 and "0 ok, 1 failed" in text
    code, text, _ = run_cli("batch", not_a_recording, "--out", tmp_path / "out2", "--quiet")
    assert "1 sources, 0 already done" in text


def test_a_wrong_process_option_is_refused_before_any_task(run_cli, tmp_path):
    with pytest.raises(SystemExit) as exc:
        run_cli("batch", SAMPLE, "--out", tmp_path / "out", "--no-such-option")
    assert exc.value.code == 2
    code, _, err = run_cli("batch", SAMPLE, "--out", tmp_path / "out", "--csv", tmp_path / "elsewhere.csv")
    assert code == 2 and "writes run.mcap and poses.csv itself" in err
    assert not (tmp_path / "out").exists()


def test_sources_come_from_patterns_and_list_files(tmp_path):
    for name in ("r1", "r2", "other"):
        (tmp_path / "data" / name).mkdir(parents=True)
    listing = tmp_path / "data" / "list.txt"
    listing.write_text("# the lab's recordings\nr2\n\n" + str(tmp_path / "data" / "other") + "  # absolute\n")
    got = expand_sources([str(tmp_path / "data" / "r*"), str(listing), str(tmp_path / "data" / "r1")])
    assert got == [str(tmp_path / "data" / "r1"), str(tmp_path / "data" / "r2"), str(tmp_path / "data" / "other")]
    assert expand_sources([str(tmp_path / "nothing*")]) == [str(tmp_path / "nothing*")]  # fails in its own row
    names = output_names([str(tmp_path / "a" / "rec"), str(tmp_path / "b" / "rec"), str(tmp_path / "c")])
    assert names[2] == "c" and names[0].startswith("rec-") and names[1].startswith("rec-") and names[0] != names[1]
    # a name DIR already holds for another source is not reused
    (tmp_path / "out" / "rec").mkdir(parents=True)
    (tmp_path / "out" / "rec" / "result.json").write_text(json.dumps({"path": str(tmp_path / "a" / "rec")}))
    assert output_names([str(tmp_path / "a" / "rec")], tmp_path / "out") == ["rec"]
    assert output_names([str(tmp_path / "b" / "rec")], tmp_path / "out") == [names[1]]


@pytest.mark.slow
def test_ctrl_c_leaves_finished_sources_complete_and_a_rerun_does_the_rest(ray_cluster, run_cli, tmp_path):
    recs = copies_of_the_sample(tmp_path, 5)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "pipeline", "batch", *map(str, recs), "--out", str(out), "--workers", "1", "--quiet"]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not (out / "s0" / "result.json").is_file() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    rows = summary_of(out)
    finished = [n for n, r in rows.items() if r["status"] == "ok"]
    assert "s0" in finished and "cancelled" in {r["status"] for r in rows.values()}
    for name in finished:  # complete: the sizes result.json records
        record = json.loads((out / name / "result.json").read_text())
        assert all((out / name / f).stat().st_size == size for f, size in record["sizes"].items())
    assert not list(out.rglob("*.part"))
    code, out, err = run_cli(*argv[3:])  # the re-run on this session's cluster
    assert code == 0, err
    assert f"5 sources, {len(finished)} already done" in out and "5 ok" in out

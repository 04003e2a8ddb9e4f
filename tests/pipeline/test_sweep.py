"""``microservo sweep``: the draws, the scenario fields they set, and runs on Ray equal to the same runs in a plain loop."""

import csv
import math
import os
import re
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from scipy import stats

from pipeline import SCENARIOS_DIR
from pipeline.sweep import _wilson, parse_vary, run_columns, run_sample, sample_table, set_field, write_runs_csv

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENT = SCENARIOS_DIR / "paper-experiment.toml"
VARY = ["objects.b.end_center_um=box([-1500,-1500,-1000],[1500,1500,1000])", "objects.b.axis=cone(10)"]


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """paper-experiment.toml cut to 2 s (100 steps a run)."""
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    text = EXPERIMENT.read_text()
    assert "duration_s = 20.0" in text
    path.write_text(text.replace("duration_s = 20.0", "duration_s = 2.0"))
    return path


def test_the_distributions_draw_what_they_say():
    rng = np.random.default_rng(3)
    box = parse_vary("objects.b.end_center_um=box([-4000,-3000,2000],[4000,3000,6000])")
    draws = np.array([box.draw(rng, None) for _ in range(4000)])
    assert draws.min(axis=0).tolist() >= [-4000, -3000, 2000] and draws.max(axis=0).tolist() <= [4000, 3000, 6000]
    for k, (lo, hi) in enumerate(((-4000, 4000), (-3000, 3000), (2000, 6000))):  # uniform per axis (KS, seeded)
        assert stats.kstest(draws[:, k], "uniform", args=(lo, hi - lo)).pvalue > 0.01
    cone = parse_vary("objects.b.axis=cone(20)")
    axis = np.array([0.085041, 0.093767, 0.991956])
    axis /= np.linalg.norm(axis)
    d = np.array([cone.draw(rng, axis.tolist()) for _ in range(4000)])
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    cos = d @ axis
    assert cos.min() >= math.cos(math.radians(20)) - 1e-12
    # uniform in solid angle: cos(theta) uniform on [cos 20 deg, 1], the azimuth uniform
    assert stats.kstest(cos, "uniform", args=(math.cos(math.radians(20)), 1 - math.cos(math.radians(20)))).pvalue > 0.01
    u = np.cross(axis, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    azimuth = np.arctan2(d @ np.cross(axis, u), d @ u)
    assert stats.kstest(azimuth, "uniform", args=(-math.pi, 2 * math.pi)).pvalue > 0.01
    choice = parse_vary("servo.k_pp=choice(0.2, 0.3, 0.6)")
    picks = [choice.draw(rng, None) for _ in range(3000)]
    assert set(picks) == {0.2, 0.3, 0.6} and all(abs(picks.count(v) / 3000 - 1 / 3) < 0.03 for v in (0.2, 0.3, 0.6))


@pytest.mark.parametrize("text, message", [
    ("objects.b.end_center_um", "expected PATH=DIST(ARGS)"),
    ("k_pp=choice(1)", "expected PATH=DIST(ARGS)"),
    ("servo.k_pp=normal(0, 1)", "expected a distribution among box, choice, cone, got 'normal'"),
    ("servo.k_pp=box(1)", "expected box(lo, hi)"),
    ("servo.k_pp=box(2, 1)", "lo <= hi"),
    ("servo.k_pp=box([1, 2], [3])", "of one length"),
    ("servo.k_pp=choice()", "at least one value"),
    ("objects.b.axis=cone(0)", "0 < half_angle_deg <= 180"),
    ("objects.b.axis=cone(a)", "not numbers, strings or [arrays]"),
])
def test_a_bad_vary_says_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_vary(text)


def test_fields_are_set_by_their_dotted_path_and_checked_by_the_scenario_reader():
    table = tomllib.loads(EXPERIMENT.read_text())
    set_field(table, "servo.k_pp", 0.3)  # a scalar for an array field fills it: k_pp = 0.3 I
    assert table["servo"]["k_pp"] == [0.3] * 5
    varied, drawn = sample_table(table, [parse_vary("servo.eps_d=choice(4.0)"), parse_vary("objects.b.axis=cone(5)")], 1, 7)
    assert varied["servo"]["eps_d"] == 4.0 and varied["objects"]["b"]["axis"] == drawn["objects.b.axis"]
    assert table["servo"]["eps_d"] == 10.0  # the scenario's tables are left as they were
    with pytest.raises(ValueError, match=r"no table \[objects.c\]"):
        sample_table(table, [parse_vary("objects.c.axis=cone(5)")], 1, 0)
    with pytest.raises(ValueError, match="expected the scenario to give the field an axis"):
        sample_table(table, [parse_vary("servo.k_pd_typo=cone(5)")], 1, 0)
    row, _ = run_sample(str(EXPERIMENT), table, [parse_vary("servo.k_ppp=choice(1.0)")], 1, 0, "detach")
    assert "unknown key 'servo.k_ppp' in [servo]" in row["error"]


def test_a_sweep_on_ray_equals_the_same_runs_in_a_plain_loop(ray_cluster, run_cli, short, tmp_path):
    argv = ["sweep", short, "--samples", 10, "--modes", "detach,naive", "--seed", 4, "--out", tmp_path / "sweep", "--quiet"]
    code, out, err = run_cli(*argv, *[a for v in VARY for a in ("--vary", v)])
    assert code == 0, err
    assert "20 runs in runs.csv" in out
    table = tomllib.loads(short.read_text())
    varies = [parse_vary(v) for v in VARY]
    rows = [run_sample(str(short), table, varies, 4, k, m)[0] for k in range(10) for m in ("detach", "naive")]
    write_runs_csv(tmp_path / "loop.csv", run_columns(varies), rows)
    assert (tmp_path / "sweep" / "runs.csv").read_bytes() == (tmp_path / "loop.csv").read_bytes()
    got = rows_of(tmp_path / "sweep" / "runs.csv")
    assert [(r["sample"], r["mode"]) for r in got] == [(str(k), m) for k in range(10) for m in ("detach", "naive")]
    assert not any(r["error"] for r in got) and "wall_s" not in got[0] and "first_step_s" not in got[0]
    for name in ("index.html", "success.png", "convergence.png", "penetration.png", "starts.png"):
        assert (tmp_path / "sweep" / name).stat().st_size > 0
    assert "microservo sweep: short.toml, 20 runs, geometry-only" in (tmp_path / "sweep" / "index.html").read_text()
    # both modes of a sample start from the same draws; samples differ
    assert got[0]["objects.b.end_center_um[0]"] == got[1]["objects.b.end_center_um[0]"] != got[2]["objects.b.end_center_um[0]"]
    # a re-run of the same sweep runs nothing; more samples run only the new ones
    code, out, _ = run_cli(*argv, *[a for v in VARY for a in ("--vary", v)])
    assert "20 runs already done" in out
    argv[3] = 12
    code, out, _ = run_cli(*argv, *[a for v in VARY for a in ("--vary", v)])
    assert "20 runs already done" in out and "24 runs in runs.csv" in out
    assert (tmp_path / "sweep" / "runs.csv").read_bytes().startswith((tmp_path / "loop.csv").read_bytes())
    # another sweep into the same folder is refused, the runs there are kept
    before = (tmp_path / "sweep" / "runs.csv").read_bytes()
    code, _, err = run_cli(*argv, "--vary", VARY[0])
    assert code == 2 and "holds the runs of another sweep" in err
    assert (tmp_path / "sweep" / "runs.csv").read_bytes() == before


def test_one_sample_alone_is_its_row_and_the_servo_command_on_its_values_agrees(ray_cluster, run_cli, short, tmp_path):
    varies = [a for v in VARY for a in ("--vary", v)]
    code, _, err = run_cli("sweep", short, "--samples", 4, "--seed", 9, "--out", tmp_path / "all", "--quiet", *varies)
    assert code == 0, err
    code, _, err = run_cli("sweep", short, "--sample", 3, "--seed", 9, "--out", tmp_path / "one", "--quiet", *varies)
    assert code == 0, err
    row = rows_of(tmp_path / "all" / "runs.csv")[3]
    assert rows_of(tmp_path / "one" / "runs.csv") == [row]
    with open(tmp_path / "one" / "logs" / "3-detach.mcap", "rb") as f:  # its run log, read by the mcap package
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/truth"])) == 100
    # the drawn values written into the scenario file by hand, run by `microservo servo`: the same run
    text = short.read_text()
    start = [row[f"objects.b.end_center_um[{i}]"] for i in range(3)]
    axis = [row[f"objects.b.axis[{i}]"] for i in range(3)]
    old_b = "end_center_um = [-1337.0, 1080.0, -1307.0]\naxis = [0.085041, 0.093767, 0.991956]"
    assert old_b in text and "seed = 12\n" in text
    text = text.replace(old_b, f"end_center_um = [{', '.join(start)}]\naxis = [{', '.join(axis)}]")
    (tmp_path / "edited.toml").write_text(text.replace("seed = 12\n", f"seed = {row['seed']}\n", 1))
    code, out, err = run_cli("servo", "--scenario", tmp_path / "edited.toml", "--geometry-only", "--mode", "detach",
                             "--out", tmp_path / "servo.mcap", "--quiet")
    assert code == 0, err
    assert f"{float(row['final_position_error_um']):.3f} µm" in out
    assert f"contact events      {row['contact_events']} ({row['contact_steps']} steps in contact" in out
    assert f"max penetration     {float(row['max_penetration_um']):.2f} µm" in out
    assert f"{row['saturated_steps']} commands clipped" in out


def test_runs_that_raise_fill_their_rows(ray_cluster, run_cli, short, tmp_path):
    code, out, err = run_cli("sweep", short, "--samples", 6, "--out", tmp_path / "s", "--quiet", "--vary", "servo.eps_d=choice(10.0, -1.0)")
    assert code == 0
    rows = rows_of(tmp_path / "s" / "runs.csv")
    bad = [r for r in rows if r["error"]]
    assert bad and len(bad) < len(rows)
    assert all(r["servo.eps_d"] == "-1.0" and "servo.eps_d: expected a number in [0, inf], got -1.0" in r["error"] for r in bad)
    assert all(r["converged"] == "" for r in bad) and "Traceback" not in err
    code, _, err = run_cli("sweep", short, "--samples", 2, "--out", tmp_path / "t", "--quiet", "--vary", "servo.eps_d=choice(-1.0)")
    assert code == 2 and "expected a number in [0, inf]" in err
    code, _, err = run_cli("sweep", short, "--out", tmp_path / "u", "--vary", "objects.c.axis=cone(3)")
    assert code == 2 and "no table [objects.c]" in err


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_runs_and_a_rerun_does_the_rest(ray_cluster, run_cli, short, tmp_path):
    argv = [sys.executable, "-m", "pipeline", "sweep", str(short), "--samples", "15", "--modes", "detach,avoid",
            "--out", str(tmp_path / "s"), "--vary", VARY[0]]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    seen = b""
    while not re.search(rb"\b([3-9]|\d\d+)/30\b", seen) and proc.poll() is None:  # tqdm's count: a few runs finished
        seen += os.read(proc.stdout.fileno(), 4096)
    proc.send_signal(signal.SIGINT)
    stderr = (seen + proc.communicate(timeout=120)[0]).decode()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    rows = rows_of(tmp_path / "s" / "runs.csv")
    assert 0 < len(rows) < 30
    assert all(r["converged"] in ("true", "false") and r["steps"] == "100" for r in rows)  # each row whole
    code, out, err = run_cli(*argv[3:], "--quiet")  # the re-run on this session's cluster
    assert code == 0, err
    assert f"{len(rows)} runs already done" in out and "30 runs in runs.csv" in out
    again = rows_of(tmp_path / "s" / "runs.csv")
    assert len(again) == 30 and all(r in again for r in rows)


def test_a_rendered_sweep_runs_the_whole_loop(ray_cluster, run_cli, tmp_path):
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(EXPERIMENT.read_text().replace("duration_s = 20.0", "duration_s = 0.1"))  # 5 rendered steps
    code, out, err = run_cli("sweep", scenario, "--samples", 2, "--rendered", "--out", tmp_path / "s", "--quiet", "--sample", 1)
    assert code == 0, err
    (row,) = rows_of(tmp_path / "s" / "runs.csv")
    assert row["steps"] == "5" and not row["error"]
    with open(tmp_path / "s" / "logs" / "1-detach.mcap", "rb") as f:  # images and features: the vision stages ran
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert {"/cam_i/image", "/cam_i/features", "/pose/raw", "/control"} <= topics


@pytest.mark.parametrize("k, n", [(0, 100), (100, 100), (300, 300), (1000, 1000), (37, 100)])
def test_the_success_rate_interval_holds_the_rate(k, n):
    # every run converged (or none did) is the usual sweep outcome: the interval must contain the rate itself (the
    # report's error bars are rate - lo and hi - rate, which matplotlib refuses when negative)
    lo, hi = _wilson(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    if k == n:
        assert hi == 1.0
    if k == 0:
        assert lo == 0.0

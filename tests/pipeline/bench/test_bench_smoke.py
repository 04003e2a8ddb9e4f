"""The collision and servo benchmarks run and print us, the peer and the ratio (no timing asserted)."""

import pytest

from pipeline import SCENARIOS_DIR
from pipeline.cli import main


def test_bench_collision_prints_both_tables(capsys):
    assert main(["bench", "collision", "--pairs", "2000", "--scalar", "20", "--optimization", "3"]) == 0
    out = capsys.readouterr().out
    assert "detect (all pairs)" in out and "python-fcl" in out and "pairs/s" in out and "ratio" in out


def test_bench_servo_prints_rates_and_the_breakdown(capsys):
    assert main(["bench", "servo", "--geometry-steps", "20", "--rendered-steps", "2"]) == 0
    out = capsys.readouterr().out
    for line in ("paper-sim, geometry-only", "paper-experiment, rendered", "extract", "track", "log (sink)"):
        assert line in out


@pytest.mark.slow
def test_bench_detach_prints_every_reading_against_the_paper_and_draws_them(capsys, tmp_path):
    assert main(["bench", "detach", "--duration", "1.0", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "peer: the paper, 7 contacts" in out
    for reading in ("velocity stage, 20 ms, 5 mm/s (before)", "force, 0.30 s (chosen)", "mass, k_pd the only damping", "error in mm"):
        assert reading in out
    assert (tmp_path / "detach-study.png").stat().st_size > 10_000 and (tmp_path / "detach-force-300ms.png").is_file()


def test_bench_accuracy_judges_a_servo_log_by_motion(capsys, tmp_path):
    import dataclasses

    from pipeline import SCENARIOS_DIR
    from pipeline.servo import load_servo_scenario, run_servo

    scenario, _ = load_servo_scenario(SCENARIOS_DIR / "paper-sim.toml")
    log = tmp_path / "run.mcap"
    run_servo(dataclasses.replace(scenario, duration_s=1.0), log, progress=False)
    assert main(["bench", "accuracy", "--servo-log", str(log)]) == 0
    out = capsys.readouterr().out
    assert "a (standing, fixed model), position" in out and "b (commands known): steady, position" in out  # servo: a is fixed


def test_bench_accuracy_judges_a_process_log_by_what_its_filters_knew(capsys, run_logs):
    # the sample recording has truth.csv but no stage columns: both parts are tracked from the images alone
    assert main(["bench", "accuracy", "--servo-log", str(run_logs("process"))]) == 0
    out = capsys.readouterr().out
    assert "a (standing, images alone), position" in out and "b (images alone): accelerating, position" in out
    assert "commands known" not in out and "fixed model" not in out


@pytest.mark.slow
def test_bench_accuracy_prints_the_three_filters_with_the_oracle(capsys):
    assert main(["bench", "accuracy", "--sequences", "3", "--blocking", "0", "--frames", "6"]) == 0
    out = capsys.readouterr().out
    for row in ("images alone: accelerating, position", "commands known: steady, axis", "stage positions recorded: standing, position"):
        assert row in out
    assert "oracle" in out and "lag um" in out


def test_bench_render_prints_the_pair_and_the_to_disk_rows_with_the_yardstick(capsys):
    assert main(["bench", "render", "--repeat", "1", "--disk-frames", "1", "--disk-scenario", str(SCENARIOS_DIR / "clean.toml")]) == 0
    out = capsys.readouterr().out
    for text in ("renderer: one frame pair", "noisy-defocus frame", "to disk: microservo render", "clean, 1 pairs", "yardstick: cv2.Canny"):
        assert text in out

"""``microservo detect`` as a user runs it: a subprocess, JSON out, a PNG, errors on stderr."""

import json
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).parents[3]
SAMPLE = ROOT / "data" / "samples" / "table1-row2.json"


def test_help_lists_the_subcommands(run_cli_process):
    out = run_cli_process("--help")
    assert out.returncode == 0
    assert "detect" in out.stdout and "bench" in out.stdout
    assert run_cli_process("detect", "--help").returncode == 0


def test_json_file_in_report_out_and_a_plot(run_cli_process, tmp_path):
    png = tmp_path / "fig8.png"
    out = run_cli_process("detect", str(SAMPLE), "--plot", str(png))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["case"] == 2 and report["contact"] is True
    assert len(report["contact_point_um"]) == 3 and "delta2" in report["params"]
    image = cv2.imread(str(png))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 300


def test_flags_alone_describe_a_pair(run_cli_process):
    out = run_cli_process(
        "detect", "--a-center", "0", "0", "0", "--a-axis", "0", "0", "-1", "--a-diameter", "4000",
        "--b-center", "0", "0", "300", "--b-axis", "0", "0", "1", "--b-diameter", "5000",
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    # coaxial facing disks 300 µm apart
    assert report["contact"] is False and report["clearance_um"] == pytest.approx(300.0)
    assert report["contact_point_um"] is None


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "expected JSON"),
        ('{"a": {}}', "expected key 'b'"),
        (
            '{"a": {"end_center_um": [0,0,0], "axis": [0,0,0], "diameter_um": 4}, '
            '"b": {"end_center_um": [0,0,1], "axis": [0,0,1], "diameter_um": 4}}',
            "axis",
        ),
    ],
)
def test_bad_input_is_one_line_on_stderr_and_exit_2(run_cli_process, tmp_path, content, message):
    bad = tmp_path / "pair.json"
    bad.write_text(content)
    out = run_cli_process("detect", str(bad))
    assert out.returncode == 2
    assert message in out.stderr and "Traceback" not in out.stderr


def test_missing_file_names_the_file(run_cli_process):
    out = run_cli_process("detect", "no/such/pair.json")
    assert out.returncode == 2 and "no/such/pair.json" in out.stderr


def test_a_bad_pair_file_is_named_in_its_error(run_cli, tmp_path):
    pair = tmp_path / "pair.json"
    pair.write_text('{"a": {"end_center_um": 0, "axis": [0, 0, -1], "diameter_um": 1}, "b": {"end_center_um": [0, 0, 1], "axis": [0, 0, 1]}}')
    code, _, err = run_cli("detect", pair, "--b-diameter", "1")
    assert code == 2 and f"{pair}: cylinder 'a': end_center_um: expected shape (3,), got shape ()" in err
    code, _, err = run_cli("detect", pair, "--a-center", "0", "0", "0", "--b-diameter", "-1")
    assert code == 2 and f"{pair} with the --b-* flags: cylinder 'b': diameter_um: expected a number > 0, got -1.0" in err
    pair.write_bytes(b'{"\xe9": 1}')
    code, _, err = run_cli("detect", pair)
    assert code == 2 and err == f"microservo detect: error: {pair}: expected UTF-8 JSON text, found byte 0xe9 at offset 2\n"
    pair.write_text("[" * 100_000)
    code, _, err = run_cli("detect", pair)
    assert code == 2 and f"{pair}: expected a pair of cylinders, found JSON nested too deeply to read" in err

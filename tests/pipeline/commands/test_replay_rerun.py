"""``replay --rerun-from S --diff`` reproduces every stage of real logs exactly, and a changed parameter shows.

The logs: the default rendered servo run (images logged every 25th step only), a
geometry-only servo run through contacts, and a ``process`` run of the shipped
sample with broken frames and images logged every 4th frame.  Each is re-run from
every stage, with and without ``--out``: an unchanged pipeline gives "no
differences" (exit 0); a ``--set`` of each stage's parameter gives differences in
that stage's output (exit 1).
"""

import re
import shutil
from pathlib import Path

import pytest

from pipeline.log import open_run
from pipeline.loop import STAGES
from pipeline.servo import load_servo_scenario, run_servo

ROOT = Path(__file__).resolve().parents[3]
SAMPLE = ROOT / "data" / "sample-recording"
NAMES = [s.name for s in STAGES]


@pytest.fixture(scope="module")
def rendered_log(tmp_path_factory):
    """The default scenario's rendered loop for 0.6 s: 30 steps, images logged at steps 0 and 25 (every 25th)."""
    import dataclasses

    scenario, render = load_servo_scenario(ROOT / "data" / "scenarios" / "paper-sim.toml")
    path = tmp_path_factory.mktemp("rendered") / "rendered.mcap"
    run_servo(dataclasses.replace(scenario, duration_s=0.6), path, render=render, progress=False)
    return path


@pytest.fixture(scope="module")
def geometry_log(tmp_path_factory):
    """The default scenario's geometry-only loop for 3 s, through its first contacts (the detach force acts)."""
    import dataclasses

    scenario, _ = load_servo_scenario(ROOT / "data" / "scenarios" / "paper-sim.toml")
    path = tmp_path_factory.mktemp("geometry") / "geometry.mcap"
    run_servo(dataclasses.replace(scenario, duration_s=3.0), path, progress=False)
    return path


@pytest.fixture(scope="module")
def process_log(tmp_path_factory):
    """``microservo process`` of the sample with a corrupt and a missing image, images logged every 4th frame."""
    from pipeline.cli import main

    tmp = tmp_path_factory.mktemp("process")
    rec = tmp / "rec"
    shutil.copytree(SAMPLE, rec)
    (rec / "cam_i" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    (rec / "cam_j" / "000005.png").unlink()
    assert main(["process", str(rec), "--out", str(tmp / "run.mcap"), "--image-every", "4", "--quiet"]) == 0
    return tmp / "run.mcap"


def rerun(run_cli, log, stage, *extra, out=None):
    args = ["replay", log, "--rerun-from", stage, "--diff", *extra]
    if out is not None:
        args += ["--out", out, "--force"]
    return run_cli(*args)


def not_rerun(out: str, stage: str) -> int:
    found = re.search(rf"stage {stage}: (\d+) of \d+ frames not re-run", out)
    return int(found.group(1)) if found else 0


def assert_reproduced(run_cli, log, tmp_path):
    for stage in NAMES:
        for out in (None, tmp_path / f"{stage}.mcap"):
            code, text, err = rerun(run_cli, log, stage, out=out)
            assert code == 0 and "no differences" in text, (stage, out, text[-2000:], err[-2000:])
            if out is not None:  # the new log holds every logged topic, the re-run ones recomputed equal
                assert set(open_run(out).topics) == set(open_run(log).topics)


@pytest.mark.slow
def test_a_rendered_servo_log_reruns_exactly_from_every_stage(run_cli, rendered_log, tmp_path):
    run = open_run(rendered_log)
    assert run.topics["/cam_i/image"].count == 2 and run.topics["/cam_i/features"].count == 30
    assert_reproduced(run_cli, rendered_log, tmp_path)
    _, text, _ = rerun(run_cli, rendered_log, "extract")
    assert not_rerun(text, "extract") == 28  # the frames without logged images keep their logged features


@pytest.mark.slow
@pytest.mark.parametrize("stage, setting, topic", [
    ("extract", "extract.measure.cap_fraction=0.5", "/cam_i/features"),  # a shorter cap fit moves the end points
    ("reconstruct", "reconstruct.floor_end_px=0.5", "/pose/raw"),  # a larger covariance floor
    ("track", "track.start_velocity_std_um_s=10", "/pose/filtered"),  # a tighter start: the first frames differ
    ("collision", "collision.inflate_diameter_a_um=400", "/collision"),  # every clearance 200 um less
    ("control", "control.k_pp=[0.6, 0.6, 0.6, 0.6, 0.6]", "/control"),  # twice the gain: every command
])
def test_a_changed_parameter_of_a_rendered_log_shows_in_its_stage(run_cli, rendered_log, stage, setting, topic):
    code, text, _ = rerun(run_cli, rendered_log, stage, "--set", setting)
    assert code == 1 and f"stage {stage} ({topic}): " in text


@pytest.mark.slow
def test_a_geometry_only_log_reruns_exactly_from_every_stage(run_cli, geometry_log, tmp_path):
    controls = [m.message for m in open_run(geometry_log).messages(["/control"])]
    assert any(c.detach_active for c in controls)  # in contact: the control stage needs the collision report
    assert_reproduced(run_cli, geometry_log, tmp_path)
    _, text, _ = rerun(run_cli, geometry_log, "reconstruct")
    assert not_rerun(text, "reconstruct") == 150  # no features in the log: the source's raw poses are kept
    code, text, _ = rerun(run_cli, geometry_log, "control", "--set", "control.eps_d=20")
    assert code == 1 and "stage control (/control): " in text and "u_d[" in text  # twice the detach force


@pytest.mark.slow
def test_a_process_log_reruns_exactly_from_every_stage(run_cli, process_log, tmp_path):
    run = open_run(process_log)
    assert run.topics["/cam_i/image"].count == 3  # frames 0, 4 and 8 logged with images (3 and 5 have none to log)
    assert_reproduced(run_cli, process_log, tmp_path)
    _, text, _ = rerun(run_cli, process_log, "extract")
    assert not_rerun(text, "extract") == 9  # 12 frames, 3 with their images logged
    code, text, _ = rerun(run_cli, process_log, "track", "--set", "track.accel_um_s2=500")
    assert code == 1 and "stage track (/pose/filtered): " in text


_CHOICES = {"mode": "naive", "driven": "stage_position"}  # another valid word for each string parameter


def _changed(name, value):
    """A different valid value of a parameter (halved probabilities, grown numbers, the other flag, another word)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2 if 0 < value < 1 else 1.5 * value + 0.25
    if isinstance(value, str):
        return _CHOICES[name]
    return [_changed(name, v) for v in value]


def _with_changed_defaults(cls):
    """A subclass of the parameter dataclass ``cls`` with every default changed (a sub-table's too; a dict kept)."""
    import dataclasses

    import numpy as np

    base, fields = cls(), []
    for f in dataclasses.fields(cls):
        value = getattr(base, f.name)
        if dataclasses.is_dataclass(value):
            fields.append((f.name, f.type, dataclasses.field(default_factory=_with_changed_defaults(type(value)))))
        elif isinstance(value, np.ndarray):
            new = np.array(_changed(f.name, value.tolist()))
            fields.append((f.name, f.type, dataclasses.field(default_factory=new.copy)))
        elif isinstance(value, tuple):
            fields.append((f.name, f.type, dataclasses.field(default=tuple(_changed(f.name, list(value))))))
        elif not isinstance(value, dict):  # the calibration: no other default makes sense
            fields.append((f.name, f.type, dataclasses.field(default=_changed(f.name, value))))
    return dataclasses.make_dataclass(cls.__name__, fields, bases=(cls,), frozen=True)


def _leaves(section, path=()):
    for key, value in section.items():
        if isinstance(value, dict) and key != "calibration":
            yield from _leaves(value, (*path, key))
        elif key != "calibration":
            yield (*path, key), value


@pytest.fixture
def changed_defaults(monkeypatch):
    """Every stage's parameter defaults changed in code, where the stages and the configuration take them from."""
    import sys

    from pipeline import loop

    loop._resolve.cache_clear()
    for s in STAGES:
        original = s.params_type
        patched = _with_changed_defaults(original)
        for module in list(sys.modules.values()):
            if getattr(module, original.__name__, None) is original:
                monkeypatch.setattr(module, original.__name__, patched)
    loop._resolve.cache_clear()
    yield
    loop._resolve.cache_clear()


@pytest.mark.slow
def test_an_older_log_reruns_with_its_logged_parameters_whatever_the_defaults_in_code(run_cli, rendered_log, request):
    from pipeline.loop import effective_config

    before = effective_config({})
    request.getfixturevalue("changed_defaults")
    after = effective_config({})
    for name in NAMES:  # every parameter's default did change (so the configuration would carry today's otherwise)
        old, new = dict(_leaves(before[name])), dict(_leaves(after[name]))
        assert old.keys() == new.keys() and all(old[k] != new[k] for k in old), name
    for stage in ("extract", "track"):  # from extract: every stage; from track: the geometry-only loop's stages
        code, text, err = rerun(run_cli, rendered_log, stage)
        assert code == 0 and "no differences" in text, (stage, text[-2000:], err[-2000:])

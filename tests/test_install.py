"""Installing without ``-e``: the package list is complete, and a wheel in a fresh virtual environment runs the commands.

The wheel test builds the project's wheel, installs it (with its dependencies)
into a new virtual environment and runs ``microservo servo --geometry-only``
and ``microservo process`` on the sample recording from a folder outside the
source tree, so that nothing can be found next to the sources by accident.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_of_the_source_tree_is_listed():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for top in ("microservo", "pipeline", "calibration", "synth_images")
        for init in (ROOT / top).rglob("__init__.py")
    }
    assert set(config["packages"]) == on_disk | {"microservo_data"}
    assert config["package-dir"] == {"microservo_data": "data"}


def _run(*command, cwd, timeout=900):
    done = subprocess.run([str(c) for c in command], capture_output=True, text=True, cwd=cwd, timeout=timeout)
    assert done.returncode == 0, f"{' '.join(map(str, command))}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    return done


@pytest.mark.slow
def test_a_wheel_in_a_fresh_environment_runs_servo_and_process(tmp_path):
    wheels = tmp_path / "wheels"
    _run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", wheels, ROOT, cwd=tmp_path)
    (wheel,) = wheels.glob("microservo-*.whl")
    env = tmp_path / "env"
    venv.create(env, with_pip=True)
    python = env / "bin" / "python"
    _run(python, "-m", "pip", "install", "-q", wheel, cwd=tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    where = _run(python, "-c", "import microservo_data, pipeline; print(microservo_data.SCENARIOS_DIR); print(pipeline.__file__)", cwd=work)
    scenarios, package = where.stdout.split()
    assert Path(scenarios).is_relative_to(env) and Path(package).is_relative_to(env)  # the installed copies, not the sources
    microservo = env / "bin" / "microservo"
    servo = _run(microservo, "servo", "--geometry-only", "--duration", "2", "--quiet", cwd=work)
    assert "paper-sim.toml" in servo.stdout and (work / "run.mcap").is_file()
    named = _run(microservo, "servo", "--scenario", "paper-experiment", "--geometry-only", "--duration", "1", "--out", "exp.mcap",
                 "--quiet", cwd=work)
    assert "paper-experiment.toml" in named.stdout
    sample = Path(scenarios).parent / "sample-recording"
    process = _run(microservo, "process", sample, "--out", "sample.mcap", "--csv", "sample.csv", "--quiet", cwd=work)
    assert "/pose/raw a: ok 12" in process.stdout and "/pose/raw b: ok 12" in process.stdout
    assert len((work / "sample.csv").read_text().splitlines()) == 1 + 24  # header + 12 frames x 2 objects

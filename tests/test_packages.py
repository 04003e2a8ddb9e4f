"""Packages depend one way: microservo, microservo_data <- calibration <- synth_images <- pipeline (README, Development).

Read from the sources' import statements (``ast``), including imports inside
functions, so a late import cannot hide a dependency that points back.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: What each package may import of the project's packages besides itself (microservo_data is data/: the shipped
#: scenarios and recordings, a leaf like the base).
ALLOWED = {
    "microservo": set(),
    "microservo_data": set(),
    "calibration": {"microservo", "microservo_data"},
    "synth_images": {"microservo", "microservo_data", "calibration"},
}
FOLDER = {"microservo_data": "data"}
PROJECT = {"microservo", "calibration", "synth_images", "pipeline", "microservo_data"}


def _imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names & PROJECT


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_the_packages_below_it(package):
    found = {}
    for path in sorted((ROOT / FOLDER.get(package, package)).rglob("*.py")):
        bad = _imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            found[str(path.relative_to(ROOT))] = sorted(bad)
    assert found == {}, f"{package} imports packages above it: {found}"


def test_the_check_sees_a_late_import(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from pipeline.messages import PosesMessage\n    import synth_images\n")
    assert _imported_packages(module) == {"pipeline", "synth_images"}


def test_the_collision_detector_imports_nothing_of_the_pipeline_around_it():
    # pipeline.messages records the detector's reports, so the detector must not import the messages (or the loop)
    found = {}
    for path in sorted((ROOT / "pipeline" / "collision").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        modules = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level == 0 and n.module}
        modules |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        bad = sorted(m for m in modules if m.startswith("pipeline") and not m.startswith("pipeline.collision"))
        if bad:
            found[str(path.relative_to(ROOT))] = bad
    assert found == {}

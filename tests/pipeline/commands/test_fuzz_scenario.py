"""Fuzzing scenario files (TOML) handed to ``render`` and ``servo``: any value at any key, unknown keys, damaged bytes.

A mutated scenario is either run (exit 0) or refused with one line naming
the file (exit 2); never a traceback.  The values are drawn from small ones
of every TOML type, so a valid mutation still renders in a second or two.
"""

import json
import math
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .fuzzing import bit_flipped, outcome, random_bytes, truncated

ROOT = Path(__file__).resolve().parents[3]
SCENARIOS = ROOT / "data" / "scenarios"
FUZZ = settings(max_examples=80, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SMALL = st.one_of(
    st.sampled_from([0, 1, 2, -1, 3, 0.0, 0.5, -0.5, 1e-300, float("nan"), float("inf"), -float("inf"), True, False]),
    st.text(max_size=6),
)
VALUE = st.recursive(SMALL, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(["a", "b", "t_s", "x"]), inner, max_size=2),
                     max_leaves=5)


def toml_value(v) -> str:
    """``v`` as a TOML value (inline tables for dicts)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(toml_value, v)) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_text(doc: dict) -> str:
    """The scenario document back as TOML: each top-level table a ``[section]`` of key = value lines."""
    lines = []
    for section, table in doc.items():
        if not isinstance(table, dict):
            lines.insert(0, f"{json.dumps(section)} = {toml_value(table)}")
            continue
        lines.append(f"[{json.dumps(section)}]")
        lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def leaves(doc, prefix=()):
    """Every key path of the document, tables and values."""
    for k, v in doc.items() if isinstance(doc, dict) else enumerate(doc):
        yield (*prefix, k)
        if isinstance(v, (dict, list)):
            yield from leaves(v, (*prefix, k))


def mutated(doc: dict, data) -> dict:
    """``doc`` with one of: a number scaled, a value replaced, a key deleted, an unknown key added (drawn by hypothesis' ``data``)."""
    paths = list(leaves(doc))
    path = data.draw(st.sampled_from(paths))
    *parents, last = path
    node = doc
    for k in parents:
        node = node[k]
    how = data.draw(st.sampled_from(["replace", "delete", "add", "scale"]))
    value = node[last]
    if how == "scale" and isinstance(value, (int, float)) and not isinstance(value, bool):  # a plausible other value: still runs
        factor = data.draw(st.sampled_from([0.5, 0.9, 1.1, 2.0]))
        node[last] = type(value)(round(value * factor)) if isinstance(value, int) else value * factor
    elif how in ("replace", "scale"):
        node[last] = data.draw(VALUE)
    elif how == "delete":
        del node[last]
    elif isinstance(node, dict):
        node[data.draw(st.sampled_from(["extra", "seed", "t_s", "diameter_um"]))] = data.draw(VALUE)
    else:
        node.append(data.draw(VALUE))
    return doc


def scenario_file(folder: Path, name: str, data) -> Path:
    doc = tomllib.loads((SCENARIOS / name).read_text())
    for _ in range(data.draw(st.integers(1, 3))):
        doc = mutated(doc, data)
    path = folder / "mutated.toml"
    path.write_text(toml_text(doc))
    return path


def servo_and_render(run_cli, path: Path, kind: str, commands=("servo", "render")) -> None:
    """``servo --geometry-only`` (0.1 s) and ``render`` of the scenario ``path``, through the oracle."""
    tmp = path.parent
    argv = {"servo": ("servo", "--scenario", path, "--geometry-only", "--duration", "0.1", "--out", tmp / "run.mcap"),
            "render": ("render", path, "--out", tmp / "rec")}
    for command in commands:
        outcome(command, kind, run_cli(*argv[command], "--quiet"), path.name)


@pytest.mark.slow
@FUZZ
@given(data=st.data(), command=st.sampled_from(["servo", "render"]))
def test_any_scenario_values(run_cli, data, command):
    with tempfile.TemporaryDirectory() as tmp:
        path = scenario_file(Path(tmp), {"servo": "paper-sim.toml", "render": "sample.toml"}[command], data)
        servo_and_render(run_cli, path, "scenario values", (command,))


@pytest.mark.slow
@settings(max_examples=30, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), how=st.sampled_from(["truncate", "flip", "random bytes", "not utf-8", "nested", "zero bytes"]),
       command=st.sampled_from(["servo", "render"]))
def test_any_scenario_bytes(run_cli, seed, how, command):
    rng = np.random.default_rng(seed)
    # render: the small sample (a flip in a comment leaves paper-sim's 3000 full-size frames to render)
    data = (SCENARIOS / {"servo": "paper-sim.toml", "render": "sample.toml"}[command]).read_bytes()
    data = {"truncate": lambda: truncated(data, rng), "flip": lambda: bit_flipped(data, rng, flips=3), "random bytes": lambda: random_bytes(rng),
            "not utf-8": lambda: data.replace(b"[scenario]", b"[sc\xe9nario]"), "nested": lambda: b"x = " + b"[" * 100_000,
            "zero bytes": lambda: b""}[how]()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mutated.toml"
        path.write_bytes(data)
        servo_and_render(run_cli, path, f"scenario bytes: {how}", (command,))

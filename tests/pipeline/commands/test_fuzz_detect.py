"""Fuzzing the pair file handed to ``detect``: any JSON at any key, damaged bytes; flags over a bad file."""

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .fuzzing import bit_flipped, outcome, random_bytes, set_at, truncated

PAIR = {"a": {"end_center_um": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, -1.0], "diameter_um": 4000.0},
        "b": {"end_center_um": [3000.0, 0.0, 500.0], "axis": [0.0, 0.0, 1.0], "diameter_um": 5000.0}}
FUZZ = settings(max_examples=200, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=8)
WHERE = ["a", "b", "a.end_center_um", "b.axis", "a.diameter_um", "b.end_center_um.1", "a.axis.2", "b.diameter_um", "."]


def detect(run_cli, doc_bytes: bytes, kind: str, *flags) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pair.json"
        path.write_bytes(doc_bytes)
        code, out, err = run_cli("detect", path, *flags)
        outcome("detect", kind, (code, out, err), "pair.json")
        if code == 0:
            assert set(json.loads(out)) >= {"contact", "clearance_um"}
        return code


@pytest.mark.slow
@FUZZ
@given(where=st.sampled_from(WHERE), value=JSON | st.sampled_from([0, -1.0, 1e-300, 1e300, 2**80, float("nan"), [1, 2], [0, 0, 0]]),
       delete=st.booleans())
def test_any_pair_json(run_cli, where, value, delete):
    doc = set_at(json.loads(json.dumps(PAIR)), where, value, delete)
    detect(run_cli, json.dumps(doc).encode(), "pair values")


@pytest.mark.slow
@FUZZ
@given(seed=st.integers(0, 2**32 - 1), how=st.sampled_from(["truncate", "flip", "random bytes", "not utf-8", "nested", "zero bytes"]))
def test_any_pair_bytes(run_cli, seed, how):
    rng = np.random.default_rng(seed)
    data = json.dumps(PAIR).encode()
    data = {"truncate": lambda: truncated(data, rng), "flip": lambda: bit_flipped(data, rng), "random bytes": lambda: random_bytes(rng),
            "not utf-8": lambda: data.replace(b'"a"', b'"\xe9"'), "nested": lambda: b"[" * 100_000, "zero bytes": lambda: b""}[how]()
    detect(run_cli, data, f"pair bytes: {how}")


def test_flags_complete_a_pair_file_and_a_bad_value_names_it(run_cli):
    doc = json.loads(json.dumps(PAIR))
    del doc["b"]["axis"]
    assert detect(run_cli, json.dumps(doc).encode(), "pair values", "--b-axis", "0", "0", "1") == 0
    doc["a"]["diameter_um"] = -4
    assert detect(run_cli, json.dumps(doc).encode(), "pair values", "--b-axis", "0", "0", "1") == 2

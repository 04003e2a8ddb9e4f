"""calibration.json: the exact format, round trips and errors that name the key."""

import copy
import json

import numpy as np
import pytest

from calibration import RigErrors, load_calibration, rig_calibration, save_calibration
from microservo.errors import CalibrationError


def _doc():
    s = 1 / 3.45
    return {
        "units": "um",
        "cameras": {
            "i": {"jacobian_px_per_um": [[s, 0, 0], [0, 0, -s]], "origin_px": [1223.5, 1023.5], "image_size_px": [2448, 2048]},
            "j": {"jacobian_px_per_um": [[0, s, 0], [0, 0, -s]], "origin_px": [1223.5, 1023.5], "image_size_px": [2448, 2050]},
        },
    }


def test_save_then_load_is_bit_exact(tmp_path):
    cal = rig_calibration(1.0, errors=RigErrors(0.7, 0.003, 0.002, 0.004), seed=9)
    path = tmp_path / "calibration.json"
    save_calibration(cal, path)
    back = load_calibration(path)
    for name in ("i", "j"):
        a, b = cal.cameras[name], back.cameras[name]
        assert np.array_equal(a.jacobian_px_per_um, b.jacobian_px_per_um)  # shortest round-trip repr
        assert np.array_equal(a.origin_px, b.origin_px)
        assert a.image_size_px == b.image_size_px
    # the written document has exactly DESIGN.md's keys
    doc = json.loads(path.read_text())
    assert set(doc) == {"units", "cameras"} and set(doc["cameras"]) == {"i", "j"}
    assert set(doc["cameras"]["i"]) == {"jacobian_px_per_um", "origin_px", "image_size_px"}


def test_loads_the_design_example(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(_doc()))
    cal = load_calibration(path)
    assert cal.j.image_size_px == (2448, 2050)  # the paper's camera i is 2448 x 2050: sizes are per camera
    assert cal.i.jacobian_px_per_um[1, 2] == pytest.approx(-1 / 3.45)


def _edit(doc, dotted, value):
    *parents, last = dotted.split(".")
    node = doc
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value


@pytest.mark.parametrize(
    "dotted, value, message",
    [
        ("units", KeyError, "missing key 'units'"),
        ("units", "mm", 'units: expected "um", got \'mm\''),
        ("cameras", KeyError, "cameras: expected an object"),
        ("cameras.j", KeyError, "missing key 'cameras.j'"),
        ("cameras.i.origin_px", KeyError, "missing key 'cameras.i.origin_px'"),
        ("cameras.i.jacobian_px_per_um", [[1, 0, 0]], r"cameras.i.jacobian_px_per_um: expected shape \(2, 3\), got shape \(1, 3\)"),
        ("cameras.j.origin_px", [1, 2, 3], r"cameras.j.origin_px: expected shape \(2,\), got shape \(3,\)"),
        ("cameras.j.origin_px", [float("nan"), 2], "cameras.j.origin_px: expected finite numbers, got nan"),
        ("cameras.i.image_size_px", [2448], "cameras.i.image_size_px: expected two integers"),
        ("cameras.j.jacobian_px_per_um", [[0.29, 0, 0], [0, 0, -0.29]], "cameras: the two cameras cannot recover 3-D"),
        # the rows' cross product overflowed: a NaN viewing direction, and process ended with "SVD did not converge"
        ("cameras.j.jacobian_px_per_um", [[0, 1e300, 0], [0, 0, -1e300]], "cameras.j.jacobian_px_per_um: expected entries whose products are finite"),
    ],
)
def test_bad_files_name_the_file_and_key(tmp_path, dotted, value, message):
    doc = copy.deepcopy(_doc())
    _edit(doc, dotted, value)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))  # json writes NaN as the literal NaN, which Python's reader accepts
    with pytest.raises(CalibrationError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_not_json(tmp_path):
    path = tmp_path / "c.json"
    path.write_text("{units: um")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(path)


def test_not_utf8_and_nested_too_deeply(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_bytes(b'{"units": "\xcf"}')
    with pytest.raises(CalibrationError, match=r"calibration.json: expected UTF-8 JSON text, found byte 0xcf at offset 11"):
        load_calibration(path)
    path.write_text("[" * 100_000)
    with pytest.raises(CalibrationError, match=r"calibration.json: expected a calibration document, found JSON nested too deeply"):
        load_calibration(path)

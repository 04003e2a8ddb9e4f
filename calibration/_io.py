"""Reading and writing ``calibration.json``.

The format (DESIGN.md)::

    {"units": "um",
     "cameras": {"i": {"jacobian_px_per_um": [[..3..], [..3..]], "origin_px": [u0, v0], "image_size_px": [W, H]},
                 "j": {...}}}

Numbers are written with Python's shortest round-trip repr, so
save-then-load gives back the same floats bit for bit.  Keys other than
these are ignored on loading and not written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from calibration._camera import Calibration, Camera
from microservo._validation import parse_text_file
from microservo.errors import CalibrationError

__all__ = ["load_calibration", "save_calibration", "calibration_from_dict", "calibration_to_dict"]

_CAMERA_KEYS = ("jacobian_px_per_um", "origin_px", "image_size_px")


def calibration_to_dict(calibration: Calibration) -> dict:
    """The JSON document of a calibration, as plain Python lists and numbers."""
    return {
        "units": "um",
        "cameras": {
            name: {
                "jacobian_px_per_um": cam.jacobian_px_per_um.tolist(),
                "origin_px": cam.origin_px.tolist(),
                "image_size_px": list(cam.image_size_px),
            }
            for name, cam in calibration.cameras.items()
        },
    }


def calibration_from_dict(doc, source: str = "calibration") -> Calibration:
    """Build a :class:`Calibration` from its JSON document.

    Parameters
    ----------
    doc : dict
        The parsed JSON.
    source : str
        Prefix of error messages (the file name).

    Raises
    ------
    CalibrationError
        (a ``ValueError``) naming the key and what was found: a missing key,
        a wrong shape, a non-finite number, units other than ``"um"``, or a
        pair of cameras that cannot recover 3-D.
    """
    if not isinstance(doc, dict):
        raise CalibrationError(f"{source}: expected a JSON object at the top level, got {type(doc).__name__}")
    if "units" not in doc:
        raise CalibrationError(f"{source}: missing key 'units' (expected \"um\")")
    if doc["units"] != "um":
        raise CalibrationError(f"{source}: units: expected \"um\", got {doc['units']!r}")
    cams = doc.get("cameras")
    if not isinstance(cams, dict):
        found = "nothing" if cams is None else type(cams).__name__
        raise CalibrationError(f"{source}: cameras: expected an object with cameras 'i' and 'j', got {found}")
    built = {}
    for name in ("i", "j"):
        key = f"cameras.{name}"
        cam = cams.get(name)
        if not isinstance(cam, dict):
            raise CalibrationError(f"{source}: missing key '{key}'" if cam is None else f"{source}: {key}: expected an object, got {cam!r}")
        for k in _CAMERA_KEYS:
            if k not in cam:
                raise CalibrationError(f"{source}: missing key '{key}.{k}'")
        try:
            built[name] = Camera(cam["jacobian_px_per_um"], cam["origin_px"], cam["image_size_px"])
        except ValueError as exc:
            raise CalibrationError(f"{source}: {key}.{exc}") from None
    try:
        return Calibration(built["i"], built["j"])  # checks the pair (check_stereo_pair)
    except ValueError as exc:
        raise CalibrationError(f"{source}: {exc}") from None


def load_calibration(path) -> Calibration:
    """Read ``calibration.json``.

    Raises
    ------
    CalibrationError
        If the file is not JSON or its content is invalid (the message names
        the file and the key).
    OSError
        If the file cannot be read.
    """
    path = Path(path)
    try:
        doc = parse_text_file(path, json.loads, "JSON", "a calibration document", CalibrationError)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not valid JSON: {exc}") from None
    return calibration_from_dict(doc, str(path))


def save_calibration(calibration: Calibration, path) -> None:
    """Write ``calibration.json`` (atomically: a temporary file renamed over the target)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(calibration_to_dict(calibration), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)

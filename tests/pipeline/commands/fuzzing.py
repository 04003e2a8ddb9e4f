"""The fuzz tests' oracle and seeded mutations of the files a user hands over.

:func:`outcome` is the oracle every fuzzed command run goes through: exit 0,
or exit 2 with one line on stderr that starts ``microservo COMMAND: error:``
and names the file (any of ``names``); never a traceback (in process an
uncaught exception fails the test by itself).  Each call is counted by
command and input class in :data:`TRIED`; the package's conftest prints the
table at the end of the session (docs/reliability.md quotes it).
"""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import tifffile

#: (command, input class, outcome "exit 0" / "exit 2") -> runs.
TRIED: Counter = Counter()


def outcome(command: str, kind: str, result, *names, also: tuple = ()) -> int:
    """Check one run ``(code, out, err)`` of ``microservo COMMAND`` and count it; returns the exit code.

    ``also``: exit codes the command gives on purpose besides 0 and 2 (``replay --diff``'s 1); ``COMMAND`` may carry its mode (``replay --step``).
    """
    code, out, err = result
    assert "Traceback" not in err and "Traceback" not in out, err
    TRIED[(command, kind, f"exit {code}")] += 1
    if code == 0 or code in also:
        return code
    assert code == 2, f"exit code {code}: {err}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and lines[-1].startswith(f"microservo {command.split()[0]}: error: "), err
    assert sum(": error: " in line for line in lines) == 1, err
    assert any(str(n) in lines[-1] for n in names), f"the error does not name any of {[str(n) for n in names]}: {lines[-1]}"
    return 2


def truncated(data: bytes, rng: np.random.Generator) -> bytes:
    """``data`` cut at a random length (0 <= length < len)."""
    return data[: int(rng.integers(0, max(len(data), 1)))]


def bit_flipped(data: bytes, rng: np.random.Generator, flips: int = 1, start: int = 0, end: int | None = None) -> bytes:
    """``data`` with ``flips`` random bits inverted in ``[start, end)``."""
    out = bytearray(data)
    end = len(out) if end is None else end
    for _ in range(flips):
        at = int(rng.integers(start, end))
        out[at] ^= 1 << int(rng.integers(0, 8))
    return bytes(out)


def random_bytes(rng: np.random.Generator, n: int = 300) -> bytes:
    return rng.integers(0, 256, int(rng.integers(1, n)), dtype=np.uint8).tobytes()


def set_at(doc, dotted: str, value=None, delete: bool = False):
    """``doc`` (a parsed JSON document) with the value at ``dotted`` (``"cameras.i.origin_px.1"``, ``"."`` the whole) replaced or deleted."""
    if dotted == ".":
        return value
    *parents, last = dotted.split(".")
    node = doc
    for key in parents:
        node = node[int(key) if isinstance(node, list) else key]
    key = int(last) if isinstance(node, list) else last
    if delete:
        del node[key]
    else:
        node[key] = value
    return doc


IMAGE_DAMAGE = ["zero bytes", "truncated", "bit flips", "random bytes", "wrong size", "16-bit", "colour", "float32 TIFF", "int32 TIFF",
                "2 pages", "1x1", "JPEG named .png", "directory"]
# decoded and used: OpenCV converts these to grey 8/16-bit of the right size (of a multi-page TIFF, its first page)
USABLE = {"16-bit", "colour", "JPEG named .png", "2 pages"}


def damage_image(path: Path, how: str, rng: np.random.Generator) -> None:
    """Replace the image file ``path`` by a damaged one."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    data = path.read_bytes()
    if how == "zero bytes":
        path.write_bytes(b"")
    elif how == "truncated":
        path.write_bytes(truncated(data, rng))
    elif how == "bit flips":
        path.write_bytes(bit_flipped(data, rng, flips=int(rng.integers(1, 20))))
    elif how == "random bytes":
        path.write_bytes(random_bytes(rng, 5000))
    elif how == "wrong size":
        cv2.imwrite(str(path), cv2.resize(image, (image.shape[1] // 2, image.shape[0])))
    elif how == "16-bit":
        cv2.imwrite(str(path), image.astype(np.uint16) * 257)
    elif how == "colour":
        cv2.imwrite(str(path), np.dstack([image] * 3))
    elif how == "JPEG named .png":
        path.write_bytes(cv2.imencode(".jpg", image)[1].tobytes())
    elif how == "float32 TIFF":
        buf = io.BytesIO()
        tifffile.imwrite(buf, image.astype(np.float32) / 255)
        path.write_bytes(buf.getvalue())
    elif how == "int32 TIFF":
        buf = io.BytesIO()
        tifffile.imwrite(buf, image.astype(np.int32))
        path.write_bytes(buf.getvalue())
    elif how == "2 pages":
        buf = io.BytesIO()
        tifffile.imwrite(buf, np.stack([image, image]))
        path.write_bytes(buf.getvalue())
    elif how == "1x1":
        cv2.imwrite(str(path), image[:1, :1])
    elif how == "directory":
        path.unlink()
        path.mkdir()
    else:
        raise ValueError(how)

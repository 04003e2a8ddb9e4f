"""Argument validation shared by every package, and the read-only array copies that validated records hold.

Each helper takes the value and the *name of the argument* and raises
:class:`ValueError` whose message names the argument and says what was
expected and what was found, in the style of pytransform3d's ``check_*``
functions.  They return the value converted to a float64 ``ndarray`` (or a
float), so callers write ``p_um = check_vector(p_um, "end_center_um")``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "check_array",
    "check_finite_scalar",
    "check_nonnegative",
    "check_positive",
    "check_unit_vector",
    "check_vector",
    "check_vectors",
    "parse_text_file",
    "readonly",
]


_FLOAT64 = np.dtype(np.float64)


def check_array(value, name: str, shape: tuple) -> np.ndarray:
    """Return ``value`` as a finite float64 array of the given shape.

    Parameters
    ----------
    value : array_like
    name : str
        Name of the argument, used in the error message.
    shape : tuple of int or None
        Expected shape; ``None`` in a position accepts any length there.

    Raises
    ------
    ValueError
        If the shape differs or an element is NaN or infinite.
    """
    if type(value) is np.ndarray and (value.dtype is _FLOAT64 or value.dtype == np.float64):
        arr = value
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: expected numbers of shape {_fmt(shape)}, got {value!r}") from exc
    if arr.shape != shape and (arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape))):
        raise ValueError(f"{name}: expected shape {_fmt(shape)}, got shape {arr.shape}")
    if arr.ndim == 1 and arr.size <= 16:
        # a finite sum means every element is finite (a NaN or an infinity makes it NaN or infinite); else look at each
        total = sum(arr.tolist())
        finite = total - total == 0.0 or all(map(math.isfinite, arr.tolist()))
    else:
        finite = np.isfinite(arr).all()
    if not finite:
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}: expected finite numbers, got {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr


def check_vector(value, name: str, size: int = 3) -> np.ndarray:
    """Return a finite float64 vector of length ``size``."""
    return check_array(value, name, (size,))


def check_vectors(value, name: str, size: int = 3) -> np.ndarray:
    """Return a finite float64 array of shape (N, size); a single vector becomes (1, size)."""
    arr = np.asarray(value, dtype=np.float64) if not isinstance(value, np.ndarray) else value
    if np.ndim(arr) == 1:
        arr = np.reshape(arr, (1, -1))
    return check_array(arr, name, (None, size))


def check_unit_vector(value, name: str) -> np.ndarray:
    """Return ``value`` normalised to unit length.

    Raises
    ------
    ValueError
        If the vector is not finite or its norm is zero (not above 1e-300,
        the smallest a direction is recovered from).
    """
    v = check_vector(value, name)
    norm = math.sqrt(v.dot(v))  # np.linalg.norm of a vector: the same dot, without its dispatch
    if not norm > 1e-300:
        raise ValueError(f"{name}: expected a non-zero direction, got {v.tolist()}")
    return v / norm


def check_finite_scalar(value, name: str) -> float:
    """Return ``value`` as a finite float."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name}: expected a finite number, got {x}")
    return x


def check_positive(value, name: str) -> float:
    """Return ``value`` as a finite float > 0."""
    x = check_finite_scalar(value, name)
    if not x > 0:
        raise ValueError(f"{name}: expected a number > 0, got {x}")
    return x


def check_nonnegative(value, name: str) -> float:
    """Return ``value`` as a finite float >= 0."""
    x = check_finite_scalar(value, name)
    if not x >= 0:
        raise ValueError(f"{name}: expected a number >= 0, got {x}")
    return x


def parse_text_file(path, parse, kind: str, expected: str, error: type[Exception]):
    """``parse(text)`` of the UTF-8 text file ``path``: a file a user hands over (JSON, TOML), read without a traceback.

    Parameters
    ----------
    path : path
    parse : callable
        ``json.loads``, ``tomllib.loads``: its own syntax errors pass through for the caller to word.
    kind : str
        The format's name in the messages (``"JSON"``).
    expected : str
        What the file should hold (``"a calibration document"``).
    error : type
        The error class raised (it takes the message).

    Raises
    ------
    error
        ``PATH: expected UTF-8 JSON text, found byte 0xe9 at offset 12``, or the
        document nested too deeply for the parser (``[[[[...``).
    OSError
        If the file cannot be read.
    """
    with open(path, "rb") as f:
        raw = f.read()
    try:
        return parse(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(f"{path}: expected UTF-8 {kind} text, found byte {raw[exc.start]:#04x} at offset {exc.start}") from None
    except RecursionError:
        raise error(f"{path}: expected {expected}, found {kind} nested too deeply to read") from None


def readonly(value) -> np.ndarray:
    """A read-only float64 copy of ``value``, for the arrays that frozen records hold."""
    arr = np.array(value, dtype=np.float64, copy=True)
    arr.flags.writeable = False
    return arr


def _fmt(shape: tuple) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"

"""The fuzz tests' oracle and seeded mutations of the files a user hands over.

:func:`outcome` is the oracle every fuzzed command run goes through: exit 0,
or exit 2 with one line on stderr that starts ``microservo COMMAND: error:``
and names the file (any of ``names``); never a traceback (in process an
uncaught exception fails the test by itself).  Each call is counted by
command and input class in :data:`TRIED`; the package's conftest prints the
table at the end of the session (docs/reliability.md quotes it).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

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

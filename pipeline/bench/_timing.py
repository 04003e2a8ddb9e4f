"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence

__all__ = ["QUIET_CANNY_MS", "interleaved_medians", "median_seconds", "print_table", "scaled_target", "yardstick_ms"]

#: The yardstick on the quiet machine for which the targets' absolute figures are stated (ms).
QUIET_CANNY_MS = 5.0


def median_seconds(fn: Callable[[], object], *, repeat: int = 7, number: int = 1, warmup: int = 1) -> float:
    """Median wall time of one call of ``fn`` in seconds.

    ``fn`` is called ``warmup`` times untimed, then ``repeat`` batches of
    ``number`` calls are timed with :func:`time.perf_counter`; the result is the
    median batch time divided by ``number``.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def interleaved_medians(fns: Sequence[Callable[[], object]], *, repeat: int = 7, warmup: int = 1) -> list[float]:
    """Median wall time in seconds of one call of each of ``fns``, timed in turn.

    Each is called ``warmup`` times untimed, then ``repeat`` rounds call each
    once, timed with :func:`time.perf_counter`: load that comes and goes over
    the run falls on every row alike, where :func:`median_seconds` of one row
    after another lets it favour some rows.
    """
    for fn in fns:
        for _ in range(warmup):
            fn()
    samples: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, times in zip(fns, samples):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return [statistics.median(times) for times in samples]


def print_table(title: str, header: list[str], rows: list[list[object]]) -> None:
    """Print a plain-text table with right-aligned columns."""
    cells = [header] + [[_cell(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]
    print(title)
    for k, row in enumerate(cells):
        print("  " + "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            print("  " + "  ".join("-" * w for w in widths))


def scaled_target(target: float, canny_ms: float, *, rate: bool) -> float:
    """A target stated for a :data:`QUIET_CANNY_MS` yardstick, scaled to this run's ``canny_ms``.

    A rate (``rate=True``: steps/s, pairs/s, MB/s) scales by ``QUIET_CANNY_MS / canny_ms``, a time by its inverse.
    """
    factor = QUIET_CANNY_MS / canny_ms
    return target * factor if rate else target / factor


def _cell(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return str(value)


def yardstick_ms(repeat: int = 7) -> float:
    """The same-run yardstick: median ms of ``cv2.Canny(image, 50, 150)`` of both frames of a 2448x2048 pair.

    The pair is frame 0 of ``data/scenarios/clean.toml``, rendered here.
    """
    import cv2

    from pipeline import SCENARIOS_DIR
    from synth_images import load_scenario, render_pair

    sc = load_scenario(SCENARIOS_DIR / "clean.toml")
    scene, _ = sc.scene(0)
    pair = render_pair(scene, sc.frame_rng(0, "noise"))
    return 1e3 * median_seconds(lambda: (cv2.Canny(pair.image_i, 50, 150), cv2.Canny(pair.image_j, 50, 150)), repeat=repeat)

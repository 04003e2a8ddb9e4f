"""``microservo bench servo``: the closed loop's speed, every stage logged, against the camera rate."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from pipeline import SCENARIOS_DIR

HELP = "servo loop speed: geometry-only steps/s and the full rendered loop's rate against the paper's 50 Hz"

#: Geometry-only steps per second at a QUIET_CANNY_MS yardstick (the rendered loop's target: the scenario's frame rate).
TARGET_GEOMETRY_STEPS_S = 2000.0

_DEFAULT = [str(SCENARIOS_DIR / "paper-sim.toml"), str(SCENARIOS_DIR / "paper-experiment.toml")]


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", nargs="+", default=_DEFAULT, help="servo scenarios (default: both paper scenarios)")
    parser.add_argument("--geometry-steps", type=int, default=3000, help="steps of the geometry-only loop (default 3000)")
    parser.add_argument("--rendered-steps", type=int, default=None,
                        help="steps of the rendered loop (default: the scenario's whole run, 3000 for paper-sim; 0 skips it)")


def run(args) -> int:
    from pipeline.bench._timing import QUIET_CANNY_MS, print_table, scaled_target, yardstick_ms
    from pipeline.servo import load_servo_scenario, run_servo

    for name in ("geometry_steps", "rendered_steps"):
        if getattr(args, name) is not None and (getattr(args, name) < 0 or getattr(args, name) == 1):
            raise ValueError(f"--{name.replace('_', '-')}: expected 0 or a count >= 2 (the rate is the steps' after the "
                             f"first), got {getattr(args, name)}")
    canny_ms = yardstick_ms()
    rows = []
    breakdown = {}
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.scenario:
            scenario, render = load_servo_scenario(path)
            for label, steps, rendered in (("geometry-only", args.geometry_steps, False), ("rendered", args.rendered_steps, True)):
                if steps == 0:
                    continue
                # the whole run by default: its approach, contacts and convergence load the loop unlike its first seconds
                sc = scenario if steps is None else dataclasses.replace(scenario, duration_s=steps * scenario.dt_s)
                times: dict[str, float] = {}
                summary = run_servo(sc, Path(tmp) / "bench.mcap", render=render if rendered else None, overwrite=True,
                                    progress=True, timings=times)
                # the camera's rate is the loop's once it runs: the first step (a first detection over both full
                # frames, the compiled kernels loaded) is shown apart
                rate = (summary.steps - 1) / (summary.wall_s - summary.first_step_s)
                target = TARGET_GEOMETRY_STEPS_S if not rendered else 1.0 / scenario.dt_s
                scaled = scaled_target(target, canny_ms, rate=True)
                name = f"{Path(path).stem}, {label}"
                rows.append([name, summary.steps, summary.first_step_s * 1e3, rate, target, scaled, rate / scaled,
                             "met" if rate >= scaled else "NOT MET"])
                breakdown[name] = {k: v / summary.steps * 1e6 for k, v in times.items()}
    print_table(
        "servo loop: steps per second with every stage logged (peer: the target rate; rendered: the paper's 50 Hz)",
        ["loop", "steps", "first step ms", "steps/s", f"target at {QUIET_CANNY_MS:g} ms", "target scaled", "ratio", ""],
        rows,
    )
    print(f"steps/s: the steps after the first; target scaled: the target times {QUIET_CANNY_MS:g} ms / this run's yardstick")
    for label, parts in breakdown.items():
        print_table(
            f"{label}: mean time per step (the first included)",
            ["part", "µs/step"],
            [[("source (render)" if "rendered" in label and k == "source" else "log (sink)" if k == "sink" else k), v]
             for k, v in sorted(parts.items(), key=lambda kv: -kv[1])],
        )
    print("images are logged every `image_every` steps of the scenario (25: 2 Hz), every other output at every step")
    print(f"yardstick: cv2.Canny(50, 150) of both frames of a 2448x2048 pair, median {canny_ms:.2f} ms")
    return 0

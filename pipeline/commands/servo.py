"""``microservo servo``: drive b to its goal beside a on the synthetic stage, with everything logged.

The images come from the renderer, or, when the scenario has a ``[source]``
table, from a frame source (:mod:`pipeline.sources`) — a recording
(``path``, relative to the scenario, with ``cam_i``/``cam_j`` or
``topic_i``/``topic_j`` and ``fps`` as ``process`` takes them) or live
cameras (``capture_i``/``capture_j``: a device index, a stream URL or a
video file).  The stage stays the synthetic one.
"""

from __future__ import annotations

from pipeline import SCENARIOS_DIR

HELP = "run the detach-aware servo loop on a synthetic stage (default: the paper's simulation) and log it"

#: The scenario run without --scenario.
DEFAULT_SCENARIO = SCENARIOS_DIR / "paper-sim.toml"
DEFAULT_OUT = "run.mcap"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", metavar="FILE", default=str(DEFAULT_SCENARIO),
                        help="servo scenario: a TOML file or a shipped scenario's name (default: paper-sim)")
    parser.add_argument("--mode", choices=("detach", "avoid", "naive"), help="controller mode (default: the scenario's)")
    parser.add_argument("--out", metavar="RUN.mcap", default=DEFAULT_OUT, help=f"the run log (default: {DEFAULT_OUT}, replaced)")
    parser.add_argument("--force", action="store_true", help="replace an existing --out file other than the default")
    parser.add_argument("--geometry-only", action="store_true", help="skip rendering and extraction: noisy poses from the truth")
    parser.add_argument("--duration", type=float, metavar="SEC", help="run this long instead of the scenario's duration")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


#: The keys of a servo scenario's ``[source]`` table, which :func:`scenario_source` takes.
SOURCE_KEYS = ("path", "cam_i", "cam_j", "topic_i", "topic_j", "fps", "capture_i", "capture_j")


def scenario_source(render):
    """The frame source a servo scenario's ``[source]`` table names (None without one)."""
    from microservo.errors import ScenarioError
    from pipeline.sources import CaptureSource, open_source
    from synth_images import ScenarioTable

    if "source" not in render.tables:
        return None
    t = ScenarioTable(render.tables["source"].data, "source", str(render.path), SOURCE_KEYS)
    base = render.path.parent
    captures = [t.raw(k, "a device index, a stream URL or a video file", required=False) for k in ("capture_i", "capture_j")]
    if any(c is not None for c in captures):
        if any(isinstance(c, bool) or not isinstance(c, (int, str)) for c in captures) or t.has("path"):
            raise t.error("source.capture_i/capture_j", "both cameras as a device index or a URL/file (and no path)", captures)
        targets = [c if isinstance(c, int) or "://" in c else str(base / c) for c in captures]
        return CaptureSource(*targets, calibration=render.calibration)
    names = {k: t.string(k, required=False) for k in ("cam_i", "cam_j", "topic_i", "topic_j")}
    try:
        return open_source(base / t.string("path"), **names, fps=t.number("fps", lo=0.0, lo_open=True, required=False),
                           calibration=render.calibration)
    except ValueError as exc:
        raise ScenarioError(f"{render.path}: [source]: {exc}") from None


def run(args) -> int:
    import dataclasses
    import json
    import sys

    from calibration import calibration_to_dict
    from microservo.errors import RunInterrupted
    from pipeline.servo import load_servo_scenario, run_servo

    scenario, render = load_servo_scenario(args.scenario)
    if args.mode:
        scenario = dataclasses.replace(scenario, control=dataclasses.replace(scenario.control, mode=args.mode))
    if args.duration is not None:
        if not args.duration > 0:
            raise ValueError(f"--duration: expected seconds > 0, got {args.duration}")
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    overwrite = args.force or args.out == DEFAULT_OUT
    calibration = calibration_to_dict(render.calibration)
    attachments = {"scenario.toml": render.path.read_bytes(), "calibration.json": json.dumps(calibration, indent=2).encode()}
    frames = None if args.geometry_only else scenario_source(render)
    mode = "geometry-only" if args.geometry_only else "rendered" if frames is None else "frame source"
    print(f"servo: {render.path.name}, mode {scenario.control.mode}, {mode}, {scenario.steps} steps of {scenario.dt_s:g} s -> {args.out}")
    if frames is not None:
        for line in frames.describe().lines():
            print(f"  {line}")
    try:
        summary = run_servo(
            scenario, args.out,
            render=None if args.geometry_only or frames is not None else render, frames=frames,
            config_extra={"scenario": str(args.scenario), "loop": mode},
            calibration=calibration, attachments=attachments, overwrite=overwrite, progress=not args.quiet,
        )
    except RunInterrupted as exc:
        print(f"servo: interrupted ({exc}); the stage was stopped and {args.out} closed", file=sys.stderr)
        return 130
    finally:
        if frames is not None:
            frames.close()
    for line in summary.lines():
        print("  " + line)
    return 0

"""``microservo detect``: collision report of two cylinders, as JSON."""

from __future__ import annotations

import json
import sys

HELP = "detect collision between two cylinders (JSON file or flags) and print the report as JSON"


def add_arguments(parser) -> None:
    parser.add_argument(
        "pair",
        nargs="?",
        help='JSON file {"a": {"end_center_um": [x,y,z], "axis": [x,y,z], "diameter_um": D}, "b": {...}}; '
        "flags below override its fields",
    )
    for name in ("a", "b"):
        parser.add_argument(f"--{name}-center", nargs=3, type=float, metavar=("X", "Y", "Z"), help=f"{name}'s end-disk centre (µm)")
        parser.add_argument(f"--{name}-axis", nargs=3, type=float, metavar=("X", "Y", "Z"), help=f"{name}'s axis, from the disk into the body")
        parser.add_argument(f"--{name}-diameter", type=float, metavar="UM", help=f"{name}'s diameter (µm)")
    parser.add_argument("--paper-literal", action="store_true", help="report the paper's own contact decision and point")
    parser.add_argument("--plot", metavar="FILE.png", help="draw the projection plane as in the paper's Fig. 8")
    parser.add_argument("--indent", type=int, default=2, help="JSON indentation (default 2)")


def run(args) -> int:
    from microservo._validation import parse_text_file
    from microservo.errors import InputError
    from pipeline.collision import Cylinder, detect

    spec = {"a": {}, "b": {}}
    if args.pair:
        try:
            loaded = parse_text_file(args.pair, json.loads, "JSON", "a pair of cylinders", InputError)
        except json.JSONDecodeError as exc:
            raise InputError(f"{args.pair}: expected JSON, got a syntax error at line {exc.lineno}: {exc.msg}") from None
        if not isinstance(loaded, dict):
            raise InputError(f"{args.pair}: expected an object with keys 'a' and 'b', got {type(loaded).__name__}")
        for name in ("a", "b"):
            if not isinstance(loaded.get(name), dict):
                raise InputError(f"{args.pair}: expected key '{name}' holding an object, found {loaded.get(name)!r}")
            spec[name] = dict(loaded[name])
    flagged = {"a": False, "b": False}
    for name in ("a", "b"):
        for key, flag in (("end_center_um", "center"), ("axis", "axis"), ("diameter_um", "diameter")):
            value = getattr(args, f"{name}_{flag}")
            if value is not None:
                spec[name][key] = value
                flagged[name] = True
        missing = [k for k in ("end_center_um", "axis", "diameter_um") if k not in spec[name]]
        if missing:
            source = args.pair or "the flags"
            raise InputError(
                f"{source}: cylinder '{name}' lacks {', '.join(missing)} (give a JSON file or --{name}-center/--{name}-axis/--{name}-diameter)"
            )
    cyl = {}
    for name in ("a", "b"):
        try:
            cyl[name] = Cylinder(spec[name]["end_center_um"], spec[name]["axis"], spec[name]["diameter_um"])
        except ValueError as exc:
            source = (f"{args.pair} with the --{name}-* flags" if flagged[name] else args.pair) if args.pair else "the flags"
            raise InputError(f"{source}: cylinder '{name}': {exc}") from exc
    report = detect(cyl["a"], cyl["b"], paper_literal=args.paper_literal)
    json.dump(report.to_dict(), sys.stdout, indent=args.indent)
    sys.stdout.write("\n")
    if args.plot:
        from pipeline.collision._plot import plot_projection

        plot_projection(cyl["a"], cyl["b"], report, args.plot)
    return 0

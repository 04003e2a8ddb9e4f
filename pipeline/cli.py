"""The ``microservo`` command line.

Each subcommand lives in ``pipeline/commands/<name>.py`` (``import_.py`` for
``import``, a Python keyword) and defines ``HELP``
(one line), ``add_arguments(parser)`` and ``run(args) -> int``.  Command
modules import their heavy dependencies inside ``run`` so that ``--help``
stays fast.  Errors raised on purpose (:class:`microservo.errors.MicroservoError`,
``ValueError``, ``OSError``) become one line on stderr and exit code 2.
A command whose parser sets the default ``forwarded=[]`` (``batch``) gets the
options its parser does not know in ``args.forwarded`` instead of an error.
"""

from __future__ import annotations

import argparse
import importlib
import keyword
import sys

from microservo import __version__

#: Subcommands, in the order ``--help`` lists them.
COMMANDS = ["servo", "report", "detect", "render", "process", "calibrate", "import", "replay", "recover", "export", "batch",
            "sweep", "bench", "stages"]


def command_module(name: str) -> str:
    """The module of command ``name``: ``pipeline.commands.<name>``, with PEP 8's trailing underscore for a keyword (``import_``)."""
    return f"pipeline.commands.{name}_" if keyword.iskeyword(name) else f"pipeline.commands.{name}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microservo",
        description="Visual servoing of cylindrical micro-parts under two side-view microscopes.",
    )
    parser.add_argument("--version", action="version", version=f"microservo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(command_module(name))
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        if not hasattr(args, "forwarded"):
            parser.error(f"unrecognized arguments: {' '.join(unknown)}")
        args.forwarded = unknown
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    from microservo.errors import MicroservoError

    try:
        return int(args._run(args) or 0)
    except (MicroservoError, ValueError, OSError) as exc:
        print(f"microservo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"microservo {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

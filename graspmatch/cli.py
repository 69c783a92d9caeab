"""The ``graspmatch`` command line.

Each verb registers a parser and a handler; handlers import what they need, so
``graspmatch --help`` stays instant. Exit codes: 0 success, 1 error (one line
on stderr, traceback with ``--debug``), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys

from graspmatch import __version__

VERBS = []  # (name, help, add_arguments, handler)


def verb(name, help):
    """Register a CLI verb: decorate a function ``(parser) -> handler``."""

    def register(add_arguments):
        VERBS.append((name, help, add_arguments))
        return add_arguments

    return register


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspmatch",
        description="Grasp inference by grasp-template alignment on surface distributions.",
    )
    parser.add_argument("--version", action="version", version=f"graspmatch {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for name, help_text, add_arguments in VERBS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(handler=add_arguments(p))
    return parser


def main(argv=None) -> int:
    from graspmatch import commands  # noqa: F401  (registers the verbs)

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("graspmatch: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one line for users; the traceback with --debug
        if args.debug:
            raise
        name = type(exc).__name__
        print(f"graspmatch: error: {exc} ({name}; --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    # run the imported module's main: verbs register into graspmatch.cli, not this __main__ copy
    from graspmatch.cli import main as _main

    sys.exit(_main())

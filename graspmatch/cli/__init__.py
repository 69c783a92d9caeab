"""The ``graspmatch`` command line: one module per verb group, and a plain table of verbs.

``graspmatch --help`` reads only :data:`VERBS`; a verb's module (and with it the
layers it drives) is imported only when that verb is used, so the top-level help
stays instant. Exit codes: 0 success, 1 error (one line on stderr, the traceback
with ``--debug``), 2 bad usage.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from graspmatch import __version__

#: (verb, help, module, function): ``module.function(parser)`` adds the verb's
#: arguments and returns its handler ``handler(args) -> exit code``.
VERBS = (
    ("align", "find the pose of a model in a scene (the counterpart of nuklei pe)",
     "graspmatch.cli.align", "add_arguments"),
    ("library", "build, generate, list and show grasp-template libraries",
     "graspmatch.cli.library", "add_arguments"),
    ("haptics", "success prediction from tactile readings: evaluate (leave-one-out), train",
     "graspmatch.cli.haptics", "add_arguments"),
    ("query", "ranked grasps of a part of a scene, from a template library",
     "graspmatch.cli.query", "add_arguments"),
    ("demo", "the main job on bundled defaults: query a simulated novel object with the "
             "bundled library", "graspmatch.cli.query", "add_demo_arguments"),
    ("prepare", "compile the kernels now (once per install) so the first query is fast",
     "graspmatch.cli.query", "add_prepare_arguments"),
    ("bench", "the grasp-template experiments: transfer (Table 1), align accuracy, speed",
     "graspmatch.cli.bench", "add_arguments"),
)


def _chosen_verb(argv) -> str | None:
    """The verb named in ``argv`` (the first word that is not an option), if it is one."""
    names = {v[0] for v in VERBS}
    for word in argv:
        if not word.startswith("-"):
            return word if word in names else None
    return None


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser; only the verb named in ``argv`` (all verbs when None) gets its arguments."""
    parser = argparse.ArgumentParser(
        prog="graspmatch",
        description="Grasp inference by grasp-template alignment on surface distributions.",
    )
    parser.add_argument("--version", action="version", version=f"graspmatch {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    chosen = None if argv is None else _chosen_verb(argv)
    for name, help_text, module, function in VERBS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv is None or name == chosen:
            add_arguments = getattr(importlib.import_module(module), function)
            p.set_defaults(handler=add_arguments(p))
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(argv)  # imports the verb's module: Ctrl-C may come here
    except KeyboardInterrupt:
        print("graspmatch: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a verb module that cannot be imported (a broken install)
        if "--debug" in argv:
            raise
        print(f"graspmatch: error: {_one_line(exc)} ({type(exc).__name__}; --debug for the "
              "traceback)", file=sys.stderr)
        return 1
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
        print(f"graspmatch: error: {_one_line(exc)} ({name}; --debug for the traceback)",
              file=sys.stderr)
        return 1


def _one_line(exc, limit: int = 2000) -> str:
    """An exception's message on one line, cut to ``limit`` characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."

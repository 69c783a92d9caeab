"""The ``graspmatch`` command line: one module per verb group, and a plain table of verbs.

``graspmatch --help`` reads only :data:`VERBS`; a verb's module (and with it the
layers it drives) is imported only when that verb is used, so the top-level help
stays instant. Exit codes: 0 success, 1 error (one line on stderr, the traceback
with ``--debug``), 2 bad usage, 130 interrupted (Ctrl-C; the one line
``graspmatch: interrupted``).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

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
    ("segment", "the objects and parts of a raw view, each part named by its cluster",
     "graspmatch.cli.segment", "add_arguments"),
    ("query", "ranked grasps of a part of a scene (or of every part found), from a template "
              "library",
     "graspmatch.cli.query", "add_arguments"),
    ("demo", "the main job on bundled defaults: query a simulated novel object with the "
             "bundled library", "graspmatch.cli.query", "add_demo_arguments"),
    ("prepare", "compile the kernels now (once per install) so the first query is fast",
     "graspmatch.cli.query", "add_prepare_arguments"),
    ("serve", "a resident grasp server: HTTP POST /query answers as query --json does, "
              "without a process start per request", "graspmatch.cli.serve", "add_arguments"),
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


#: Options whose values are coordinates, per verb: option -> the words its value takes
#: (1: ``X,Y,Z`` in one word; 3: ``X Y Z``, or ``X,Y,Z`` in one word).
COORDINATE_OPTIONS = {
    "query": {"--viewpoint": 1, "--base": 1},
    "segment": {"--viewpoint": 1},
    "demo": {"--base": 1},
    "align": {"--viewpoint": 3},
}


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def join_coordinates(argv, verb) -> list:
    """``argv`` with each coordinate option of ``verb`` joined to its value by ``=``.

    argparse takes a word that starts with ``-`` and is not a plain negative
    number (``-0.3,0.2,0.8``, ``-1e-3``) for an option, so ``--viewpoint
    -0.3,0.2,0.8`` would lose its value. A following word that is a number or
    a comma-separated list (and does not start with ``--``) is joined:
    ``--viewpoint=-0.3,0.2,0.8``, and the option's type then checks it; for an
    option of three words (``align --viewpoint X Y Z``) the number words that
    follow, up to three, become ``--viewpoint=X,Y,Z``. Words after ``--`` are
    left alone.
    """
    options = COORDINATE_OPTIONS.get(verb, {})
    words = list(argv)
    out = []
    i = 0
    while i < len(words):
        word = words[i]
        if word == "--":
            out.extend(words[i:])
            break
        count = options.get(word)
        nxt = words[i + 1] if i + 1 < len(words) else None
        if (count is None or nxt is None or nxt.startswith("--")
                or not ("," in nxt or _is_number(nxt))):
            out.append(word)
            i += 1
            continue
        taken = [nxt]
        if count > 1 and "," not in nxt:
            while (len(taken) < count and i + 1 + len(taken) < len(words)
                   and _is_number(words[i + 1 + len(taken)])):
                taken.append(words[i + 1 + len(taken)])
        out.append(f"{word}={','.join(taken)}")
        i += 1 + len(taken)
    return out


class _Parser(argparse.ArgumentParser):
    """The top-level parser: joins coordinate options to their values before parsing."""

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(join_coordinates(args, _chosen_verb(args)), namespace)


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser; only the verb named in ``argv`` (all verbs when None) gets its arguments."""
    parser = _Parser(
        prog="graspmatch",
        description="Grasp inference by grasp-template alignment on surface distributions.",
    )
    parser.add_argument("--version", action="version", version=f"graspmatch {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=argparse.ArgumentParser)
    chosen = None if argv is None else _chosen_verb(argv)
    for name, help_text, module, function in VERBS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv is None or name == chosen:
            add_arguments = getattr(importlib.import_module(module), function)
            p.set_defaults(handler=add_arguments(p))
    return parser


class _Interrupts:
    """A SIGINT handler that raises KeyboardInterrupt, as Python's does, and remembers it.

    Some extension modules turn a KeyboardInterrupt raised while they import
    into an ImportError; with this handler installed such an error still ends
    the command as interrupted.
    """

    def __init__(self):
        self.seen = False

    def __call__(self, signum, frame):
        self.seen = True
        raise KeyboardInterrupt

    def install(self):
        """Install in place of Python's own handler; returns the one to restore, or None."""
        if threading.current_thread() is not threading.main_thread():
            return None
        previous = signal.getsignal(signal.SIGINT)
        if previous is not signal.default_int_handler:  # ignored, or someone else's
            return None
        signal.signal(signal.SIGINT, self)
        return previous


#: verbs after which the console script ends the process without the interpreter's
#: teardown (:func:`console_main`)
QUICK_EXIT_VERBS = ("align",)


def console_main() -> None:
    """The ``graspmatch`` console script: :func:`main` on ``sys.argv``, then the exit.

    After a verb of :data:`QUICK_EXIT_VERBS`, whose output is complete when it
    returns, stdout and stderr are flushed and the process ends at once
    (``os._exit``): the interpreter's teardown of what numba built in the
    process (about 0.15 s of a 1 to 2 s ``graspmatch align``) is skipped. Every
    other verb exits through ``sys.exit`` as usual. :func:`main` itself never
    ends the process.
    """
    import os

    code = main()
    if _chosen_verb(sys.argv[1:]) in QUICK_EXIT_VERBS:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (OSError, ValueError):  # a closed or broken pipe: exit as usual
            sys.exit(code)
        os._exit(code)
    sys.exit(code)


def main(argv=None) -> int:
    """Run ``graspmatch ARGV``; returns the exit code (130 when interrupted by Ctrl-C)."""
    interrupts = _Interrupts()
    previous = interrupts.install()
    try:
        return _main(sys.argv[1:] if argv is None else list(argv), interrupts)
    except KeyboardInterrupt:  # anywhere: importing a verb's layers, parsing, running
        print("graspmatch: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _main(argv, interrupts) -> int:
    try:
        parser = build_parser(argv)  # imports the verb's module and the layers below it
    except Exception as exc:  # a verb module that cannot be imported (a broken install)
        if interrupts.seen:
            raise KeyboardInterrupt from exc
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
    except Exception as exc:  # one line for users; the traceback with --debug
        if interrupts.seen:
            raise KeyboardInterrupt from exc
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

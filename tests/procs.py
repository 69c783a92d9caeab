"""Child processes for the tests that send them signals."""

import sys

# A shell that starts a job in the background (``cmd &`` without job control) starts
# it with SIGINT ignored, and its children inherit that; Python then installs no
# KeyboardInterrupt handler, so a test of what Ctrl-C does would see nothing happen.
# The launcher (without site, so that a test's sitecustomize does not run in it)
# puts SIGINT back to its default action, which survives exec, and execs Python.
_LAUNCH = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
           "os.execv(sys.argv[1], sys.argv[1:])")


def python_with_sigint(*args) -> list:
    """The command line of ``python ARGS`` (this interpreter) with SIGINT at its default."""
    return [sys.executable, "-S", "-c", _LAUNCH, sys.executable, *map(str, args)]

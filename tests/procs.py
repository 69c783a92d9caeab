"""Child processes for the tests that send them signals."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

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


def child_env(**extra) -> dict:
    """This process's environment for a child graspmatch process, with ``extra`` set.

    A relative NUMBA_CACHE_DIR would be resolved in the child's working folder (a
    test's tmp_path), where it would recompile every kernel: it is made absolute.
    """
    env = dict(os.environ)
    cache = env.get("NUMBA_CACHE_DIR")
    env["NUMBA_CACHE_DIR"] = str((Path.cwd() / cache) if cache else ROOT / ".cache" / "numba")
    env.setdefault("NUMBA_THREADING_LAYER", "omp")
    env["MPLBACKEND"] = "Agg"
    env.update(extra)
    return env

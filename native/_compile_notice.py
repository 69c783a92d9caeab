"""One line on stderr when graspmatch's kernels compile, and nothing when they load.

numba compiles a kernel on its first call with new argument types, unless its
on-disk cache (``cache=True``) already holds it. The first run in a fresh
environment therefore spends tens of seconds compiling; without a word, that
looks like a hang. numba fires its ``numba:compile`` event only on a cache
miss, just before compiling, so a listener on it says exactly when the cost
is paid: once per process, and never on runs that load from the cache.
"""

from __future__ import annotations

import sys

from numba.core import event

MESSAGE = "compiling graspmatch kernels (once, about 30 s)..."


class CompileNotice(event.Listener):
    """Print :data:`MESSAGE` at the first compile of a graspmatch kernel in this process."""

    def __init__(self, stream=None):
        self.stream = stream
        self.said = False

    def on_start(self, ev):
        if self.said:
            return
        dispatcher = (ev.data or {}).get("dispatcher")
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
        if not module.startswith(__name__.rpartition(".")[0]):
            return
        self.said = True
        try:
            stream = self.stream if self.stream is not None else sys.stderr
            print(MESSAGE, file=stream, flush=True)
        except (OSError, ValueError):  # a closed stderr must not stop the compile
            pass

    def on_end(self, ev):
        pass


NOTICE = CompileNotice()
_installed = False


def install() -> None:
    """Register the notice with numba (idempotent)."""
    global _installed
    if not _installed:
        event.register("numba:compile", NOTICE)
        _installed = True

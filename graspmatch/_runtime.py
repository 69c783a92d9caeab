"""Process-wide settings that must be in place before numba is imported.

- numba's threading layer: Open3D's import disables TBB, so graspmatch asks for
  OpenMP (``NUMBA_THREADING_LAYER=omp``) unless the user chose a layer.
- numba's cache: kernels are compiled with ``cache=True``. numba writes its
  cache next to the source files; where the install folder is read-only (a
  system-wide or container install) graspmatch points ``NUMBA_CACHE_DIR`` at a
  writable per-user folder instead.
- the process clock: :data:`IMPORT_STARTED`, when graspmatch's import began, so
  that a command can say how long its imports took (``GRASPMATCH_TIMINGS=1``,
  :func:`timings_requested`).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

#: ``time.perf_counter()`` when this module, the first of graspmatch's, was imported
IMPORT_STARTED = time.perf_counter()

#: the environment variable that asks a command for its stage times on stderr
TIMINGS_ENV = "GRASPMATCH_TIMINGS"


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".gm-write-test"):
            pass
    except OSError:
        return False
    return True


def choose_cache_dir(package_dir: Path, environ: dict | None = None) -> str | None:
    """Return the folder numba should cache into, or None to keep numba's own choice.

    Parameters
    ----------
    package_dir : Path
        The folder that holds the compiled kernels' source (``graspmatch/native``).
    environ : dict, optional
        The environment to read (default ``os.environ``).

    Returns
    -------
    str or None
        ``None`` when ``NUMBA_CACHE_DIR`` is already set or ``package_dir`` is
        writable; otherwise a writable per-user cache folder.
    """
    env = os.environ if environ is None else environ
    if env.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(package_dir / "__pycache__"):
        return None
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    for candidate in (Path(base) / "graspmatch" / "numba",
                      Path(tempfile.gettempdir()) / f"graspmatch-numba-{os.getuid()}"):
        if _writable(candidate):
            return str(candidate)
    return None


def configure() -> None:
    """Apply the threading-layer and cache settings (idempotent)."""
    os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")
    native_dir = Path(__file__).resolve().parent.parent / "native"
    if not native_dir.is_dir():  # regular install: graspmatch/native
        native_dir = Path(__file__).resolve().parent / "native"
    chosen = choose_cache_dir(native_dir)
    if chosen is not None:
        os.environ["NUMBA_CACHE_DIR"] = chosen


def timings_requested(environ: dict | None = None) -> bool:
    """Whether the environment asks for stage times (``GRASPMATCH_TIMINGS`` set, not 0).

    Parameters
    ----------
    environ : dict, optional
        The environment to read (default ``os.environ``).

    Returns
    -------
    bool
        True unless :data:`TIMINGS_ENV` is unset, empty, ``0``, ``false`` or ``no``.
    """
    env = os.environ if environ is None else environ
    return env.get(TIMINGS_ENV, "").strip().lower() not in ("", "0", "false", "no")

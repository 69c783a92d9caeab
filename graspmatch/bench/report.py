"""What a benchmark reports: its result, JSON output, machine facts, timing and plots.

Every experiment returns a :class:`BenchResult`; :func:`write_json` writes it
(or any JSON-able payload of a benchmark script) atomically, with the facts of
:func:`machine_info`; :func:`plot_result` draws a result with
:mod:`graspmatch.viz.bench`. The benchmark scripts in ``benchmarks/`` time their
kernels with :func:`best_of`.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

import graspmatch
from graspmatch.exceptions import InputError
from graspmatch.viz.bench import plot_alignment_errors, plot_speed, plot_transfer

__all__ = [
    "BenchResult",
    "best_of",
    "json_ready",
    "machine_info",
    "percent",
    "plot_result",
    "progress_bar",
    "write_json",
]


def json_ready(value):
    """``value`` with numpy arrays and scalars as Python lists and numbers, NaN and inf as None.

    Parameters
    ----------
    value : object
        Dicts (keys become strings), lists and tuples (become lists), numpy
        arrays and scalars, and plain JSON values, nested.

    Returns
    -------
    object
        What ``json.dumps(..., allow_nan=False)`` accepts.
    """
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.floating):
        value = float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path, payload) -> Path:
    """Write ``payload`` as JSON to ``path``, atomically (a temporary file, then a rename).

    Parameters
    ----------
    path : str or Path
        The file; its folder is created.
    payload : dict
        JSON-able after :func:`json_ready` (so NaN and inf are written as null).

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_ready(payload), indent=1, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def _version(dist):
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _source_state() -> dict:
    """The git commit of the package's checkout and whether it has local changes, if known."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {}
    if commit.returncode != 0:
        return {}
    return {"commit": commit.stdout.strip(),
            "modified": sorted(line[3:] for line in status.stdout.splitlines() if line)}


def machine_info() -> dict:
    """Versions and machine facts a benchmark figure depends on (JSON-ready).

    Returns
    -------
    dict
        graspmatch's version and source commit, Python, numpy, numba (and its
        thread count), scipy, open3d, python-fcl, pin and ray versions, CPU
        count, platform and processor.
    """
    import numba

    return {
        "graspmatch": graspmatch.__version__,
        "source": _source_state(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": int(numba.get_num_threads()),
        "scipy": _version("scipy"),
        "open3d": _version("open3d"),
        "python-fcl": _version("python-fcl"),
        "pin": _version("pin"),
        "ray": _version("ray"),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
    }


def best_of(fn, repeats=3):
    """The best time of a few runs of ``fn()``, and the last run's result.

    Parameters
    ----------
    fn : callable
        Called with no arguments.
    repeats : int

    Returns
    -------
    (float, object)
        Best wall time in seconds, the value of the last call.
    """
    best = float("inf")
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def progress_bar(total, desc, enabled):
    """A tqdm progress bar on stderr (a silent one when ``enabled`` is false)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False,
                dynamic_ncols=True)


def percent(x) -> str:
    """A rate in [0, 1] as a whole percentage for a table, ``"-"`` for None."""
    return "-" if x is None else f"{100 * x:.0f}%"


@dataclass(frozen=True)
class BenchResult:
    """A benchmark's figures: ``summary`` (what the table shows), ``trials`` (every
    measurement), the ``settings`` that produced them, ``machine`` facts and wall
    ``seconds``. ``table`` is the markdown printed by the CLI."""

    name: str
    settings: dict
    summary: dict
    trials: tuple
    table: str
    machine: dict
    seconds: float

    def to_dict(self) -> dict:
        """The JSON written by ``graspmatch bench``: benchmark, settings, machine, seconds,
        summary and trials."""
        trials = [t.to_dict() if hasattr(t, "to_dict") else t for t in self.trials]
        return json_ready({"benchmark": self.name, "settings": self.settings,
                           "machine": self.machine, "seconds": self.seconds,
                           "summary": self.summary, "trials": trials})


def plot_result(result: BenchResult, folder) -> Path:
    """A PNG of a result in ``folder``: ``bench_<name>.png``. Needs matplotlib.

    Parameters
    ----------
    result : BenchResult
        Of ``run_transfer``, ``run_align`` or ``run_speed``.
    folder : str or Path
        Created if missing.

    Returns
    -------
    Path
    """
    path = Path(folder) / f"bench_{result.name}.png"
    s = result.summary
    if result.name == "transfer":
        title = (f"Grasp transfer, {result.settings['hand']}, cluster "
                 f"{result.settings['cluster']}, {result.settings['scenes']} scene(s) each")
        return plot_transfer(s["objects"], title, path)
    if result.name == "align":
        ok = [t for t in result.trials if t.candidates > 0]
        limits = s["thresholds"]
        return plot_alignment_errors([t.rotation_error for t in ok],
                                     [t.translation_error for t in ok],
                                     [t.contact_error for t in ok], path,
                                     translation_limit=limits["translation_m"],
                                     rotation_limit=math.radians(limits["rotation_deg"]))
    if result.name == "speed":
        return plot_speed(s["scene_size"], s["library_size"], s["object"], path)
    raise InputError(f"No plot for benchmark {result.name!r}")

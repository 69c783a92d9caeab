"""What a benchmark reports: its result, JSON output, machine facts, timing and plots.

Every experiment returns a :class:`BenchResult`; :func:`write_json` writes it
(or any JSON-able payload of a benchmark script) atomically, with the facts of
:func:`machine_info`; :func:`plot_result` draws a result with
:mod:`graspmatch.viz.bench`. The benchmark scripts in ``benchmarks/`` time their
kernels with :func:`best_of`.

What these writers replace: a JSON file only when graspmatch wrote it (its
top-level ``"written_by": "graspmatch"``, :func:`is_report_json`), a plot
only when graspmatch drew it (a PNG text chunk, :func:`is_report_png`); a new
file may go into any folder. Anything else is refused unless ``force``.
:func:`check_outputs` runs these checks before an experiment starts.
"""

from __future__ import annotations

import json
import math
import os
import platform
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

import graspmatch
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.files import check_output_file, read_manifest, write_file_atomic
from graspmatch.viz.bench import plot_alignment_errors, plot_segment, plot_speed, plot_transfer

__all__ = [
    "WRITTEN_BY",
    "BenchResult",
    "best_of",
    "check_outputs",
    "count_with_ci",
    "is_report_json",
    "is_report_png",
    "json_ready",
    "machine_info",
    "percent",
    "plot_path",
    "plot_result",
    "progress_bar",
    "wilson_interval",
    "write_json",
]

#: The top-level key and value :func:`write_json` adds: how a file is known as graspmatch's.
WRITTEN_BY = ("written_by", "graspmatch")
_JSON_MAX_BYTES = 1 << 28  # larger files are not reports graspmatch wrote
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_MARK_TEXT = b"graspmatch\x00bench plot"
_PNG_MARK = (struct.pack(">I", len(_PNG_MARK_TEXT)) + b"tEXt" + _PNG_MARK_TEXT
             + struct.pack(">I", zlib.crc32(b"tEXt" + _PNG_MARK_TEXT) & 0xFFFFFFFF))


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


def is_report_json(path) -> bool:
    """Whether ``path`` is a JSON report graspmatch wrote.

    Reports carry the ``"written_by"`` marker; those of earlier versions, without
    it, are recognised by their ``"machine"`` record naming the graspmatch version.
    """
    path = Path(path)
    if path.is_symlink() or not path.is_file() or path.stat().st_size > _JSON_MAX_BYTES:
        return False
    try:
        d = read_manifest(path, FileFormatError, "report")
    except FileFormatError:
        return False
    if not isinstance(d, dict):
        return False
    if d.get(WRITTEN_BY[0]) == WRITTEN_BY[1]:
        return True
    machine = d.get("machine")
    return isinstance(machine, dict) and "graspmatch" in machine and "numba" in machine


def write_json(path, payload, force=False) -> Path:
    """Write ``payload`` as JSON to ``path``, atomically (a temporary file, then a rename).

    The file gets the top-level key ``"written_by": "graspmatch"`` first, so
    that a later run may replace it; an existing file without it is replaced
    only with ``force``.

    Parameters
    ----------
    path : str or Path
        The file; its folder is created.
    payload : dict
        JSON-able after :func:`json_ready` (so NaN and inf are written as null).
    force : bool
        Replace an existing file that graspmatch did not write.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        When ``path`` is a folder, a symbolic link, or (without ``force``) a
        file graspmatch did not write.
    """
    path = check_output_file(path, is_report_json, force, what="a JSON report graspmatch wrote",
                             fix="pass --force (force=True)")
    payload = json_ready(payload)
    if isinstance(payload, dict):
        payload = {WRITTEN_BY[0]: WRITTEN_BY[1],
                   **{k: v for k, v in payload.items() if k != WRITTEN_BY[0]}}
    text = json.dumps(payload, indent=1, allow_nan=False) + "\n"
    return write_file_atomic(path, text.encode("utf-8"))


def is_report_png(path) -> bool:
    """Whether ``path`` is a plot :func:`plot_result` drew (a PNG with graspmatch's text chunk)."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    with open(path, "rb") as f:
        head = f.read(33 + len(_PNG_MARK))
    return head[:8] == _PNG_SIGNATURE and head[33:] == _PNG_MARK


def _mark_png(data: bytes) -> bytes:
    """The PNG ``data`` with graspmatch's text chunk right after its header chunk."""
    if data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise InputError("Expected a PNG from the plot, got other bytes")
    end = 8 + 12 + struct.unpack(">I", data[8:12])[0]
    return data[:end] + _PNG_MARK + data[end:]


def plot_path(folder, name) -> Path:
    """Where :func:`plot_result` puts the plot of benchmark ``name``: ``folder/bench_<name>.png``.
    """
    return Path(folder) / f"bench_{name}.png"


def check_outputs(json_out=None, plots=None, name="", force=False, flag="--force") -> None:
    """Refuse, before an experiment runs, outputs that :func:`write_json` or
    :func:`plot_result` would refuse afterwards.

    Parameters
    ----------
    json_out : str or Path, optional
        The JSON file.
    plots : str or Path, optional
        The plot folder (``bench_<name>.png`` inside it).
    name : str
        The benchmark's name.
    force : bool
    flag : str
        The option that forces, for the message.

    Raises
    ------
    InputError
        Naming the file, and saying to pick another or pass ``flag``.
    """
    if json_out is not None:
        check_output_file(json_out, is_report_json, force,
                          what="a JSON report graspmatch wrote", fix=f"pass {flag}")
    if plots is not None:
        folder = Path(plots)
        if folder.exists() and not folder.is_dir():
            raise InputError(f"Expected --plots to be a folder, got the file {folder}; pick a "
                             "folder, or 'none' for no plot")
        check_output_file(plot_path(folder, name), is_report_png, force,
                          what="a plot graspmatch drew", fix=f"pass {flag}")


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


def wilson_interval(successes, n, z=1.96):
    """The Wilson score interval of a rate of ``successes`` in ``n`` trials.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at
    0 or n successes, which matters for the small counts of a benchmark.

    Parameters
    ----------
    successes : int
        In [0, n].
    n : int
        Trials, >= 0.
    z : float
        The normal quantile of the confidence (1.96: 95%).

    Returns
    -------
    (float, float) or None
        (low, high) in [0, 1]; None when ``n`` is 0 (no rate to bound).

    Raises
    ------
    InputError
        When ``n`` < 0, ``successes`` lies outside [0, n] or ``z`` <= 0.
    """
    k, n, z = float(successes), float(n), float(z)
    if n < 0 or not 0 <= k <= n or not z > 0:
        raise InputError(f"Expected 0 <= successes <= n and z > 0, got successes={successes}, "
                         f"n={n:g}, z={z:g}")
    if n == 0:
        return None
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def count_with_ci(successes, n, z=1.96) -> str:
    """``"12/20 (60%, 95% CI 39-78%)"`` for a table: the count, the rate and its Wilson interval.

    ``"0/0"`` when ``n`` is 0. The confidence in the text is that of ``z``
    (95% for 1.96).
    """
    ci = wilson_interval(successes, n, z)
    if ci is None:
        return f"{successes}/{n}"
    level = 100 * math.erf(float(z) / math.sqrt(2.0))
    return (f"{successes}/{n} ({100 * successes / n:.0f}%, {level:.0f}% CI "
            f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f}%)")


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


def plot_result(result: BenchResult, folder, force=False) -> Path:
    """A PNG of a result in ``folder``: ``bench_<name>.png``. Needs matplotlib.

    The plot is drawn to a temporary file in ``folder`` and renamed into
    place. A new file may go into any folder; an existing ``bench_<name>.png``
    is replaced only when graspmatch drew it (:func:`is_report_png`), or with
    ``force``.

    Parameters
    ----------
    result : BenchResult
        Of ``run_transfer``, ``run_align`` or ``run_speed``.
    folder : str or Path
        Created if missing.
    force : bool
        Replace an existing file of that name that graspmatch did not draw.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        When the plot file is a folder or a symbolic link, or (without
        ``force``) a file graspmatch did not draw; for an unknown benchmark.
    """
    if result.name not in ("transfer", "align", "speed", "segment"):
        raise InputError(f"No plot for benchmark {result.name!r}")
    check_outputs(None, folder, result.name, force, flag="--force (force=True)")
    path = plot_path(folder, result.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=".png", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        _draw(result, tmp)
        write_file_atomic(path, _mark_png(tmp.read_bytes()))
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _draw(result: BenchResult, path: Path) -> None:
    s = result.summary
    if result.name == "transfer":
        title = (f"Grasp transfer, {result.settings['hand']}, cluster "
                 f"{result.settings['cluster']}, {result.settings['scenes']} scene(s) each")
        plot_transfer(s["objects"], title, path)
    elif result.name == "align":
        ok = [t for t in result.trials if t.candidates > 0]
        limits = s["thresholds"]
        plot_alignment_errors([t.rotation_error for t in ok],
                              [t.translation_error for t in ok],
                              [t.contact_error for t in ok], path,
                              translation_limit=limits["translation_m"],
                              rotation_limit=math.radians(limits["rotation_deg"]))
    elif result.name == "segment":
        plot_segment(s["groups"], s["confusion"], path)
    else:
        plot_speed(s["scene_size"], s["library_size"], s["object"], path)

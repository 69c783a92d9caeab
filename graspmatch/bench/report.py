"""Shared helpers for the benchmark scripts: machine info, JSON output, timing."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path


def machine_info() -> dict:
    import numba
    import numpy as np

    import graspmatch

    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "numpy": np.__version__,
        "graspmatch": graspmatch.__version__,
    }


def write_json(path, payload) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=float))
    tmp.replace(path)
    return path


def best_of(fn, repeats=3):
    """(best seconds, last result) over a few runs."""
    best = float("inf")
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out

"""How long does ``graspmatch align`` take as a fresh process, and where does the time go?

Nuklei's two example cases (bottle in a table top, spray can in its view;
files in mm under ../shared/data/nuklei, as in benchmarks/align.py) are
aligned by ``graspmatch align MODEL SCENE --units mm --seed 0 --json``, each
run a fresh process, ``--runs`` times per case (medians; the cases take
turns, round by round, so that load drifting on shared cores hits both
alike). With ``GRASPMATCH_TIMINGS=1`` the command prints its stages on stderr
(docs/benchmarks.md, "Cold start"):

- ``imports``: from the start of graspmatch's import to the verb's handler
  (numpy, numba and graspmatch's modules);
- ``load``: reading both files into surface distributions (Open3D's normal
  estimation and scipy's KD-tree included, with their imports);
- ``kernels``: the part of the alignment call spent with numba's compiler
  lock held: its per-process set-up and loading each kernel from the cache
  (or compiling it, when the cache misses);
- ``work``: the rest of the alignment call;
- ``output``: writing the result;
- ``total``: their sum. The wall time of the process less ``total`` is the
  interpreter's start before graspmatch is imported and its exit (the bare
  interpreter, ``python -c pass``, is timed as the floor of the start).

The peer is the same alignment in this process once its kernels are loaded:
``--warm`` calls, each on files read again and on a scene prepared again
(``clear_scene_cache``), as a fresh process has to. Printed: the cold medians
by stage, the warm medians, and their ratios; quality beside speed: whether
every cold run returned exactly the pose and score of the in-process call
with the same seed, and that pose's error against Nuklei's reference
(centroid in mm, long axis in degrees). A first run per case (not counted)
fills the OS's file cache and numba's cache; a run that had to compile is
flagged. ``PYTHONPROFILEIMPORTTIME=1`` on one more run of the first case
gives the import time by top-level package (self time).

The machine's load average is printed and stored beside the figures. Writes
JSON (``--json-out``).

    python benchmarks/coldstart.py [--runs 5] [--warm 5] [--json-out out/bench_coldstart.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from graspmatch.bench.report import machine_info, write_json
from graspmatch.core.alignment import align, clear_scene_cache
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.native._compile_notice import MESSAGE as COMPILE_MESSAGE

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuklei"
CASES = [("bottle_in_tabletop", "bottle.xyz", "tabletop.xyz"),
         ("spray_in_spray_view", "spray.ply", "spray_view.pcd")]
UNITS, SCALE, SEED = "mm", 1e-3, 0
#: the stages ``GRASPMATCH_TIMINGS=1`` prints, in order
STAGES = ("imports", "load", "kernels", "work", "output", "total")
TIMING = re.compile(r"^graspmatch: timing: (\w+) ([0-9.eE+-]+) s$")


def command():
    """The ``graspmatch`` command of this interpreter: its console script, else ``-m``."""
    script = Path(sys.executable).with_name("graspmatch")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "graspmatch"]


def stages(stderr: str) -> dict:
    """The stage times (seconds) a run printed under ``GRASPMATCH_TIMINGS=1``."""
    out = {}
    for line in stderr.splitlines():
        m = TIMING.match(line.strip())
        if m:
            out[m.group(1)] = float(m.group(2))
    return out


def cold_run(args_list, env):
    """One fresh ``graspmatch align`` process: wall seconds, stages, its JSON, compile flag."""
    t = time.perf_counter()
    p = subprocess.run(args_list, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args_list)} failed ({p.returncode}): {p.stderr[-2000:]}")
    out = json.loads(p.stdout)
    st = stages(p.stderr)
    row = {"wall": wall, "stages": st, "compiled": COMPILE_MESSAGE in p.stderr,
           "align_call": out["seconds"], "load": out["seconds_load"],
           "score": out["score"], "T_scene_model": out["T_scene_model"]}
    if "total" in st:
        row["start_and_exit"] = wall - st["total"]
    return row


def bare_interpreter(n):
    """Median wall seconds of ``python -c pass`` over n runs (the floor of a process)."""
    t = []
    for _ in range(n):
        s = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        t.append(time.perf_counter() - s)
    return float(np.median(t))


def imports_by_package(args_list, env, top=12):
    """Import self time (seconds) by top-level package in one run (``-X importtime``)."""
    p = subprocess.run(args_list, capture_output=True, text=True,
                       env=dict(env, PYTHONPROFILEIMPORTTIME="1"))
    per = Counter()
    for line in p.stderr.splitlines():
        if line.startswith("import time:") and "|" in line and "self [us]" not in line:
            self_us, _, name = line[len("import time:"):].split("|")
            per[name.strip().split(".")[0]] += int(self_us) * 1e-6
    return dict(per.most_common(top)), float(sum(per.values()))


def axis_errors(model_points, T, T_ref):
    """(centroid error in the pose's units, long-axis error in degrees) of pose T against T_ref."""
    c = model_points.mean(0)
    _, vecs = np.linalg.eigh(np.cov((model_points - c).T))
    axis = vecs[:, 2]
    d = np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_ref[:3, :3] @ c + T_ref[:3, 3]))
    a = np.degrees(np.arccos(min(1.0, abs((T[:3, :3] @ axis) @ (T_ref[:3, :3] @ axis)))))
    return float(d), float(a)


def in_process(model_file, scene_file, n_warm):
    """The same alignment in this process: the first call, then n_warm warm ones.

    Each warm call reads both files again and prepares its scene again (a
    fresh process has to). Returns the times, the pose in the files' units and
    the score as the command prints them.
    """
    def load():
        return (SurfaceDistribution.from_file(DATA / model_file, units=UNITS),
                SurfaceDistribution.from_file(DATA / scene_file, units=UNITS))

    t = time.perf_counter()
    model, scene = load()
    first_load = time.perf_counter() - t
    t = time.perf_counter()
    res = align(model, scene, seed=SEED)
    first_align = time.perf_counter() - t
    loads, aligns = [], []
    for _ in range(n_warm):
        clear_scene_cache()
        t = time.perf_counter()
        model, scene = load()
        loads.append(time.perf_counter() - t)
        t = time.perf_counter()
        res = align(model, scene, seed=SEED)
        aligns.append(time.perf_counter() - t)
    T = res.best.copy()
    T[:3, 3] /= SCALE  # as the command writes it
    return {"first_load": first_load, "first_align": first_align,
            "load_median": float(np.median(loads)), "align_median": float(np.median(aligns)),
            "loads": loads, "aligns": aligns, "score": float(res.scores[0]),
            "T_scene_model": T.tolist(), "model_points_units": model.positions / SCALE}


def _fmt(v):
    return "-" if v is None else f"{v:.3f}"


def main(argv=None):
    """Run the cold-start benchmark: print its table and write its JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="fresh processes per case (median)")
    ap.add_argument("--warm", type=int, default=5, help="warm in-process calls per case")
    ap.add_argument("--json-out", default="out/bench_coldstart.json")
    args = ap.parse_args(argv)
    if not (DATA / "reference.json").is_file():
        print(f"reference data not found at {DATA}", file=sys.stderr)
        return 2
    ref = json.loads((DATA / "reference.json").read_text())
    env = dict(os.environ, GRASPMATCH_TIMINGS="1")
    cmd = command()
    calls = {key: cmd + ["align", str(DATA / m), str(DATA / s), "--units", UNITS,
                         "--seed", str(SEED), "--json"] for key, m, s in CASES}
    load_before = os.getloadavg()
    print(f"load average before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f} "
          f"({os.cpu_count()} cpus); command: {' '.join(cmd)} align ... --json, "
          f"{args.runs} fresh processes per case")

    prime = {key: cold_run(c, env) for key, c in calls.items()}
    runs = {key: [] for key in calls}
    for _ in range(args.runs):
        for key, c in calls.items():
            runs[key].append(cold_run(c, env))
    bare = bare_interpreter(args.runs)
    imports, imports_total = imports_by_package(calls[CASES[0][0]], env)

    results = {"machine": machine_info(), "command": cmd, "runs": args.runs, "warm": args.warm,
               "load_before": load_before, "bare_interpreter_seconds": bare,
               "import_self_seconds_by_package": imports,
               "import_self_seconds_total": imports_total, "cases": {}}
    print(f"\n{'case':22} {'':8} {'wall':>6} {'imports':>7} {'load':>6} {'kernels':>7} "
          f"{'work':>6} {'align':>6} {'output':>6} {'start+exit':>10}")
    for key, model_file, scene_file in CASES:
        rs = runs[key]
        warm = in_process(model_file, scene_file, args.warm)
        med = {s: (float(np.median([r["stages"][s] for r in rs]))
                   if all(s in r["stages"] for r in rs) else None) for s in STAGES}
        med["wall"] = float(np.median([r["wall"] for r in rs]))
        med["align_call"] = float(np.median([r["align_call"] for r in rs]))
        med["load_json"] = float(np.median([r["load"] for r in rs]))
        med["start_and_exit"] = (float(np.median([r["start_and_exit"] for r in rs]))
                                 if med["total"] is not None else None)
        identical = all(r["T_scene_model"] == warm["T_scene_model"]
                        and r["score"] == warm["score"] for r in rs + [prime[key]])
        T_ref = np.array(ref[key]["T_scene_model"])
        d_mm, a_deg = axis_errors(warm.pop("model_points_units"), np.array(warm["T_scene_model"]),
                                  T_ref)
        warm_total = warm["load_median"] + warm["align_median"]
        ratios = {"wall_over_warm_load_and_align": med["wall"] / warm_total,
                  "align_call_over_warm_align": med["align_call"] / warm["align_median"],
                  "load_over_warm_load": med["load_json"] / warm["load_median"]}
        load = med["load"] if med["load"] is not None else med["load_json"]
        print(f"{key:22} {'cold':8} {med['wall']:6.3f} {_fmt(med['imports']):>7} "
              f"{load:6.3f} {_fmt(med['kernels']):>7} {_fmt(med['work']):>6} "
              f"{med['align_call']:6.3f} {_fmt(med['output']):>6} "
              f"{_fmt(med['start_and_exit']):>10}")
        print(f"{'':22} {'warm':8} {warm_total:6.3f} {'':>7} {warm['load_median']:6.3f} "
              f"{'':>7} {'':>6} {warm['align_median']:6.3f}")
        print(f"{'':22} {'cold/warm':8} {ratios['wall_over_warm_load_and_align']:6.2f} {'':>7} "
              f"{ratios['load_over_warm_load']:6.2f} {'':>7} {'':>6} "
              f"{ratios['align_call_over_warm_align']:6.2f}")
        print(f"{'':22} {'here':8} first call of the case in this process "
              f"{warm['first_align']:.3f} s (the first case's loads the kernels), its first "
              f"load {warm['first_load']:.3f} s")
        compiled = " (compiled)" if prime[key]["compiled"] else ""
        counted = "; a counted run compiled" if any(r["compiled"] for r in rs) else ""
        print(f"{'':22} {'quality':8} same pose and score in every run: {identical}; "
              f"centroid {d_mm:.1f} mm, axis {a_deg:.1f} deg from Nuklei's reference; "
              f"prime run {prime[key]['wall']:.3f} s{compiled}{counted}")
        results["cases"][key] = {"model": model_file, "scene": scene_file, "cold_runs": rs,
                                 "prime_run": prime[key], "cold_median": med, "in_process": warm,
                                 "ratios": ratios, "identical_to_in_process": identical,
                                 "centroid_error_mm": d_mm, "axis_error_deg": a_deg}
    print(f"\nbare interpreter (python -c pass): {bare:.3f} s; import self time by package, "
          f"one run of {CASES[0][0]} ({imports_total:.2f} s in all, -X importtime):")
    print("  " + ", ".join(f"{k} {v:.3f}" for k, v in imports.items()))
    results["load_after"] = os.getloadavg()
    print(f"load average after: {results['load_after'][0]:.2f} {results['load_after'][1]:.2f} "
          f"{results['load_after'][2]:.2f}")
    path = write_json(args.json_out, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

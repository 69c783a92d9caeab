"""Query latency by stage against scene size and library size: ``graspmatch bench speed``.

One simulated view is resized (:func:`resize_cloud`) to several point counts
and queried with a cluster's templates, then queried as it is with libraries
of several sizes (:func:`replicate_templates`). :func:`run_speed` runs it in
this process, one query at a time; :func:`format_speed_table` prints it.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from graspmatch.bench.inputs import (check_cluster, check_count, check_objects, derive_seed,
                                     hand_name, library_facts, load_library, part_mask)
from graspmatch.bench.report import BenchResult, machine_info, progress_bar
from graspmatch.engine import GraspEngine
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.robots.arm import load_arm
from graspmatch.sim.labelled import simulated_view

__all__ = ["format_speed_table", "replicate_templates", "resize_cloud", "run_speed"]


def resize_cloud(points, mask, n, rng, jitter=0.001):
    """A scene of exactly ``n`` points made from a view, and its part mask.

    Up to the view's size: a random subset, in random order. More: the view repeated, each
    copy after the first moved by Gaussian noise of ``jitter`` metres per axis
    (about the sensor's own noise), so the surface stays where it was but is
    denser, as several views of a static scene merged would be.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        World frame, metres.
    mask : ndarray of bool, shape (N,)
    n : int
    rng : numpy.random.Generator
    jitter : float
        Metres.

    Returns
    -------
    (ndarray (n, 3), ndarray of bool (n,))
    """
    points = np.asarray(points, dtype=np.float64)
    n = check_count(n, "the scene size")
    if n <= len(points):
        # unsorted: a cloud of the view's own size is the view reordered, new to any cache
        idx = rng.permutation(len(points))[:n]
        return points[idx], mask[idx]
    copies = -(-n // len(points))
    pts = np.concatenate([points] + [points + rng.normal(0.0, jitter, points.shape)
                                     for _ in range(copies - 1)])[:n]
    return pts, np.tile(mask, copies)[:n]


def replicate_templates(templates, n) -> list:
    """``n`` templates cycling through ``templates``, copies renamed ``<id>.r<k>``."""
    n = check_count(n, "the library size")
    if not templates:
        raise InputError("Expected at least one template to replicate")
    out = []
    for i in range(n):
        t = templates[i % len(templates)]
        k = i // len(templates)
        out.append(t if k == 0 else replace(t, id=f"{t.id}.r{k}"))
    return out


def _slope(xs, ys):
    """Exponent b of y ~ x**b (least squares in log-log), None with fewer than 2 points."""
    ok = [(x, y) for x, y in zip(xs, ys) if x > 0 and y and y > 0]
    if len(ok) < 2:
        return None
    lx, ly = np.log([x for x, _ in ok]), np.log([y for _, y in ok])
    return float(np.polyfit(lx, ly, 1)[0])


def run_speed(library=None, hand="franka", cluster="body", object_name="box", seed=0,
              sizes=(10_000, 30_000, 100_000, 300_000, 1_000_000),
              library_sizes=(1, 3, 10, 30, 100), repeats=2, arm="panda",
              progress=False) -> BenchResult:
    """Query latency by stage and throughput against scene size and library size.

    One simulated view of ``object_name`` is resized (:func:`resize_cloud`)
    to each of ``sizes`` and queried with the cluster's templates; then the
    view as it is is queried with libraries of ``library_sizes`` templates
    (:func:`replicate_templates`). Every query is on a freshly resized cloud,
    so scene preparation (normals, collision model) is in each time, as for a
    new sensor frame. A first query, compiling and loading the kernels, is
    timed apart. Runs in this process, one query at a time.

    Returns
    -------
    BenchResult
        ``summary``: ``scene_size`` and ``library_size`` rows (median seconds
        per stage, per template, queries per second, grasps found) and the
        log-log growth exponent of the total time with each.
    """
    t0 = time.perf_counter()
    lib, folder = load_library(library)
    hand = hand_name(hand)
    objects = check_objects([object_name], ())
    object_name = objects[0]
    derive_seed(seed, "", 0, "")
    c, templates = check_cluster(lib, hand, cluster)
    repeats = check_count(repeats, "repeats")
    sizes = [check_count(int(n), "a scene size") for n in sizes]
    library_sizes = [check_count(int(n), "a library size") for n in library_sizes]
    parts = tuple(c.parts or (c.name,))
    s_seed = derive_seed(seed, object_name, 0, "scene")
    _, _, cloud = simulated_view(object_name, seed=s_seed)
    mask = part_mask(cloud, parts)
    if mask.sum() < 3:
        raise InputError(f"The view of {object_name!r} shows no {'+'.join(parts)}; pick another "
                         "object or seed")
    arm_model = load_arm(arm, hand, T_world_base=cloud.T_world_base) if arm else None
    trials = []

    def measure(engine, sweep, value, n_points, n_templates):
        runs, error = [], ""
        for r in range(repeats):
            rng = np.random.default_rng(derive_seed(seed, object_name, r, f"{sweep}:{value}"))
            pts, m = resize_cloud(cloud.points, mask, n_points, rng)
            try:
                res = engine.query(pts, m, cluster=c.name, k=n_templates, seed=seed + r,
                                   viewpoint=cloud.viewpoint)
            except Exception as exc:  # recorded in the row: one size must not end the sweep
                error = f"{type(exc).__name__}: {exc}"
                bar.update(repeats - r)
                break
            runs.append(res)
            bar.update(1)
        if error:
            trials.append({"sweep": sweep, "points": int(n_points), "templates": int(n_templates),
                           "repeats": repeats, "error": error})
            return
        sec = {k: float(np.median([x.seconds[k] for x in runs])) for k in runs[0].seconds}
        row = {"sweep": sweep, "points": int(n_points), "templates": int(n_templates),
               "repeats": repeats, "seconds": sec, "error": "",
               "align_per_template_s": sec["align"] / n_templates,
               "queries_per_second": 1.0 / sec["total"] if sec["total"] > 0 else None,
               "grasps": [len(x) for x in runs],
               "feasible_templates": [x.rejection_counts()["feasible_templates"] for x in runs]}
        trials.append(row)

    total = repeats * (len(sizes) + len(library_sizes))
    with progress_bar(total, "speed queries", progress) as bar:
        engine = GraspEngine(TemplateLibrary(templates, clusters=lib.clusters), hand,
                             arm=arm_model).prepare()
        t = time.perf_counter()
        engine.query(cloud.points, mask, cluster=c.name, k=len(templates), seed=seed,
                     viewpoint=cloud.viewpoint)
        warmup = time.perf_counter() - t
        for n in sizes:
            measure(engine, "scene_size", n, n, len(templates))
        for m in library_sizes:
            sub = TemplateLibrary(replicate_templates(templates, m), clusters=lib.clusters)
            eng = GraspEngine(sub, hand, arm=arm_model).prepare()
            measure(eng, "library_size", m, len(cloud.points), m)
    scene_rows = [r for r in trials if r["sweep"] == "scene_size" and not r["error"]]
    lib_rows = [r for r in trials if r["sweep"] == "library_size" and not r["error"]]
    summary = {
        "object": object_name, "view_points": int(len(cloud.points)),
        "part_points": int(mask.sum()), "warmup_query_s": warmup,
        "scene_size": scene_rows, "library_size": lib_rows,
        "errors": [{k: r[k] for k in ("sweep", "points", "templates", "error")}
                   for r in trials if r["error"]],
        "growth_exponent": {
            "total_vs_points": _slope([r["points"] for r in scene_rows],
                                      [r["seconds"]["total"] for r in scene_rows]),
            "prepare_vs_points": _slope([r["points"] for r in scene_rows],
                                        [r["seconds"]["prepare"] for r in scene_rows]),
            "align_vs_points": _slope([r["points"] for r in scene_rows],
                                      [r["seconds"]["align"] for r in scene_rows]),
            "total_vs_templates": _slope([r["templates"] for r in lib_rows],
                                         [r["seconds"]["total"] for r in lib_rows]),
            "align_vs_templates": _slope([r["templates"] for r in lib_rows],
                                         [r["seconds"]["align"] for r in lib_rows]),
        },
    }
    settings = {"object": object_name, "hand": hand, "cluster": c.name, "parts": list(parts),
                "seed": int(seed), "sizes": sizes, "library_sizes": library_sizes,
                "repeats": repeats, "arm": arm, "base_templates": [t.id for t in templates],
                "library": library_facts(lib, folder),
                "densify": "subsample below the view's size; above it, the view repeated with "
                           "1 mm Gaussian jitter per copy",
                "executor": {"executor": "in-process", "workers": 1}}
    return BenchResult("speed", settings, summary, tuple(trials), format_speed_table(summary),
                       machine_info(), time.perf_counter() - t0)


def format_speed_table(summary) -> str:
    """The speed summary as markdown: one table per sweep, then the growth exponents."""
    out = (f"Object {summary['object']!r}: view of {summary['view_points']} points "
           f"({summary['part_points']} on the part); first query (compile/load and warm-up) "
           f"{summary['warmup_query_s']:.2f} s, excluded below.\n\n")
    for key, title in (("scene_size", "Against scene size"),
                       ("library_size", "Against library size")):
        rows = summary[key]
        if not rows:
            continue
        # every stage the engine timed, in its order, so that the stages add up to the total
        stages = [k for k in rows[0]["seconds"] if k != "total"]
        head = ("| points | templates | total (s) | " + " | ".join(
            "IK" if k == "ik" else k for k in stages) + " | align per template (s) | queries/s "
            "| feasible templates |\n|" + "---:|" * (len(stages) + 6))
        out += f"{title} (median of {rows[0]['repeats']} queries)\n\n{head}\n"
        for r in rows:
            s = r["seconds"]
            qps = r["queries_per_second"]
            out += (f"| {r['points']} | {r['templates']} | {s['total']:.3f} | "
                    + "".join(f"{s.get(k, 0.0):.3f} | " for k in stages)
                    + f"{r['align_per_template_s']:.3f} | {'-' if qps is None else f'{qps:.2f}'} | "
                    f"{'/'.join(str(x) for x in r['feasible_templates'])} |\n")
        out += "\n"
    for e in summary["errors"]:
        out += (f"Failed: {e['points']} points, {e['templates']} templates: {e['error']}\n")
    if summary["errors"]:
        out += "\n"
    g = summary["growth_exponent"]
    out += ("Growth exponents (time ~ size**b, log-log fit): " + ", ".join(
        f"{k.replace('_', ' ')} {'-' if v is None else f'{v:.2f}'}" for k, v in g.items()) + ".\n")
    return out

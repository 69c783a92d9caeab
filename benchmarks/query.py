"""How long does a grasp query take, and where does the time go?

A simulated 640x480 depth view of an object (default: the novel box and the
training mug), queried with the default library's templates for the Franka
hand and the Panda arm, after a warm-up query (compilation, scene preparation).
Prints seconds per stage (alignment, collision, IK), per template, and the
feasible grasps found (quality beside speed), and writes JSON. Each object is
queried by the engine's alignment settings (``EngineConfig().align``) and by
the full-size search ``AlignConfig()`` as the peer, in the same process, and
the ratio of their times is printed.

    python benchmarks/query.py [--objects box mug-tall] [--repeats 3] [--json-out out/bench_query.json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graspmatch.bench.report import machine_info, write_json
from graspmatch.core.alignment import AlignConfig
from graspmatch.data import default_library
from graspmatch.engine import EngineConfig, GraspEngine
from graspmatch.library.templates import TemplateLibrary
from graspmatch.robots.arm import load_arm
from graspmatch.sim.judge import GraspJudge
from graspmatch.sim.labelled import simulated_view


def main(argv=None):
    """Run the query benchmark: print its table and write its JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["box", "mug-tall"])
    ap.add_argument("--part", default="body")
    ap.add_argument("--library", default=str(default_library()))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json-out", default="out/bench_query.json")
    args = ap.parse_args(argv)

    library = TemplateLibrary.load(args.library)
    rows = []
    configs = [("engine", EngineConfig()), ("AlignConfig()", EngineConfig(align=AlignConfig()))]
    for name, (label, config) in [(n, c) for n in args.objects for c in configs]:
        scene, view, cloud = simulated_view(name, seed=args.seed)
        part = cloud.part_mask(args.part)
        arm = load_arm("panda", "franka", T_world_base=cloud.T_world_base)
        engine = GraspEngine(library, "franka", arm=arm, config=config).prepare()
        n_templates = len(library.select(cluster=args.part if args.part in
                                         [c.name for c in library.clusters] else None,
                                         hand="franka"))
        t = time.perf_counter()
        engine.query(cloud.points, part, cluster="body", k=5, seed=args.seed,
                     viewpoint=cloud.viewpoint)  # warm-up, timed apart
        warm = time.perf_counter() - t
        runs = []
        for r in range(args.repeats):
            res = engine.query(cloud.points, part, cluster="body", k=5, seed=args.seed + r,
                               viewpoint=cloud.viewpoint)
            runs.append(res)
        sec = {k: float(np.median([x.seconds[k] for x in runs])) for k in runs[0].seconds}
        judge = GraspJudge(scene, "franka")
        ok = [bool(judge.judge(g.T_world_wrist, g.grasp_type)) for g in runs[0]]
        rows.append({
            "object": name, "align": label, "points": int(len(cloud.points)),
            "part_points": int(part.sum()),
            "templates": n_templates, "first_query_s": warm, "seconds": sec,
            "per_template_s": sec["total"] / max(n_templates, 1),
            "grasps": len(runs[0]), "grasps_judged_successful": int(sum(ok)),
            "rejections": runs[0].rejection_counts(),
        })
    print(f"{'object':<10} {'search':<14} {'points':>7} {'tmpl':>4} {'total s':>8} {'per tmpl':>9} "
          f"{'align':>7} {'collision':>9} {'IK':>7} {'prepare':>8} {'grasps':>6} {'judge ok':>8} "
          f"{'first s':>8}")
    for r in rows:
        s = r["seconds"]
        print(f"{r['object']:<10} {r['align']:<14} {r['points']:>7} {r['templates']:>4} "
              f"{s['total']:>8.3f} "
              f"{r['per_template_s'] * 1000:>7.0f}ms {s['align']:>7.3f} {s['collision']:>9.4f} "
              f"{s['ik']:>7.4f} {s['prepare']:>8.4f} {r['grasps']:>6} {r['grasps_judged_successful']:>8} "
              f"{r['first_query_s']:>8.2f}")
    for name in args.objects:
        a, b = [r for r in rows if r["object"] == name]
        ratio = a["seconds"]["align"] / b["seconds"]["align"]
        a["align_time_ratio_to_full_search"] = ratio
        print(f"{name}: the engine's alignment takes {ratio:.2f}x the full-size search's time")
    payload = {"settings": vars(args), "machine": machine_info(), "results": rows}
    print(f"JSON: {write_json(args.json_out, payload)}")


if __name__ == "__main__":
    main()

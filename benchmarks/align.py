"""How reliable and how fast is template alignment, on real sensor data and on an engine-like query?

Part 1 runs Nuklei's two example cases (bottle in a table top, spray can in
its view; files in mm under ../shared/data/nuklei) through graspmatch.core.alignment
and through Open3D's FPFH + RANSAC + point-to-plane ICP in one process, over
several seeds, on the scene as recorded (prepared once, then reused, as the
engine does) and moved by a random rigid transform (a new scene each time,
so its preparation is timed too). A run is correct when the model centroid
lands within 10 mm of the reference pose and the model's long axis within 10
degrees. Rounds are interleaved (graspmatch, then Open3D, seed by seed) and
repeated; times are medians over every run. Nuklei's own time comes from
reference.json (measured with Nuklei on this kind of machine).

Part 2 is the engine's workload: a simulated 640x480 depth view of a table
with the target and two distractors (~100k points), a part box from the
part's points, and 8 templates (0.08 m cube crops of the target's mesh
sample in wrist-like frames, the wrist 6 cm behind a surface point looking
at it), each aligned with ``part=box, n_results=8`` on the same scene
object. It reports the time per template over the whole query (levels built
on first use included) and two quality figures: the best pose on the target's
surface (median point distance below 3 mm) and its score at least 0.97 of
the score at the true pose (the search found a maximum as good as the truth).
The patches are centred on surface points that face the camera, and the
second figure counts only templates whose true pose scores above 0.3 (in
view). Both the default AlignConfig and AlignConfig.for_parts() are run.

Part 3 is the synthetic set: one-sided noisy views of an asymmetric mesh at
random poses (graspmatch.sim.synthetic, the cases of the tests), each aligned
with several seeds with free space (the default) and without it
(``AlignConfig(free_space=0)``); a run is correct within 10 mm ADD.

Compile time is measured apart. The machine's load average is printed and
stored beside the figures (the 2 cores are shared). Writes JSON (--json-out).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from graspmatch.bench.report import machine_info, write_json
from graspmatch.core.alignment import AlignConfig, align, clear_scene_cache, prepare_scene
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.native import search
from graspmatch.obb import OrientedBox
from graspmatch.poses import random_transforms
from graspmatch.sim import synthetic
from graspmatch.sim.scene import make_scene
from graspmatch.sim.sensor import DepthCamera, default_view

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuklei"
CASES = [("bottle_in_tabletop", "bottle.xyz", "tabletop.xyz", 3.5),
         ("spray_in_spray_view", "spray.ply", "spray_view.pcd", 4.7)]
VISIBLE_SCORE = 0.3  # normalised score of the true pose above which its patch is in view
ENGINE_SCENES = [("mug-tall", "handle"), ("mug-tall", "body"), ("container", "body"),
                 ("container", "rim")]


def errors(model_points, T, T_ref):
    c = model_points.mean(0)
    _, vecs = np.linalg.eigh(np.cov((model_points - c).T))
    axis = vecs[:, 2]
    d = np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_ref[:3, :3] @ c + T_ref[:3, 3]))
    a = np.degrees(np.arccos(min(1.0, abs((T[:3, :3] @ axis) @ (T_ref[:3, :3] @ axis)))))
    return float(d), float(a)


def open3d_align(model_pts, scene_pts, voxel, seed):
    """FPFH features, RANSAC on feature matches, then point-to-plane ICP (metres)."""
    import open3d as o3d

    o3d.utility.random.seed(int(seed))
    reg = o3d.pipelines.registration

    def prep(p):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(p, dtype=np.float64)))
        down = pc.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        fpfh = reg.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return down, fpfh

    src, fs = prep(model_pts)
    dst, fd = prep(scene_pts)
    dist = 1.5 * voxel
    ransac = reg.registration_ransac_based_on_feature_matching(
        src, dst, fs, fd, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    icp = reg.registration_icp(src, dst, voxel, ransac.transformation,
                               reg.TransformationEstimationPointToPlane())
    return np.asarray(icp.transformation)


def _summary(rows, key="seconds"):
    t = np.array([r[key] for r in rows])
    return {"median_seconds": float(np.median(t)), "p90_seconds": float(np.percentile(t, 90)),
            "mean_seconds": float(t.mean())}


def nuklei_part(args, ref):
    out = {}
    print(f"{'case':22} {'method':11} {'ok':>7} {'median s':>9} {'p90 s':>7}  "
          "(graspmatch: recorded scene, prepared once / moved scene, prepared per run)")
    for key, model_file, scene_file, nuklei_s in CASES:
        T_ref = np.array(ref[key]["T_scene_model"])
        T_ref[:3, 3] *= 1e-3
        model = SurfaceDistribution.from_file(DATA / model_file, units="mm")
        scene = SurfaceDistribution.from_file(DATA / scene_file, units="mm")
        clear_scene_cache()
        t = time.perf_counter()
        align(model, scene, seed=0)  # compiles or loads the kernels, prepares the scene
        compile_s = time.perf_counter() - t
        rng = np.random.default_rng(2024)
        moves = [np.eye(4)] * args.seeds + list(random_transforms(args.seeds, rng, 0.5))
        moved = [None] * args.seeds + [G for G in moves[args.seeds:]]
        rows = {"graspmatch": [], "open3d": []}
        for rep in range(args.repeats):
            for k, G in enumerate(moves):
                # a moved scene is a new object: its preparation is part of its time
                s = scene if moved[k] is None else scene.transform(G)
                Tr = G @ T_ref
                t = time.perf_counter()
                res = align(model, s, seed=k)
                dt = time.perf_counter() - t
                d, a = errors(model.positions, res.best, Tr)
                rows["graspmatch"].append({"seed": k, "round": rep, "moved": moved[k] is not None,
                                           "seconds": dt, "centroid_mm": d * 1e3, "axis_deg": a,
                                           "score": float(res.scores[0]), "phases": res.seconds})
                if not args.skip_open3d:
                    t = time.perf_counter()
                    T_o3d = open3d_align(model.positions, s.positions, args.voxel_mm * 1e-3, k)
                    dt = time.perf_counter() - t
                    d, a = errors(model.positions, T_o3d, Tr)
                    rows["open3d"].append({"seed": k, "round": rep, "moved": moved[k] is not None,
                                           "seconds": dt, "centroid_mm": d * 1e3,
                                           "axis_deg": a})
        case = {"compile_seconds": compile_s, "nuklei_seconds": nuklei_s,
                "nuklei_note": ref[key].get("note", "")}
        for method, rs in rows.items():
            if not rs:
                continue
            first = [r for r in rs if r["round"] == 0]  # correctness: deterministic per seed
            ok = sum(r["centroid_mm"] < 10 and r["axis_deg"] < 10 for r in first)
            case[method] = {"runs": rs, "correct": ok, "of": len(first), **_summary(rs)}
            line = (f"{key:22} {method:11} {ok:>3}/{len(first):<3} "
                    f"{case[method]['median_seconds']:9.3f} {case[method]['p90_seconds']:7.3f}")
            if method == "graspmatch":
                rec = _summary([r for r in rs if not r["moved"]])["median_seconds"]
                mov = _summary([r for r in rs if r["moved"]])["median_seconds"]
                case[method]["median_seconds_recorded"] = rec
                case[method]["median_seconds_moved"] = mov
                line += f"  ({rec:.3f} / {mov:.3f})"
            print(line)
        gm = case["graspmatch"]["median_seconds"]
        case["speedup_over_nuklei"] = nuklei_s / gm
        msg = (f"{'':22} compile {compile_s:.2f} s; graspmatch is {nuklei_s / gm:.1f}x faster "
               f"than Nuklei's {nuklei_s} s")
        if "open3d" in case:
            ratio = gm / case["open3d"]["median_seconds"]
            case["median_time_ratio_graspmatch_over_open3d"] = ratio
            msg += f", {ratio:.2f}x Open3D's median"
        print(msg)
        out[key] = case
    return out


def wrist_templates(obj, part, n, rng, eye_obj, roi=0.08, back=0.06):
    """n template patches of a part, each in a wrist-like frame: (SurfaceDistribution, T_obj_wrist).

    The wrist looks along -normal at a random surface point of the part that
    faces the camera at ``eye_obj`` (object frame), from ``back`` metres; the
    patch is the cube of side ``roi`` (wrist axes) around that point, cut from
    an even 4000-point sample of the object's mesh.
    """
    import trimesh

    pts, face = trimesh.sample.sample_surface_even(obj.mesh, 4000, seed=int(rng.integers(1 << 30)))
    nrm = obj.mesh.face_normals[face]
    facing = np.sum(nrm * (eye_obj - pts), axis=1) > 0
    on_part = np.flatnonzero((obj.face_parts[face] == obj.part_index(part)) & facing)
    out = []
    for _ in range(n):
        i = rng.choice(on_part)
        z = -nrm[i]
        a = rng.normal(size=3)
        x = a - (a @ z) * z
        x /= np.linalg.norm(x)
        T_obj_wrist = np.eye(4)
        T_obj_wrist[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T_obj_wrist[:3, 3] = pts[i] - back * z
        T_wrist_obj = np.linalg.inv(T_obj_wrist)
        p = pts @ T_wrist_obj[:3, :3].T + T_wrist_obj[:3, 3]
        c = T_wrist_obj[:3, :3] @ pts[i] + T_wrist_obj[:3, 3]
        inside = np.all(np.abs(p - c) <= roi / 2, axis=1)
        out.append((SurfaceDistribution(p[inside], (nrm @ T_wrist_obj[:3, :3].T)[inside]),
                    T_obj_wrist))
    return out


def engine_part(args):
    out = {}
    for name, cfg in (("default", AlignConfig()), ("for_parts", AlignConfig.for_parts())):
        clear_scene_cache()
        print(f"\nengine-like queries, AlignConfig{'.for_parts' if name != 'default' else ''}(): "
              f"{args.templates} templates per query, part box, n_results=8, one scene object "
              "per query")
        out[name] = _engine_queries(args, cfg)
    return out


def _engine_queries(args, cfg):
    import trimesh
    from scipy.spatial import cKDTree

    queries = []
    print(f"{'scene':28} {'points':>7} {'first s':>8} {'median s':>9} {'mean s':>7} "
          f"{'on surface':>10} {'>=0.97 truth':>12}")
    for q, (target, part) in enumerate(ENGINE_SCENES[:args.engine_scenes]):
        rng = np.random.default_rng(100 + q)
        sc = make_scene(target, seed=q, distractors=2)
        T_world_camera = default_view(sc, seed=q)
        view = DepthCamera(seed=q).capture(sc, T_world_camera, seed=q)
        points, _, _ = view.cloud()
        dist = SurfaceDistribution.from_arrays(points, viewpoint=T_world_camera[:3, 3])
        box = OrientedBox.from_points(view.part_points(0, part))
        eye_obj = np.linalg.inv(sc.T_world_obj[0]) @ np.r_[T_world_camera[:3, 3], 1.0]
        templates = wrist_templates(sc.target, part, args.templates, rng, eye_obj[:3])
        surface = cKDTree(trimesh.sample.sample_surface_even(sc.object_mesh_world(0), 30000,
                                                             seed=1)[0])
        rows = []
        for k, (tmpl, T_obj_wrist) in enumerate(templates):
            t = time.perf_counter()
            res = align(tmpl, dist, part=box, n_results=8, seed=1000 * q + k, config=cfg)
            dt = time.perf_counter() - t
            T_true = sc.T_world_obj[0] @ T_obj_wrist
            moved = tmpl.positions @ res.best[:3, :3].T + res.best[:3, 3]
            on_surface = float(np.median(surface.query(moved)[0]))
            # the score at the true pose, on the level the scores come from
            prep = prepare_scene(dist)
            lev = next(lv for lv in reversed(prep._levels.values())
                       if lv.h == res.h and lv.index is not None)
            true_raw = np.empty(1)
            search.score_poses(lev.index, np.ascontiguousarray(T_true[None]), tmpl.positions,
                               tmpl.orientations, tmpl.weights, 0, true_raw)
            rows.append({"template": k, "points": len(tmpl), "seconds": dt,
                         "phases": res.seconds, "on_surface_mm": on_surface * 1e3,
                         "score": float(res.scores[0]),
                         "true_score": float(true_raw[0] / res.normaliser)})
        t = np.array([r["seconds"] for r in rows])
        on = sum(r["on_surface_mm"] < 3.0 for r in rows)
        # a true pose is visible when its score is that of a one-sided view at least
        visible = [r for r in rows if r["true_score"] > VISIBLE_SCORE]
        good = sum(r["score"] >= 0.97 * r["true_score"] for r in visible)
        name = f"{target}/{part}"
        print(f"{name:28} {len(dist):7d} {t[0]:8.3f} {np.median(t):9.3f} {t.mean():7.3f} "
              f"{on:>6}/{len(rows):<3} {good:>8}/{len(visible):<3}")
        queries.append({"scene": name, "points": len(dist), "part_extents_m": box.extents.tolist(),
                        "rows": rows, "first_seconds": float(t[0]),
                        "median_seconds": float(np.median(t)), "mean_seconds": float(t.mean()),
                        "on_surface": on, "as_good_as_truth": good, "visible": len(visible),
                        "of": len(rows)})
    allt = np.array([r["seconds"] for qq in queries for r in qq["rows"]])
    summary = {"median_seconds_per_template": float(np.median(allt)),
               "mean_seconds_per_template": float(allt.mean()),
               "on_surface": sum(qq["on_surface"] for qq in queries),
               "as_good_as_truth": sum(qq["as_good_as_truth"] for qq in queries),
               "visible": sum(qq["visible"] for qq in queries),
               "of": sum(qq["of"] for qq in queries)}
    print(f"{'all':28} {'':7} {'':8} {summary['median_seconds_per_template']:9.3f} "
          f"{summary['mean_seconds_per_template']:7.3f} {summary['on_surface']:>6}/"
          f"{summary['of']:<3} {summary['as_good_as_truth']:>8}/{summary['visible']:<3}")
    return {"queries": queries, **summary}


def synthetic_part(args):
    cases = synthetic.cases(args.synthetic, seed=args.synthetic_seed)
    out = {"cases": args.synthetic, "case_seed": args.synthetic_seed,
           "seeds_per_case": args.synthetic_seeds}
    print(f"\nsynthetic one-sided views: {args.synthetic} cases x {args.synthetic_seeds} seeds "
          f"(case generator seed {args.synthetic_seed}), correct within 10 mm ADD")
    print(f"{'config':24} {'ok':>9} {'median s':>9}")
    for name, cfg in (("free space (default)", AlignConfig()),
                      ("no free space", AlignConfig(free_space=0.0))):
        ok, times, wrong = 0, [], []
        for k, (T, template, scene) in enumerate(cases):
            for s in range(args.synthetic_seeds):
                res = align(template, scene, seed=1000 * s + k, config=cfg)
                times.append(res.seconds["total"])
                good = synthetic.add_error(template.positions, res.best, T) < 0.01
                ok += good
                if not good:
                    wrong.append([k, s])
        n = len(cases) * args.synthetic_seeds
        out[name] = {"correct": ok, "of": n, "median_seconds": float(np.median(times)),
                     "wrong_case_seed": wrong}
        print(f"{name:24} {ok:>4}/{n:<4} {np.median(times):9.3f}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per case and per scene pose")
    ap.add_argument("--repeats", type=int, default=2, help="timing rounds over the seeds")
    ap.add_argument("--voxel-mm", type=float, default=6.0, help="Open3D voxel size (mm)")
    ap.add_argument("--engine-scenes", type=int, default=4,
                    help=f"engine-like queries to run (at most {len(ENGINE_SCENES)}; 0: none)")
    ap.add_argument("--templates", type=int, default=8, help="templates per engine-like query")
    ap.add_argument("--omp-wait", choices=("default", "passive"), default="default",
                    help="OMP_WAIT_POLICY for this run (passive: idle threads sleep instead "
                    "of spinning, which matters on shared cores)")
    ap.add_argument("--synthetic", type=int, default=20,
                    help="synthetic one-sided views (0: none)")
    ap.add_argument("--synthetic-seeds", type=int, default=5, help="seeds per synthetic view")
    ap.add_argument("--synthetic-seed", type=int, default=7,
                    help="seed of the synthetic case generator (7: the tests' cases)")
    ap.add_argument("--json-out", default="out/bench_align_nuklei.json")
    ap.add_argument("--skip-open3d", action="store_true")
    args = ap.parse_args(argv)
    if args.omp_wait == "passive":
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"  # read when OpenMP starts (first kernel)
    if not (DATA / "reference.json").is_file():
        print(f"reference data not found at {DATA}", file=sys.stderr)
        return 2

    ref = json.loads((DATA / "reference.json").read_text())
    load_before = os.getloadavg()
    print(f"load average before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f} "
          f"({os.cpu_count()} cpus), OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '')}")
    results = {"machine": machine_info(), "config": repr(AlignConfig()),
               "seeds": args.seeds, "repeats": args.repeats, "voxel_mm": args.voxel_mm,
               "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
               "load_before": load_before, "cases": nuklei_part(args, ref)}
    if args.engine_scenes > 0:
        results["engine"] = engine_part(args)
    if args.synthetic > 0:
        results["synthetic"] = synthetic_part(args)
    results["load_after"] = os.getloadavg()
    print(f"load average after: {results['load_after'][0]:.2f} {results['load_after'][1]:.2f} "
          f"{results['load_after'][2]:.2f}")
    path = write_json(args.json_out, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

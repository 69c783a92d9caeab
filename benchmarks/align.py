"""How reliable and how fast is template alignment on real sensor data?

Runs Nuklei's two example cases (bottle in a table top, spray can in its view;
files in mm under ../shared/data/nuklei) through graspmatch.align and through
Open3D's FPFH + RANSAC + point-to-plane ICP in one process, over several
seeds, on the scene as recorded and moved by a random rigid transform. A run
is correct when the model centroid lands within 10 mm of the reference pose
and the model's long axis within 10 degrees. Prints success counts and the
median-time ratio; writes JSON (--json-out). Compile time is measured apart.
Nuklei's own time comes from reference.json (measured with Nuklei on this
kind of machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_json  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuklei"
CASES = [("bottle_in_tabletop", "bottle.xyz", "tabletop.xyz"),
         ("spray_in_spray_view", "spray.ply", "spray_view.pcd")]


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds per case and per scene pose")
    ap.add_argument("--voxel-mm", type=float, default=6.0, help="Open3D voxel size (mm)")
    ap.add_argument("--json-out", default="out/bench_align.json")
    ap.add_argument("--skip-open3d", action="store_true")
    args = ap.parse_args(argv)
    if not (DATA / "reference.json").is_file():
        print(f"reference data not found at {DATA}", file=sys.stderr)
        return 2

    from graspmatch.align import AlignConfig, align
    from graspmatch.poses import random_transforms
    from graspmatch.surface import SurfaceDistribution

    ref = json.loads((DATA / "reference.json").read_text())
    results = {"machine": machine_info(), "config": repr(AlignConfig()),
               "seeds": args.seeds, "voxel_mm": args.voxel_mm, "cases": {}}
    print(f"{'case':22} {'method':11} {'ok':>7} {'median s':>9} {'p90 s':>7}")
    for key, model_file, scene_file in CASES:
        T_ref = np.array(ref[key]["T_scene_model"])
        T_ref[:3, 3] *= 1e-3
        model = SurfaceDistribution.from_file(DATA / model_file, units="mm")
        scene = SurfaceDistribution.from_file(DATA / scene_file, units="mm")
        t = time.perf_counter()
        align(model, scene, seed=0)  # compiles or loads the kernels
        compile_s = time.perf_counter() - t
        rng = np.random.default_rng(2024)
        moves = [np.eye(4)] * args.seeds + list(random_transforms(args.seeds, rng, 0.5))
        rows = {"graspmatch": [], "open3d": []}
        for k, G in enumerate(moves):
            s = scene if k < args.seeds else scene.transform(G)
            Tr = G @ T_ref
            t = time.perf_counter()
            res = align(model, s, seed=k)
            dt = time.perf_counter() - t
            d, a = errors(model.positions, res.best, Tr)
            rows["graspmatch"].append({"seed": k, "moved": k >= args.seeds, "seconds": dt,
                                       "centroid_mm": d * 1e3, "axis_deg": a,
                                       "score": float(res.scores[0]),
                                       "phases": res.seconds})
            if not args.skip_open3d:
                t = time.perf_counter()
                T_o3d = open3d_align(model.positions, s.positions, args.voxel_mm * 1e-3, k)
                dt = time.perf_counter() - t
                d, a = errors(model.positions, T_o3d, Tr)
                rows["open3d"].append({"seed": k, "moved": k >= args.seeds, "seconds": dt,
                                       "centroid_mm": d * 1e3, "axis_deg": a})
        case = {"compile_seconds": compile_s,
                "nuklei_seconds_reference": ref[key].get("note", "")}
        for method, rs in rows.items():
            if not rs:
                continue
            ok = sum(r["centroid_mm"] < 10 and r["axis_deg"] < 10 for r in rs)
            times = np.array([r["seconds"] for r in rs])
            case[method] = {"runs": rs, "correct": ok, "of": len(rs),
                            "median_seconds": float(np.median(times)),
                            "p90_seconds": float(np.percentile(times, 90))}
            print(f"{key:22} {method:11} {ok:>3}/{len(rs):<3} {np.median(times):9.3f} "
                  f"{np.percentile(times, 90):7.3f}")
        if "open3d" in case:
            case["median_time_ratio_graspmatch_over_open3d"] = (
                case["graspmatch"]["median_seconds"] / case["open3d"]["median_seconds"])
        nuklei_s = 3.5 if key.startswith("bottle") else 4.7  # reference.json notes
        case["nuklei_seconds"] = nuklei_s
        case["speedup_over_nuklei"] = nuklei_s / case["graspmatch"]["median_seconds"]
        print(f"{'':22} compile {compile_s:.2f} s; graspmatch is "
              f"{case['speedup_over_nuklei']:.1f}x faster than Nuklei's {nuklei_s} s"
              + (f", {case['median_time_ratio_graspmatch_over_open3d']:.2f}x Open3D's median"
                 if "open3d" in case else ""))
        results["cases"][key] = case
    path = write_json(args.json_out, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

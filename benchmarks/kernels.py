"""How fast is the compiled core? Density evaluation and Monte Carlo correlation.

(a) density of 1e6 query points in a 1e5-point scene;
(b) correlation of 1e4 poses x 500 template samples on a 5e4-point scene.

The peer is the same computation with scipy's cKDTree (neighbour search) and
numpy (kernel arithmetic), run in this process. Its rate (kernel evaluations
per second) is measured on a subset of the queries, since the computation is
the same per query. A kernel evaluation is one (query, scene kernel) pair
within the kernel's support; both sides count the same pairs.

Each rate is also given as a share of the kernel's compute limit: threads x
clock x 16 double flop per cycle (AVX2 FMA: 2 units x 4 lanes x 2) over about
25 flop per evaluation (distance, kernel, orientation kernel, two exps). The
clock is an assumption (--ghz, 3.0 by default), printed with the figures.

    python benchmarks/kernels.py [--json-out out/bench_kernels.json] [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graspmatch.bench.report import best_of, machine_info, write_json
from graspmatch.core import density
from graspmatch.core.kernels import concentration
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.poses import random_rotations

#: double-precision flop per cycle and core with AVX2 FMA (2 units x 4 lanes x 2)
FLOP_PER_CYCLE = 16
#: flop of one kernel evaluation: distance, position kernel, orientation kernel, exps
FLOP_PER_EVALUATION = 25


def surface_cloud(n, rng):
    """Points on a table-top-like surface: a 1 m x 1 m plane with a few spheres on it (metres)."""
    n_plane = n // 2
    p_plane = np.column_stack([rng.uniform(-0.5, 0.5, n_plane), rng.uniform(-0.5, 0.5, n_plane),
                               np.zeros(n_plane)])
    n_plane_normals = np.tile([0.0, 0.0, 1.0], (n_plane, 1))
    m = n - n_plane
    centres = rng.uniform(-0.4, 0.4, (8, 3))
    centres[:, 2] = 0.1
    d = rng.standard_normal((m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p_sph = centres[rng.integers(0, 8, m)] + 0.08 * d
    pos = np.vstack([p_plane, p_sph])
    nor = np.vstack([n_plane_normals, d])
    return pos, nor


def reference_density(scene, queries_p, queries_o):
    """cKDTree neighbour search + numpy kernels; returns (values, pairs)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(scene.positions)
    r = scene.support
    lists = tree.query_ball_point(queries_p, r, workers=-1, return_sorted=False)
    lengths = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    cols = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
    rows = np.repeat(np.arange(len(lists)), lengths)
    d = np.linalg.norm(scene.positions[cols] - queries_p[rows], axis=1)
    kp = np.maximum(0.0, 1.0 - d / (2 * scene.h))
    dot = np.abs(np.einsum("ij,ij->i", scene.orientations[cols], queries_o[rows]))
    v = scene.weights[cols] * kp * np.exp(concentration(scene.sigma, scene.kind) * (dot - 1.0))
    return np.bincount(rows, weights=v, minlength=len(lists)), int(len(cols))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json-out", default="out/bench_kernels.json")
    ap.add_argument("--quick", action="store_true", help="10x smaller problems (a smoke run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ghz", type=float, default=3.0,
                    help="the clock assumed for the compute limit (GHz)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    f = 10 if args.quick else 1
    results = {"settings": {"seed": args.seed, "quick": args.quick}, "machine": machine_info()}

    # ---------------------------------------------------------------- density
    n_scene, n_query = 100_000 // f, 1_000_000 // f
    pos, nor = surface_cloud(n_scene, rng)
    scene = SurfaceDistribution(pos, nor, kind="s2p", h=0.01, sigma=0.4)
    qpos, qnor = surface_cloud(n_query, rng)
    qpos += rng.normal(0, 0.003, qpos.shape)
    t = time.perf_counter()
    # compile (or load from cache) and build the index large batches use (cell lists)
    density.evaluate(scene, qpos[:density.CELL_LISTS_ABOVE], qnor[:density.CELL_LISTS_ABOVE])
    compile_s = time.perf_counter() - t
    secs, (vals, _) = best_of(
        lambda: density.evaluate(scene, qpos, qnor, count=False), 3)
    pairs = density.evaluate(scene, qpos, qnor)[1]  # counted apart, untimed
    sub = max(1, n_query // 20)
    ref_secs, (ref_vals, ref_pairs) = best_of(
        lambda: reference_density(scene, qpos[:sub], qnor[:sub]), 1)
    np.testing.assert_allclose(vals[:sub], ref_vals, rtol=1e-9, atol=1e-14)
    rate, ref_rate = pairs / secs, ref_pairs / ref_secs
    results["density"] = {
        "scene_points": n_scene, "queries": n_query, "h_m": scene.h,
        "kernel_evaluations": pairs, "seconds": secs, "evaluations_per_s": rate,
        "reference_queries": sub, "reference_seconds": ref_secs,
        "reference_evaluations_per_s": ref_rate, "ratio": rate / ref_rate,
        "first_call_seconds": compile_s,
    }

    # ------------------------------------------------------------ correlation
    n_scene, n_poses, n_samples = 50_000 // f, 10_000 // f, 500
    pos, nor = surface_cloud(n_scene, rng)
    scene = SurfaceDistribution(pos, nor, kind="s2p", h=0.01, sigma=0.4)
    # template: a patch of the scene; poses: near the truth (a search's late phase)
    patch = np.linalg.norm(pos - pos[0], axis=1) < 0.06
    template = scene.subset(patch)
    T = np.tile(np.eye(4), (n_poses, 1, 1))
    small = random_rotations(n_poses, rng)
    T[:, :3, :3] = np.eye(3) * 0.7 + small * 0.3
    T[:, :3, :3] = np.linalg.qr(T[:, :3, :3])[0] * np.sign(
        np.diagonal(np.linalg.qr(T[:, :3, :3])[1], axis1=1, axis2=2))[:, None, :]
    T[:, :3, 3] = rng.normal(0, 0.01, (n_poses, 3))
    T[np.linalg.det(T[:, :3, :3]) < 0, :3, 2] *= -1
    t = time.perf_counter()
    density.correlate(scene, template, T[:2], n_samples, 0)
    compile_s = time.perf_counter() - t
    secs, (scores, pairs) = best_of(lambda: density.correlate(scene, template, T, n_samples, 0), 3)

    def reference_corr(k):
        rng_s = np.random.default_rng(0)
        sel = density.draw_samples(template, n_samples, rng_s)
        sp, so = template.positions[sel], template.orientations[sel]
        out, tot = [], 0
        for Tp in T[:k]:
            v, c = reference_density(scene, sp @ Tp[:3, :3].T + Tp[:3, 3], so @ Tp[:3, :3].T)
            out.append(v.mean())
            tot += c
        return np.array(out), tot

    k = max(1, n_poses // 50)
    ref_secs, (ref_scores, ref_pairs) = best_of(lambda: reference_corr(k), 1)
    np.testing.assert_allclose(scores[:k], ref_scores, rtol=1e-9, atol=1e-14)
    rate, ref_rate = pairs / secs, ref_pairs / ref_secs
    results["correlation"] = {
        "scene_points": n_scene, "poses": n_poses, "samples": n_samples, "h_m": scene.h,
        "kernel_evaluations": pairs, "seconds": secs, "evaluations_per_s": rate,
        "poses_per_s": n_poses / secs, "reference_poses": k, "reference_seconds": ref_secs,
        "reference_evaluations_per_s": ref_rate, "ratio": rate / ref_rate,
        "first_call_seconds": compile_s,
    }

    threads = results["machine"]["numba_threads"]
    limit = threads * args.ghz * 1e9 * FLOP_PER_CYCLE / FLOP_PER_EVALUATION
    results["compute_limit"] = {"evaluations_per_s": limit, "threads": threads,
                                "ghz": args.ghz, "flop_per_cycle": FLOP_PER_CYCLE,
                                "flop_per_evaluation": FLOP_PER_EVALUATION}
    for name in ("density", "correlation"):
        results[name]["share_of_limit"] = results[name]["evaluations_per_s"] / limit
    print(f"{'case':<12} {'kernel evals':>13} {'seconds':>9} {'evals/s':>10} {'of limit':>9} "
          f"{'peer evals/s':>13} {'ratio':>7} {'first call s':>13}")
    for name in ("density", "correlation"):
        r = results[name]
        print(f"{name:<12} {r['kernel_evaluations']:>13.3e} {r['seconds']:>9.3f} "
              f"{r['evaluations_per_s']:>10.3e} {100 * r['share_of_limit']:>8.1f}% "
              f"{r['reference_evaluations_per_s']:>13.3e} "
              f"{r['ratio']:>6.1f}x {r['first_call_seconds']:>13.2f}")
    print(f"compute limit {limit:.2e}/s = {threads} threads x {args.ghz:g} GHz x "
          f"{FLOP_PER_CYCLE} flop/cycle / {FLOP_PER_EVALUATION} flop per evaluation")
    print(f"threads: {threads}; JSON: {write_json(args.json_out, results)}")


if __name__ == "__main__":
    main()

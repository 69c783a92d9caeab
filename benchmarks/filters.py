"""How fast are the grasp filters? Hand collision against a 50k-point scene, and arm IK.

(a) microseconds per hand collision query (Franka, Allegro) against a 50k-point
    table-top scene held as an octomap octree or as a BVH of merged voxel boxes
    (1 cm voxels), at random wrist poses above the table; also with a support
    plane and with target points ignored in the closing region;
(b) milliseconds per Panda IK solve for reachable targets (forward kinematics
    of random joints), for targets within the chain's reach bound but beyond
    the arm's workspace, and for targets 1.5 m away; and per warm-started
    pre-grasp/grasp/retreat sequence.

The peer of (a) is the same collision answer without the compiled bounding-box
prefilter: every link placed and passed to fcl.collide, in this process.
Wall and CPU time per call are printed (the CPU time of this process is less
disturbed by other work on shared cores). Success and collision counts are
printed beside the times; the collision
variants take turns over five rounds and the best round counts, since load
drifts on a shared machine. Compilation (or loading numba's cache) and model
loading are timed apart.

    python benchmarks/filters.py [--json-out out/bench_filters.json] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from graspmatch.bench.report import machine_info, write_json
from graspmatch.robots.arm import grasp_waypoints, load_arm
from graspmatch.robots.collision import Environment, check_hand, hand_links
from graspmatch.robots.hands import load_hand


def table_scene(n, rng):
    """A 0.8 m x 0.8 m table at z = 0 (60 % of the points) with boxes and cylinders on it."""
    n_table = int(0.6 * n)
    table = np.column_stack([rng.uniform(-0.4, 0.4, (n_table, 2)), rng.normal(0.0, 0.001, n_table)])
    parts, objects = [], []
    m = n - n_table
    k = 6
    for i in range(k):
        c = np.r_[rng.uniform(-0.3, 0.3, 2), 0.0]
        cnt = m // k if i < k - 1 else m - (k - 1) * (m // k)
        if i % 2 == 0:  # box
            e = rng.uniform(0.04, 0.12, 3)
            f = rng.integers(0, 5, cnt)  # five visible faces (not the bottom)
            u = rng.uniform(-0.5, 0.5, (cnt, 3)) * e
            ax = np.where(f < 4, f // 2, 2)
            sign = np.where(f == 4, 0.5, np.where(f % 2 == 0, -0.5, 0.5))
            u[np.arange(cnt), ax] = sign * e[ax]
            p = u + c + [0, 0, e[2] / 2]
        else:  # cylinder side
            r, h = rng.uniform(0.025, 0.05), rng.uniform(0.08, 0.2)
            a = rng.uniform(0, 2 * np.pi, cnt)
            p = np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a),
                                 rng.uniform(0, h, cnt)])
        parts.append(p)
        objects.append(p)
    return np.vstack([table, *parts]), objects


def random_wrist_poses(n, rng, z_range=(0.05, 0.35)):
    """Wrist poses over the table, approach (wrist z) downwards within 45 deg, random yaw."""
    out = np.empty((n, 4, 4))
    for i in range(n):
        yaw, tilt_dir = rng.uniform(0, 2 * np.pi, 2)
        tilt = rng.uniform(0, np.pi / 4)
        z = -np.array([np.sin(tilt) * np.cos(tilt_dir), np.sin(tilt) * np.sin(tilt_dir),
                       np.cos(tilt)])
        x0 = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        x = x0 - (x0 @ z) * z
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T[:3, 3] = [rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), rng.uniform(*z_range)]
        out[i] = T
    return out


def naive_check(env, hand, T, q):
    """The peer: place every link and ask fcl, no prefilter (points obstacle only)."""
    import fcl

    links = hand_links(hand)
    T_links = T @ hand.collision_piece_poses(q)
    for i in range(len(links.names)):
        obj = links.place(i, T_links[i])
        if fcl.collide(obj, env._voxels.obj, env._request, fcl.CollisionResult()):
            return True
    return False


def time_per_call(fn, items, repeats=3):
    """(best wall seconds per call, results, best CPU seconds per call) over a few runs."""
    best, best_cpu = np.inf, np.inf
    out = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = [fn(x) for x in items]
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best / len(items), out, best_cpu / len(items)


def interleaved(configs, items, rounds=5):
    """Best time per call of each config; the configs take turns (load drifts on shared CPUs)."""
    best = {k: (np.inf, None, np.inf) for k in configs}
    for _ in range(rounds):
        for k, fn in configs.items():
            t, c = time.perf_counter(), time.process_time()
            out = [fn(x) for x in items]
            dt = (time.perf_counter() - t) / len(items)
            dc = (time.process_time() - c) / len(items)
            if dt < best[k][0]:
                best[k] = (dt, out, min(dc, best[k][2]))
            else:
                best[k] = (best[k][0], best[k][1], min(dc, best[k][2]))
    return best


def bench_collision(n_points, n_queries, rng):
    pts, objects = table_scene(n_points, rng)
    poses = random_wrist_poses(n_queries, rng)
    rows, envs = [], {}
    for method in ("octree", "boxes"):
        t = time.perf_counter()
        envs[method] = Environment.from_points(pts, 0.01, method=method)
        build = time.perf_counter() - t
        rows.append({"what": f"build {method}", "seconds": build, "voxels": envs[method].n_voxels,
                     "boxes": envs[method].n_boxes})
    t = time.perf_counter()
    env_plane = Environment.from_points(pts, 0.01, support_plane="ransac", method="octree")
    rows.append({"what": "build octree + RANSAC plane", "seconds": time.perf_counter() - t,
                 "voxels": env_plane.n_voxels})
    results = []
    for hand_name in ("franka", "allegro"):
        t = time.perf_counter()
        hand = load_hand(hand_name)
        gt = hand.grasp_types[0]
        q = hand.preshape(gt)
        check_hand(envs["octree"], hand, poses[0], q)  # compile or load the kernel
        warm = time.perf_counter() - t
        configs = {
            "octree": lambda T: check_hand(envs["octree"], hand, T, q),
            "boxes": lambda T: check_hand(envs["boxes"], hand, T, q),
            "octree+plane": lambda T: check_hand(env_plane, hand, T, q),
            "octree, peer (no prefilter)": lambda T: naive_check(envs["octree"], hand, T, q),
        }
        timed = interleaved(configs, poses)
        answers = {k: [bool(r) for r in out] for k, (_, out, _) in timed.items()}
        for label, (dt, out, dc) in timed.items():
            row = {"hand": hand_name, "env": label, "us_per_query": dt * 1e6,
                   "cpu_us_per_query": dc * 1e6, "collisions": int(sum(answers[label])),
                   "queries": len(poses)}
            if label.endswith("peer (no prefilter)"):
                same = [a == b for a, b in zip(answers[label], answers["octree"])]
                row["agrees_with_octree"] = int(sum(same))
            else:
                row["fcl_tests_per_query"] = float(np.mean([r.exact_tests for r in out]))
            results.append(row)
        # closing-region rule: the hand centred on an object, that object's points ignored
        target = objects[0]
        c = target.mean(axis=0)
        grasp_poses = []
        for T in random_wrist_poses(max(50, n_queries // 10), rng, z_range=(0, 0)):
            T = T.copy()
            T[:3, 3] = c - (hand.T_wrist_tcp[2, 3]) * T[:3, 2]
            grasp_poses.append(T)

        def at_grasp(T, hand=hand, q=q, gt=gt, target=target):
            return check_hand(envs["octree"], hand, T, q, ignore_points_world=target, grasp_type=gt)

        t = time.perf_counter()
        at_grasp(grasp_poses[0])
        rows.append({"what": f"{hand_name}: split the target's voxels off (once per target)",
                     "seconds": time.perf_counter() - t})
        dt, out, dc = time_per_call(at_grasp, grasp_poses)
        results.append({"hand": hand_name,
                        "env": "octree, at grasp poses, target ignored in region",
                        "us_per_query": dt * 1e6, "cpu_us_per_query": dc * 1e6,
                        "collisions": int(sum(map(bool, out))),
                        "queries": len(grasp_poses),
                        "freed_voxels_mean": float(np.mean([r.freed_voxels for r in out]))})
        rows.append({"what": f"load {hand_name} + first query", "seconds": warm})
    return rows, results


def bench_ik(n_targets, rng):
    rows, results = [], []
    for hand_name in ("franka", "allegro"):
        t = time.perf_counter()
        arm = load_arm("panda", hand=hand_name)
        arm.ik(arm.fk(arm.home))  # compile or load the kernel
        rows.append({"what": f"load panda+{hand_name} + first IK",
                     "seconds": time.perf_counter() - t})
        Q = rng.uniform(arm.lower + 0.05, arm.upper - 0.05, (n_targets, 7))
        reachable = [arm.fk(q) for q in Q]
        seeds = iter(range(10**9))
        dt, out, dc = time_per_call(lambda T: arm.ik(T, seed=next(seeds)), reachable, repeats=1)
        ok = [r for r in out if r]
        results.append({"arm": f"panda+{hand_name}", "targets": "reachable (FK of random joints)",
                        "ms_per_solve": dt * 1e3, "cpu_ms_per_solve": dc * 1e3,
                        "success": len(ok), "n": len(out),
                        "iterations_mean": float(np.mean([r.iterations for r in out])),
                        "residual_max_ok": float(max(r.residual for r in ok)) if ok else None})
        # within the chain bound but beyond the workspace: last joint 0.82-0.87 m from the first
        far = []
        for _ in range(max(20, n_targets // 5)):
            d = rng.normal(size=3)
            d[2] = abs(d[2])
            d /= np.linalg.norm(d)
            T = np.eye(4)
            p7 = arm.shoulder + rng.uniform(0.82, 0.87) * d
            T_jw = arm.T_joint_wrist
            T[:3, 3] = p7 + T_jw[:3, :3].T @ T_jw[:3, 3]
            far.append(T)
        dt, out, dc = time_per_call(lambda T: arm.ik(T, seed=1), far, repeats=1)
        results.append({"arm": f"panda+{hand_name}",
                        "targets": "unreachable inside the reach bound",

                        "ms_per_solve": dt * 1e3, "cpu_ms_per_solve": dc * 1e3,
                        "success": int(sum(map(bool, out))),
                        "n": len(out), "reasons": sorted({r.reason for r in out})})
        away = []
        for d in rng.normal(size=(max(20, n_targets // 5), 3)):
            T = np.eye(4)
            T[:3, 3] = 1.5 * d / np.linalg.norm(d)
            away.append(T)
        dt, out, dc = time_per_call(lambda T: arm.ik(T), away)
        results.append({"arm": f"panda+{hand_name}", "targets": "1.5 m from the base",
                        "ms_per_solve": dt * 1e3, "cpu_ms_per_solve": dc * 1e3,
                        "success": int(sum(map(bool, out))),
                        "n": len(out), "reasons": sorted({r.reason for r in out})})
        seqs = [grasp_waypoints(T) for T in reachable[: max(20, n_targets // 5)]]
        dt, out, dc = time_per_call(lambda s: arm.check_sequence(s), seqs, repeats=1)
        results.append({"arm": f"panda+{hand_name}",
                        "targets": "pre-grasp/grasp/retreat, warm-started",
                        "ms_per_sequence": dt * 1e3, "cpu_ms_per_sequence": dc * 1e3,
                        "all_three_ok": int(sum(all(x) for x in out)),
                        "n": len(out)})
    return rows, results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json-out", default="out/bench_filters.json")
    ap.add_argument("--quick", action="store_true", help="fewer queries (a smoke run)")
    ap.add_argument("--points", type=int, default=50_000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(20240611)
    n_q = 300 if args.quick else 2000
    n_ik = 50 if args.quick else 300
    setup_c, coll = bench_collision(args.points, n_q, rng)
    setup_i, ik = bench_ik(n_ik, rng)

    print(f"hand collision, {args.points} scene points, 1 cm voxels")
    print(f"{'hand':8} {'environment':50} {'us/query':>9} {'cpu us':>7} {'collide':>8} {'of':>6}")
    for r in coll:
        print(f"{r['hand']:8} {r['env']:50} {r['us_per_query']:9.1f} {r['cpu_us_per_query']:7.1f} "
              f"{r['collisions']:8d} {r['queries']:6d}")
    for hand in ("franka", "allegro"):
        a = next(r for r in coll if r["hand"] == hand and r["env"] == "octree")
        b = next(r for r in coll if r["hand"] == hand and r["env"].startswith("octree, peer"))
        ratio = b["us_per_query"] / a["us_per_query"]
        print(f"  {hand}: the prefiltered octree query takes 1/{ratio:.1f} of the peer's time; "
              f"answers agree on {b['agrees_with_octree']}/{b['queries']}")

    print("\nPanda IK (damped least squares)")
    print(f"{'arm':16} {'targets':42} {'ms':>8} {'cpu ms':>7} {'ok':>5} {'of':>5}")
    for r in ik:
        ms = r.get("ms_per_solve", r.get("ms_per_sequence"))
        cpu = r.get("cpu_ms_per_solve", r.get("cpu_ms_per_sequence"))
        ok = r.get("success", r.get("all_three_ok"))
        print(f"{r['arm']:16} {r['targets']:42} {ms:8.3f} {cpu:7.3f} {ok:5d} {r['n']:5d}")
    print("\nset-up (excluded above)")
    for r in setup_c + setup_i:
        print(f"  {r['what']:56} {r['seconds']:.3f} s")
    path = write_json(args.json_out, {
        "benchmark": "filters",
        "question": __doc__.splitlines()[0],
        "machine": machine_info(),
        "scene_points": args.points,
        "resolution_m": 0.01,
        "collision": coll,
        "ik": ik,
        "setup": setup_c + setup_i,
    })
    print(f"\nwrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()

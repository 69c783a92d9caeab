"""Does haptics predict grasp success better than the alignment score? (the source's Table 2)

Grasps of the Franka hand, judged by the simulated world's judge, with
simulated tactile and kinesthetic readings, make a dataset of executed grasps
with their outcome; leave-one-out cross-validation of the Gaussian-process
classifier then gives accuracy, precision, recall, F1 and the confusion counts
for three feature sets: haptics and alignment score, haptics, alignment score.

The grasps. Three grasp templates are demonstrated once, each on a training
object (its demonstrated finger joints ``q_demo`` are where the judge's
fingers stopped in that demonstration):

- ``rim-pinch``: top-down pinch across the rim of mug-tall;
- ``body-top``: top-down parallel grasp across the container's body;
- ``body-side``: side parallel grasp across mug-tall's body, at mid-height.

Each template is then placed at its site on every training and novel object
(rim sites at random azimuths; the object's vertical axis or, for objects with
a rim too wide to straddle, half of the time the rim's wall; a side approach at
a random azimuth) and perturbed about the tool centre point, as an imperfect
alignment
would (offsets with a 3 mm / 3 mm / 4 mm standard deviation along the wrist's
x / y / z, turns of 5 deg about the approach and 3 deg about the other axes;
one grasp in four twice as much). A grasp whose preshape collides is a
planning failure and is not executed, as in the source's experiment; every
other grasp is judged, and its outcome is 1 (success) or -1 (failure).

The alignment score. The engine's S* needs the full template library and a
sensed scene, which this script does not run; its place is taken by a proxy,
the *pad-surface fit*: the fraction of the template's pad sample points (the
taxel centres of both pads at ``q_demo``, at the executed wrist pose) within
3 mm of the object's surface. It is judge-independent (pure geometry, no
closing) and is said to be a proxy in the output. Real engine scores can
replace ``score.npy`` in the dataset folder.

Writes the dataset (``out/haptics_dataset/``, format in docs/haptics.md), the
figures (``out/bench_haptics.json``), and prints the table beside the
source's. ``--small DIR`` writes a 20-grasp dataset instead (the test data in
``tests/data/haptics_small``).

    python benchmarks/haptics.py [--per-site 12] [--seed 0] [--json-out out/bench_haptics.json]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from graspmatch.bench.report import machine_info, write_json

from graspmatch.robots.hands import load_hand  # noqa: E402
from graspmatch.learn.haptics import (  # noqa: E402
    FEATURE_SETS,
    HapticsDataset,
    PredictorConfig,
    evaluate,
    save_dataset,
    tactile_layout,
)
from graspmatch.sim.judge import GraspJudge  # noqa: E402
from graspmatch.sim.objects import NOVEL_OBJECTS, TRAINING_OBJECTS, make_object  # noqa: E402
from graspmatch.sim.scene import make_scene  # noqa: E402
from graspmatch.sim.tactile import simulate_reading  # noqa: E402

SOURCE_TABLE2 = {  # Table 2 of the source: 40 grasps, 26 successes
    "haptics+score": dict(accuracy=0.78, precision=0.79, recall=0.88, f1=0.84, tp=23, tn=8, fp=6, fn=3),
    "haptics": dict(accuracy=0.85, precision=0.83, recall=0.96, f1=0.89, tp=25, tn=9, fp=5, fn=1),
    "score": dict(accuracy=0.70, precision=0.73, recall=0.85, f1=0.79, tp=22, tn=6, fp=8, fn=4),
}
SCORE_KIND = ("proxy: pad-surface fit, the fraction of the template's taxel centres (pads at q_demo, "
              "executed wrist pose) within 3 mm of the object surface; not the engine's S*")
FIT_TOLERANCE = 0.003
WIDEST = 0.075  # the Franka hand opens 8 cm: wider bodies with a rim get body-top grasps on their wall too
TEMPLATES = {  # name: (grasp type, site kind, demonstration object)
    "rim-pinch": ("pinch", "rim", "mug-tall"),
    "body-top": ("parallel", "top", "container"),
    "body-side": ("parallel", "side", "mug-tall"),
}


# ----------------------------------------------------------------------------- poses


def wrist_from_tcp(hand, R_world_wrist, p_world_tcp):
    """T_world_wrist with the given axes and tool centre point."""
    T = np.eye(4)
    T[:3, :3] = R_world_wrist
    T[:3, 3] = np.asarray(p_world_tcp) - R_world_wrist @ hand.T_wrist_tcp[:3, 3]
    return T


def top_down_axes(closing_obj):
    z = np.array([0.0, 0.0, -1.0])
    x = np.asarray(closing_obj, float)
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def side_axes(approach_obj):
    z = np.asarray(approach_obj, float)
    z = z / np.linalg.norm(z)
    x = np.array([-z[1], z[0], 0.0])
    return np.column_stack([x, np.cross(z, x), z])


def rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def perturb(hand, T_obj_wrist, rng, scale):
    """Move the grasp about its TCP: offsets and turns in the wrist frame."""
    T_obj_tcp = T_obj_wrist @ hand.T_wrist_tcp
    dT = np.eye(4)
    dT[:3, 3] = rng.normal(0.0, [0.003, 0.003, 0.004]) * scale
    ang = rng.normal(0.0, np.radians([3.0, 3.0, 5.0])) * scale
    dT[:3, :3] = rotation([0, 0, 1], ang[2]) @ rotation([0, 1, 0], ang[1]) @ rotation([1, 0, 0], ang[0])
    return T_obj_tcp @ dT @ np.linalg.inv(hand.T_wrist_tcp)


# ----------------------------------------------------------------------------- sites


def section_segments(obj, z):
    """Segments (S, 2, 2) of the object's horizontal section at height z (object frame, x y)."""
    import trimesh

    seg = trimesh.intersections.mesh_plane(obj.mesh, [0, 0, 1], [0, 0, z])
    return np.asarray(seg, dtype=np.float64).reshape(-1, 2, 3)[:, :, :2]


def rim_site(obj, azimuth):
    """(tcp_obj, closing_obj) of a top-down pinch across the rim at an azimuth, or None.

    A horizontal ray from the object's axis crosses the object's section 3 mm
    under the rim's top; its last two crossings are the rim's wall, and the
    pinch centres on it, 8 mm under the top.
    """
    if "rim" not in obj.part_names:
        return None
    faces = obj.mesh.faces[obj.face_parts == obj.part_index("rim")]
    top = float(obj.mesh.vertices[np.unique(faces), 2].max())
    u = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    seg = section_segments(obj, top - 0.003)
    a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    den = d[:, 0] * u[1] - d[:, 1] * u[0]
    ok = np.abs(den) > 1e-12
    t = np.where(ok, (a[:, 1] * u[0] - a[:, 0] * u[1]) / np.where(ok, den, 1.0), -1.0)
    hit = ok & (t >= 0) & (t <= 1)
    rad = np.sort((a[hit] + t[hit, None] * d[hit]) @ u[:2])
    rad = rad[rad > 0]
    if len(rad) < 2:
        return None
    r = 0.5 * (rad[-2] + rad[-1])
    return r * u + [0, 0, top - 0.008], u


def top_site(obj):
    """Top-down parallel grasp on the object's axis across its narrower side, 2.5 cm below the top."""
    lo, hi = obj.mesh.bounds
    ext = hi - lo
    closing = np.array([1.0, 0, 0]) if ext[0] <= ext[1] else np.array([0, 1.0, 0])
    return np.array([0.0, 0.0, hi[2] - 0.025]), closing


def side_site(obj, azimuth):
    """Side parallel grasp approaching the object's axis at an azimuth, 2 cm past its near face."""
    h = obj.extents[2]
    z = float(np.clip(0.5 * h, 0.045, h - 0.02))
    approach = -np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    seg = section_segments(obj, z)
    if len(seg) == 0:
        return None
    near = float(np.max(seg.reshape(-1, 2) @ -approach[:2]))  # distance of the near face from the axis
    tcp = np.array([0.0, 0.0, z]) - approach * (near - 0.02)
    return tcp, approach


def template_pose(hand, obj, template, rng, nominal=False):
    """T_obj_wrist of a template's site on an object (random azimuth unless nominal), or None."""
    gt, site, _ = TEMPLATES[template]
    handle_side = 0.0
    if "handle" in obj.part_names:
        hv = obj.mesh.vertices[np.unique(obj.mesh.faces[obj.face_parts == obj.part_index("handle")])]
        handle_side = math.atan2(hv[:, 1].mean(), hv[:, 0].mean())
    az = handle_side + math.pi if nominal else rng.uniform(0, 2 * math.pi)
    if site == "rim":
        s = rim_site(obj, az)
        if s is None:
            return None
        return wrist_from_tcp(hand, top_down_axes(s[1]), s[0])
    if site == "top":
        lo, hi = obj.mesh.bounds
        if min(hi[:2] - lo[:2]) > WIDEST and "rim" in obj.part_names and (nominal or rng.uniform() < 0.5):
            # too wide to straddle: half of the fits land on the wall instead of the axis
            s = rim_site(obj, az)
            return None if s is None else wrist_from_tcp(hand, top_down_axes(s[1]), s[0])
        tcp, closing = top_site(obj)
        return wrist_from_tcp(hand, top_down_axes(closing), tcp)
    s = side_site(obj, az)
    if s is None:
        return None
    return wrist_from_tcp(hand, side_axes(s[1]), s[0])


# ----------------------------------------------------------------------------- score proxy


class PadFit:
    """Fraction of the template's taxel centres within FIT_TOLERANCE of an object's surface."""

    def __init__(self, hand, layout, mesh_world):
        import open3d as o3d

        self.hand, self.layout = hand, layout
        self.rc = o3d.t.geometry.RaycastingScene()
        self.rc.add_triangles(o3d.core.Tensor(np.asarray(mesh_world.vertices, np.float32)),
                              o3d.core.Tensor(np.asarray(mesh_world.faces, np.uint32)))
        self._o3d = o3d

    def __call__(self, T_world_wrist, q_demo):
        T_wrist_link = self.hand.link_poses(q_demo)
        pts = []
        for g in self.layout.pads:
            T = T_world_wrist @ T_wrist_link[g.name] @ g.T_link_pad
            p = g.taxel_points_pad().reshape(-1, 3)
            pts.append(p @ T[:3, :3].T + T[:3, 3])
        pts = np.vstack(pts).astype(np.float32)
        d = self.rc.compute_distance(self._o3d.core.Tensor(pts)).numpy()
        return float(np.mean(d <= FIT_TOLERANCE))


# ----------------------------------------------------------------------------- the run


def demonstrations(hand):
    """q_demo of each template: where the fingers stopped in its nominal demonstration."""
    out = {}
    for name, (gt, _, demo_obj) in TEMPLATES.items():
        obj = make_object(demo_obj)
        scene = make_scene(obj, seed=1)
        T = scene.T_world_target @ template_pose(hand, obj, name, None, nominal=True)
        v = GraspJudge(scene, hand).judge(T, gt)
        if not v.success:
            raise RuntimeError(f"the {name} demonstration on {demo_obj} failed: {v.reason}")
        out[name] = np.asarray(v.q_final, dtype=np.float64)
    return out


def collect(per_site, seed, log=print):
    hand = load_hand("franka")
    layout = tactile_layout(hand)
    q_demo = demonstrations(hand)
    rng = np.random.default_rng(seed)
    readings, outcomes, scores, rows = [], [], [], []
    planned = 0
    reasons: dict[str, int] = {}
    for oi, name in enumerate(TRAINING_OBJECTS + NOVEL_OBJECTS):
        obj = make_object(name)
        scene = make_scene(obj, seed=100 + oi)
        judge = GraspJudge(scene, hand)
        fit = PadFit(hand, layout, scene.object_mesh_world(0))
        for template, (gt, _, _) in TEMPLATES.items():
            for k in range(per_site):
                planned += 1
                T_obj_wrist = template_pose(hand, obj, template, rng)
                if T_obj_wrist is None:
                    reasons["no site on this object"] = reasons.get("no site on this object", 0) + 1
                    continue
                scale = 2.0 if k % 4 == 3 else 1.0
                T_world_wrist = scene.T_world_target @ perturb(hand, T_obj_wrist, rng, scale)
                v = judge.judge(T_world_wrist, gt)
                if v.reason.startswith("preshape collides"):
                    key = "preshape collides (not executed)"
                    reasons[key] = reasons.get(key, 0) + 1
                    continue
                key = "ok" if v.success else v.reason.split(":")[0].split(" with ")[0]
                reasons[key] = reasons.get(key, 0) + 1
                readings.append(simulate_reading(v, hand, T_world_wrist, gt, q_demo[template], rng, layout))
                outcomes.append(1 if v.success else -1)
                scores.append(fit(T_world_wrist, q_demo[template]))
                rows.append({"object": name, "novel": name in NOVEL_OBJECTS, "template": template,
                             "grasp_type": gt, "success": bool(v.success), "reason": v.reason,
                             "perturbation_scale": scale, "score": scores[-1]})
        done = [r for r in rows if r["object"] == name]
        log(f"  {name:13s} executed {len(done):3d}, successes {sum(r['success'] for r in done):3d}")
    return hand, layout, readings, np.array(outcomes), np.array(scores), rows, planned, reasons


def dataset_of(hand, layout, readings, outcomes, scores, rows, seed):
    return HapticsDataset.from_readings(
        readings, outcomes, scores, hand=hand.name, joint_names=hand.joint_names, score_kind=SCORE_KIND,
        value_max=layout.value_max,
        metadata={"source": "benchmarks/haptics.py (simulated world, judge verdicts, simulated readings)",
                  "seed": seed, "grasps": rows})


def print_table(results, source=SOURCE_TABLE2, out=print):
    out(f"{'features':16s} {'':8s} {'acc':>5s} {'prec':>5s} {'rec':>5s} {'F1':>5s} "
        f"{'TP':>4s} {'TN':>4s} {'FP':>4s} {'FN':>4s}")
    for cv in results:
        for label, m in (("measured", cv.metrics.to_dict()), ("source", source.get(cv.feature_set))):
            if m is None:
                continue
            out(f"{cv.feature_set if label == 'measured' else '':16s} {label:8s} {m['accuracy']:5.2f} "
                f"{m['precision']:5.2f} {m['recall']:5.2f} {m['f1']:5.2f} {m['tp']:4d} {m['tn']:4d} "
                f"{m['fp']:4d} {m['fn']:4d}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-site", type=int, default=12, help="perturbed grasps per template and object")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--restarts", type=int, default=PredictorConfig().n_restarts_optimizer,
                    help="random restarts of the kernel optimisation")
    ap.add_argument("--out-dir", default="out/haptics_dataset")
    ap.add_argument("--json-out", default="out/bench_haptics.json")
    ap.add_argument("--small", metavar="DIR", help="write a 20-grasp dataset to DIR and stop")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    per_site = 3 if args.small else args.per_site
    hand, layout, readings, y, s, rows, planned, reasons = collect(per_site, args.seed, log)
    t_collect = time.perf_counter() - t0
    if args.small:
        # 20 grasps, both outcomes: alternate successes and failures while both last.
        pos, neg = list(np.flatnonzero(y == 1)), list(np.flatnonzero(y == -1))
        pick = []
        while len(pick) < 20 and (pos or neg):
            for pool in (pos, neg):
                if pool and len(pick) < 20:
                    pick.append(pool.pop(0))
        pick = sorted(pick)
        ds = dataset_of(hand, layout, [readings[i] for i in pick], y[pick], s[pick],
                        [rows[i] for i in pick], args.seed)
        save_dataset(args.small, ds)
        print(f"wrote {len(ds)} grasps ({ds.positives} successes) to {args.small}")
        return 0

    ds = dataset_of(hand, layout, readings, y, s, rows, args.seed)
    save_dataset(args.out_dir, ds)
    t1 = time.perf_counter()
    results = evaluate(ds, FEATURE_SETS, config=PredictorConfig(n_restarts_optimizer=args.restarts))
    t_eval = time.perf_counter() - t1

    n, npos = len(ds), ds.positives
    train = [r for r in rows if not r["novel"]]
    novel = [r for r in rows if r["novel"]]
    print(f"dataset: {n} executed grasps of {planned} planned ({npos} successes, {n - npos} failures), "
          f"written to {args.out_dir}")
    print(f"success rate: training objects {sum(r['success'] for r in train)}/{len(train)}, "
          f"novel objects {sum(r['success'] for r in novel)}/{len(novel)}")
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())))
    print(f"alignment score: {SCORE_KIND}")
    print(f"leave-one-out cross-validation, GP classification (ARD squared exponential), "
          f"{args.restarts} restarts; source: 40 grasps, 26 successes")
    print_table(results)
    print(f"time: collecting {t_collect:.1f} s, cross-validation {t_eval:.1f} s")
    payload = {
        "question": "success classification from haptics vs alignment score (source Table 2)",
        "machine": machine_info(),
        "dataset": {"path": args.out_dir, "grasps": n, "successes": npos, "failures": n - npos,
                    "planned": planned, "outcomes": reasons, "hand": hand.name,
                    "pads": [list(p) for p in layout.shapes], "score_kind": SCORE_KIND,
                    "training_objects": {"executed": len(train),
                                         "successes": sum(r["success"] for r in train)},
                    "novel_objects": {"executed": len(novel),
                                      "successes": sum(r["success"] for r in novel)}},
        "method": {"cv": "leave-one-out", "classifier": "GaussianProcessClassifier, ConstantKernel*RBF(ARD)",
                   "restarts": args.restarts, "seed": args.seed, "per_site": args.per_site},
        "results": {cv.feature_set: cv.metrics.to_dict() for cv in results},
        "source": SOURCE_TABLE2,
        "ratio_f1_to_source": {cv.feature_set: cv.metrics.f1 / SOURCE_TABLE2[cv.feature_set]["f1"]
                               for cv in results},
        "seconds": {"collect": t_collect, "cross_validation": t_eval},
    }
    write_json(args.json_out, payload)
    print(f"wrote {args.json_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

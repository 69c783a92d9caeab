"""``graspmatch query`` and ``graspmatch demo``: ranked grasps of a part of a scene."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

from graspmatch.data import default_library, demo_scene
from graspmatch.engine import GraspEngine
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.obb import OrientedBox
from graspmatch.pointio import read_points, unit_scale
from graspmatch.robots.arm import load_arm
from graspmatch.sim.labelled import LabelledCloud, is_labelled_cloud
from graspmatch.viz.query import write_html, write_png

DEMO_SCENE = demo_scene()


def parse_base(text):
    """``x,y,z[,yaw_deg]`` (metres, degrees) -> T_world_base (4, 4), or InputError."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (3, 4):
        raise InputError(f"--base expects x,y,z[,yaw_deg] in metres/degrees, got {text!r}")
    T = np.eye(4)
    if len(vals) == 4:
        a = np.radians(vals[3])
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = vals[:3]
    return T


def parse_viewpoint(text):
    """``x,y,z`` -> (3,) in the scene's units, or InputError."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not np.isfinite(vals).all():
        raise InputError(f"--viewpoint expects x,y,z in the scene's units, got {text!r}")
    return np.array(vals)


def add_query_arguments(parser, demo=False):
    """Register the options ``query`` and ``demo`` share (``demo``: without scene and part)."""
    if not demo:
        parser.add_argument("scene", metavar="SCENE",
                            help="scene cloud, world frame: .npz labelled cloud, or a point file "
                                 "(.xyz/.txt/.npy/.ply/.pcd)")
    parser.add_argument("--library", metavar="DIR", default=None,
                        help="template library folder (default: the bundled library, "
                             "graspmatch/data/templates)")
    if not demo:
        part = parser.add_mutually_exclusive_group(required=True)
        part.add_argument("--part-obb", metavar="FILE", help="JSON oriented box of the part")
        part.add_argument("--part-indices", metavar="FILE",
                          help="the part's point indices (.npy or text, one per line)")
        part.add_argument("--part-label", metavar="NAME",
                          help="the part's label in a labelled cloud (e.g. body, mug-tall/handle)")
        parser.add_argument("--units", default="m", choices=("m", "cm", "mm"),
                            help="length unit of the scene and part files (default m)")
        parser.add_argument("--viewpoint", metavar="X,Y,Z", default=None,
                            help="sensor position in --units (normals face it and alignment "
                                 "scores the free space it saw; default the file's, else none)")
    parser.add_argument("--hand", default="franka", help="franka, allegro or a hand description file")
    parser.add_argument("--cluster", default=None, help="part cluster name or id (default: all)")
    parser.add_argument("--arm", default="panda", choices=("panda", "none"),
                        help="arm whose reach is checked (none: reach is not checked)")
    parser.add_argument("--base", default=None, metavar="X,Y,Z[,YAW]",
                        help="arm base pose in the world (default the scene file's, else the origin)")
    parser.add_argument("--k", type=int, default=5, help="grasps to return (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--html", metavar="OUT", default=None, help="write a 3D view (HTML)")
    parser.add_argument("--png", metavar="OUT", default=None, help="write a PNG snapshot")


def _load_part(args, points, labelled):
    if args.part_obb:
        return OrientedBox.load(args.part_obb, units=args.units)
    if args.part_indices:
        p = Path(args.part_indices)
        idx = np.load(p, allow_pickle=False) if p.suffix == ".npy" else np.loadtxt(p, dtype=np.int64, ndmin=1)
        return np.asarray(idx, dtype=np.int64).ravel()
    if labelled is None:
        raise InputError("--part-label needs a labelled cloud (.npz); use --part-obb or --part-indices")
    return labelled.part_mask(args.part_label)


def _print_table(result, file=None):
    file = sys.stdout if file is None else file
    print(f"{'rank':>4} {'score':>6} {'template':<40} {'type':<9} {'wrist position (m)':<26} cand",
          file=file)
    for i, g in enumerate(result.grasps):
        p = g.T_world_wrist[:3, 3]
        print(f"{i + 1:>4} {g.score:>6.3f} {g.template_id:<40} {g.grasp_type:<9} "
              f"[{p[0]:+.3f} {p[1]:+.3f} {p[2]:+.3f}]     #{g.candidate_rank + 1}", file=file)
    if not result.grasps:
        print("no feasible grasp", file=file)
    print("\nrejections per template (candidates: below score / collision / IK -> accepted #):",
          file=file)
    for r in result.report:
        acc = "-" if r.feasible is None else f"#{r.feasible + 1}"
        why = ", ".join(f"{k} x{v}" for k, v in sorted(r.colliding_links.items()))
        ik = "; ".join(f"{f['pose']}: {f['reason']} ({f['residual']:.3g})" for f in r.ik_failures[:2])
        print(f"  {r.template_id:<40} {r.candidates:>2}: {r.below_score} / {r.collision} / {r.ik}"
              f" -> {acc}" + (f"  [{why}]" if why else "") + (f"  [IK {ik}]" if ik else "")
              + (f"  [{r.align_reason}]" if r.align_reason else ""), file=file)
    s = result.seconds
    print(f"\ntime: {s['total']:.2f} s (prepare {s['prepare']:.2f}, align {s['align']:.2f}, "
          f"collision {s['collision']:.3f}, IK {s['ik']:.3f})", file=file)


def _run(args, scene_path, units, viewpoint_text, part_getter):
    labelled = None
    viewpoint = None
    if is_labelled_cloud(scene_path):
        labelled = LabelledCloud.load(scene_path)
        points = labelled.points
        viewpoint = labelled.viewpoint
    else:
        pf = read_points(scene_path)
        points = pf.positions * unit_scale(units)
        viewpoint = None if pf.viewpoint is None else pf.viewpoint * unit_scale(units)
    finite = np.isfinite(points).all(axis=1)
    if viewpoint_text:
        viewpoint = parse_viewpoint(viewpoint_text) * unit_scale(units)
    part = part_getter(points, labelled)
    if isinstance(part, np.ndarray) and part.dtype == bool:
        part = part[finite]
    elif isinstance(part, np.ndarray) and not finite.all():
        remap = np.cumsum(finite) - 1
        part = remap[part[finite[part]]]
    points = points[finite]
    arm = None
    if args.arm != "none":
        T_base = parse_base(args.base) if args.base else (
            labelled.T_world_base if labelled is not None and labelled.T_world_base is not None
            else np.eye(4))
        arm = load_arm(args.arm, hand=args.hand, T_world_base=T_base)
    engine = GraspEngine(_library_dir(args), args.hand, arm=arm)
    cluster = args.cluster
    if cluster is not None and cluster.isdigit():
        cluster = int(cluster)
    result = engine.query(points, part, cluster=cluster, k=args.k, seed=args.seed,
                          viewpoint=viewpoint)
    part_points = None
    if isinstance(part, np.ndarray):
        part_points = points[part]
    if args.html:
        print(f"3D view: {write_html(result, engine, points, args.html, part_points)}", file=sys.stderr)
    if args.png:
        print(f"snapshot: {write_png(result, engine, points, args.png, part_points)}", file=sys.stderr)
    if args.json:
        json.dump(result.to_dict(), sys.stdout, indent=1, default=float)
        print()
    else:
        _print_table(result)
    return 0


def _library_dir(args) -> str:
    """``--library``, or the bundled library when it was not given."""
    return str(default_library()) if args.library is None else args.library


def add_arguments(parser):
    """Register the options of ``query``; returns the handler."""
    add_query_arguments(parser)
    return run_query


def run_query(args) -> int:
    """Handler of ``graspmatch query``: print the ranked grasps (JSON with ``--json``)."""
    return _run(args, args.scene, args.units, args.viewpoint,
                lambda points, labelled: _load_part(args, points, labelled))


def add_demo_arguments(parser):
    """Register the options of ``demo``; returns the handler."""
    add_query_arguments(parser, demo=True)
    parser.add_argument("--out", metavar="DIR", default="out",
                        help="where the demo writes demo.html and demo.png (default out/)")
    parser.add_argument("--part", default="body", help="the part of the demo scene to grasp")
    return run_demo


def run_demo(args) -> int:
    """Query the bundled scene (a simulated depth view of a novel object) with the default library."""
    if not DEMO_SCENE.is_file():
        raise InputError(f"The bundled demo scene {DEMO_SCENE} is missing; reinstall graspmatch")
    out = Path(args.out)
    args.html = args.html or str(out / "demo.html")
    args.png = args.png or str(out / "demo.png")
    cloud = LabelledCloud.load(DEMO_SCENE)
    if args.cluster is None:  # the templates of the part's own cluster, as the source does
        found = TemplateLibrary.load(_library_dir(args)).cluster_of_part(args.part)
        args.cluster = found.name if found is not None else None
    print(f"demo scene: {DEMO_SCENE.name}, a simulated 640x480 depth view of a {cloud.target!r} "
          f"(novel object), {len(cloud.points)} points; part {args.part!r}; "
          f"library {_library_dir(args)}",
          file=sys.stderr)
    return _run(args, DEMO_SCENE, "m", None, lambda points, labelled: labelled.part_mask(args.part))


def add_prepare_arguments(parser):
    """``prepare`` has no options; returns the handler."""
    return run_prepare


def run_prepare(args) -> int:
    """Compile the kernels now: one small query on the demo scene runs every kernel a query uses.

    numba caches what it compiles (``NUMBA_CACHE_DIR``), so later processes load the kernels
    instead of compiling them; on a warm cache this takes a few seconds.
    """
    t0 = time.perf_counter()
    demo = argparse.Namespace(library=None, hand="franka", cluster=None, arm="panda", base=None,
                              k=1, seed=0, json=False, html=None, png=None, part="body")
    with contextlib.redirect_stdout(io.StringIO()):
        _run(demo, DEMO_SCENE, "m", None, lambda points, labelled: labelled.part_mask(demo.part))
    print(f"graspmatch kernels ready ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0

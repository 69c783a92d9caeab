"""``graspmatch align MODEL SCENE``: the pose of a model in a scene (Nuklei's ``pe``)."""

from __future__ import annotations

import json
import sys
import time
import warnings

from graspmatch.cli.args import argument_type, numbers, positive_int, seed_int
from graspmatch.core.alignment import AlignConfig, align
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.obb import OrientedBox
from graspmatch.pointio import unit_scale


def parse_viewpoint(text):
    """``X,Y,Z`` (``X Y Z`` on the command line) -> (3,) in the files' units, or InputError."""
    return numbers(text, "--viewpoint", (3,), "X Y Z (or X,Y,Z) in --units")


def add_arguments(parser):
    """Register the options of ``align`` on an argparse parser; returns the handler."""
    parser.add_argument("model", metavar="MODEL", help="model (template) point or mesh file")
    parser.add_argument("scene", metavar="SCENE", help="scene point file")
    parser.add_argument("--units", default="m", choices=("m", "cm", "mm"),
                        help="length unit of both files, the part box and the output (default m)")
    parser.add_argument("--seed", type=seed_int, default=None,
                        help="random seed, 0 to 2**32 - 1 (same seed, same answer)")
    parser.add_argument("--part-obb", metavar="FILE", default=None,
                        help='JSON box {"centre": [3], "rotation": 3x3, "extents": [3]} in the '
                             "scene frame: only poses whose model box meets it are returned")
    parser.add_argument("--n-results", type=positive_int, default=1, metavar="K",
                        help="distinct poses to return, best first, at least 1 (default 1)")
    parser.add_argument("--viewpoint", type=argument_type(parse_viewpoint, "--viewpoint"),
                        metavar="X Y Z", default=None,
                        help="the sensor position in the scene frame (--units) when SCENE is one "
                             "depth view: poses that put the model where the sensor saw through "
                             "are penalised (default: the .pcd file's VIEWPOINT, else none)")
    parser.add_argument("--no-free-space", action="store_true",
                        help="ignore the viewpoint: score the correlation alone")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return run


def _pose_in_units(T, scale):
    T = T.copy()
    T[:3, 3] /= scale
    return T


def run(args) -> int:
    """Handler of ``graspmatch align``: 0 on a pose found, 1 when none (reason on stderr)."""
    scale = unit_scale(args.units)
    t0 = time.perf_counter()
    model = SurfaceDistribution.from_file(args.model, units=args.units)
    scene = SurfaceDistribution.from_file(args.scene, units=args.units, viewpoint=args.viewpoint)
    part = OrientedBox.load(args.part_obb, units=args.units) if args.part_obb else None
    t_load = time.perf_counter() - t0
    config = AlignConfig(free_space=0.0) if args.no_free_space else AlignConfig()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = align(model, scene, part=part, n_results=args.n_results, seed=args.seed,
                       config=config)
    for w in caught:  # one line each, without a source line
        print(f"graspmatch: warning: {w.message}", file=sys.stderr)
    seconds = result.seconds.get("total", 0.0)
    poses = [_pose_in_units(T, scale) for T in result.T_scene_template]
    if args.json:
        out = {
            "T_scene_model": poses[0].tolist() if poses else None,
            "score": float(result.scores[0]) if len(result) else None,
            "seconds": seconds,
            "seconds_load": t_load,
            "units": args.units,
            "results": [{"T_scene_model": T.tolist(), "score": float(s), "free_space": float(f)}
                        for T, s, f in zip(poses, result.scores, result.free_space)],
            "free_space": (float(result.free_space[0]) if len(result) and not result.free_space_off
                           else None),
            "free_space_off": result.free_space_off,
            "viewpoint": (None if scene.viewpoint is None
                          else (scene.viewpoint / scale).tolist()),
            "n_proposals": result.n_proposals,
            "n_constraint_rejected": result.n_constraint_rejected,
            "n_early_rejected": result.n_early_rejected,
            "h": result.h / scale,
            "phases": result.seconds,
            "reason": result.reason,
        }
        print(json.dumps(out))
    else:
        if len(result):
            print(f"{'rank':>4}  {'score':>7}  {'x':>10} {'y':>10} {'z':>10}  ({args.units})")
            for k, (T, s) in enumerate(zip(poses, result.scores)):
                x, y, z = T[:3, 3]
                print(f"{k + 1:>4}  {s:7.4f}  {x:10.3f} {y:10.3f} {z:10.3f}")
            print(f"best T_scene_model ({args.units}):")
            for row in poses[0]:
                print("  " + " ".join(f"{v:12.6f}" for v in row))
        print(f"{seconds:.3f} s alignment, {t_load:.3f} s loading", file=sys.stderr)
    if not len(result):
        if not args.json:
            print(f"graspmatch: no pose found: {result.reason}", file=sys.stderr)
        return 1
    return 0

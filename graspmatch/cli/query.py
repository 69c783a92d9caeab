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

from graspmatch.cli.args import argument_type, non_negative_int, numbers, positive_int, seed_int
from graspmatch.data import default_library, demo_scene
from graspmatch.depthio import read_depth_view, read_pixel_mask
from graspmatch.engine import EngineConfig, GraspEngine, part_rows
from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.files import load_npy
from graspmatch.library.templates import TemplateLibrary
from graspmatch.obb import OrientedBox
from graspmatch.pointio import read_points, unit_scale
from graspmatch.robots.arm import load_arm
from graspmatch.sim.labelled import LabelledCloud, is_labelled_cloud
from graspmatch.viz.query import write_html, write_png

DEMO_SCENE = demo_scene()


def parse_base(text):
    """``x,y,z[,yaw_deg]`` (metres, degrees) -> T_world_base (4, 4), or InputError."""
    vals = numbers(text, "--base", (3, 4), "x,y,z[,yaw_deg] in metres and degrees")
    T = np.eye(4)
    if len(vals) == 4:
        a = np.radians(vals[3])
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = vals[:3]
    return T


def parse_probability(text):
    """A probability in [0, 1], or InputError."""
    p = numbers(text, "--min-probability", (1,), "a probability from 0 to 1")[0]
    if not 0.0 <= p <= 1.0:
        raise InputError(f"--min-probability expects a probability from 0 to 1, got {text}")
    return float(p)


def parse_viewpoint(text):
    """``x,y,z`` -> (3,) in the scene's units, or InputError."""
    return numbers(text, "--viewpoint", (3,), "x,y,z in the scene's units")


def read_part_indices(path) -> np.ndarray:
    """The part of ``--part-indices FILE``: row numbers of the scene file, or a mask.

    A ``.npy`` file holds row numbers (integers, or floats that are whole
    numbers) or a boolean mask with one entry per row; a text file holds row
    numbers, separated by spaces, commas or new lines (``#`` starts a comment).
    The rules that follow (range, NaN rows) are :func:`graspmatch.engine.part_rows`'.
    """
    p = Path(path)
    if p.suffix.lower() == ".npy":
        return load_npy(p, f"--part-indices {p}").ravel()
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else "not a text file"
        raise FileFormatError(f"--part-indices {p}: cannot read ({reason})") from None
    values = []
    for number, line in enumerate(text.splitlines(), 1):
        for word in line.split("#", 1)[0].replace(",", " ").split():
            try:
                values.append(int(word))
            except ValueError:
                raise FileFormatError(
                    f"--part-indices {p}: line {number} holds {brief(word)}; expected whole row "
                    "numbers (0-based), separated by spaces, commas or new lines") from None
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        raise FileFormatError(f"--part-indices {p}: a row number is beyond the range of 64-bit "
                              "integers") from None


def add_query_arguments(parser, demo=False):
    """Register the options ``query`` and ``demo`` share (``demo``: without scene and part)."""
    if not demo:
        parser.add_argument("scene", metavar="SCENE", nargs="?", default=None,
                            help="scene cloud, world frame: .npz labelled cloud, or a point file "
                                 "(.xyz/.txt/.npy/.ply/.pcd); omitted with --depth")
        add_depth_arguments(parser)
    parser.add_argument("--library", metavar="DIR", default=str(default_library()),
                        help="template library folder (default: the bundled library, "
                             "graspmatch/data/templates)")
    if not demo:
        part = parser.add_mutually_exclusive_group()
        part.add_argument("--part-obb", metavar="FILE", help="JSON oriented box of the part")
        part.add_argument("--part-indices", metavar="FILE",
                          help="the part's point indices (.npy or text, one per line)")
        part.add_argument("--part-label", metavar="NAME",
                          help="the part's label in a labelled cloud (e.g. body, mug-tall/handle)")
        part.add_argument("--part-mask", metavar="PNG",
                          help="with --depth: the part's pixels (non-zero) in a PNG of the depth "
                               "image's size")
        part.add_argument("--object", metavar="ID", type=non_negative_int, default=None,
                          help="without a part: segment the scene and query only this object's "
                               "parts (ids as `graspmatch segment` prints them)")
        parser.add_argument("--min-probability", type=argument_type(parse_probability,
                                                                    "--min-probability"),
                            default=0.5, metavar="P",
                            help="without a part: parts named with a lower probability are "
                                 "'unknown' and get no templates (default 0.5)")
        parser.add_argument("--units", default="m", choices=("m", "cm", "mm"),
                            help="length unit of the scene and part files (default m)")
        parser.add_argument("--viewpoint", metavar="X,Y,Z", default=None,
                            type=argument_type(parse_viewpoint, "--viewpoint"),
                            help="sensor position in --units (normals face it and alignment "
                                 "scores the free space it saw; default the file's, else none)")
    parser.add_argument("--hand", default="franka", help="franka, allegro or a hand description file")
    parser.add_argument("--cluster", default=None, help="part cluster name or id (default: all)")
    parser.add_argument("--arm", default="panda", metavar="ARM",
                        help="arm whose reach is checked: panda (default), ur5, an arm "
                             "description file (docs/integration.md), or none")
    parser.add_argument("--base", default=None, metavar="X,Y,Z[,YAW]",
                        type=argument_type(parse_base, "--base"),
                        help="arm base pose in the world: metres, and a yaw about z in degrees "
                             "(default the scene file's, else the origin)")
    parser.add_argument("--k", type=positive_int, default=5,
                        help="grasps to return, at least 1 (default 5)")
    parser.add_argument("--seed", type=seed_int, default=0,
                        help="random seed, 0 to 2**32 - 1 (default 0)")
    parser.add_argument("--rank", default="combined", choices=("score", "quality", "combined"),
                        help="order of the grasps: alignment score S*, closing quality, or both "
                             "(default combined; docs/grasp_quality.md)")
    parser.add_argument("--completion", default="symmetry", choices=("symmetry", "extrude", "none"),
                        help="how the part's unseen side is completed before the collision and "
                             "closing checks (default symmetry, falling back to extrude)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--format", choices=("graspmatch", "moveit"), default="graspmatch",
                        help="graspmatch: the table, or with --json format graspmatch.grasps; "
                             "moveit: a JSON list shaped like moveit_msgs/Grasp (docs/integration.md)")
    parser.add_argument("--frame-id", default="world", metavar="NAME",
                        help="the name of the world frame the poses are in (JSON frame_id and "
                             "header.frame_id; default world)")
    parser.add_argument("--html", metavar="OUT", default=None, help="write a 3D view (HTML)")
    parser.add_argument("--png", metavar="OUT", default=None, help="write a PNG snapshot")


def _load_part(args, points, labelled, depth=None):
    if getattr(args, "part_mask", None):
        return read_pixel_mask(args.part_mask, depth.shape)
    if args.part_obb:
        return OrientedBox.load(args.part_obb, units=args.units)
    if args.part_indices:
        part = read_part_indices(args.part_indices)
        try:
            part_rows(part, np.isfinite(points).all(axis=1))  # its errors name the file
        except InputError as exc:
            raise InputError(f"--part-indices {args.part_indices}: {exc}") from None
        return part
    if not args.part_label:
        return None  # no part: the scene is segmented and every part with templates queried
    if labelled is None:
        raise InputError("--part-label needs a labelled cloud (.npz); use --part-obb or --part-indices")
    return labelled.part_mask(args.part_label)


def _print_table(result, file=None):
    file = sys.stdout if file is None else file
    if result.segmentation is not None:
        seg = result.segmentation
        print("parts found: " + (", ".join(
            f"object {o.id} part {p.id} {p.cluster} ({p.probability:.2f}, {len(p.indices)} points)"
            for o, p in seg.parts()) or f"none ({seg.reason})"), file=file)
    if result.note:
        print(result.note, file=file)
    print(f"{'rank':>4} {'score':>6} {'eps':>6} {'margin':>7} {'template':<40} {'type':<9} "
          f"{'wrist position (m)':<26} cand", file=file)
    for i, g in enumerate(result.grasps):
        p = g.T_world_wrist[:3, 3]
        q = g.quality or {}
        eps = f"{q['epsilon']:.3f}" if q else "-"
        margin = f"{q['friction_margin_deg']:+.0f} deg" if q else "-"
        where = f"  object {g.object} part {g.part}" if g.object is not None else ""
        print(f"{i + 1:>4} {g.score:>6.3f} {eps:>6} {margin:>7} {g.template_id:<40} "
              f"{g.grasp_type:<9} [{p[0]:+.3f} {p[1]:+.3f} {p[2]:+.3f}]     "
              f"#{g.candidate_rank + 1}{where}", file=file)
    if not result.grasps:
        print("no feasible grasp", file=file)
    if result.part_nonfinite:
        print(f"part: {result.part_nonfinite} of the rows it names are NaN or inf in the scene, "
              "dropped", file=file)
    c = result.completion
    if c and c.get("method"):
        print(f"part completion: {c['method']}, {c['points']} points added, "
              f"{100 * c['consistency']:.0f}% consistent with the free space seen", file=file)
    print("\nrejections per template (candidates: below score / collision / closing / IK -> "
          "accepted #):", file=file)
    for r in result.report:
        if r.screened_out:
            print(f"  {r.template_id:<40} not aligned: below the pre-screen's best "
                  f"(cheap score {r.best_score:.3f})", file=file)
            continue
        acc = "-" if r.feasible is None else f"#{r.feasible + 1}"
        why = ", ".join(f"{k} x{v}" for k, v in sorted(r.colliding_links.items()))
        closing = ", ".join(f"{k} x{v}" for k, v in sorted(r.closing_reasons.items()))
        ik = "; ".join(f"{f['pose']}: {f['reason']} ({f['residual']:.3g})" for f in r.ik_failures[:2])
        print(f"  {r.template_id:<40} {r.candidates:>2}: {r.below_score} / {r.collision} / "
              f"{r.closing} / {r.ik} -> {acc}" + (f"  [{why}]" if why else "")
              + (f"  [closing: {closing}]" if closing else "") + (f"  [IK {ik}]" if ik else "")
              + (f"  [{r.align_reason}]" if r.align_reason else ""), file=file)
    s = result.seconds
    print(f"\ntime: {s['total']:.2f} s (prepare {s['prepare']:.2f}, completion "
          f"{s.get('complete', 0.0):.2f}, pre-screen {s.get('prescreen', 0.0):.2f}, align "
          f"{s['align']:.2f}, collision {s['collision']:.3f}, closing {s.get('closing', 0.0):.3f}, "
          f"refinement {s.get('refine', 0.0):.3f}, IK {s['ik']:.3f})", file=file)


def add_depth_arguments(parser):
    """``--depth``, ``--intrinsics``, ``--depth-scale`` and ``--camera-pose`` (query, segment)."""
    parser.add_argument("--depth", metavar="FILE", default=None,
                        help="a depth image instead of SCENE: 16-bit PNG in millimetres, or float "
                             ".npy in metres (needs --intrinsics)")
    parser.add_argument("--intrinsics", metavar="FILE", default=None,
                        help="pinhole intrinsics JSON: fx, fy, cx, cy, width, height (OpenCV "
                             "convention), or Open3D's PinholeCameraIntrinsic JSON")
    parser.add_argument("--depth-scale", type=float, default=None, metavar="S",
                        help="PNG depth units per metre (default 1000: millimetres)")
    parser.add_argument("--camera-pose", metavar="FILE", default=None,
                        help="JSON 4x4 T_world_camera (OpenCV axes: x right, y down, z forward); "
                             "default: the camera frame is the world")


def depth_input(args):
    """The DepthView that --depth asks for, or None; InputError for a wrong combination."""
    depth = getattr(args, "depth", None)
    scene = getattr(args, "scene", None)
    if depth is None:
        for flag in ("intrinsics", "camera_pose", "depth_scale", "part_mask"):
            if getattr(args, flag, None) is not None:
                raise InputError(f"--{flag.replace('_', '-')} goes with --depth")
        if scene is None:
            raise InputError("Expected a SCENE file, or --depth FILE with --intrinsics FILE")
        return None
    if scene is not None:
        raise InputError("Give either SCENE or --depth, not both")
    if args.intrinsics is None:
        raise InputError("--depth needs --intrinsics FILE (fx, fy, cx, cy, width, height)")
    if args.viewpoint is not None:
        raise InputError("--viewpoint does not go with --depth: the camera is the viewpoint "
                         "(--camera-pose places it)")
    return read_depth_view(args.depth, args.intrinsics, args.camera_pose, args.depth_scale)


def read_scene(scene_path, units, viewpoint):
    """(points (N, 3) in metres, viewpoint (3,) or None, LabelledCloud or None) of a scene file.

    ``viewpoint`` (3,) in ``units`` overrides the file's. A labelled cloud
    (``.npz``) is in metres whatever ``units`` says.
    """
    labelled = None
    if is_labelled_cloud(scene_path):
        labelled = LabelledCloud.load(scene_path)
        points = labelled.points
        file_viewpoint = labelled.viewpoint
    else:
        pf = read_points(scene_path)
        points = pf.positions * unit_scale(units)
        file_viewpoint = None if pf.viewpoint is None else pf.viewpoint * unit_scale(units)
    viewpoint = file_viewpoint if viewpoint is None else viewpoint * unit_scale(units)
    return points, viewpoint, labelled


def build_engine(args, T_world_base, library=None, part_classifier=None) -> GraspEngine:
    """The engine the query options ask for: ``--library``, ``--hand``, ``--arm`` (placed at
    ``T_world_base``), ``--rank`` and ``--completion``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``query`` options (``graspmatch serve`` parses a request into the same).
    T_world_base : array-like, shape (4, 4)
        The arm's base in the world frame (unused with ``--arm none``).
    library : TemplateLibrary, optional
        A library loaded already, instead of ``args.library`` (``graspmatch serve``
        shares one between its engines).
    part_classifier : PartClassifier, optional
        Default: the library folder's ``part_classifier.json``, if any.

    Returns
    -------
    GraspEngine
    """
    arm = None
    if args.arm != "none":
        arm = load_arm(args.arm, hand=args.hand, T_world_base=T_world_base)
    config = EngineConfig(rank=args.rank,
                          completion=None if args.completion == "none" else args.completion)
    return GraspEngine(args.library if library is None else library, args.hand, arm=arm,
                       config=config, part_classifier=part_classifier)


def query_engine(engine, args, points, part, viewpoint):
    """``engine.query`` with the query options ``--cluster``, ``--object``, ``--k``, ``--seed``
    and ``--min-probability``.

    Parameters
    ----------
    engine : GraspEngine
    args : argparse.Namespace
        Parsed ``query`` options.
    points : ndarray, shape (N, 3)
        The scene, world frame, metres; NaN rows allowed.
    part : OrientedBox, ndarray of int or bool, or None
        The part (None: the scene is segmented).
    viewpoint : ndarray, shape (3,), or None
        The sensor position, world frame, metres.

    Returns
    -------
    QueryResult

    Raises
    ------
    InputError
        ``--object`` with a part, and whatever the engine refuses.
    """
    cluster = args.cluster
    if cluster is not None and cluster.isdigit():
        cluster = int(cluster)
    object_id = getattr(args, "object", None)
    if object_id is not None and part is not None:
        raise InputError("--object picks an object of the segmented scene: use it without "
                         "--part-obb, --part-indices and --part-label")
    return engine.query(points, part, cluster=cluster, k=args.k, seed=args.seed,
                        viewpoint=viewpoint, object_id=object_id,
                        min_probability=getattr(args, "min_probability", 0.5))


def result_json(result, args) -> str:
    """The JSON text ``query --json`` prints for ``result`` (``--format moveit``: the MoveIt
    list), without the final new line; ``--frame-id`` names the world frame."""
    frame_id = getattr(args, "frame_id", "world")
    if getattr(args, "format", "graspmatch") == "moveit":
        return json.dumps(result.to_moveit(frame_id), indent=1)
    return json.dumps(result.to_dict(frame_id), indent=1, default=float)


def _run(args, scene_path, units, viewpoint, part_getter, depth=None):
    """Query ``scene_path`` (or the back-projected ``depth`` view); ``viewpoint`` (3,) in
    ``units`` overrides the file's."""
    if depth is not None:
        points, viewpoint, labelled = depth.points, depth.viewpoint, None
    else:
        points, viewpoint, labelled = read_scene(scene_path, units, viewpoint)
    part = part_getter(points, labelled)  # an OrientedBox, rows of the file as given, or None
    finite = np.isfinite(points).all(axis=1)
    if args.base is not None:
        T_base = args.base
    elif labelled is not None and labelled.T_world_base is not None:
        T_base = labelled.T_world_base
    else:
        T_base = np.eye(4)
    engine = build_engine(args, T_base)
    result = query_engine(engine, args, points, part, viewpoint)
    all_points = points
    points = points[finite]
    part_points = None
    if isinstance(part, np.ndarray):
        part_points = points[part_rows(part, finite).indices]
    elif part is None and result.grasps:  # the part of the best grasp
        best = result.grasps[0]
        part_points = all_points[result.segmentation.object(best.object).parts[best.part].indices]
    if args.html:
        print(f"3D view: {write_html(result, engine, points, args.html, part_points)}", file=sys.stderr)
    if args.png:
        print(f"snapshot: {write_png(result, engine, all_points, args.png, part_points, viewpoint=viewpoint)}",
              file=sys.stderr)
    if getattr(args, "format", "graspmatch") == "moveit" or args.json:
        print(result_json(result, args))
    else:
        _print_table(result)
    return 0


def add_arguments(parser):
    """Register the options of ``query``; returns the handler."""
    add_query_arguments(parser)
    return run_query


def run_query(args) -> int:
    """Handler of ``graspmatch query``: print the ranked grasps (JSON with ``--json``)."""
    depth = depth_input(args)
    return _run(args, args.scene, args.units, args.viewpoint,
                lambda points, labelled: _load_part(args, points, labelled, depth), depth)


def add_demo_arguments(parser):
    """Register the options of ``demo``; returns the handler."""
    add_query_arguments(parser, demo=True)
    parser.add_argument("--out", metavar="DIR", default="out",
                        help="where the demo writes demo.html and demo.png (default out/)")
    parser.add_argument("--part", default=None,
                        help="grasp this labelled part of the demo scene (e.g. body) instead of "
                             "segmenting the view and querying every part found")
    return run_demo


def run_demo(args) -> int:
    """Query the bundled scene (a simulated depth view of a novel object) with the default library."""
    if not DEMO_SCENE.is_file():
        raise InputError(f"The bundled demo scene {DEMO_SCENE} is missing; reinstall graspmatch")
    out = Path(args.out)
    args.html = args.html or str(out / "demo.html")
    args.png = args.png or str(out / "demo.png")
    cloud = LabelledCloud.load(DEMO_SCENE)
    if args.part is not None and args.cluster is None:  # the part's own cluster's templates
        found = TemplateLibrary.load(args.library).cluster_of_part(args.part)
        args.cluster = found.name if found is not None else None
    what = (f"part {args.part!r} (from the labels)" if args.part is not None
            else "no part given: the view is segmented and every part found is queried")
    print(f"demo scene: {DEMO_SCENE.name}, a simulated 640x480 depth view of a {cloud.target!r} "
          f"(novel object), {len(cloud.points)} points; {what}; library {args.library}",
          file=sys.stderr)
    return _run(args, DEMO_SCENE, "m", None, lambda points, labelled: (
        None if args.part is None else labelled.part_mask(args.part)))


def add_prepare_arguments(parser):
    """``prepare`` has no options; returns the handler."""
    return run_prepare


def run_prepare(args) -> int:
    """Compile the kernels now: one small query on the demo scene runs every kernel a query uses.

    numba caches what it compiles (``NUMBA_CACHE_DIR``), so later processes load the kernels
    instead of compiling them; on a warm cache this takes a few seconds.
    """
    t0 = time.perf_counter()
    demo = argparse.Namespace(library=str(default_library()), hand="franka", cluster=None,
                              arm="panda", base=None,
                              k=1, seed=0, json=False, html=None, png=None, part="body",
                              rank="combined", completion="symmetry")
    with contextlib.redirect_stdout(io.StringIO()):
        _run(demo, DEMO_SCENE, "m", None, lambda points, labelled: labelled.part_mask(demo.part))
    print(f"graspmatch kernels ready ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0

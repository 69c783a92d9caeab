"""``graspmatch library``: build, generate, list and show template libraries.

    graspmatch library build DEMOS... -o DIR [--force]
    graspmatch library generate [--objects ...] [--hand franka ...] [--per-cluster 48]
                                [--seed 0] -o DIR [--force]
    graspmatch library list [DIR]
    graspmatch library show DIR ID [--png OUT]

Tables on stdout (JSON with ``--json``), progress bars and notes on stderr.
``-o DIR`` may name a new or empty folder or a template library, which is
replaced once the new one is complete; any other folder is refused unless
``--force`` is given. The check runs before any work.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from graspmatch.cli.args import non_negative_int, positive_int, seed_int
from graspmatch.data import default_library
from graspmatch.files import check_output_folder
from graspmatch.library.demos import load_demonstrations
from graspmatch.library.templates import (DEFAULT_CLUSTERS, SparseTemplateWarning, TemplateLibrary,
                                          build_library, is_library_folder, library_size,
                                          make_template, select_demonstrations)
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import (HeuristicConfig, catalogue_observation,
                                      heuristic_demonstrations)
from graspmatch.sim.objects import TRAINING_OBJECTS, is_object_name, make_object
from graspmatch.sim.part_data import train_part_classifier
from graspmatch.viz.templates import save_template_png


_FORCE_HELP = ("replace the contents of DIR even when it is not a template library (without "
               "it, DIR must be new, empty, or a library graspmatch wrote)")
_OUTPUT_HELP = ("library folder to write: a new or empty folder, or a template library, which "
                "is replaced once the new one is complete")


def add_arguments(parser: argparse.ArgumentParser):
    """Register the ``library`` sub-commands; returns the verb's handler."""
    sub = parser.add_subparsers(dest="library_command", metavar="COMMAND")

    p = sub.add_parser("build", help="build a library from demonstration files",
                       description="One template per demonstration (JSON files, or folders "
                       "of them).")
    p.add_argument("demos", nargs="+", metavar="DEMOS", help="demonstration .json files or folders")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help=_OUTPUT_HELP)
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)
    _template_options(p)
    _classifier_options(p)
    p.add_argument("--copy-demos", action="store_true",
                   help="also copy the demonstrations into DIR/demos")
    p.set_defaults(library_handler=_build)

    p = sub.add_parser("generate", help="make demonstrations with the geometric heuristic and "
                       "build a library from them",
                       description="Opposition-axis heuristic on simulated objects, judged in "
                       "simulation; writes DIR/manifest.json, DIR/arrays and DIR/demos.")
    p.add_argument("--objects", nargs="+", metavar="NAME",
                   help="catalogue objects (default: the training objects mug-tall container pot)")
    p.add_argument("--hand", nargs="+", default=["franka"], metavar="HAND",
                   help="hands to demonstrate with (default: franka)")
    p.add_argument("--types", "--grasp-types", dest="grasp_types", nargs="+", metavar="TYPE",
                   help="grasp types to try (default: all of each hand's)")
    p.add_argument("--judge", choices=("static", "shake"), default="static",
                   help="judge that accepts a demonstration: static force closure (default) or "
                        "shake (MuJoCo: shaken along three axes, then 5 s under gravity; about "
                        "a second per grasp)")
    p.add_argument("--postures", type=positive_int, default=1, metavar="N",
                   help="postures drawn per grasp type from its posture distribution "
                        "(default 1: the type's fixed preshape)")
    p.add_argument("--parts", nargs="+", metavar="PART",
                   help="object parts to try (default: all; parts an object lacks are skipped)")
    p.add_argument("--per-cluster", type=positive_int, default=48, metavar="N",
                   help="templates kept per hand and part cluster, at least 1 (default: 48)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="seed of scenes, spins and sensor noise, 0 to 2**32 - 1 (default: 0)")
    p.add_argument("--n-spin", type=positive_int, default=8, metavar="N",
                   help="spins sampled about the opposition axis, at least 1 (default: 8)")
    p.add_argument("--observation", choices=("view", "mesh"), default="view",
                   help="what a demonstration records of the object: a simulated depth view "
                   "(default) or the catalogue mesh")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help=_OUTPUT_HELP)
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)
    _template_options(p)
    _classifier_options(p)
    p.set_defaults(library_handler=_generate)

    p = sub.add_parser("list", help="list a library's templates")
    p.add_argument("library", metavar="DIR", nargs="?", default=str(default_library()),
                   help="library folder (default: the bundled library)")
    p.add_argument("--cluster", help="only this cluster (name or id)")
    p.add_argument("--hand", help="only this hand")
    p.add_argument("--grasp-type", help="only this grasp type")
    p.add_argument("--json", action="store_true", help="JSON on stdout")
    p.set_defaults(library_handler=_list)

    p = sub.add_parser("show", help="show one template (and draw it)")
    p.add_argument("library", metavar="DIR")
    p.add_argument("id", metavar="ID")
    p.add_argument("--png", metavar="OUT",
                   help="write a picture of the template in its wrist frame")
    p.add_argument("--json", action="store_true", help="JSON on stdout")
    p.set_defaults(library_handler=_show)

    def handler(args):
        h = getattr(args, "library_handler", None)
        if h is None:
            parser.print_help(sys.stderr)
            return 2
        return h(args)

    return handler


def _classifier_options(p):
    p.add_argument("--part-views", type=non_negative_int, default=4, metavar="N",
                   help="simulated views per training object for the part classifier that "
                        "names the parts of a segmented scene (default 4; 0: no classifier)")


def _part_classifier(args, lib, objects) -> dict:
    """``{part_classifier.json: bytes}`` trained on views of ``objects``, or {} with --part-views 0."""
    from graspmatch.learn.parts import CLASSIFIER_FILE

    if not args.part_views:
        return {}
    objects = [o for o in objects if is_object_name(o)] or list(TRAINING_OBJECTS)
    bar = None if args.quiet else (lambda done, total: _note(
        f"part classifier: {done}/{total} views") if done == total or done % 10 == 0 else None)
    clf = train_part_classifier(objects, lib.clusters, views=args.part_views,
                                seed=getattr(args, "seed", 0),
                                progress=bar)
    _note(f"part classifier: clusters {list(clf.clusters)}, {len(clf.X_train_)} parts from "
          f"{len(objects)} objects x {args.part_views} views")
    return {CLASSIFIER_FILE: json.dumps(clf.to_dict()).encode("utf-8")}


def _template_options(p):
    p.add_argument("--roi-size", type=float, default=0.08, metavar="M",
                   help="side of the cube ROI around the contacts, metres (default: 0.08)")
    p.add_argument("--adaptive", action="store_true",
                   help="size the ROI from the grasped part's box instead")
    p.add_argument("--points", type=positive_int, default=4000, metavar="N",
                   help="points sampled on a mesh observation, at least 1 (default: 4000)")
    p.add_argument("--min-points", type=non_negative_int, default=100, metavar="N",
                   help="templates with fewer points are flagged (build) or dropped (generate)")
    p.add_argument("--json", action="store_true", help="JSON summary on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _note(msg):
    print(f"graspmatch library: {msg}", file=sys.stderr)


# --------------------------------------------------------------------------- summaries


def _counts(lib) -> list:
    rows = []
    for hand in sorted({t.hand for t in lib}):
        for c in lib.clusters:
            ts = lib.select(cluster=c.id, hand=hand)
            if ts:
                rows.append({"hand": hand, "cluster": c.name, "templates": len(ts),
                             "points": [len(t) for t in ts]})
    return rows


def _print_summary(lib, path, size, extra=None, as_json=False):
    counts = _counts(lib)
    if as_json:
        out = {"library": str(path), "templates": len(lib), "bytes": size, "by_cluster": counts}
        out.update(extra or {})
        print(json.dumps(out, indent=1))
        return
    print(f"{path}: {len(lib)} templates, {size['total'] / 1e6:.2f} MB "
          f"(arrays {size['arrays'] / 1e6:.2f} MB, demonstrations {size['demos'] / 1e6:.2f} MB)")
    print(f"{'hand':<10} {'cluster':<10} {'templates':>9}  points")
    for r in counts:
        print(f"{r['hand']:<10} {r['cluster']:<10} {r['templates']:>9}  "
              f"{', '.join(str(n) for n in r['points'])}")


# --------------------------------------------------------------------------- handlers


def _check_output(args):
    """Refuse ``-o`` before any work unless it may be replaced (see the module's docstring)."""
    check_output_folder(args.output, is_library_folder, args.force,
                        what="a graspmatch template library", fix="pass --force")


def _build(args):
    _check_output(args)
    demos = load_demonstrations(args.demos, catalogue=catalogue_observation)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SparseTemplateWarning)
        lib = build_library(demos, roi_size=args.roi_size, adaptive=args.adaptive,
                            n_points=args.points, min_points=args.min_points,
                            progress=not args.quiet)
    for w in caught:
        _note(f"warning: {w.message}")
    seen = sorted({d.observation.object_name for d in demos if d.observation.object_name})
    extra = _part_classifier(args, lib, seen)
    lib.save(args.output, demos if args.copy_demos else (), force=args.force, extra_files=extra)
    _print_summary(lib, args.output, library_size(args.output),
                   {"sparse_templates": len(caught)}, args.json)
    return 0


def _generate(args):
    _check_output(args)
    objects = list(args.objects or TRAINING_OBJECTS)
    config = HeuristicConfig(n_spin=args.n_spin, judge_kind=args.judge, postures=args.postures)
    heuristic, demos = [], []
    for hand in args.hand:
        offered = load_hand(hand).grasp_types
        types = [g for g in args.grasp_types if g in offered] if args.grasp_types else None
        if types == []:
            _note(f"{hand} offers none of the grasp types {args.grasp_types}; skipped")
            continue
        for name in objects:
            obj = make_object(name)
            parts = [p for p in args.parts if p in obj.part_names] if args.parts else None
            if parts == []:
                continue
            r = heuristic_demonstrations(obj, hand, grasp_types=types, parts=parts,
                                         seed=args.seed, config=config,
                                         progress=not args.quiet, observation=args.observation)
            heuristic.append({"object": name, "hand": hand, "judge": args.judge,
                              "candidates": r.n_candidates,
                              "from_below": r.n_from_below, "judged": r.n_judged,
                              "accepted": r.n_accepted, "by_type": r.by_type})
            if not args.quiet:
                _note(f"{name} / {hand}: {r.n_accepted} of {r.n_judged} judged candidates "
                      f"accepted ({r.n_candidates} generated, {r.n_from_below} from below)")
            demos.extend(r.demonstrations)
    surfaces, templates, sparse = {}, {}, 0
    for d in demos:
        key = id(d.observation)
        if key not in surfaces:
            surfaces[key] = d.observation.surface(args.points, args.seed)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SparseTemplateWarning)
            t = make_template(d, args.roi_size, args.adaptive, n_points=args.points,
                              min_points=args.min_points, seed=args.seed,
                              surface=surfaces[key])
        if caught:
            sparse += 1
            continue
        templates[d.id] = t
    chosen = select_demonstrations([d for d in demos if d.id in templates], args.per_cluster,
                                   DEFAULT_CLUSTERS)
    meta = {"generator": "heuristic", "objects": objects, "hands": list(args.hand),
            "grasp_types": args.grasp_types, "parts": args.parts,
            "per_cluster": args.per_cluster, "seed": args.seed, "n_spin": args.n_spin,
            "observation": args.observation, "roi_size": args.roi_size,
            "adaptive": args.adaptive, "n_points": args.points, "min_points": args.min_points,
            "heuristic": heuristic, "sparse_dropped": sparse}
    lib = TemplateLibrary([templates[d.id] for d in chosen], DEFAULT_CLUSTERS, meta)
    extra = _part_classifier(args, lib, objects)
    lib.save(args.output, chosen, force=args.force, extra_files=extra)
    for hand in args.hand:
        for c in lib.clusters:
            n = len(lib.select(cluster=c.id, hand=hand))
            if n < args.per_cluster:
                _note(f"{hand} / {c.name}: only {n} of {args.per_cluster} templates "
                      "(the heuristic found no more accepted grasps)")
    _print_summary(lib, args.output, library_size(args.output),
                   {"heuristic": heuristic, "sparse_dropped": sparse}, args.json)
    return 0


def _list(args):
    lib = TemplateLibrary.load(args.library)
    cluster = args.cluster
    if cluster is not None and cluster.isdigit():
        cluster = int(cluster)
    ts = lib.select(cluster=cluster, grasp_type=args.grasp_type, hand=args.hand)
    if args.json:
        print(json.dumps([{"id": t.id, "cluster": t.cluster_name, "cluster_id": t.cluster_id,
                           "grasp_type": t.grasp_type, "hand": t.hand, "points": len(t),
                           "source": {"object": t.source.object, "part": t.source.part,
                                      "demo": t.source.demo}} for t in ts], indent=1))
        return 0
    w = max([len("id")] + [len(t.id) for t in ts])
    print(f"{'id':<{w}}  {'cluster':<8} {'grasp type':<10} {'hand':<8} {'points':>6}  source")
    for t in ts:
        print(f"{t.id:<{w}}  {t.cluster_name:<8} {t.grasp_type:<10} {t.hand:<8} {len(t):>6}  "
              f"{t.source.object}/{t.source.part}")
    return 0


def _show(args):
    lib = TemplateLibrary.load(args.library)
    t = lib[args.id]
    info = t.summary()
    if args.png:
        save_template_png(t, args.png)
        info["png"] = str(args.png)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    lo, hi = t.points_wrist.min(0), t.points_wrist.max(0)
    print(f"template {t.id}")
    print(f"  cluster     {t.cluster_name} (id {t.cluster_id})")
    print(f"  hand        {t.hand}, grasp type {t.grasp_type}")
    print(f"  source      object {t.source.object!r}, part {t.source.part!r}, "
          f"demonstration {t.source.demo!r}")
    print(f"  points      {len(t)} (h = {t.h * 1000:.2f} mm), wrist frame "
          f"x {lo[0]:+.3f}..{hi[0]:+.3f}"
          f", y {lo[1]:+.3f}..{hi[1]:+.3f}, z {lo[2]:+.3f}..{hi[2]:+.3f} m")
    print(f"  ROI         {t.roi_size * 100:.1f} cm cube at "
          f"{', '.join(f'{v:+.3f}' for v in t.roi_centre_wrist)} m")
    print(f"  box         extents {', '.join(f'{v * 100:.1f}' for v in t.obb_wrist.extents)} cm")
    print(f"  contacts    {len(t.contacts_wrist)}: "
          + "; ".join(", ".join(f"{v:+.3f}" for v in c) for c in t.contacts_wrist))
    for name, T in (("pre-grasp", t.T_wrist_pregrasp), ("retreat", t.T_wrist_retreat)):
        print(f"  {name:<11} {', '.join(f'{v:+.3f}' for v in T[:3, 3])} m from the grasp")
    print(f"  q_preshape  {', '.join(f'{v:.3f}' for v in t.q_preshape)}")
    print(f"  q_grasp     {', '.join(f'{v:.3f}' for v in t.q_grasp)}")
    for k in ("tactile", "kinesthetic"):
        a = getattr(t, k)
        print(f"  {k:<11} {'none' if a is None else f'shape {a.shape}'}")
    if args.png:
        print(f"  picture     {args.png}")
    return 0

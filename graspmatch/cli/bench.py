"""``graspmatch bench transfer|align|speed|segment|sampler|judges``: the experiments.

Each prints a markdown table on stdout (the figures as JSON with ``--json``),
writes every figure with the settings and machine that produced it to
``--json-out`` (default ``out/bench_<name>.json``) and a PNG to ``--plots``
(default ``out/``); progress bars go to stderr.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from graspmatch.bench.accuracy import run_align
from graspmatch.bench.executors import make_executor
from graspmatch.bench.judges import DEFAULT_JUDGE_OBJECTS, format_agreement, run_judge_agreement
from graspmatch.bench.report import check_outputs, json_ready, plot_result, write_json
from graspmatch.bench.sampler import add_sampler_arguments, run_sampler_cli
from graspmatch.bench.segment import run_segment
from graspmatch.bench.serve import run_serve_bench
from graspmatch.bench.speed import run_speed
from graspmatch.bench.transfer import run_transfer
from graspmatch.cli.args import non_negative_int, positive_int, seed_int
from graspmatch.core.alignment import AlignConfig
from graspmatch.data import default_library
from graspmatch.engine import EngineConfig
from graspmatch.exceptions import InputError
from graspmatch.sim.objects import OBJECT_SETS


def _common(p, executor=True):
    p.add_argument("--library", metavar="DIR", default=str(default_library()),
                   help="template library folder (default: the bundled library)")
    p.add_argument("--hand", default="franka",
                   help="hand whose templates are used: franka (parallel jaw), allegro, or a "
                        "description file (default franka)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="run seed; each scene is seeded from (seed, object, scene index)")
    p.add_argument("--json-out", metavar="FILE", default=None,
                   help="where to write every figure and the settings (default "
                        "out/bench_<name>.json); an existing file is replaced only if "
                        "graspmatch wrote it, unless --force")
    p.add_argument("--plots", metavar="DIR", default="out",
                   help="folder for the PNG plot bench_<name>.png (default out/); 'none' for "
                        "no plot. Any folder may take a new plot; an existing file of that "
                        "name is replaced only if graspmatch drew it, unless --force")
    p.add_argument("--force", action="store_true",
                   help="replace --json-out and the plot even when graspmatch did not write "
                        "them")
    p.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    if executor:
        p.add_argument("--executor", choices=("process", "serial", "ray"), default="process",
                       help="how scenes are run: worker processes on this machine (default), "
                            "in this process, or on a Ray cluster (graspmatch[distributed])")
        p.add_argument("--workers", type=positive_int, default=None,
                       help="worker processes or Ray actors (default: one per CPU)")
        p.add_argument("--address", default=None,
                       help="Ray cluster address (default: start a local one)")


def _engine_options(p):
    p.add_argument("--no-free-space", action="store_true",
                   help="score alignments without the view's free space")
    p.add_argument("--no-plane-in-search", action="store_true",
                   help="let the search put the preshape hand into the table (the collision "
                        "filter still rejects it)")


def _transfer_engine_options(p):
    p.add_argument("--rank", choices=("score", "quality", "combined"), default="combined",
                   help="how grasps are ordered across templates: by alignment score, by the "
                        "closing check's quality, or both (default combined)")
    p.add_argument("--no-completion", action="store_true",
                   help="check collisions and closing on the observed points only (no "
                        "completion of the part's unseen side)")
    refine = p.add_mutually_exclusive_group()
    refine.add_argument("--refine", action="store_true",
                        help="refine the best candidate of a template that does not hold by "
                             "small slides and turns (EngineConfig.refine; off by default)")
    refine.add_argument("--no-refine", action="store_true",
                        help="keep each aligned pose as it is (no local refinement: the default)")
    p.add_argument("--no-closing-check", action="store_true",
                   help="keep candidates the closing check would drop")
    p.add_argument("--prescreen", type=non_negative_int, default=None, metavar="M",
                   help="align fully only the best M templates of a cheap first pass; 0 aligns "
                        f"every template fully (default {EngineConfig().prescreen})")


def engine_config_from_args(args) -> EngineConfig:
    """The EngineConfig that the engine options of ``bench transfer`` and ``bench align`` ask for.

    ``--no-free-space`` and ``--no-plane-in-search`` (both experiments);
    ``--rank``, ``--no-completion``, ``--refine``, ``--no-refine``, ``--no-closing-check``
    and ``--prescreen`` (``bench transfer``).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``bench transfer`` or ``bench align`` arguments.

    Returns
    -------
    EngineConfig
        The defaults where no option is given.
    """
    align = AlignConfig.for_parts(free_space=0.0) if args.no_free_space else None
    config = EngineConfig(align=align, plane_in_search=not args.no_plane_in_search)
    changes = {}
    if getattr(args, "rank", None) is not None:
        changes["rank"] = args.rank
    if getattr(args, "no_completion", False):
        changes["completion"] = None
    if getattr(args, "no_refine", False):
        changes["refine"] = False
    if getattr(args, "refine", False):
        changes["refine"] = True
    if getattr(args, "no_closing_check", False):
        changes["closing_check"] = False
    if getattr(args, "prescreen", None) is not None:
        changes["prescreen"] = args.prescreen
    return replace(config, **changes)


def _objects(p, default_text):
    p.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                   help=f"catalogue objects, space or comma separated (default {default_text})")


def add_arguments(parser):
    """Register the ``bench`` experiments on an argparse parser; returns the handler."""
    sub = parser.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)

    t = sub.add_parser("transfer", help="grasp transfer to training and novel objects (Table 1)",
                       description="Fit every template of a cluster to the part of each object "
                                   "in random scenes, execute its best feasible pose in the "
                                   "judge, and count planned, executed and successful grasps.")
    _common(t)
    _objects(t, "the training and the novel objects, unless --set is given")
    t.add_argument("--set", nargs="+", default=None, metavar="NAME", dest="sets",
                   choices=tuple(OBJECT_SETS),
                   help="object sets whose objects are run, with any --objects: "
                        f"{', '.join(OBJECT_SETS)} (default training novel)")
    t.add_argument("--cluster", default="body", help="part cluster whose templates are tried "
                                                     "(default body)")
    t.add_argument("--part", nargs="+", default=None, metavar="LABEL",
                   help="part labels that make the part of interest (default the cluster's "
                        "parts, e.g. body and rim)")
    t.add_argument("--scenes", type=positive_int, default=2,
                   help="random scenes per object (default 2)")
    t.add_argument("--arm", default="panda", metavar="ARM",
                   help="arm whose reach is checked: panda (default), ur5, an arm description "
                        "file, or none")
    t.add_argument("--parts", choices=("true", "predicted"), default="true", dest="part_source",
                   help="the part to grasp: from the sensor's labels (true, default), or "
                        "segmented and named by the library's part classifier (predicted: the "
                        "engine queries the parts of the object that holds the target)")
    t.add_argument("--judge", choices=("static", "shake"), default="static",
                   help="judge of the executed grasps: static force closure (default) or shake "
                        "(MuJoCo: the hand closes, is shaken along three axes, then holds the "
                        "object 5 s under gravity)")
    _engine_options(t)
    _transfer_engine_options(t)

    a = sub.add_parser("align", help="pose accuracy of template alignment where the truth is known",
                       description="Align each template to scenes of the object it was "
                                   "demonstrated on and compare with the demonstrated wrist pose "
                                   "moved by the object's pose.")
    _common(a)
    _objects(a, "the training objects")
    a.add_argument("--cluster", default=None, help="only this cluster's templates (default all)")
    a.add_argument("--scenes", type=positive_int, default=3,
                   help="random scenes per object (default 3)")
    a.add_argument("--symmetry", action="append", default=[], metavar="OBJECT=SYM",
                   help="judge OBJECT up to SYM instead of the catalogue's symmetry: none, z "
                        "(any turn about its z axis) or zN (N-fold, e.g. container=z4)")
    _engine_options(a)

    s = sub.add_parser("speed", help="query latency by stage against scene and library size",
                       description="Query one simulated view resized to several point counts, "
                                   "then with libraries of several sizes; one query at a time.")
    _common(s, executor=False)
    s.add_argument("--object", default="box", help="catalogue object of the view (default box)")
    s.add_argument("--cluster", default="body", help="part cluster (default body)")
    s.add_argument("--sizes", nargs="+", type=positive_int,
                   default=[10_000, 30_000, 100_000, 300_000, 1_000_000],
                   help="scene sizes in points (default 10000 30000 100000 300000 1000000)")
    s.add_argument("--library-sizes", nargs="+", type=positive_int, default=[1, 3, 10, 30, 100],
                   help="library sizes in templates (default 1 3 10 30 100)")
    s.add_argument("--repeats", type=positive_int, default=2, help="queries per size (default 2)")
    s.add_argument("--arm", default="panda", metavar="ARM",
                   help="panda (default), ur5, an arm description file, or none")

    g = sub.add_parser("segment", help="object and part segmentation and cluster naming against "
                                       "the sensor's labels",
                       description="Segment simulated views of the catalogue objects, alone and "
                                   "beside a distractor, and score objects, parts and clusters "
                                   "against the labels.")
    _common(g, executor=False)
    _objects(g, "the training and the novel objects, unless --set is given")
    g.add_argument("--set", nargs="+", default=None, metavar="NAME", dest="sets",
                   choices=tuple(OBJECT_SETS),
                   help=f"object sets: {', '.join(OBJECT_SETS)} (default training novel)")
    g.add_argument("--views", type=positive_int, default=3,
                   help="views per object alone, and as many beside a distractor (default 3)")
    g.add_argument("--no-distractors", action="store_true",
                   help="only the views of each object alone")
    g.add_argument("--min-probability", type=float, default=0.5, metavar="P",
                   help="parts named with a lower probability are 'unknown' (default 0.5)")

    add_sampler_arguments(sub.add_parser(
        "sampler", help="factorised grasp sampling against its baselines, judged",
        description="Train the factorised sampler (posture, position, vMF rotation) and its "
                    "baselines on the heuristic's judged grasps, draw grasps from each and "
                    "judge them."), count=positive_int, seed=seed_int)

    v = sub.add_parser("serve", help="latency of graspmatch serve against a graspmatch query "
                                     "process per request",
                       description="Ask graspmatch serve (a subprocess, over HTTP) and "
                                   "graspmatch query --json (a new process each) the same "
                                   "full-library query on the bundled demo scene: p50 and p99 "
                                   "latency, the ratio CLI/serve, throughput with concurrent "
                                   "clients, and whether the answers agree.")
    v.add_argument("--requests", type=positive_int, default=100,
                   help="sequential requests to the server (default 100)")
    v.add_argument("--cli-requests", type=positive_int, default=5,
                   help="graspmatch query processes, fewer since each pays the process start "
                        "(default 5)")
    v.add_argument("--clients", type=positive_int, default=2,
                   help="concurrent clients of the throughput run (default 2)")
    v.add_argument("--concurrent-requests", type=positive_int, default=20, metavar="N",
                   help="requests the concurrent clients send in all (default 20)")
    v.add_argument("--k", type=positive_int, default=5, help="grasps per query (default 5)")
    v.add_argument("--library", metavar="DIR", default=str(default_library()),
                   help="template library folder (default: the bundled library)")
    v.add_argument("--hand", default="franka", help="hand whose templates answer (default "
                                                    "franka)")
    v.add_argument("--seed", type=seed_int, default=0,
                   help="seed of the first request; request i uses seed + i (default 0)")
    v.add_argument("--json-out", metavar="FILE", default=None,
                   help="where to write every figure and the settings (default "
                        "out/bench_serve.json); an existing file is replaced only if "
                        "graspmatch wrote it, unless --force")
    v.add_argument("--force", action="store_true",
                   help="replace --json-out even when graspmatch did not write it")
    v.add_argument("--json", action="store_true", help="print the figures as JSON on stdout")
    v.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    v.set_defaults(plots="none")  # no plot: the table and the JSON say it all

    j = sub.add_parser("judges", help="agreement of the static judge and the shake judge",
                       description="Judge the heuristic's candidate grasps with the static "
                                   "force-closure judge and a seeded subset with the shake judge "
                                   "(MuJoCo); count agreement and classify every disagreement.")
    j.add_argument("--hands", nargs="+", default=["franka", "allegro"], metavar="HAND",
                   help="hands (default franka allegro)")
    j.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                   help="objects: catalogue names, shape-<n> or set names (default: "
                        "16 small training objects and shapes)")
    j.add_argument("--per-object", type=positive_int, default=12, metavar="N",
                   help="shaken grasps per object and hand, half of them accepted by the static "
                        "judge where there are enough (default 12)")
    j.add_argument("--types", nargs="+", default=None, metavar="TYPE", dest="grasp_types",
                   help="grasp types (default: each hand's)")
    j.add_argument("--seed", type=seed_int, default=0, help="seed (default 0)")
    j.add_argument("--in-hand", action="store_true",
                   help="no table under the object (grasps judged in the hand alone)")
    j.add_argument("--workers", type=positive_int, default=1,
                   help="worker processes (default 1)")
    j.add_argument("--json-out", default="out/bench_judges.json",
                   help="JSON result file (default out/bench_judges.json)")
    j.add_argument("--force", action="store_true",
                   help="replace --json-out even when graspmatch did not write it")
    return run_bench


def _run_judges(args) -> int:
    check_outputs(args.json_out, None, "judges", args.force)
    objects = []
    for o in args.objects or DEFAULT_JUDGE_OBJECTS:
        objects.extend(OBJECT_SETS.get(o, (o,)))
    result = run_judge_agreement(args.hands, objects, args.per_object, args.seed,
                                 args.grasp_types, workers=args.workers,
                                 in_hand=args.in_hand)
    path = write_json(args.json_out, json_ready(result), force=args.force)
    print(format_agreement(result))
    print(f"figures: {path}", file=sys.stderr)
    return 0


def run_bench(args) -> int:
    """Handler of ``graspmatch bench``: run the experiment, write its JSON and plot, print it."""
    if args.experiment == "sampler":
        return run_sampler_cli(args)
    if args.experiment == "judges":
        return _run_judges(args)
    json_out = args.json_out or os.path.join("out", f"bench_{args.experiment}.json")
    plots = args.plots if args.plots and args.plots.lower() != "none" else None
    check_outputs(json_out, plots, args.experiment, args.force)
    progress = not args.no_progress
    arm = None if getattr(args, "arm", "panda") == "none" else getattr(args, "arm", "panda")
    if args.experiment == "segment":
        result = run_segment(args.library, args.objects, args.sets, args.views, args.seed,
                             not args.no_distractors, args.min_probability, progress=progress)
    elif args.experiment == "speed":
        result = run_speed(args.library, args.hand, args.cluster, args.object, args.seed,
                           args.sizes, args.library_sizes, args.repeats, arm, progress)
    elif args.experiment == "serve":
        result = run_serve_bench(args.requests, args.cli_requests, args.clients,
                                 args.concurrent_requests, args.k, args.seed, args.library,
                                 args.hand, progress)
    else:
        if args.workers is not None and args.workers < 1:
            raise InputError(f"--workers expects an integer >= 1, got {args.workers}")
        executor = make_executor(args.executor, args.workers, args.address)
        if args.experiment == "transfer":
            result = run_transfer(args.library, args.hand, args.objects, args.cluster,
                                  args.scenes, args.seed, args.part, arm, executor, progress,
                                  engine_config=engine_config_from_args(args), sets=args.sets,
                                  part_source=args.part_source, judge=args.judge)
        else:
            symmetries = {}
            for item in args.symmetry:
                name, sep, sym = item.partition("=")
                if not sep:
                    raise InputError(f"--symmetry expects OBJECT=SYM (e.g. container=z4), "
                                     f"got {item!r}")
                symmetries[name] = sym
            result = run_align(args.library, args.hand, args.objects, args.cluster,
                               args.scenes, args.seed, executor, progress,
                               engine_config=engine_config_from_args(args),
                               symmetries=symmetries)
    path = write_json(json_out, result.to_dict(), force=args.force)
    print(f"figures: {path}", file=sys.stderr)
    if args.plots and args.plots.lower() != "none":
        print(f"plot: {plot_result(result, Path(args.plots), force=args.force)}",
              file=sys.stderr)
    if args.json:
        json.dump(result.to_dict(), sys.stdout, indent=1)
        print()
    else:
        print(result.table)
    print(f"{result.name}: {result.seconds:.1f} s", file=sys.stderr)
    return 0

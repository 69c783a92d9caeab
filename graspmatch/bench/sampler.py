"""The sampler comparison: factorised against joint, two-model and no-vMF variants, judged.

:func:`run_sampler_benchmark` builds the training set (the heuristic's
judge-accepted grasps of each object, cached under ``out/``), fits every
variant of :data:`graspmatch.learn.sampler.VARIANTS`, draws ``n`` grasps per
object and grasp type from each, and judges them in a scene with the object
on a table (:func:`graspmatch.sim.scene.make_scene`, placed with a seed other
than the training scene's). Two protocols:

* **seen**: every variant is fitted on all the objects and judged on each of
  them (how well it models the grasps it was shown);
* **held out**: for each object, the variants are refitted without it and
  judged on it (leave-one-object-out: how well the condition carries over).

:func:`format_table` prints the result as markdown. The CLI verb
``graspmatch bench sampler`` calls :func:`add_sampler_arguments` and
:func:`run_sampler_cli`.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from graspmatch.bench.report import check_outputs, json_ready, write_json
from graspmatch.exceptions import InputError
from graspmatch.learn.sampler import VARIANTS, GraspSampler, SamplerConfig
from graspmatch.robots.hands import load_hand
from graspmatch.sim.grasp_data import heuristic_dataset
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.scene import make_scene

__all__ = [
    "DEFAULT_OBJECTS",
    "add_sampler_arguments",
    "format_table",
    "run_sampler_benchmark",
    "run_sampler_cli",
]

# The catalogue objects on which the heuristic finds Franka grasps in numbers
# (it finds none on the box and the plate, six on the frying pan).
DEFAULT_OBJECTS = ("mug-tall", "container", "pot", "mug-squat")
_EVAL_SEED_OFFSET = 1000  # the judging scenes are placed with seed + this


def _rate(k, n):
    return float(k) / n if n else float("nan")


def _judge_variant(sampler, objects, grasp_types, n, seed, judges, counts_by):
    """Judge ``n`` draws per object and grasp type; fill counts_by[obj][gt]."""
    for oi, name in enumerate(objects):
        scene, judge = judges[name]
        counts_by.setdefault(name, {})
        for gi, gt in enumerate(grasp_types):
            if gt not in sampler.grasp_types:
                counts_by[name][gt] = dict(success=0, n=0, rate=float("nan"), reasons={})
                continue
            g = sampler.sample(scene.target, gt, n, seed=[seed, oi, gi])
            ok, reasons = 0, {}
            for T_obj_wrist in g.T_obj_wrist:
                v = judge.judge(scene.T_world_target @ T_obj_wrist, gt)
                ok += bool(v.success)
                r = v.reason.split(":")[0]
                reasons[r] = reasons.get(r, 0) + 1
            counts_by[name][gt] = dict(success=ok, n=len(g), rate=_rate(ok, len(g)),
                                       reasons=dict(sorted(reasons.items())))


def _summary(by_object, grasp_types):
    by_type = {}
    for gt in grasp_types:
        k = sum(by_object[o][gt]["success"] for o in by_object)
        n = sum(by_object[o][gt]["n"] for o in by_object)
        by_type[gt] = dict(success=k, n=n, rate=_rate(k, n))
    k = sum(v["success"] for v in by_type.values())
    n = sum(v["n"] for v in by_type.values())
    return dict(overall=dict(success=k, n=n, rate=_rate(k, n)), by_grasp_type=by_type,
                by_object=by_object)


def run_sampler_benchmark(objects, hand, n, seed, grasp_types=None, progress=True, *,
                          holdout=True, variants=None, cache_dir="out/sampler_data",
                          config=None) -> dict:
    """Fit every sampler variant on heuristic grasps and judge what each draws.

    Parameters
    ----------
    objects : sequence of str
        Catalogue objects, both the training set and the objects judged on.
    hand : str
        A hand name (``"franka"``, ``"allegro"``).
    n : int
        Grasps drawn per variant, object and grasp type.
    seed : int
        Seeds the heuristic (training scenes), the draws and the judging
        scenes (placed with ``seed + 1000``).
    grasp_types : sequence of str, optional
        Default: all of the hand's.
    progress : bool
        Progress lines on stderr.
    holdout : bool
        Also run the leave-one-object-out protocol (True).
    variants : sequence of str, optional
        Default: :data:`graspmatch.learn.sampler.VARIANTS`.
    cache_dir : str or Path or None
        Where the heuristic's grasps are cached (None: not cached).
    config : SamplerConfig, optional

    Returns
    -------
    dict
        JSON-able: the settings, the training set's size per object and grasp
        type, and for ``"seen"`` (and ``"held_out"``) per variant the success
        counts and rates overall, by grasp type and by object and grasp type
        (with the judge's reasons), and the fitting and judging times.
    """
    objects = tuple(str(o) for o in objects)
    if not objects:
        raise InputError("Expected at least one object for the sampler benchmark, got none")
    if int(n) < 1:
        raise InputError(f"Expected n >= 1 grasps per variant and grasp type, got {n}")
    n = int(n)
    hand_obj = load_hand(hand)
    grasp_types = tuple(hand_obj.grasp_types if grasp_types is None else grasp_types)
    variants = tuple(VARIANTS if variants is None else variants)
    for v in variants:
        if v not in VARIANTS:
            raise InputError(f"Expected variants among {VARIANTS}, got {v!r}")
    config = SamplerConfig() if config is None else config

    def log(msg):
        if progress:
            print(f"[bench sampler] {msg}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    log(f"training grasps of {len(objects)} objects with {hand_obj.name} "
        "(the heuristic and the judge; cached)")
    dataset = heuristic_dataset(objects, hand_obj, seed=seed, grasp_types=grasp_types,
                                cache_dir=cache_dir, progress=progress)
    t_data = time.perf_counter() - t0
    train_counts = {o: {gt: int(((dataset.object_name == o) & (dataset.grasp_type == gt)).sum())
                        for gt in grasp_types} for o in objects}
    judge_config = JudgeConfig(mu_sweep=(JudgeConfig().mu,))
    judges = {}
    for o in objects:
        scene = make_scene(o, seed=seed + _EVAL_SEED_OFFSET)
        judges[o] = (scene, GraspJudge(scene, hand_obj, config=judge_config))

    def fit_types(ds):
        """Grasp types of ``ds`` with enough grasps to fit."""
        keep = [gt for gt in grasp_types if (ds.grasp_type == gt).sum() >= 2]
        return ds.subset(np.isin(ds.grasp_type, keep)), keep

    result = dict(hand=hand_obj.name, objects=list(objects), n=n, seed=int(seed),
                  grasp_types=list(grasp_types), variants=list(variants),
                  judge=dict(mu=judge_config.mu, scene_seed=seed + _EVAL_SEED_OFFSET),
                  train_grasps=train_counts, config=config.__dict__.copy(),
                  dataset_seconds=t_data)
    protocols = [("seen", None)] + ([("held_out", o) for o in objects] if holdout else [])
    out = {"seen": {v: {} for v in variants}}
    if holdout:
        out["held_out"] = {v: {} for v in variants}
    timing = {v: dict(fit_s=0.0, judge_s=0.0) for v in variants}
    for protocol, left_out in protocols:
        if left_out is None:
            train, evaluate = dataset, objects
        else:
            train, evaluate = dataset.without_objects([left_out]), (left_out,)
        train, _ = fit_types(train)
        for v in variants:
            what = "all objects" if left_out is None else f"all but {left_out}"
            if not len(train):
                log(f"{protocol}: no training grasps for {what}; {v} skipped")
                for o in evaluate:
                    out[protocol][v][o] = {gt: dict(success=0, n=0, rate=float("nan"),
                                                    reasons={}) for gt in grasp_types}
                continue
            t = time.perf_counter()
            sampler = GraspSampler.fit(train, v, config)
            timing[v]["fit_s"] += time.perf_counter() - t
            t = time.perf_counter()
            _judge_variant(sampler, evaluate, grasp_types, n, seed, judges, out[protocol][v])
            timing[v]["judge_s"] += time.perf_counter() - t
            done = {o: {gt: out[protocol][v][o][gt]["success"] for gt in grasp_types}
                    for o in evaluate}
            log(f"{protocol} ({what}): {v}: successes of {n} {done}")
    for protocol in out:
        result[protocol] = {v: _summary(out[protocol][v], grasp_types) for v in variants}
    result["timing"] = timing
    result["total_seconds"] = time.perf_counter() - t0
    return result


def _cell(d):
    if not d["n"]:
        return "-"
    return f"{100 * d['rate']:.0f}% ({d['success']}/{d['n']})"


def format_table(result) -> str:
    """Markdown tables of a :func:`run_sampler_benchmark` result: success by variant.

    One table per protocol ("seen", "held out"): a row per variant, columns
    overall and per grasp type; then the same per object.
    """
    gts = result["grasp_types"]
    lines = [f"Sampler success rates, {result['hand']}, n = {result['n']} per variant, object "
             f"and grasp type, judged at mu = {result['judge']['mu']}",
             "",
             "training grasps: " + ", ".join(
                 f"{o} " + "/".join(str(result["train_grasps"][o][g]) for g in gts)
                 for o in result["objects"]) + f" ({'/'.join(gts)})"]
    for protocol, title in (("seen", "objects in training"),
                            ("held_out", "object held out of training")):
        if protocol not in result:
            continue
        block = result[protocol]
        lines += ["", f"### {title} ({protocol})", "",
                  "| variant | overall | " + " | ".join(gts) + " |",
                  "|---|---|" + "---|" * len(gts)]
        for v in result["variants"]:
            s = block[v]
            lines.append(f"| {v} | {_cell(s['overall'])} | "
                         + " | ".join(_cell(s["by_grasp_type"][g]) for g in gts) + " |")
        objs = result["objects"]
        lines += ["", "| variant | " + " | ".join(objs) + " |", "|---|" + "---|" * len(objs)]
        for v in result["variants"]:
            bo = block[v]["by_object"]
            cells = []
            for o in objs:
                k = sum(bo[o][g]["success"] for g in gts)
                m = sum(bo[o][g]["n"] for g in gts)
                cells.append(_cell(dict(success=k, n=m, rate=_rate(k, m))))
            lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def add_sampler_arguments(parser, count=int, seed=int):
    """Add the ``bench sampler`` options to ``parser`` (an argparse parser).

    ``count`` and ``seed`` are the argparse types of ``--n`` and ``--seed``.
    """
    parser.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS),
                        help="catalogue objects to train on and judge "
                             f"(default: {' '.join(DEFAULT_OBJECTS)})")
    parser.add_argument("--hand", default="franka", help="hand name (default franka)")
    parser.add_argument("--n", type=count, default=30,
                        help="grasps drawn per variant, object and grasp type (default 30)")
    parser.add_argument("--seed", type=seed, default=0, help="seed (default 0)")
    parser.add_argument("--grasp-types", nargs="+", default=None,
                        help="grasp types (default: all of the hand's)")
    parser.add_argument("--no-holdout", action="store_true",
                        help="skip the leave-one-object-out protocol")
    parser.add_argument("--cache-dir", default="out/sampler_data",
                        help="cache of the heuristic's grasps (default out/sampler_data)")
    parser.add_argument("--position-frame", choices=("object", "box"), default="object",
                        help="model grasp centres in the object frame (default) or relative "
                             "to the object's box")
    parser.add_argument("--json-out", default="out/bench_sampler.json",
                        help="JSON result file (default out/bench_sampler.json); an existing "
                             "file is replaced only if graspmatch wrote it, unless --force")
    parser.add_argument("--force", action="store_true",
                        help="replace --json-out even when graspmatch did not write it")
    parser.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    return parser


def run_sampler_cli(args) -> int:
    """Run the benchmark from parsed arguments; print a table (or JSON) and write the JSON."""
    force = getattr(args, "force", False)
    if args.json_out:
        check_outputs(args.json_out, None, "sampler", force)
    config = SamplerConfig(position_frame=getattr(args, "position_frame", "object"))
    result = run_sampler_benchmark(args.objects, args.hand, args.n, args.seed,
                                   grasp_types=args.grasp_types, progress=True,
                                   holdout=not args.no_holdout, cache_dir=args.cache_dir,
                                   config=config)
    ready = json_ready(result)  # empty cells' NaN rates become null: valid JSON
    if args.json_out:
        write_json(args.json_out, ready, force=force)
    if args.json:
        print(json.dumps(ready, allow_nan=False))
    else:
        print(format_table(result))
        if args.json_out:
            print(f"\n(written to {args.json_out})", file=sys.stderr)
    return 0

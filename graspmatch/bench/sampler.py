"""The sampler comparison: factorised against joint, two-model and no-vMF variants, judged.

:func:`run_sampler_benchmark` builds the training set (the heuristic's
judge-accepted grasps of each object, cached under ``out/``), fits every
variant of :data:`graspmatch.learn.sampler.VARIANTS`, draws ``n`` grasps per
object and grasp type from each, and judges them in a scene with the object
on a table (:func:`graspmatch.sim.scene.make_scene`, placed with a seed other
than the training scene's), by the static force-closure judge or the shake
judge (``judge="shake"``, :class:`graspmatch.sim.shake.ShakeJudge`). Two
protocols:

* **seen**: every variant is fitted on all the objects and judged on each of
  them (how well it models the grasps it was shown);
* **held out**: the objects are dealt into ``folds`` groups (seeded); each
  group is judged with variants refitted without it (leave-objects-out
  cross-validation: how well the condition carries over to shapes not
  trained on). ``folds=None`` leaves one object out at a time.

The heuristic and the judging run per object in an executor
(:mod:`graspmatch.bench.executors`). :func:`format_table` prints the result
as markdown. The CLI verb ``graspmatch bench sampler`` calls
:func:`add_sampler_arguments` and :func:`run_sampler_cli`.
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import NamedTuple

import numpy as np

from graspmatch.bench.executors import make_executor
from graspmatch.bench.report import check_outputs, json_ready, write_json
from graspmatch.exceptions import InputError
from graspmatch.learn.sampler import AXES, VARIANTS, GraspDataset, GraspSampler, SamplerConfig
from graspmatch.robots.hands import load_hand
from graspmatch.sim.grasp_data import heuristic_dataset, object_properties
from graspmatch.sim.heuristic import HeuristicConfig
from graspmatch.sim.judge import MIN_SQUEEZE, GraspJudge, JudgeConfig
from graspmatch.sim.shake import JUDGE_KINDS, make_judge
from graspmatch.sim.objects import OBJECT_SETS
from graspmatch.sim.scene import make_scene

__all__ = [
    "DEFAULT_OBJECTS",
    "add_sampler_arguments",
    "feasible_summary",
    "format_table",
    "run_sampler_benchmark",
    "run_sampler_cli",
]

# The catalogue objects on which the heuristic finds Franka grasps in numbers
# (it finds none on the box and the plate, six on the frying pan).
DEFAULT_OBJECTS = ("mug-tall", "container", "pot", "mug-squat")
_EVAL_SEED_OFFSET = 1000  # the judging scenes are placed with seed + this
#: the reason of a collision-free cell's missing grasp: its draws ran out
NO_FREE_DRAW = "no collision-free draw"
#: what the hand executes: each grasp's drawn preshape, or the grasp type's fixed one
POSTURES = ("drawn", "fixed")


def _rate(k, n):
    return float(k) / n if n else float("nan")


class _DataJob:
    """Executor job: one object's heuristic grasps (cached on disk by heuristic_dataset)."""

    def __init__(self, hand, seed, grasp_types, cache_dir, config):
        self.hand, self.seed, self.grasp_types = hand, seed, grasp_types
        self.cache_dir, self.config = cache_dir, config

    def setup(self):
        return None

    def run(self, state, name):
        counts = {}
        ds = heuristic_dataset([name], self.hand, seed=self.seed, grasp_types=self.grasp_types,
                               cache_dir=self.cache_dir, config=self.config, counts=counts)
        return ds, counts.get(name)


class _Draw(NamedTuple):
    """A draw left to the judging worker: ``sampler.sample_free`` with its collision check."""

    sampler: GraspSampler
    props: object
    n: int
    seed: list
    max_draws: int
    rank: bool = False


class _JudgeJob:
    """Executor job: judge one object's grasps; a judge per object, built once.

    A task's grasps come drawn (a :class:`SampledGrasp`, or None for none) or
    as a :class:`_Draw`, drawn here collision-free against the judging scene.
    With ``posture="drawn"`` the hand executes each grasp's drawn preshape
    (:meth:`graspmatch.robots.hands.Hand.executed_postures`), and the
    collision check tests it; with ``"fixed"`` the grasp type's preshape.
    Per grasp type it returns the verdicts ``(success, reason, draw index)``,
    the draws made and the seconds the drawing took.
    """

    def __init__(self, hand, judge, scene_seed, table=True, posture="drawn",
                 closing_check=False, centre=False, grip_check=False, grip_margin=0.0,
                 grip_squeeze=MIN_SQUEEZE):
        self.hand, self.judge, self.scene_seed, self.table = hand, judge, scene_seed, table
        self.posture, self.closing_check, self.centre = posture, closing_check, centre
        self.grip_check, self.grip_margin = grip_check, float(grip_margin)
        self.grip_squeeze = float(grip_squeeze)

    def setup(self):
        return {}

    def _executed(self, gt, q):
        """(preshapes, closed postures) the hand executes for drawn postures ``q`` (k, J)."""
        hand = load_hand(self.hand)
        if self.posture == "drawn":
            return hand.executed_postures(gt, q)
        k = len(q)
        return np.tile(hand.preshape(gt), (k, 1)), np.tile(hand.closed(gt), (k, 1))

    def run(self, judges, task):
        name, items = task  # items: [(grasp type, T_obj_wrist (n, 4, 4) or _Draw, seed)]
        if name not in judges:
            scene = make_scene(name, seed=self.scene_seed)
            if self.judge == "static":
                judge = GraspJudge(scene, self.hand, config=JudgeConfig(
                    mu_sweep=(JudgeConfig().mu,), table=self.table))
            else:
                judge = make_judge(self.judge, scene, self.hand, table=self.table)
            judges.clear()  # one object at a time: judges hold meshes and models
            judges[name] = (scene, judge)
        scene, judge = judges[name]
        out = []
        for gt, what, seed in items:
            draw_s = 0.0
            if isinstance(what, _Draw):
                if self.grip_check:
                    check = judge.grip_check(gt, drawn_posture=True,
                                             min_margin_deg=self.grip_margin,
                                             min_squeeze=self.grip_squeeze)
                elif self.closing_check:
                    check = judge.proposal_check(gt, drawn_posture=True)
                else:
                    check = judge.collision_check(gt, drawn_posture=True)
                adjust = None
                if self.centre:
                    move = judge.centring(gt, drawn_posture=True)

                    def adjust(T, q, gt=gt, move=move):
                        return move(T, self._executed(gt, q)[0])
                t = time.perf_counter()
                g = what.sampler.sample_free(
                    what.props, gt, what.n,
                    lambda T, q, gt=gt, check=check: check(T, self._executed(gt, q)[0]),
                    seed=what.seed, max_draws=what.max_draws, adjust=adjust, rank=what.rank)
                draw_s = time.perf_counter() - t
            else:
                g = what
            if g is None or not len(g):
                out.append(dict(verdicts=[], draws=0 if g is None else int(g.draws),
                                draw_s=draw_s))
                continue
            q_pre, q_closed = self._executed(gt, g.q)
            verdicts = []
            for T_obj_wrist, k, qp, qc in zip(g.T_obj_wrist, g.draw_index, q_pre, q_closed):
                # the shake's seed follows the draw, so a grasp is shaken alike either way
                kw = {} if self.judge == "static" else {"seed": int(seed) + int(k)}
                v = judge.judge(scene.T_world_target @ T_obj_wrist, gt, q_preshape=qp,
                                q_closed=qc, **kw)
                verdicts.append((bool(v.success), v.reason.split(":")[0], int(k)))
            out.append(dict(verdicts=verdicts, draws=int(g.draws), draw_s=draw_s))
        return out


def _free_and_raw(verdicts, n):
    """(collision-free verdicts, raw verdicts) of one cell of ``n`` grasps asked for.

    Collision-free: the kept draws' verdicts, padded to ``n`` with failures
    where the draws ran out. Raw: what the first ``n`` draws alone would have
    got; the kept ones among them have their verdicts and the others collided
    (the judge's first test is the same collision check).
    """
    free = [(ok, r) for ok, r, _ in verdicts]
    free += [(False, NO_FREE_DRAW)] * (n - len(free))
    raw = [(ok, r) for ok, r, k in verdicts if k < n]
    raw += [(False, "preshape collides")] * (n - len(raw))
    return free, raw


def _counts(verdicts):
    ok = sum(v for v, _ in verdicts)
    reasons = {}
    for _, r in verdicts:
        reasons[r] = reasons.get(r, 0) + 1
    return dict(success=ok, n=len(verdicts), rate=_rate(ok, len(verdicts)),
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


def sampling_time(sampler, props, grasp_types, batch=100, repeats=3) -> float:
    """Milliseconds per grasp drawn in batches of ``batch`` (the best of ``repeats`` rounds).

    One round draws a batch of every grasp type the sampler has for every
    object in ``props`` (a mapping of name to properties).
    """
    types = [gt for gt in grasp_types if gt in sampler.grasp_types]
    best = math.inf
    for r in range(int(repeats)):
        t = time.perf_counter()
        k = 0
        for i, p in enumerate(props.values()):
            for gt in types:
                k += len(sampler.sample(p, gt, batch, seed=[r, i]))
        if k:
            best = min(best, 1000.0 * (time.perf_counter() - t) / k)
    return best if math.isfinite(best) else float("nan")


def _folds(objects, folds, seed):
    """Groups of held-out objects: one each (folds None) or ``folds`` seeded groups."""
    if folds is None:
        return [[o] for o in objects]
    folds = int(folds)
    if folds < 2 or folds > len(objects):
        raise InputError(f"Expected 2 to {len(objects)} folds for {len(objects)} objects, "
                         f"got {folds}")
    order = np.random.default_rng(seed).permutation(len(objects))
    return [[objects[i] for i in sorted(order[k::folds])] for k in range(folds)]


def run_sampler_benchmark(objects, hand, n, seed, grasp_types=None, progress=True, *,
                          holdout=True, variants=None, cache_dir="out/sampler_data",
                          config=None, folds=None, judge="static", data_judge="static",
                          postures=1, max_candidates=None, workers=1, in_hand=False,
                          collision_free=False, max_draws=None, posture="drawn",
                          closing_check=False, centre=False, rank=False,
                          grip_check=False, grip_margin=0.0, grip_squeeze=None) -> dict:
    """Fit every sampler variant on heuristic grasps and judge what each draws.

    Parameters
    ----------
    objects : sequence of str
        Catalogue objects or procedural shapes (``"shape-<n>"``), both the
        training set and the objects judged on.
    hand : str
        A hand name (``"franka"``, ``"allegro"``).
    n : int
        Grasps drawn per variant, object and grasp type.
    seed : int
        Seeds the heuristic (training scenes), the folds, the draws and the
        judging scenes (placed with ``seed + 1000``).
    grasp_types : sequence of str, optional
        Default: all of the hand's.
    progress : bool
        Progress lines on stderr.
    holdout : bool
        Also run the held-out protocol (True).
    variants : sequence of str, optional
        Default: :data:`graspmatch.learn.sampler.VARIANTS`.
    cache_dir : str or Path or None
        Where the heuristic's grasps are cached (None: not cached).
    config : SamplerConfig, optional
    folds : int or None
        Held-out protocol: ``folds`` seeded groups of objects (leave-objects-out
        cross-validation), or None for one object at a time.
    judge : {"static", "shake"}
        The judge of the drawn grasps.
    data_judge : {"static", "shake", "both"}
        The judge that accepts the heuristic's training grasps (see
        :class:`graspmatch.sim.heuristic.HeuristicConfig`).
    postures : int
        Postures drawn per grasp type for the heuristic (:class:`HeuristicConfig`).
    max_candidates : int or None
        The heuristic's candidates per part and grasp type (None: all).
    workers : int
        Worker processes for the heuristic and the judging (1: this process).
    in_hand : bool
        Generate and judge the grasps in the hand alone, no table under the
        object (:class:`HeuristicConfig`), as the source does (False).
    collision_free : bool
        Draw each cell's ``n`` grasps with
        :meth:`graspmatch.learn.GraspSampler.sample_free` against the judging
        scene's preshape collision check, as a robot filters proposals against
        what it sees (False: the raw draws). The raw figures of the same draws
        are reported beside (``raw``).
    max_draws : int or None
        Draws allowed per cell with ``collision_free`` (default ``10 * n``).
    posture : {"drawn", "fixed"}
        What the hand executes: each grasp's drawn preshape, closed by the
        type's joint offsets (:meth:`graspmatch.robots.hands.Hand.executed_postures`;
        the training grasps closed so), or the grasp type's fixed preshape.
    closing_check : bool
        With ``collision_free``, also draw again where the hand's closing region
        holds none of the object (:meth:`graspmatch.sim.judge.GraspJudge.proposal_check`:
        the fingers would close on nothing). The raw figures are then not
        reported: draws this check rejects are not judged.
    centre : bool
        With ``collision_free``, slide each draw along its closing axis to centre
        the object between the opposition pads before it is checked
        (:meth:`graspmatch.sim.judge.GraspJudge.centring`). No raw figures either.
    rank : bool
        With ``collision_free``, draw each cell's ``max_draws`` at once and keep
        the most probable that pass (``GraspSampler.sample_free(rank=True)``).
        No raw figures either.
    grip_check : bool
        With ``collision_free``, also draw again where the fingers, closed
        kinematically on the object, do not hold it by the static judge or
        their opposition contacts are not antipodal
        (:meth:`graspmatch.sim.judge.GraspJudge.grip_check`; it replaces the
        closing check). No raw figures either.
    grip_margin : float
        With ``grip_check``, the least antipodal margin of the opposition
        contacts a draw must have, degrees (0: inside the friction cones).
    grip_squeeze : float, optional
        With ``grip_check``, the least share of its closing travel each
        opposition link must have left where it stopped on the object
        (:func:`graspmatch.robots.grip.squeeze`; 0: not tested;
        default :data:`graspmatch.sim.judge.MIN_SQUEEZE`).

    Returns
    -------
    dict
        JSON-able: the settings, the training set's size per object and grasp
        type (``train_grasps``; ``heuristic`` has the candidates tried, judged and
        accepted where the cache kept them), the objects judged (``objects``: those with a training grasp; the
        others in ``not_judged``), the folds, and for ``"seen"`` (and ``"held_out"``) per variant the
        success counts and rates overall, by grasp type and by object and grasp
        type (with the judge's reasons), the fitting, sampling and judging
        times, and the sampling time per grasp. With ``collision_free``, ``raw``
        holds the same summaries for the first ``n`` draws of each cell, and
        ``timing`` the milliseconds per collision-free grasp (drawing and checking).
    """
    objects = tuple(dict.fromkeys(str(o) for o in objects))
    if not objects:
        raise InputError("Expected at least one object for the sampler benchmark, got none")
    if int(n) < 1:
        raise InputError(f"Expected n >= 1 grasps per variant and grasp type, got {n}")
    if judge not in JUDGE_KINDS:
        raise InputError(f"Expected a judge among {JUDGE_KINDS}, got {judge!r}")
    if data_judge not in JUDGE_KINDS + ("both",):
        raise InputError(f"Expected a data judge among {JUDGE_KINDS + ('both',)}, "
                         f"got {data_judge!r}")
    if posture not in POSTURES:
        raise InputError(f"Expected a posture among {POSTURES}, got {posture!r}")
    n = int(n)
    max_draws = 10 * n if max_draws is None else int(max_draws)
    grip_margin = float(grip_margin)
    if not math.isfinite(grip_margin) or grip_margin < 0:
        raise InputError(f"Expected a grip margin of 0 degrees or more, got {grip_margin}")
    if grip_margin and not grip_check:
        raise InputError("A grip margin needs the grip check (grip_check=True)")
    if grip_squeeze is not None and float(grip_squeeze) and not grip_check:
        raise InputError("A grip squeeze needs the grip check (grip_check=True)")
    grip_squeeze = MIN_SQUEEZE if grip_squeeze is None else float(grip_squeeze)
    if not 0.0 <= grip_squeeze <= 1.0:
        raise InputError(f"Expected a grip squeeze between 0 and 1, got {grip_squeeze}")
    if (closing_check or centre or rank or grip_check) and not collision_free:
        raise InputError("The closing and grip checks, the centring and the ranking act on "
                         "collision-free draws; pass collision_free=True with them")
    if collision_free and max_draws < n:
        raise InputError(f"Expected max_draws >= n = {n}, got {max_draws}")
    hand_obj = load_hand(hand)
    grasp_types = tuple(hand_obj.grasp_types if grasp_types is None else grasp_types)
    for gt in grasp_types:
        hand_obj.opposition_links(gt)  # raises on a type the hand lacks
    variants = tuple(VARIANTS if variants is None else variants)
    for v in variants:
        if v not in VARIANTS:
            raise InputError(f"Expected variants among {VARIANTS}, got {v!r}")
    config = SamplerConfig() if config is None else config
    executor = make_executor("serial" if int(workers) <= 1 else "process", int(workers))

    def log(msg):
        if progress:
            print(f"[bench sampler] {msg}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    log(f"training grasps of {len(objects)} objects with {hand_obj.name} "
        f"(the heuristic and the {data_judge} judge; cached)")
    hconfig = HeuristicConfig(judge_kind=data_judge, postures=int(postures),
                              max_candidates=max_candidates, in_hand=bool(in_hand))
    parts = executor.map(_DataJob(hand_obj.name, seed, grasp_types, cache_dir, hconfig), objects)
    dataset = GraspDataset.concatenate([p[0] for p in parts])
    heuristic_counts = {o: p[1] for o, p in zip(objects, parts) if p[1] is not None}
    t_data = time.perf_counter() - t0
    train_counts = {o: {gt: int(((dataset.object_name == o) & (dataset.grasp_type == gt)).sum())
                        for gt in grasp_types} for o in objects}
    props = {o: object_properties(o) for o in objects}
    # an object the heuristic finds no grasp on (too big for every type's opening) is
    # reported with its zero counts and not judged
    judged = tuple(o for o in objects if sum(train_counts[o].values()) > 0)
    skipped = [o for o in objects if o not in judged]
    if not judged:
        raise InputError(f"The heuristic found no grasp of {list(grasp_types)} on any of "
                         f"{list(objects)}")
    groups = _folds(judged, folds, seed) if holdout else []

    def fit_types(ds):
        """Grasp types of ``ds`` with enough grasps to fit."""
        keep = [gt for gt in grasp_types if (ds.grasp_type == gt).sum() >= 2]
        return ds.subset(np.isin(ds.grasp_type, keep)), keep

    scene_seed = seed + _EVAL_SEED_OFFSET
    result = dict(hand=hand_obj.name, objects=list(judged), not_judged=skipped, n=n,
                  seed=int(seed),
                  grasp_types=list(grasp_types), variants=list(variants),
                  judge=dict(kind=judge, mu=JudgeConfig().mu, scene_seed=scene_seed),
                  data_judge=data_judge, postures=int(postures), folds=groups,
                  in_hand=bool(in_hand), collision_free=bool(collision_free),
                  max_draws=max_draws if collision_free else None, posture=posture,
                  closing_check=bool(closing_check), centre=bool(centre), rank=bool(rank),
                  grip_check=bool(grip_check),
                  grip_margin_deg=grip_margin if grip_check else None,
                  grip_squeeze=grip_squeeze if grip_check else None,
                  train_grasps=train_counts,
                  heuristic=heuristic_counts,
                  config=config.__dict__.copy(),
                  dataset_seconds=t_data, executor=executor.describe())
    protocols = [("seen", list(judged))] + [("held_out", g) for g in groups]
    out = {"seen": {v: {} for v in variants}}
    if holdout:
        out["held_out"] = {v: {} for v in variants}
    raw = {p: {v: {} for v in variants} for p in out}
    timing = {v: dict(fit_s=0.0, sample_s=0.0, samples=0, judge_s=0.0, free_s=0.0,
                      free_grasps=0, free_draws=0) for v in variants}
    job = _JudgeJob(hand_obj.name, judge, scene_seed, table=not in_hand, posture=posture,
                    closing_check=bool(closing_check), centre=bool(centre),
                    grip_check=bool(grip_check), grip_margin=grip_margin,
                    grip_squeeze=grip_squeeze)
    for protocol, evaluate in protocols:
        train = dataset if protocol == "seen" else dataset.without_objects(evaluate)
        train, kept = fit_types(train)
        what = "all objects" if protocol == "seen" else f"all but {', '.join(evaluate)}"
        for v in variants:
            if not len(train):
                log(f"{protocol}: no training grasps for {what}; {v} skipped")
                for o in evaluate:
                    out[protocol][v][o] = {gt: _counts([]) for gt in grasp_types}
                    raw[protocol][v][o] = {gt: _counts([]) for gt in grasp_types}
                continue
            t = time.perf_counter()
            sampler = GraspSampler.fit(train, v, config)
            timing[v]["fit_s"] += time.perf_counter() - t
            tasks = []
            for o in evaluate:
                items = []
                for gi, gt in enumerate(grasp_types):
                    if gt not in sampler.grasp_types:
                        items.append((gt, None, 0))
                        continue
                    if collision_free:
                        items.append((gt, _Draw(sampler, props[o], n, [seed, judged.index(o), gi],
                                                max_draws, bool(rank)), seed + 7919 * gi))
                        continue
                    t = time.perf_counter()
                    g = sampler.sample(props[o], gt, n, seed=[seed, judged.index(o), gi])
                    timing[v]["sample_s"] += time.perf_counter() - t
                    timing[v]["samples"] += len(g)
                    items.append((gt, g, seed + 7919 * gi))
                tasks.append((o, items))
            if protocol == "seen":
                timing[v]["ms_per_sample_batch100"] = sampling_time(
                    sampler, {o: props[o] for o in evaluate}, grasp_types)
            t = time.perf_counter()
            verdicts = executor.map(job, tasks)
            timing[v]["judge_s"] += time.perf_counter() - t
            for (o, items), per_type in zip(tasks, verdicts):
                out[protocol][v][o], raw[protocol][v][o] = {}, {}
                for (gt, drawn, _), r in zip(items, per_type):
                    cell_n = (drawn.n if isinstance(drawn, _Draw)
                              else 0 if drawn is None else len(drawn))
                    free, first = _free_and_raw(r["verdicts"], cell_n)
                    out[protocol][v][o][gt] = _counts(free)
                    raw[protocol][v][o][gt] = _counts(first)
                    if isinstance(drawn, _Draw):
                        timing[v]["free_s"] += r["draw_s"]
                        timing[v]["free_grasps"] += len(r["verdicts"])
                        timing[v]["free_draws"] += r["draws"]
            done = sum(out[protocol][v][o][gt]["success"] for o in evaluate for gt in grasp_types)
            total = sum(out[protocol][v][o][gt]["n"] for o in evaluate for gt in grasp_types)
            log(f"{protocol} ({what}): {v}: {done}/{total} held")
    for protocol in out:
        result[protocol] = {v: _summary(out[protocol][v], grasp_types) for v in variants}
    result["feasible"] = feasible_summary(result)
    if collision_free and not (closing_check or centre or rank or grip_check):
        result["raw"] = {p: {v: _summary(raw[p][v], grasp_types) for v in variants} for p in raw}
    for v in variants:
        k = timing[v]["samples"]
        timing[v]["ms_per_sample"] = 1000.0 * timing[v]["sample_s"] / k if k else float("nan")
        k = timing[v]["free_grasps"]
        timing[v]["ms_per_free_grasp"] = (1000.0 * timing[v]["free_s"] / k if k
                                          else float("nan"))
    result["timing"] = timing
    result["total_seconds"] = time.perf_counter() - t0
    return result


def feasible_summary(result) -> dict:
    """Success on the cells where the grasp type can grasp the object, and on the others.

    A cell (object, grasp type) is feasible when the heuristic found a grasp of
    that type on that object (``train_grasps``); where it found none, the
    object does not fit between the type's pads along any of its axes. Per
    protocol and variant: the mean over grasp types of the rates on all cells
    and on the feasible cells only, and the counts of both kinds of cell.

    Returns
    -------
    dict
        ``{protocol: {variant: {"mean_all", "mean_feasible", "feasible": {success,
        n, rate}, "infeasible": {success, n, rate}, "by_grasp_type": {type: {success,
        n, rate}}}}}``; a type without feasible cells is left out of
        ``mean_feasible``.
    """
    gts = result["grasp_types"]
    train = result["train_grasps"]
    out = {}
    for protocol in ("seen", "held_out"):
        if protocol not in result:
            continue
        out[protocol] = {}
        for v, summary in result[protocol].items():
            bo = summary["by_object"]
            per, yes, no = {}, [0, 0], [0, 0]
            for gt in gts:
                k = n = 0
                for o in bo:
                    cell = bo[o][gt]
                    if train.get(o, {}).get(gt, 0) > 0:
                        k, n = k + cell["success"], n + cell["n"]
                    else:
                        no[0], no[1] = no[0] + cell["success"], no[1] + cell["n"]
                yes[0], yes[1] = yes[0] + k, yes[1] + n
                per[gt] = dict(success=k, n=n, rate=_rate(k, n))
            rates = [per[g]["rate"] for g in gts if per[g]["n"]]
            all_rates = [summary["by_grasp_type"][g]["rate"] for g in gts
                         if summary["by_grasp_type"][g]["n"]]
            out[protocol][v] = dict(
                mean_all=float(np.mean(all_rates)) if all_rates else float("nan"),
                mean_feasible=float(np.mean(rates)) if rates else float("nan"),
                feasible=dict(success=yes[0], n=yes[1], rate=_rate(*yes)),
                infeasible=dict(success=no[0], n=no[1], rate=_rate(*no)), by_grasp_type=per)
    return out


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
    judge = result["judge"]
    folds = result.get("folds") or []
    lines = [f"Sampler success rates, {result['hand']}, n = {result['n']} per variant, object "
             f"and grasp type, {judge.get('kind', 'static')} judge at mu = {judge['mu']}"
             + (f", held out by {len(folds)} folds" if folds else "")
             + (", the hand executing the type's fixed preshape"
                if result.get("posture") == "fixed" else ""),
             "",
             "training grasps: " + ", ".join(
                 f"{o} " + "/".join(str(result["train_grasps"][o][g]) for g in gts)
                 for o in result["objects"]) + f" ({'/'.join(gts)})"]
    if result.get("not_judged"):
        lines.append("no training grasp found on (not judged): "
                     + ", ".join(result["not_judged"]))
    free = bool(result.get("collision_free"))
    blocks = []
    drawn = ("draws free of collision and closing on the object, "
             if result.get("closing_check") else "collision-free draws, ")
    if result.get("grip_check"):
        drawn = "draws whose kinematic closing holds the object antipodally, "
    if result.get("centre"):
        drawn = "centred " + drawn
    if result.get("rank"):
        drawn = "most probable " + drawn
    for source, how in ((result, drawn if free else ""),
                        (result.get("raw") or {}, "raw draws, no collision check, ")):
        blocks += [(source, p, how + t) for p, t in (("seen", "objects in training"),
                                                     ("held_out", "object held out of training"))]
    for source, protocol, title in blocks:
        if protocol not in source:
            continue
        block = source[protocol]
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
    feasible = feasible_summary(result)
    if any(feasible.values()):
        lines += ["", "### cells where the type can grasp the object (the heuristic found a "
                      "grasp of it there) and the others", "",
                  "| protocol | variant | mean over types | mean over types, feasible cells "
                  "| feasible cells | other cells |", "|---|---|---|---|---|---|"]

        def pct(x):
            return "-" if not np.isfinite(x) else f"{100 * x:.1f}%"

        for protocol, per in feasible.items():
            for v, f in per.items():
                lines.append(f"| {protocol} | {v} | {pct(f['mean_all'])} | "
                             f"{pct(f['mean_feasible'])} | {_cell(f['feasible'])} | "
                             f"{_cell(f['infeasible'])} |")
    timing = result.get("timing") or {}
    if timing:
        lines += ["", "| variant | fit s | ms per sample (batches of n) | ms per sample "
                      "(batches of 100) | ms per collision-free grasp | draws per kept grasp "
                      "| judge s |", "|---|---|---|---|---|---|---|"]
        def fig(x, fmt):  # "-" where the run measured nothing (plain or collision-free)
            return "-" if x is None or not np.isfinite(x) else format(x, fmt)

        for v in result["variants"]:
            t = timing[v]
            kept = t.get("free_grasps", 0)
            lines.append(f"| {v} | {t['fit_s']:.1f} | {fig(t.get('ms_per_sample'), '.2f')}"
                         f" | {fig(t.get('ms_per_sample_batch100'), '.3f')}"
                         f" | {fig(t.get('ms_per_free_grasp'), '.2f')}"
                         f" | {fig(t.get('free_draws', 0) / kept if kept else None, '.2f')}"
                         f" | {t['judge_s']:.1f} |")
    return "\n".join(lines)


def add_sampler_arguments(parser, count=int, seed=int):
    """Add the ``bench sampler`` options to ``parser`` (an argparse parser).

    ``count`` and ``seed`` are the argparse types of ``--n`` and ``--seed``.
    """
    parser.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS),
                        help="objects to train on and judge: catalogue names, shape-<n>, or "
                             f"set names ({', '.join(OBJECT_SETS)}) "
                             f"(default: {' '.join(DEFAULT_OBJECTS)})")
    parser.add_argument("--hand", default="franka", help="hand name (default franka)")
    parser.add_argument("--n", type=count, default=30,
                        help="grasps drawn per variant, object and grasp type (default 30)")
    parser.add_argument("--seed", type=seed, default=0, help="seed (default 0)")
    parser.add_argument("--types", "--grasp-types", dest="grasp_types", nargs="+", default=None,
                        metavar="TYPE", help="grasp types (default: all of the hand's)")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=None,
                        metavar="VARIANT",
                        help=f"sampler variants to compare (default all: {' '.join(VARIANTS)})")
    parser.add_argument("--no-holdout", action="store_true",
                        help="skip the held-out protocol")
    parser.add_argument("--folds", type=count, default=None,
                        help="held-out protocol by K seeded folds of objects (leave-objects-out "
                             "cross-validation; default: one object at a time)")
    parser.add_argument("--judge", choices=JUDGE_KINDS, default="static",
                        help="judge of the drawn grasps: static force closure (default) or "
                             "shake (MuJoCo: shaken, then 5 s under gravity)")
    parser.add_argument("--data-judge", choices=JUDGE_KINDS + ("both",), default="static",
                        help="judge of the heuristic's training grasps: static (default), "
                             "shake, or both (shaken only where the static judge accepts)")
    parser.add_argument("--postures", type=count, default=1,
                        help="postures drawn per grasp type for the heuristic (default 1: the "
                             "type's fixed preshape)")
    parser.add_argument("--max-candidates", type=count, default=None,
                        help="the heuristic's candidates per part and grasp type (default all)")
    parser.add_argument("--in-hand", action="store_true",
                        help="generate and judge grasps in the hand alone, no table under the "
                             "object, as the source does")
    parser.add_argument("--collision-free", action="store_true",
                        help="draw until each grasp's preshape is free of the scene (the judge's "
                             "collision check), as a robot filters proposals; the raw draws' "
                             "figures are reported beside")
    parser.add_argument("--max-draws", type=count, default=None,
                        help="draws allowed per object and grasp type with --collision-free "
                             "(default 10 n)")
    parser.add_argument("--closing-check", action="store_true",
                        help="with --collision-free, also draw again where the hand's closing "
                             "region holds none of the object (it would close on nothing)")
    parser.add_argument("--grip-check", action="store_true",
                        help="with --collision-free, also close each draw's fingers "
                             "kinematically on the object and draw again unless they hold it "
                             "(static judge) with antipodal opposition contacts")
    parser.add_argument("--grip-margin", type=float, default=0.0, metavar="DEG",
                        help="with --grip-check, the least antipodal margin of the opposition "
                             "contacts a draw must have, degrees (default 0: inside the "
                             "friction cones)")
    parser.add_argument("--grip-squeeze", type=float, default=None, metavar="SHARE",
                        help="with --grip-check, the least share of its closing travel each "
                             f"opposition link must have left where it stopped on the object "
                             f"(default {MIN_SQUEEZE:g}; 0: not tested)")
    parser.add_argument("--centre", action="store_true",
                        help="with --collision-free, slide each draw along its closing axis to "
                             "centre the object between the pads before checking it")
    parser.add_argument("--rank", action="store_true",
                        help="with --collision-free, draw the whole budget at once and keep the "
                             "most probable draws that pass (the model's density of posture "
                             "and position)")
    parser.add_argument("--posture", choices=POSTURES, default="drawn",
                        help="what the hand executes: each grasp's drawn preshape, closed by "
                             "the type's joint offsets (default), or the type's fixed preshape")
    parser.add_argument("--workers", type=count, default=1,
                        help="worker processes for the heuristic and the judging (default 1)")
    parser.add_argument("--condition", choices=("auto", "shape", "size"), default="auto",
                        help="what the sampler conditions on (default auto: the shape "
                             "descriptor where known, see docs/sampler.md)")
    parser.add_argument("--cache-dir", default="out/sampler_data",
                        help="cache of the heuristic's grasps (default out/sampler_data)")
    parser.add_argument("--position-frame", choices=("object", "box"), default="object",
                        help="model grasp centres in the object frame (default) or relative "
                             "to the object's box")
    parser.add_argument("--axes", choices=AXES, default="object",
                        help="frame the sampler models grasps in: the object's own axes "
                             "(default) or its box's axes sorted, largest first")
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
    config = SamplerConfig(position_frame=getattr(args, "position_frame", "object"),
                           axes=getattr(args, "axes", "object"),
                           condition=getattr(args, "condition", "auto"))
    objects = []
    for o in args.objects:
        objects.extend(OBJECT_SETS.get(o, (o,)))  # a set's name stands for its objects
    result = run_sampler_benchmark(objects, args.hand, args.n, args.seed,
                                   grasp_types=args.grasp_types, progress=True,
                                   holdout=not args.no_holdout, cache_dir=args.cache_dir,
                                   variants=getattr(args, "variants", None),
                                   config=config, folds=args.folds, judge=args.judge,
                                   data_judge=args.data_judge, postures=args.postures,
                                   max_candidates=args.max_candidates, workers=args.workers,
                                   in_hand=args.in_hand,
                                   collision_free=getattr(args, "collision_free", False),
                                   max_draws=getattr(args, "max_draws", None),
                                   posture=getattr(args, "posture", "drawn"),
                                   closing_check=getattr(args, "closing_check", False),
                                   centre=getattr(args, "centre", False),
                                   rank=getattr(args, "rank", False),
                                   grip_check=getattr(args, "grip_check", False),
                                   grip_margin=getattr(args, "grip_margin", 0.0),
                                   grip_squeeze=getattr(args, "grip_squeeze", None))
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

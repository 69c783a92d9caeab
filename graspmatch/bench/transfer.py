"""The grasp-transfer experiment (the source's Table 1): ``graspmatch bench transfer``.

Every template of a part cluster is fitted to the part of each object in
random scenes and its best feasible pose is judged, as is the engine's single
best grasp per scene (the real use). :func:`run_transfer` runs it,
:func:`summarise_transfer` counts what happened and why, and
:func:`format_transfer_table` prints it.

Frames: ``world`` is the simulated scene's (z up), ``wrist`` the hand's.
"""

from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass, fields

from graspmatch.bench.executors import ProcessExecutor
from graspmatch.bench.inputs import (LibrarySource, SceneTask, check_cluster, check_count,
                                     check_objects, derive_seed, hand_name, library_facts,
                                     load_library, object_set, part_mask, scene_tasks)
from graspmatch.bench.report import BenchResult, json_ready, machine_info, percent, progress_bar
from graspmatch.engine import EngineConfig, GraspEngine
from graspmatch.exceptions import InputError
from graspmatch.robots.arm import load_arm
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.labelled import simulated_view
from graspmatch.sim.objects import list_objects

__all__ = [
    "SceneTrial",
    "TemplateTrial",
    "format_transfer_table",
    "judge_reason_class",
    "run_transfer",
    "summarise_transfer",
]


@dataclass(frozen=True)
class TemplateTrial:
    """One template's planned grasp in one scene, and the judge's verdict if executed.

    ``executed`` means the engine found a feasible pose (no hand collision, the
    arm reaches grasp, pre-grasp and retreat); ``planning_failure`` says why
    not otherwise. ``candidates``, ``collision``, ``ik`` and ``below_score``
    count the template's alignment candidates and what removed them;
    ``colliding_links`` maps ``"link->obstacle"`` to candidates, ``ik_reasons``
    ``"pose: reason"`` to candidates. The verdict fields (``success``,
    ``judge_reason``, ``epsilon`` at the judge's mu, ``success_by_mu`` over its
    sweep) are empty for a grasp that was not executed.
    """

    template_id: str
    grasp_type: str
    source_object: str
    candidates: int
    below_score: int
    collision: int
    ik: int
    colliding_links: dict
    ik_reasons: dict
    executed: bool
    planning_failure: str
    score: float
    candidate_rank: int | None
    success: bool
    judge_reason: str
    epsilon: float
    success_by_mu: dict
    mean_success_over_mu: float


@dataclass(frozen=True)
class SceneTrial:
    """Every template tried on one scene, and the engine's best grasp there.

    ``best_template`` is the template of the engine's top-ranked grasp (None
    when no template had a feasible pose); ``best_success`` its verdict.
    ``seconds`` (view, query and its stages ``query_<stage>``, judge, total)
    is the only field that differs
    between two runs of the same scene.
    """

    object: str
    set: str
    index: int
    scene_seed: int
    query_seed: int
    n_points: int
    part_points: int
    parts: tuple
    templates: tuple
    best_template: str | None
    best_success: bool
    best_mean_success_over_mu: float
    note: str
    seconds: dict

    def outcome(self) -> dict:
        """Everything but the timings: equal for equal seeds whatever ran the scene."""
        d = self.to_dict()
        d.pop("seconds")
        return d

    def to_dict(self) -> dict:
        """The fields, the templates' trials as dicts, JSON-ready."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["templates"] = [asdict(t) for t in self.templates]
        return json_ready(d)


def _planning_failure(rep) -> str:
    if rep.feasible is not None:
        return ""
    if rep.candidates == 0:
        return "no pose found" + (f" ({rep.align_reason})" if rep.align_reason else "")
    why = []
    if rep.collision:
        why.append("hand collides")
    if rep.ik:
        why.append("arm cannot reach")
    if rep.below_score:
        why.append("score below min_score")
    return " + ".join(why) or "rejected"


def judge_reason_class(reason: str) -> str:
    """The judge's reason without its numbers, to count failures by kind.

    ``"no force closure with 6 contact(s) at mu=0.6"`` -> ``"no force closure"``;
    ``"cannot hold the object's weight (0.35 kg)"`` -> ``"cannot hold the weight"``;
    ``"closed on nothing: ..."`` -> ``"closed on nothing"``; a preshape
    collision keeps its link and obstacle.
    """
    if reason.startswith("no force closure"):
        return "no force closure"
    if reason.startswith("cannot hold"):
        return "cannot hold the weight"
    if reason.startswith("closed on nothing"):
        return "closed on nothing"
    m = re.match(r"preshape collides: (\S+) with (\S+)", reason)
    if m:
        what = "another object" if m.group(2).startswith("object:") else m.group(2)
        return f"preshape collides: {m.group(1)} with {what}"
    return reason


@dataclass(frozen=True)
class _TransferJob:
    library: LibrarySource
    hand: str
    cluster: str
    parts: tuple
    arm: str | None
    engine_config: object
    judge_config: object

    def setup(self):
        library = self.library.load()
        engine = GraspEngine(library, self.hand, config=self.engine_config).prepare()
        return {"engine": engine, "templates": library.select(cluster=self.cluster, hand=self.hand)}

    def run(self, state, task: SceneTask) -> SceneTrial:
        t0 = time.perf_counter()
        seconds = {}
        s_seed = derive_seed(task.seed, task.object, task.index, "scene")
        q_seed = derive_seed(task.seed, task.object, task.index, "query")
        scene, _, cloud = simulated_view(task.object, seed=s_seed)
        seconds["view"] = time.perf_counter() - t0
        mask = part_mask(cloud, self.parts)
        engine, templates = state["engine"], state["templates"]
        # The arm stands in front of each scene's object (arm_base_for), so it changes per scene.
        engine.arm = (load_arm(self.arm, engine.hand, T_world_base=cloud.T_world_base)
                      if self.arm else None)
        t = time.perf_counter()
        note, reports, grasps = "", (), ()
        if int(mask.sum()) < 3:
            note = f"part {'+'.join(self.parts)} not visible ({int(mask.sum())} points)"
        else:
            try:
                result = engine.query(cloud.points, mask, cluster=self.cluster,
                                      k=len(templates), seed=q_seed, viewpoint=cloud.viewpoint)
            except Exception as exc:  # recorded: one scene must not end a long run
                note = f"engine error: {type(exc).__name__}: {exc}"
            else:
                reports, grasps = result.report, result.grasps
                seconds.update({f"query_{k}": v for k, v in result.seconds.items()
                                if k != "total"})
        seconds["query"] = time.perf_counter() - t
        t = time.perf_counter()
        judge = GraspJudge(scene, engine.hand, config=self.judge_config)
        by_id = {g.template_id: g for g in grasps}
        rep_by_id = {r.template_id: r for r in reports}
        verdicts, trials = {}, []
        for template in templates:
            rep = rep_by_id.get(template.id)
            g = by_id.get(template.id)
            v = None
            if g is not None:
                v = judge.judge(g.T_world_wrist, g.grasp_type)
                verdicts[template.id] = v
            ik_reasons = {}
            for f in (rep.ik_failures if rep is not None else ()):
                key = f"{f['pose']}: {f['reason']}"
                ik_reasons[key] = ik_reasons.get(key, 0) + 1
            trials.append(TemplateTrial(
                template_id=template.id, grasp_type=template.grasp_type,
                source_object=template.source.object,
                candidates=rep.candidates if rep else 0, below_score=rep.below_score if rep else 0,
                collision=rep.collision if rep else 0, ik=rep.ik if rep else 0,
                colliding_links=dict(rep.colliding_links) if rep else {}, ik_reasons=ik_reasons,
                executed=g is not None,
                planning_failure=("" if g is not None else
                                  _planning_failure(rep) if rep is not None else note),
                score=float(g.score) if g is not None else 0.0,
                candidate_rank=int(g.candidate_rank) if g is not None else None,
                success=bool(v.success) if v is not None else False,
                judge_reason=v.reason if v is not None else "",
                epsilon=float(v.epsilon) if v is not None else 0.0,
                success_by_mu={float(k): bool(x) for k, x in v.success_by_mu.items()} if v else {},
                mean_success_over_mu=float(v.mean_success_over_mu) if v is not None else 0.0))
        seconds["judge"] = time.perf_counter() - t
        seconds["total"] = time.perf_counter() - t0
        best = grasps[0].template_id if grasps else None
        bv = verdicts.get(best)
        return SceneTrial(
            object=task.object, set=object_set(task.object), index=task.index, scene_seed=s_seed,
            query_seed=q_seed, n_points=int(len(cloud.points)), part_points=int(mask.sum()),
            parts=tuple(self.parts), templates=tuple(trials), best_template=best,
            best_success=bool(bv.success) if bv is not None else False,
            best_mean_success_over_mu=float(bv.mean_success_over_mu) if bv is not None else 0.0,
            note=note, seconds=seconds)


def _count(counter, key, n=1):
    counter[key] = counter.get(key, 0) + n


def _tally(trials, mu_sweep) -> dict:
    planned = executed = successful = 0
    mean_mu = 0.0
    by_mu = {float(m): 0 for m in mu_sweep}
    best_ok = best_found = 0
    best_mu = 0.0
    for s in trials:
        best_found += s.best_template is not None
        best_ok += s.best_success
        best_mu += s.best_mean_success_over_mu
        for t in s.templates:
            planned += 1
            if t.executed:
                executed += 1
                successful += t.success
                mean_mu += t.mean_success_over_mu
                for m, ok in t.success_by_mu.items():
                    by_mu[float(m)] = by_mu.get(float(m), 0) + bool(ok)
    n = len(trials)
    return {
        "scenes": n, "planned": planned, "executed": executed, "successful": successful,
        "executed_rate": executed / planned if planned else None,
        "success_rate": successful / executed if executed else None,
        "mean_success_over_mu": mean_mu / executed if executed else None,
        "success_rate_by_mu": {m: (c / executed if executed else None) for m, c in by_mu.items()},
        "best_scenes_with_grasp": best_found, "best_successful": best_ok,
        "best_success_rate": best_ok / n if n else None,
        "best_mean_success_over_mu": best_mu / n if n else None,
    }


def summarise_transfer(trials, mu_sweep=None) -> dict:
    """Per-object and per-set counts, rates and failure reasons of a transfer run.

    Returns
    -------
    dict
        ``objects``: rows in object order; ``totals``: ``training``, ``novel``,
        ``all``; ``reasons``: ``judge`` (failures of executed grasps by
        :func:`judge_reason_class`), ``planning`` (templates not executed, by
        cause), ``collisions`` and ``ik`` (rejected candidates by link and
        obstacle, by pose and IK reason).
    """
    mu_sweep = JudgeConfig().mu_sweep if mu_sweep is None else mu_sweep
    order = list(dict.fromkeys(s.object for s in trials))
    rows = []
    for name in order:
        mine = [s for s in trials if s.object == name]
        rows.append({"object": name, "set": object_set(name), **_tally(mine, mu_sweep)})
    totals = {}
    for which in ("training", "novel"):
        mine = [s for s in trials if s.set == which]
        if mine:
            totals[which] = _tally(mine, mu_sweep)
    totals["all"] = _tally(trials, mu_sweep)
    judge, planning, collisions, ik = {}, {}, {}, {}
    for s in trials:
        for t in s.templates:
            if t.executed and not t.success:
                _count(judge, judge_reason_class(t.judge_reason))
            if not t.executed:
                _count(planning, t.planning_failure)
            for k, n in t.colliding_links.items():
                _count(collisions, k, n)
            for k, n in t.ik_reasons.items():
                _count(ik, k, n)

    def ranked(d):
        return dict(sorted(d.items(), key=lambda kv: (-kv[1], kv[0])))

    return {"objects": rows, "totals": totals,
            "reasons": {"judge": ranked(judge), "planning": ranked(planning),
                        "collisions": ranked(collisions), "ik": ranked(ik)}}


def _frac(a, b):
    return f"{a}/{b}" + (f" ({100 * a / b:.0f}%)" if b else "")


def format_transfer_table(summary, mu=0.6) -> str:
    """The transfer summary as markdown: per object, per set, then failure reasons."""
    head = ("| object | set | scenes | planned | executed | successful | success of executed "
            f"(mu={mu:g}) | mean over mu sweep | best grasp succeeded |\n"
            "|---|---|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]

    def row(name, which, r, bold=False):
        b = "**" if bold else ""
        mean = "-" if r["mean_success_over_mu"] is None else f"{r['mean_success_over_mu']:.2f}"
        lines.append(f"| {b}{name}{b} | {which} | {r['scenes']} | {r['planned']} | "
                     f"{r['executed']} | {r['successful']} | {percent(r['success_rate'])} | {mean} | "
                     f"{r['best_successful']}/{r['scenes']} |")

    for r in summary["objects"]:
        row(r["object"], r["set"], r)
    for which, r in summary["totals"].items():
        row(which, "", r, bold=True)
    tot = summary["totals"]
    out = "\n".join(lines) + "\n\n"
    out += ("Source (Table 1): executed 40/50 (80%); success on training objects 15/19 (79%), "
            "on novel objects 11/21 (52%).\n")
    a = tot["all"]
    parts = [f"executed {_frac(a['executed'], a['planned'])}"]
    for which in ("training", "novel"):
        if which in tot:
            r = tot[which]
            parts.append(f"success on {which} objects {_frac(r['successful'], r['executed'])}, "
                         f"best grasp per scene {_frac(r['best_successful'], r['scenes'])}")
    out += "This run: " + "; ".join(parts) + ".\n"
    by_mu = a["success_rate_by_mu"]
    if a["executed"]:
        out += ("Success of executed grasps by mu: "
                + ", ".join(f"{float(m):g}: {percent(v)}" for m, v in by_mu.items()) + ".\n")
    for title, key, unit in (("Why executed grasps failed (judge)", "judge", "grasps"),
                             ("Why templates were not executed", "planning", "templates"),
                             ("Candidates rejected for collision (link -> obstacle)",
                              "collisions", "candidates"),
                             ("Candidates rejected by the arm (pose: IK reason)", "ik",
                              "candidates")):
        reasons = summary["reasons"][key]
        if reasons:
            out += f"\n| {title} | {unit} |\n|---|---:|\n"
            out += "\n".join(f"| {k} | {v} |" for k, v in reasons.items()) + "\n"
    return out


def run_transfer(library=None, hand="franka", objects=None, cluster="body", scenes=2, seed=0,
                 parts=None, arm="panda", executor=None, progress=False, engine_config=None,
                 judge_config=None) -> BenchResult:
    """The grasp-transfer experiment (the source's Table 1).

    For each object, ``scenes`` random scenes (a random pose on the table, one
    simulated depth view each); the part of interest is taken from the
    sensor's labels. Every template of ``cluster`` is fitted and its best
    feasible pose (the engine's per-template result) judged; a template with
    no feasible pose counts as planned but not executed. The engine's single
    best grasp per scene is reported too.

    Parameters
    ----------
    library : TemplateLibrary or path, optional
        Default the bundled ``templates/``.
    hand : str
        Hand name or description path; only its templates are used.
    objects : sequence of str, optional
        Catalogue names (default ``TRAINING_OBJECTS + NOVEL_OBJECTS``).
    cluster : str or int
        The part cluster whose templates are tried (default ``"body"``).
    scenes : int
        Scenes per object.
    seed : int
        Run seed; each scene is seeded from (seed, object, scene index).
    parts : sequence of str, optional
        Part labels that make the part of interest (default the cluster's
        parts, e.g. body and rim for the body cluster).
    arm : str or None
        ``"panda"`` to check reachability, None not to.
    executor : SerialExecutor, ProcessExecutor or RayExecutor, optional
        Default a :class:`ProcessExecutor` with one worker per CPU.
    progress : bool
        Show a progress bar on stderr.
    engine_config, judge_config : EngineConfig, JudgeConfig, optional

    Returns
    -------
    BenchResult
        ``trials`` are :class:`SceneTrial` in (object, scene) order.

    Raises
    ------
    InputError
        For unknown objects, a cluster or hand without templates.
    """
    t0 = time.perf_counter()
    lib, folder = load_library(library)
    hand = hand_name(hand)
    objects = check_objects(objects, list_objects())
    scenes = check_count(scenes, "scenes")
    derive_seed(seed, "", 0, "")  # checks the seed
    c, templates = check_cluster(lib, hand, cluster)
    parts = tuple(c.parts or (c.name,)) if parts is None else tuple(parts)
    if not parts:
        raise InputError("Expected at least one part label, got none")
    engine_config = EngineConfig() if engine_config is None else engine_config
    judge_config = JudgeConfig() if judge_config is None else judge_config
    executor = ProcessExecutor() if executor is None else executor
    job = _TransferJob(LibrarySource.of(lib, folder), hand, c.name, parts, arm, engine_config,
                       judge_config)
    tasks = scene_tasks(objects, scenes, seed)
    with progress_bar(len(tasks), "transfer scenes", progress) as bar:
        trials = tuple(executor.map(job, tasks, bar))
    summary = summarise_transfer(trials, judge_config.mu_sweep)
    settings = {"objects": list(objects), "hand": hand, "cluster": c.name, "parts": list(parts),
                "scenes": scenes, "seed": int(seed), "arm": arm,
                "templates": [t.id for t in templates],
                "library": library_facts(lib, folder), "executor": executor.describe(),
                "engine_config": {k: v for k, v in asdict(engine_config).items() if k != "align"},
                "free_space": engine_config.align_config().free_space,
                "judge_config": asdict(judge_config)}
    return BenchResult("transfer", settings, summary, trials,
                       format_transfer_table(summary, judge_config.mu), machine_info(),
                       time.perf_counter() - t0)

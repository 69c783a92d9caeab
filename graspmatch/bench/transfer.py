"""The grasp-transfer experiment (the source's Table 1): ``graspmatch bench transfer``.

Every template of a part cluster is fitted to the part of each object in
random scenes and its best feasible pose is judged, as is the engine's single
best grasp per scene (the real use). Every third scene of an object has a
distractor standing 5 mm from the target (:func:`graspmatch.bench.inputs.scene_distractors`).
:func:`run_transfer` runs it, :func:`summarise_transfer` counts what happened
and why, with a 95% Wilson interval for every rate, and
:func:`format_transfer_table` prints it.

Frames: ``world`` is the simulated scene's (z up), ``wrist`` the hand's.
"""

from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from graspmatch.bench.executors import ProcessExecutor
from graspmatch.bench.inputs import (DISTRACTOR_GAP, LibrarySource, SceneTask, check_cluster,
                                     check_count, derive_seed, hand_name, library_facts,
                                     load_library, object_set, part_mask, scene_distractors,
                                     scene_tasks, select_objects)
from graspmatch.bench.report import (BenchResult, count_with_ci, json_ready, machine_info,
                                     progress_bar, wilson_interval)
from graspmatch.engine import EngineConfig, GraspEngine
from graspmatch.exceptions import InputError
from graspmatch.learn.parts import CLASSIFIER_FILE
from graspmatch.robots.arm import load_arm
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.shake import JUDGE_KINDS, make_judge
from graspmatch.sim.labelled import simulated_view
from graspmatch.sim.objects import OBJECT_SETS

__all__ = [
    "SceneTrial",
    "TemplateTrial",
    "best_grasp_line",
    "format_transfer_table",
    "is_preshape_collision",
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
    ``"pose: reason"`` to candidates; ``closing`` counts the candidates the
    engine's closing check dropped, ``closing_reasons`` maps its reasons to
    candidates. The verdict fields (``success``, ``judge_reason``, ``epsilon``
    at the judge's mu, ``success_by_mu`` over its sweep, ``antipodal`` the
    strict criterion at the judge's ``antipodal_mu`` with its
    ``friction_margin_deg``) are empty for a grasp that was not executed, as
    are the engine's ``quality`` (the closing check's ``epsilon``,
    ``contacts``, ``friction_margin_deg``) and ``completion`` (``method``,
    ``consistency``, ``points``) of the grasp, None where the engine gave none.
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
    closing: int = 0
    closing_reasons: dict = field(default_factory=dict)
    antipodal: bool = False
    friction_margin_deg: float | None = None
    quality: dict | None = None
    completion: dict | None = None


@dataclass(frozen=True)
class SceneTrial:
    """Every template tried on one scene, and the engine's best grasp there.

    ``best_template`` is the template of the engine's top-ranked grasp (None
    when no template had a feasible pose); ``best_success`` its verdict at the
    judge's mu, ``best_success_by_mu`` at each mu of its sweep,
    ``best_antipodal`` the strict antipodal verdict. ``distractors`` counts
    the other objects on the table, each standing 5 mm from the target
    (:data:`graspmatch.bench.inputs.DISTRACTOR_GAP`). ``seconds`` (view, query
    and its stages ``query_<stage>``, judge, total) is the only field that
    differs between two runs of the same scene.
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
    distractors: int = 0
    best_success_by_mu: dict = field(default_factory=dict)
    best_antipodal: bool = False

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
    if getattr(rep, "closing", 0):
        why.append("closing check rejects")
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
    distractors: bool = True
    part_source: str = "true"
    judge: str = "static"

    def setup(self):
        library = self.library.load()
        classifier = None
        if self.part_source == "predicted":
            folder = Path(self.library.path) if self.library.path is not None else None
            if folder is None or not (folder / CLASSIFIER_FILE).is_file():
                raise InputError("--parts predicted needs a library folder with a part "
                                 "classifier (part_classifier.json)")
            classifier = folder / CLASSIFIER_FILE
        engine = GraspEngine(library, self.hand, config=self.engine_config,
                             part_classifier=classifier).prepare()
        return {"engine": engine, "templates": library.select(cluster=self.cluster, hand=self.hand)}

    def run(self, state, task: SceneTask) -> SceneTrial:
        t0 = time.perf_counter()
        seconds = {}
        s_seed = derive_seed(task.seed, task.object, task.index, "scene")
        q_seed = derive_seed(task.seed, task.object, task.index, "query")
        n_distractors = scene_distractors(task.index) if self.distractors else 0
        if n_distractors:
            scene, _, cloud = simulated_view(task.object, seed=s_seed, distractors=n_distractors,
                                             gap=DISTRACTOR_GAP, beside=True)
        else:
            scene, _, cloud = simulated_view(task.object, seed=s_seed)
        seconds["view"] = time.perf_counter() - t0
        mask = part_mask(cloud, self.parts)
        engine, templates = state["engine"], state["templates"]
        segmentation, object_id = None, None
        if self.part_source == "predicted":
            # the parts the segmentation finds on the object that holds most of the target
            t = time.perf_counter()
            segmentation = engine.segment(cloud.points, cloud.viewpoint)
            target = np.flatnonzero(np.isin(cloud.labels, [
                k for k, n in enumerate(cloud.label_names) if n.split('/')[0] == cloud.target]))
            overlap = [np.intersect1d(target, o.indices).size for o in segmentation.objects]
            if overlap and max(overlap) > 0:
                object_id = segmentation.objects[int(np.argmax(overlap))].id
            seconds["segment"] = time.perf_counter() - t
        # The arm stands in front of each scene's object (arm_base_for), so it changes per scene.
        engine.arm = (load_arm(self.arm, engine.hand, T_world_base=cloud.T_world_base)
                      if self.arm else None)
        t = time.perf_counter()
        note, reports, grasps = "", (), ()
        if int(mask.sum()) < 3:
            note = f"part {'+'.join(self.parts)} not visible ({int(mask.sum())} points)"
        elif self.part_source == "predicted" and object_id is None:
            note = "segmentation found no object on the target"
        else:
            try:
                part = mask if self.part_source == "true" else None
                result = engine.query(cloud.points, part, cluster=self.cluster,
                                      k=len(templates), seed=q_seed, viewpoint=cloud.viewpoint,
                                      object_id=object_id, segmentation=segmentation)
            except Exception as exc:  # recorded: one scene must not end a long run
                note = f"engine error: {type(exc).__name__}: {exc}"
            else:
                reports, grasps = result.report, result.grasps
                note = result.note
                seconds.update({f"query_{k}": v for k, v in result.seconds.items()
                                if k != "total"})
        seconds["query"] = time.perf_counter() - t
        t = time.perf_counter()
        if self.judge == "static":
            judge = GraspJudge(scene, engine.hand, config=self.judge_config)
        else:
            judge = make_judge(self.judge, scene, engine.hand, mu=self.judge_config.mu)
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
            closing_reasons = dict(getattr(rep, "closing_reasons", None) or {})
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
                mean_success_over_mu=float(v.mean_success_over_mu) if v is not None else 0.0,
                closing=int(getattr(rep, "closing", 0) or 0), closing_reasons=closing_reasons,
                antipodal=bool(v.antipodal) if v is not None else False,
                friction_margin_deg=(None if v is None or v.friction_margin_deg is None
                                     else float(v.friction_margin_deg)),
                quality=_plain(g.quality) if g is not None else None,
                completion=_plain(g.completion) if g is not None else None))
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
            note=note, seconds=seconds, distractors=len(scene.objects) - 1,
            best_success_by_mu=({float(m): bool(x) for m, x in bv.success_by_mu.items()}
                                if bv is not None else {}),
            best_antipodal=bool(bv.antipodal) if bv is not None else False)


def _plain(d):
    """A grasp's quality or completion record as a plain dict (None stays None)."""
    return None if d is None else json_ready(dict(d))


def _count(counter, key, n=1):
    counter[key] = counter.get(key, 0) + n


def _rate(k, n):
    return k / n if n else None


def _ci(k, n):
    ci = wilson_interval(k, n)
    return None if ci is None else [ci[0], ci[1]]


def is_preshape_collision(reason: str) -> bool:
    """Whether a judge's reason says the hand collided before closing (rule 1)."""
    return reason.startswith("preshape collides")


def _tally(trials, mu_sweep) -> dict:
    planned = executed = successful = preshape = closing = 0
    mean_mu = 0.0
    by_mu = {float(m): 0 for m in mu_sweep}
    best_by_mu = {float(m): 0 for m in mu_sweep}
    best_ok = best_found = best_antipodal = 0
    best_mu = 0.0
    for s in trials:
        best_found += s.best_template is not None
        best_ok += s.best_success
        best_antipodal += s.best_antipodal
        best_mu += s.best_mean_success_over_mu
        for m, ok in s.best_success_by_mu.items():
            best_by_mu[float(m)] = best_by_mu.get(float(m), 0) + bool(ok)
        for t in s.templates:
            planned += 1
            closing += t.closing
            if t.executed:
                executed += 1
                successful += t.success
                preshape += (not t.success) and is_preshape_collision(t.judge_reason)
                mean_mu += t.mean_success_over_mu
                for m, ok in t.success_by_mu.items():
                    by_mu[float(m)] = by_mu.get(float(m), 0) + bool(ok)
    n = len(trials)
    no_grasp = n - best_found
    return {
        "scenes": n, "distractor_scenes": sum(s.distractors > 0 for s in trials),
        "planned": planned, "executed": executed, "successful": successful,
        "executed_rate": _rate(executed, planned), "executed_rate_ci": _ci(executed, planned),
        "success_rate": _rate(successful, executed),
        "success_rate_ci": _ci(successful, executed),
        "mean_success_over_mu": mean_mu / executed if executed else None,
        "success_rate_by_mu": {m: _rate(c, executed) for m, c in by_mu.items()},
        "success_rate_by_mu_ci": {m: _ci(c, executed) for m, c in by_mu.items()},
        "best_scenes_with_grasp": best_found, "best_successful": best_ok,
        "best_success_rate": _rate(best_ok, n), "best_success_rate_ci": _ci(best_ok, n),
        "best_successful_by_mu": dict(best_by_mu),
        "best_success_rate_by_mu": {m: _rate(c, n) for m, c in best_by_mu.items()},
        "best_success_rate_by_mu_ci": {m: _ci(c, n) for m, c in best_by_mu.items()},
        "best_antipodal": best_antipodal, "best_antipodal_rate": _rate(best_antipodal, n),
        "best_antipodal_rate_ci": _ci(best_antipodal, n),
        "best_mean_success_over_mu": best_mu / n if n else None,
        "no_feasible_grasp": no_grasp, "no_feasible_grasp_rate": _rate(no_grasp, n),
        "no_feasible_grasp_rate_ci": _ci(no_grasp, n),
        "preshape_collisions": preshape, "preshape_collision_rate": _rate(preshape, executed),
        "preshape_collision_rate_ci": _ci(preshape, executed),
        "closing_rejected": closing,
    }


def summarise_transfer(trials, mu_sweep=None) -> dict:
    """Per-object and per-set counts, rates and failure reasons of a transfer run.

    Every rate ``<name>_rate`` comes with ``<name>_rate_ci``, its 95% Wilson
    score interval ``[low, high]`` (:func:`graspmatch.bench.report.wilson_interval`;
    None with the rate when there is nothing to count): ``executed_rate`` (of
    planned templates), ``success_rate`` (of executed grasps, at the judge's
    mu; ``success_rate_by_mu`` over its sweep), ``best_success_rate`` (the
    engine's best grasp per scene; ``best_success_rate_by_mu`` over the
    sweep), ``best_antipodal_rate`` (the best grasp passes the strict
    antipodal criterion), ``no_feasible_grasp_rate`` (scenes where no
    template had a feasible pose) and ``preshape_collision_rate`` (executed
    grasps the judge failed because the preshape hand collides). The last
    two are the run's targets: 5% or less each.

    Returns
    -------
    dict
        ``objects``: rows in object order; ``totals``: one row per object set
        present (``training``, ``novel``, ``novel-wide``), then ``all``;
        ``reasons``: ``judge`` (failures of executed grasps by
        :func:`judge_reason_class`), ``planning`` (templates not executed, by
        cause), ``collisions`` and ``ik`` (rejected candidates by link and
        obstacle, by pose and IK reason), ``closing`` (candidates the
        engine's closing check dropped, by its reason).
    """
    mu_sweep = JudgeConfig().mu_sweep if mu_sweep is None else mu_sweep
    order = list(dict.fromkeys(s.object for s in trials))
    rows = []
    for name in order:
        mine = [s for s in trials if s.object == name]
        rows.append({"object": name, "set": object_set(name), **_tally(mine, mu_sweep)})
    totals = {}
    sets = list(OBJECT_SETS) + sorted({s.set for s in trials} - set(OBJECT_SETS))
    for which in sets:
        mine = [s for s in trials if s.set == which]
        if mine:
            totals[which] = _tally(mine, mu_sweep)
    totals["all"] = _tally(trials, mu_sweep)
    judge, planning, collisions, ik, closing = {}, {}, {}, {}, {}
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
            for k, n in t.closing_reasons.items():
                _count(closing, k, n)

    def ranked(d):
        return dict(sorted(d.items(), key=lambda kv: (-kv[1], kv[0])))

    return {"objects": rows, "totals": totals,
            "reasons": {"judge": ranked(judge), "planning": ranked(planning),
                        "collisions": ranked(collisions), "ik": ranked(ik),
                        "closing": ranked(closing)}}


def _at_mu(counts, mu):
    """The count at ``mu`` of a by-mu dict (keys floats, or strings after JSON), or None."""
    for m, c in counts.items():
        if abs(float(m) - float(mu)) < 1e-9:
            return c
    return None


def best_grasp_line(r, mu=0.6, also_mu=0.4, antipodal_mu=0.5) -> str:
    """``"best grasp per scene: 30/45 at mu 0.6, 28/45 at mu 0.4, 25/45 strict antipodal at
    mu 0.5"`` for one row of :func:`summarise_transfer` (``also_mu`` left out when the judge's
    sweep lacks it)."""
    n = r["scenes"]
    parts = [f"{r['best_successful']}/{n} at mu {mu:g}"]
    low = _at_mu(r["best_successful_by_mu"], also_mu)
    if low is not None and abs(float(also_mu) - float(mu)) > 1e-9:
        parts.append(f"{low}/{n} at mu {also_mu:g}")
    parts.append(f"{r['best_antipodal']}/{n} strict antipodal at mu {antipodal_mu:g}")
    return "best grasp per scene: " + ", ".join(parts)


def format_transfer_table(summary, mu=0.6, also_mu=0.4, antipodal_mu=0.5) -> str:
    """The transfer summary as markdown: per object, per set, then targets and failure reasons.

    Counts carry their rate and its 95% Wilson interval ("12/20 (60%, 95% CI 39-78%)").
    ``mu`` is the judge's, ``also_mu`` a second mu of its sweep at which the best
    grasp is reported beside it, ``antipodal_mu`` the strict criterion's.
    """
    head = (f"| object | set | scenes | planned | executed | successful (mu={mu:g}) | "
            f"mean over mu sweep | best grasp succeeded (mu={mu:g}) | "
            f"best grasp at mu={also_mu:g} | best grasp antipodal (mu={antipodal_mu:g}) |\n"
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]

    def row(name, which, r, bold=False):
        b = "**" if bold else ""
        n = r["scenes"]
        mean = "-" if r["mean_success_over_mu"] is None else f"{r['mean_success_over_mu']:.2f}"
        low = _at_mu(r["best_successful_by_mu"], also_mu)
        lines.append(f"| {b}{name}{b} | {which} | {n} | {r['planned']} | "
                     f"{count_with_ci(r['executed'], r['planned'])} | "
                     f"{count_with_ci(r['successful'], r['executed'])} | {mean} | "
                     f"{count_with_ci(r['best_successful'], n)} | "
                     f"{'-' if low is None else count_with_ci(low, n)} | "
                     f"{count_with_ci(r['best_antipodal'], n)} |")

    for r in summary["objects"]:
        row(r["object"], r["set"], r)
    for which, r in summary["totals"].items():
        row(which, "", r, bold=True)
    tot = summary["totals"]
    out = "\n".join(lines) + "\n\n"
    out += ("Source (Table 1): executed 40/50 (80%); success on training objects 15/19 (79%), "
            "on novel objects 11/21 (52%).\n")
    a = tot["all"]
    parts = [f"executed {count_with_ci(a['executed'], a['planned'])}"]
    for which, r in tot.items():
        if which != "all":
            parts.append(f"success on {which} objects "
                         f"{count_with_ci(r['successful'], r['executed'])}")
    out += "This run: " + "; ".join(parts) + ".\n"
    for which, r in tot.items():
        label = "All objects" if which == "all" else f"{which[:1].upper()}{which[1:]} objects"
        out += f"{label}, {best_grasp_line(r, mu, also_mu, antipodal_mu)}.\n"
    out += (f"Targets (5% or less each): scenes with no feasible grasp "
            f"{count_with_ci(a['no_feasible_grasp'], a['scenes'])}; executed grasps failing "
            "because the preshape collides "
            f"{count_with_ci(a['preshape_collisions'], a['executed'])}.\n")
    if a["distractor_scenes"]:
        out += (f"{a['distractor_scenes']} of {a['scenes']} scenes have a distractor "
                f"{1000 * DISTRACTOR_GAP:g} mm from the target.\n")
    by_mu = a["success_rate_by_mu"]
    if a["executed"]:
        out += ("Success of executed grasps by mu: "
                + ", ".join(f"{float(m):g}: {'-' if v is None else f'{100 * v:.0f}%'}"
                            for m, v in by_mu.items()) + ".\n")
    for title, key, unit in (("Why executed grasps failed (judge)", "judge", "grasps"),
                             ("Why templates were not executed", "planning", "templates"),
                             ("Candidates rejected for collision (link -> obstacle)",
                              "collisions", "candidates"),
                             ("Candidates rejected by the arm (pose: IK reason)", "ik",
                              "candidates"),
                             ("Candidates dropped by the closing check", "closing",
                              "candidates")):
        reasons = summary["reasons"].get(key, {})
        if reasons:
            out += f"\n| {title} | {unit} |\n|---|---:|\n"
            out += "\n".join(f"| {k} | {v} |" for k, v in reasons.items()) + "\n"
    return out


def run_transfer(library=None, hand="franka", objects=None, cluster="body", scenes=2, seed=0,
                 parts=None, arm="panda", executor=None, progress=False, engine_config=None,
                 judge_config=None, sets=None, distractors=True, part_source="true",
                 judge="static") -> BenchResult:
    """The grasp-transfer experiment (the source's Table 1).

    For each object, ``scenes`` random scenes (a random pose on the table, one
    simulated depth view each); the part of interest is taken from the
    sensor's labels. Every third scene of an object (scene index 2, 5, ...)
    has one distractor, another catalogue object slid to 5 mm from the
    target (:func:`graspmatch.bench.inputs.scene_distractors`). Every
    template of ``cluster`` is fitted and its best feasible pose (the
    engine's per-template result) judged; a template with no feasible pose
    counts as planned but not executed. The engine's single best grasp per
    scene is reported too, at the judge's mu, at every mu of its sweep and
    under the strict antipodal criterion.

    Parameters
    ----------
    library : TemplateLibrary or path, optional
        Default the bundled ``templates/``.
    hand : str
        Hand name or description path; only its templates are used.
    objects : sequence of str, optional
        Catalogue names, added to those of ``sets``.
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
        ``judge_config.mu`` is also the shake judge's friction.
    judge : {"static", "shake"}
        The static force-closure judge (:class:`graspmatch.sim.judge.GraspJudge`)
        or the shake judge (:class:`graspmatch.sim.shake.ShakeJudge`).
    sets : sequence of str, optional
        Object sets of ``graspmatch.sim.objects.OBJECT_SETS`` (``"training"``,
        ``"novel"``, ``"novel-wide"``); with neither ``objects`` nor ``sets``,
        the training and the novel objects
        (:func:`graspmatch.bench.inputs.select_objects`).
    distractors : bool
        Put a distractor beside the target in every third scene (False: the
        target alone in every scene).
    part_source : str
        ``"true"``: the part from the sensor's labels; ``"predicted"``: the
        scene is segmented (:meth:`GraspEngine.segment`, the library's part
        classifier) and the engine queries, with ``part=None``, the parts of
        the object that holds most of the target whose cluster is ``cluster``.

    Returns
    -------
    BenchResult
        ``trials`` are :class:`SceneTrial` in (object, scene) order.

    Raises
    ------
    InputError
        For unknown objects or sets, a cluster or hand without templates.
    """
    t0 = time.perf_counter()
    lib, folder = load_library(library)
    hand = hand_name(hand)
    objects = select_objects(objects, sets)
    scenes = check_count(scenes, "scenes")
    derive_seed(seed, "", 0, "")  # checks the seed
    c, templates = check_cluster(lib, hand, cluster)
    parts = tuple(c.parts or (c.name,)) if parts is None else tuple(parts)
    if not parts:
        raise InputError("Expected at least one part label, got none")
    engine_config = EngineConfig() if engine_config is None else engine_config
    judge_config = JudgeConfig() if judge_config is None else judge_config
    executor = ProcessExecutor() if executor is None else executor
    if part_source not in ("true", "predicted"):
        raise InputError(f"Expected part_source 'true' or 'predicted', got {part_source!r}")
    if judge not in JUDGE_KINDS:
        raise InputError(f"Expected a judge among {JUDGE_KINDS}, got {judge!r}")
    job = _TransferJob(LibrarySource.of(lib, folder), hand, c.name, parts, arm, engine_config,
                       judge_config, bool(distractors), part_source, judge)
    tasks = scene_tasks(objects, scenes, seed)
    with progress_bar(len(tasks), "transfer scenes", progress) as bar:
        trials = tuple(executor.map(job, tasks, bar))
    summary = summarise_transfer(trials, judge_config.mu_sweep)
    ablation = {k: getattr(engine_config, k, None)
                for k in ("rank", "completion", "refine", "closing_check", "prescreen")}
    settings = {"objects": list(objects), "sets": None if sets is None else list(sets),
                "hand": hand, "cluster": c.name, "parts": list(parts),
                "scenes": scenes, "seed": int(seed), "arm": arm, "part_source": part_source,
                "distractors": {"count": 1 if distractors else 0, "every": 3, "from_index": 2,
                                "gap_m": DISTRACTOR_GAP},
                "templates": [t.id for t in templates],
                "library": library_facts(lib, folder), "executor": executor.describe(),
                "engine_config": {k: v for k, v in asdict(engine_config).items() if k != "align"},
                "free_space": engine_config.align_config().free_space,
                "ablation": ablation,
                "judge": judge, "judge_config": asdict(judge_config)}
    return BenchResult("transfer", settings, summary, trials,
                       format_transfer_table(summary, judge_config.mu,
                                             antipodal_mu=judge_config.antipodal_mu),
                       machine_info(), time.perf_counter() - t0)

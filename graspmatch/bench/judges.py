"""How far the two judges agree: the static force-closure judge against the shake test.

:func:`run_judge_agreement` draws the heuristic's candidate grasps
(:func:`graspmatch.sim.heuristic.heuristic_candidates`) of each object with
each hand, judges every candidate that approaches from above with the static
judge (:class:`graspmatch.sim.judge.GraspJudge`), and then judges a seeded
subset with the shake judge (:class:`graspmatch.sim.shake.ShakeJudge`): up to
``per_object`` grasps per object and hand, half of them among those the static
judge accepts, half among those it rejects after the preshape. Candidates
whose preshape collides are left out of the comparison: both judges run the
same collision check there, so they agree on them by construction.

Every disagreement is put in a class (:func:`disagreement_class`) from the two
reasons and the grasp's facts (epsilon, mass, touching links), and the
result counts them. :func:`format_agreement` prints the tables; the CLI verb is
``graspmatch bench judges``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from graspmatch.bench.executors import make_executor
from graspmatch.exceptions import InputError
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import HeuristicConfig, heuristic_candidates
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.shake import make_judge
from graspmatch.sim.objects import make_object

__all__ = ["DEFAULT_JUDGE_OBJECTS", "disagreement_class", "format_agreement",
           "run_judge_agreement"]

DEFAULT_JUDGE_OBJECTS = ("mug-tall", "can", "can-slim", "brick", "soap-bar", "ball",
                         "bottle-small", "teacup", "shape-0", "shape-1", "shape-3", "shape-4",
                         "shape-9", "shape-11", "shape-19", "shape-20")


def _reason(v) -> str:
    return v.reason.split(":")[0]


def disagreement_class(static, shake, mass) -> str:
    """Why the judges disagree on one grasp, from their verdicts and the object's mass (kg).

    ``static`` accepted and ``shake`` dropped it:

    - ``"pushed away while closing"``: the shake judge found no contact after
      closing. The static judge holds the object still while the fingers
      close on it; the simulated object is free (gravity off), so the first
      finger to touch pushes it out of the others' reach;
    - ``"heavy: weight beyond the grip"``: the object weighs more than 0.3 kg;
    - ``"light: squeezed out by the grip"``: it weighs under 0.1 kg. The
      simulated fingers press with the hand's full force (70 N for the Franka
      hand), the static judge assumes at most 20 N per contact; on a light,
      curved object the soft contacts' slight tilt under that force pushes it
      out (with 20 N servos the same grasps hold);
    - ``"weak closure: epsilon < 0.05"``: force closure holds, but only just, and
      the shaking's inertial loads (up to about 5 m/s^2) exceed it;
    - ``"one side only"``: every contact is on one opposition link's side, a
      closure the linearised cones allow but the simulated fingers slip from;
    - ``"slips in simulation"``: none of these.

    ``static`` rejected and ``shake`` held it:

    - ``"held without closure"``: the contacts do not close the wrench space
      at the static judge's mu, yet the object stays, wedged or caged between
      fingers and palm (the static judge has no geometry beyond its contacts);
    - ``"weight beyond 20 N per contact"``: the static judge's grip limit;
      the simulated fingers' actuators hold it;
    - ``"no contact within 2 mm"``: the static judge found no contact after
      its kinematic closing, the simulated fingers touch the object;
    - ``"other"``.
    """
    if static.success and not shake.success:
        if _reason(shake).startswith("closed on nothing"):
            return "pushed away while closing"
        if mass > 0.3:
            return "heavy: weight beyond the grip"
        if mass < 0.1:
            return "light: squeezed out by the grip"
        if static.epsilon < 0.05:
            return "weak closure: epsilon < 0.05"
        if len(set(static.contact_links)) < 2:
            return "one side only"
        return "slips in simulation"
    if shake.success and not static.success:
        r = _reason(static)
        if r.startswith("no force closure"):
            return "held without closure"
        if r.startswith("cannot hold"):
            return "weight beyond 20 N per contact"
        if r.startswith("closed on nothing"):
            return "no contact within 2 mm"
        return "other"
    return "agree"


class _AgreementJob:
    """Executor job: one (hand, object): static verdicts of all, shake verdicts of a subset."""

    def __init__(self, per_object, seed, grasp_types, n_spin, in_hand=False):
        self.per_object, self.seed = per_object, seed
        self.grasp_types, self.n_spin, self.in_hand = grasp_types, n_spin, in_hand

    def setup(self):
        return None

    def run(self, state, task):
        hand_name, name = task
        hand = load_hand(hand_name)
        obj = make_object(name)
        types = [g for g in (self.grasp_types or hand.grasp_types) if g in hand.grasp_types]
        config = HeuristicConfig(n_spin=self.n_spin, in_hand=self.in_hand)
        scene, candidates = heuristic_candidates(obj, hand, types, None, self.seed, config)
        table = not self.in_hand
        static = GraspJudge(scene, hand, config=JudgeConfig(mu_sweep=(JudgeConfig().mu,),
                                                            table=table))
        T_world_obj = scene.T_world_target
        judged = []
        t = time.perf_counter()
        for p, gt, T_obj_wrist, facts, (q_pre, q_closed) in candidates:
            T = T_world_obj @ T_obj_wrist
            if table and T[2, 2] > config.max_approach_up:
                continue
            v = static.judge(T, gt, q_preshape=q_pre, q_closed=q_closed)
            if _reason(v).startswith("preshape collides"):
                continue
            judged.append((gt, T, q_pre, q_closed, v))
        t_static = time.perf_counter() - t
        rng = np.random.default_rng([self.seed, len(name), sum(map(ord, name + hand_name))])
        ok = [i for i, j in enumerate(judged) if j[4].success]
        bad = [i for i, j in enumerate(judged) if not j[4].success]
        half = self.per_object // 2
        take_ok = rng.permutation(ok)[:max(half, self.per_object - len(bad))]
        take_bad = rng.permutation(bad)[:self.per_object - len(take_ok)]
        chosen = sorted(int(i) for i in np.concatenate([take_ok, take_bad]))
        shake = make_judge("shake", scene, hand, table=table)
        rows = []
        t = time.perf_counter()
        for k, i in enumerate(chosen):
            gt, T, q_pre, q_closed, sv = judged[i]
            dv = shake.judge(T, gt, q_preshape=q_pre, q_closed=q_closed, seed=self.seed + k)
            rows.append(dict(
                hand=hand_name, object=name, grasp_type=gt, static=bool(sv.success),
                static_reason=_reason(sv), epsilon=float(sv.epsilon), shake=bool(dv.success),
                shake_reason=_reason(dv),
                displacement=(None if getattr(dv, "displacement", None) is None
                              else float(dv.displacement)),
                contact_links=sorted(set(sv.contact_links)),
                cls=disagreement_class(sv, dv, obj.mass)))
        t_shake = time.perf_counter() - t
        return dict(hand=hand_name, object=name, mass=float(obj.mass),
                    candidates=len(candidates), preshape_free=len(judged),
                    static_accepted=len(ok), compared=len(rows), rows=rows,
                    seconds=dict(static=t_static, shake=t_shake,
                                 static_per_grasp=t_static / max(len(judged), 1),
                                 shake_per_grasp=t_shake / max(len(rows), 1)))


def _summary(rows):
    n = len(rows)
    both = sum(r["static"] and r["shake"] for r in rows)
    neither = sum((not r["static"]) and (not r["shake"]) for r in rows)
    s_only = sum(r["static"] and not r["shake"] for r in rows)
    d_only = sum(r["shake"] and not r["static"] for r in rows)
    classes = {}
    for r in rows:
        if r["cls"] != "agree":
            classes[r["cls"]] = classes.get(r["cls"], 0) + 1
    return dict(n=n, agree=both + neither, agreement=(both + neither) / n if n else float("nan"),
                both_hold=both, both_fail=neither, static_only=s_only, shake_only=d_only,
                classes=dict(sorted(classes.items(), key=lambda kv: -kv[1])))


def run_judge_agreement(hands=("franka", "allegro"), objects=DEFAULT_JUDGE_OBJECTS,
                        per_object=12, seed=0, grasp_types=None, n_spin=4, workers=1,
                        progress=True, in_hand=False) -> dict:
    """Judge the heuristic's candidates with both judges and count where they agree.

    Parameters
    ----------
    hands : sequence of str
    objects : sequence of str
        Catalogue names or ``"shape-<n>"``.
    per_object : int
        Grasps per object and hand given to the shake judge (half accepted by
        the static judge where there are enough).
    seed : int
        Seeds the scenes, the candidates, the subset and the shaking.
    grasp_types : sequence of str, optional
        Default: each hand's.
    n_spin : int
        The heuristic's spins per axis (4).
    workers : int
        Worker processes (1: this process).
    progress : bool
    in_hand : bool
        No table under the object (the heuristic's ``in_hand``).

    Returns
    -------
    dict
        JSON-able: settings, per hand and overall the confusion counts, the
        agreement and the disagreement classes; per object the counts and
        times; every compared grasp's row.
    """
    if int(per_object) < 2:
        raise InputError(f"Expected per_object >= 2, got {per_object}")
    objects = tuple(dict.fromkeys(str(o) for o in objects))
    hands = tuple(str(h) for h in hands)
    for h in hands:
        load_hand(h)
    executor = make_executor("serial" if int(workers) <= 1 else "process", int(workers))
    tasks = [(h, o) for h in hands for o in objects]
    t0 = time.perf_counter()
    if progress:
        print(f"[bench judges] {len(tasks)} (hand, object) pairs, up to {per_object} shaken "
              "grasps each", file=sys.stderr, flush=True)
    per = executor.map(_AgreementJob(int(per_object), int(seed), grasp_types, int(n_spin),
                                     bool(in_hand)), tasks)
    rows = [r for p in per for r in p["rows"]]
    result = dict(hands=list(hands), objects=list(objects), per_object=int(per_object),
                  seed=int(seed), n_spin=int(n_spin), in_hand=bool(in_hand),
                  executor=executor.describe(),
                  overall=_summary(rows),
                  by_hand={h: _summary([r for r in rows if r["hand"] == h]) for h in hands},
                  by_grasp_type={g: _summary([r for r in rows if r["grasp_type"] == g])
                                 for g in dict.fromkeys(r["grasp_type"] for r in rows)},
                  objects_detail=[{k: v for k, v in p.items() if k != "rows"} for p in per],
                  rows=rows, total_seconds=time.perf_counter() - t0)
    return result


def format_agreement(result) -> str:
    """Markdown tables of a :func:`run_judge_agreement` result."""
    lines = ["| hand | grasps | agree | both hold | both fail | static only | shake only |",
             "|---|---|---|---|---|---|---|"]
    for name, s in list(result["by_hand"].items()) + [("all", result["overall"])]:
        lines.append(f"| {name} | {s['n']} | {100 * s['agreement']:.0f}% ({s['agree']}) | "
                     f"{s['both_hold']} | {s['both_fail']} | {s['static_only']} | "
                     f"{s['shake_only']} |")
    lines += ["", "| disagreement class | grasps |", "|---|---|"]
    for c, k in result["overall"]["classes"].items():
        lines.append(f"| {c} | {k} |")
    sec = [p["seconds"]["shake_per_grasp"] for p in result["objects_detail"] if p["compared"]]
    if sec:
        lines += ["", f"shake judge: {np.median(sec):.2f} s per grasp (median over objects); "
                      f"run {result['total_seconds']:.0f} s"]
    return "\n".join(lines)

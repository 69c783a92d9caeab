"""Pose accuracy of template alignment where the truth is known: ``graspmatch bench align``.

Each template is aligned, as the engine aligns it, to random scenes of the
object it was demonstrated on; the true wrist pose is the demonstrated one
moved by the object's pose. :func:`pose_error` measures an estimate against
the truth up to the object's symmetry, :func:`run_align` runs the experiment
and :func:`format_align_table` prints it.

Frames: ``world`` is the simulated scene's (z up), ``wrist`` the hand's, ``obj``
the object's. Metres and radians inside; tables print centimetres and degrees.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from graspmatch.bench.executors import ProcessExecutor
from graspmatch.bench.inputs import (LibrarySource, SceneTask, check_cluster, check_count,
                                     check_hand, check_objects, derive_seed, hand_name,
                                     library_facts, load_library, part_mask, scene_tasks)
from graspmatch.bench.report import BenchResult, json_ready, machine_info, percent, progress_bar
from graspmatch.core.alignment import align
from graspmatch.engine import EngineConfig, GraspEngine
from graspmatch.exceptions import InputError
from graspmatch.library.demos import Demonstration
from graspmatch.poses import as_transform, invert, rotation_angle
from graspmatch.sim.judge import GraspJudge
from graspmatch.sim.labelled import simulated_view
from graspmatch.sim.objects import TRAINING_OBJECTS

__all__ = [
    "WITHIN_M",
    "WITHIN_RAD",
    "AlignTrial",
    "demonstrated_poses",
    "format_align_table",
    "pose_error",
    "run_align",
]

#: Alignment accuracy thresholds of the "within" share: 1 cm and 10 degrees.
WITHIN_M = 0.01
WITHIN_RAD = math.radians(10.0)


def _rot_z(angles):
    c, s = np.cos(angles), np.sin(angles)
    R = np.zeros((len(angles), 4, 4))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
    R[:, 2, 2] = R[:, 3, 3] = 1.0
    return R


def _symmetry_fold(symmetry):
    """None for continuous symmetry about z, else the number of turns about z that map it."""
    if symmetry == "none":
        return 1
    if symmetry == "z":
        return None
    m = re.fullmatch(r"z([1-9][0-9]*)", str(symmetry))
    if not m:
        raise InputError(f"Expected symmetry 'none', 'z' (any turn about the object's z axis) or "
                         f"'zN' (N-fold, e.g. 'z4' for a square), got {symmetry!r}")
    return int(m.group(1))


def pose_error(T_world_wrist, T_world_wrist_true, T_world_obj=None, symmetry="none",
               point_wrist=None, flip=False, n_angles=720, metres_per_radian=0.05):
    """Rotation and translation error of a wrist pose, up to the object's symmetry.

    Parameters
    ----------
    T_world_wrist : array-like, shape (4, 4)
        The estimate.
    T_world_wrist_true : array-like, shape (4, 4)
        The truth.
    T_world_obj : array-like, shape (4, 4), optional
        The object's pose; needed for a symmetry other than ``"none"``.
    symmetry : {"none", "z", "zN"}
        ``"z"``: the object is unchanged by any turn about its z axis, so the
        truth is any of ``T_world_obj @ Rz(a) @ inv(T_world_obj) @ T_true``;
        ``"zN"``: by turns of 360/N degrees. The error is that of the nearest
        truth, nearest by translation + ``metres_per_radian`` * rotation (for
        ``"z"`` searched every 360/``n_angles`` degrees, then refined between
        the neighbours of the best).
    point_wrist : array-like, shape (3,), optional
        A point of the wrist frame (the contacts' centre), metres: its
        displacement is the third error.
    flip : bool
        Also accept the truth turned half a turn about the wrist's approach
        axis (z): the same grasp for a hand whose fingers mirror each other.

    Returns
    -------
    (float, float, float)
        Rotation error (radians), wrist-origin translation error (metres),
        displacement of ``point_wrist`` (metres; the translation error without it).
    """
    T_est = as_transform(T_world_wrist, "T_world_wrist")
    T_true = as_transform(T_world_wrist_true, "T_world_wrist_true")
    p = None if point_wrist is None else np.asarray(point_wrist, dtype=np.float64).reshape(3)
    fold = _symmetry_fold(symmetry)

    def errors(cands):
        rot = rotation_angle(cands[:, :3, :3], T_est[:3, :3])
        trans = np.linalg.norm(cands[:, :3, 3] - T_est[:3, 3], axis=1)
        pt = trans if p is None else np.linalg.norm(
            cands[:, :3, :3] @ p + cands[:, :3, 3] - (T_est[:3, :3] @ p + T_est[:3, 3]), axis=1)
        return rot, trans, pt

    truths = [T_true, T_true @ _rot_z([np.pi])[0]] if flip else [T_true]
    if fold == 1:
        rot, trans, pt = errors(np.array(truths))
        i = int(np.argmin(trans + metres_per_radian * rot))
        return float(rot[i]), float(trans[i]), float(pt[i])
    if T_world_obj is None:
        raise InputError(f"symmetry={symmetry!r} needs T_world_obj, the object's pose (4, 4)")
    T_wo = as_transform(T_world_obj, "T_world_obj")
    T_ow = invert(T_wo)
    best = None
    for T_t in truths:
        T_obj_true = T_ow @ T_t

        def turned(angles, T_obj_true=T_obj_true):
            return T_wo @ _rot_z(np.atleast_1d(angles)) @ T_obj_true

        def cost(angles, turned=turned):
            rot, trans, _ = errors(turned(angles))
            return trans + metres_per_radian * rot

        n = int(n_angles) if fold is None else fold
        step = 2 * np.pi / n
        angles = np.arange(n) * step
        a = float(angles[int(np.argmin(cost(angles)))])
        if fold is None:
            res = minimize_scalar(lambda x, cost=cost: float(cost(x)[0]),
                                  bounds=(a - step, a + step), method="bounded",
                                  options={"xatol": 1e-9})
            if res.fun <= cost(a)[0]:
                a = float(res.x)
        rot, trans, pt = errors(turned(a))
        c = float(trans[0] + metres_per_radian * rot[0])
        if best is None or c < best[0]:
            best = (c, float(rot[0]), float(trans[0]), float(pt[0]))
    return best[1:]


@dataclass(frozen=True)
class AlignTrial:
    """One template aligned to the part of the object it was demonstrated on.

    Errors of the top-scoring pose (``rotation_error`` radians,
    ``translation_error`` metres at the wrist origin, ``contact_error`` metres
    at the contacts' centre), and of the candidate nearest the truth among the
    ``candidates`` returned (``*_best_of_k``: whether the search found the
    right pose at all), and of the top pose when the truth may also be turned
    half a turn about the wrist's approach axis (``*_flip``: the same grasp for
    a two-finger hand whose fingers mirror each other, such as the Franka
    hand). ``symmetry`` is the object symmetry the errors allow for.
    ``truth_success`` and ``top_success`` are the judge's verdicts on the true
    pose and on the top pose: the first says the truth is a grasp worth
    finding. NaN errors when the alignment found nothing (``reason``).
    """

    object: str
    index: int
    scene_seed: int
    template_id: str
    cluster: str
    symmetry: str
    candidates: int
    score: float
    rotation_error: float
    translation_error: float
    contact_error: float
    rotation_error_best_of_k: float
    translation_error_best_of_k: float
    contact_error_best_of_k: float
    rotation_error_flip: float
    translation_error_flip: float
    contact_error_flip: float
    truth_success: bool
    top_success: bool
    reason: str
    seconds: float

    @property
    def within(self) -> bool:
        """Top pose within 1 cm (wrist origin) and 10 degrees of the truth."""
        return bool(self.translation_error <= WITHIN_M and self.rotation_error <= WITHIN_RAD)

    @property
    def within_flip(self) -> bool:
        """As :attr:`within`, the truth also taken half a turn about the approach axis."""
        return bool(self.translation_error_flip <= WITHIN_M
                    and self.rotation_error_flip <= WITHIN_RAD)

    def outcome(self) -> dict:
        """Everything but the timing: equal for equal seeds whatever ran the scene."""
        d = self.to_dict()
        d.pop("seconds")
        return d

    def to_dict(self) -> dict:
        """The fields and the ``within`` verdicts, JSON-ready (NaN errors as None)."""
        d = asdict(self)
        d["within"] = self.within
        d["within_flip"] = self.within_flip
        return json_ready(d)


@dataclass(frozen=True)
class _AlignJob:
    library: LibrarySource
    hand: str
    template_ids: tuple
    T_obj_wrist: dict
    n_results: int | None
    engine_config: object
    symmetries: tuple = ()

    def setup(self):
        library = self.library.load()
        templates = [library[i] for i in self.template_ids]
        engine = GraspEngine(library, self.hand, config=self.engine_config).prepare()
        return {"library": library, "templates": templates, "engine": engine}

    def run(self, state, task: SceneTask) -> tuple:
        library, engine = state["library"], state["engine"]
        s_seed = derive_seed(task.seed, task.object, task.index, "scene")
        scene, _, cloud = simulated_view(task.object, seed=s_seed)
        judge = GraspJudge(scene, self.hand)
        # The engine's own scene preparation, template distributions and part box, so the
        # accuracy measured is that of the poses a query starts from. The engine works in
        # a frame of its own (canon); its poses are mapped back to the world below.
        prepared = engine.prepare_scene(cloud.points, cloud.viewpoint)
        cfg = engine.config.align_config()
        n_results = self.n_results or engine.config.n_candidates
        symmetry = dict(self.symmetries).get(task.object, scene.target.symmetry)
        out = []
        for t in state["templates"]:
            if t.source.object != task.object:
                continue
            T_true = scene.T_world_target @ self.T_obj_wrist[t.id]
            parts = library.cluster(t.cluster_id).parts or (t.cluster_name,)
            mask = part_mask(cloud, parts)
            nan = float("nan")
            truth_ok = bool(judge.judge(T_true, t.grasp_type).success)
            t0 = time.perf_counter()
            if mask.sum() < 3:
                out.append(AlignTrial(task.object, task.index, s_seed, t.id, t.cluster_name,
                                      symmetry, 0, 0.0, *[nan] * 9, truth_ok, False,
                                      f"part {'+'.join(parts)} not visible", 0.0))
                continue
            obb, _ = engine.locate_part(prepared, mask)
            a_seed = derive_seed(task.seed, task.object, task.index, f"align:{t.id}")
            al = align(engine.template_distribution(t), prepared.distribution, part=obb,
                       n_results=n_results, seed=a_seed, config=cfg)
            dt = time.perf_counter() - t0
            if len(al) == 0:
                out.append(AlignTrial(task.object, task.index, s_seed, t.id, t.cluster_name,
                                      symmetry, 0, 0.0, *[nan] * 9, truth_ok, False,
                                      al.reason or "no pose", dt))
                continue
            T_world_wrist = prepared.T_world_canon @ al.T_scene_template
            errs = [pose_error(T, T_true, scene.T_world_target, symmetry, t.roi_centre_wrist)
                    for T in T_world_wrist]
            k = int(np.argmin([e[1] + 0.05 * e[0] for e in errs]))
            flip = pose_error(T_world_wrist[0], T_true, scene.T_world_target, symmetry,
                              t.roi_centre_wrist, flip=True)
            out.append(AlignTrial(task.object, task.index, s_seed, t.id, t.cluster_name,
                                  symmetry, len(al), float(al.scores[0]), *errs[0], *errs[k],
                                  *flip, truth_ok,
                                  bool(judge.judge(T_world_wrist[0], t.grasp_type).success),
                                  "", dt))
        return tuple(out)


def _align_stats(trials) -> dict:
    ok = [t for t in trials if t.candidates > 0]
    rot = np.degrees([t.rotation_error for t in ok])
    tr = np.array([t.translation_error for t in ok]) * 100
    ct = np.array([t.contact_error for t in ok]) * 100
    rot_k = np.degrees([t.rotation_error_best_of_k for t in ok])
    tr_k = np.array([t.translation_error_best_of_k for t in ok]) * 100

    def med(x):
        return float(np.median(x)) if len(x) else None

    n = len(trials)
    return {
        "trials": n, "aligned": len(ok),
        "within": int(sum(t.within for t in trials)),
        "within_rate": sum(t.within for t in trials) / n if n else None,
        "contact_within_rate": (sum(t.contact_error <= WITHIN_M and t.rotation_error <= WITHIN_RAD
                                    for t in ok) / n if n else None),
        "within_best_of_k_rate": (sum(a <= 10 and b <= 1 for a, b in zip(rot_k, tr_k)) / n
                                  if n else None),
        "within_flip_rate": sum(t.within_flip for t in trials) / n if n else None,
        "truth_success_rate": sum(t.truth_success for t in trials) / n if n else None,
        "top_success_rate": sum(t.top_success for t in trials) / n if n else None,
        "rotation_deg_median": med(rot), "translation_cm_median": med(tr),
        "contact_cm_median": med(ct),
        "rotation_deg_p90": float(np.percentile(rot, 90)) if len(rot) else None,
        "translation_cm_p90": float(np.percentile(tr, 90)) if len(tr) else None,
        "rotation_deg_best_of_k_median": med(rot_k), "translation_cm_best_of_k_median": med(tr_k),
    }


def format_align_table(summary) -> str:
    """The alignment-accuracy summary as markdown."""
    lines = ["| object | template | trials | within 1 cm & 10 deg | median rot (deg) | "
             "median trans (cm) | median at contacts (cm) | p90 rot (deg) | p90 trans (cm) | "
             "within, best of k | within, half-turn allowed | judge: truth ok | judge: top ok |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def f(x, fmt="{:.1f}"):
        return "-" if x is None else fmt.format(x)

    for r in summary["rows"] + [dict(summary["all"], object="**all**", template="")]:
        lines.append(f"| {r['object']} | {r['template']} | {r['trials']} | "
                     f"{r['within']}/{r['trials']} ({percent(r['within_rate'])}) | "
                     f"{f(r['rotation_deg_median'])} | {f(r['translation_cm_median'], '{:.2f}')} | "
                     f"{f(r['contact_cm_median'], '{:.2f}')} | {f(r['rotation_deg_p90'])} | "
                     f"{f(r['translation_cm_p90'], '{:.2f}')} | "
                     f"{percent(r['within_best_of_k_rate'])} | {percent(r['within_flip_rate'])} | "
                     f"{percent(r['truth_success_rate'])} | {percent(r['top_success_rate'])} |")
    return "\n".join(lines) + "\n"


def demonstrated_poses(library, folder, templates) -> dict:
    """The demonstrated wrist pose of each template: the truth of the align benchmark.

    Parameters
    ----------
    library : TemplateLibrary
    folder : Path or None
        The library's folder, where its demonstrations are stored.
    templates : sequence of GraspTemplate

    Returns
    -------
    dict
        Template id -> ``T_obj_wrist`` (4, 4) of its source demonstration.
    """
    if folder is None:
        raise InputError("The align benchmark needs the demonstrations stored with the library; "
                         "pass the library as a folder (TemplateLibrary.save with demonstrations)")
    by_id = {}
    for p in library.demonstration_files(folder):
        by_id[Path(p).stem] = Path(p)
    out = {}
    for t in templates:
        p = by_id.get(t.source.demo)
        if p is None:
            raise InputError(f"Template {t.id!r}: its demonstration {t.source.demo!r} is not "
                             f"stored in {folder}; rebuild the library with its demonstrations")
        out[t.id] = np.array(Demonstration.load(p).T_obj_wrist, dtype=np.float64)
    return out


def run_align(library=None, hand="franka", objects=None, cluster=None, scenes=2, seed=0,
              executor=None, progress=False, n_results=None, engine_config=None,
              symmetries=None) -> BenchResult:
    """Pose accuracy of template alignment where the truth is known.

    Each template demonstrated on one of ``objects`` is aligned as the engine
    aligns it (its scene preparation, template distributions, part box and
    candidate count; the cluster's parts of the scene's object as the part) to
    ``scenes`` random scenes of that object; the true wrist
    pose is the demonstrated one moved by the object's pose,
    ``scene.T_world_target @ T_obj_wrist``. Objects with ``symmetry="z"`` are
    judged up to rotations about their z axis.

    Parameters
    ----------
    library : TemplateLibrary folder, optional
        Default the bundled ``templates/``; its demonstrations must be stored with it.
    hand : str
    objects : sequence of str, optional
        Default ``TRAINING_OBJECTS``.
    cluster : str or int, optional
        Only this cluster's templates (default all).
    scenes, seed, executor, progress
        As :func:`run_transfer`.
    n_results : int, optional
        Candidates per alignment (default the engine's ``n_candidates``).
    engine_config : EngineConfig, optional
        The engine whose scene preparation and alignment settings are measured.
    symmetries : Mapping, optional
        Object name -> symmetry (``"none"``, ``"z"``, ``"zN"``), overriding
        the catalogue's (:func:`pose_error`); e.g. ``{"container": "z4"}`` for
        a square container.

    Returns
    -------
    BenchResult
        ``trials`` are :class:`AlignTrial`.
    """
    t0 = time.perf_counter()
    lib, folder = load_library(library)
    hand = hand_name(hand)
    objects = check_objects(objects, TRAINING_OBJECTS)
    scenes = check_count(scenes, "scenes")
    derive_seed(seed, "", 0, "")
    if cluster is None:
        check_hand(lib, hand)
        templates = lib.select(hand=hand)
    else:
        _, templates = check_cluster(lib, hand, cluster)
    templates = [t for t in templates if t.source.object in objects]
    if not templates:
        have = sorted({t.source.object for t in lib.select(hand=hand)})
        raise InputError(f"No {hand} template was demonstrated on {list(objects)}, so no true "
                         f"pose is known; the library's {hand} templates come from {have}")
    engine_config = EngineConfig() if engine_config is None else engine_config
    n_results = (engine_config.n_candidates if n_results is None
                 else check_count(n_results, "n_results"))
    symmetries = dict(symmetries or {})
    for name, sym in symmetries.items():
        check_objects([name], ())
        _symmetry_fold(sym)
    truth = demonstrated_poses(lib, folder, templates)
    executor = ProcessExecutor() if executor is None else executor
    job = _AlignJob(LibrarySource.of(lib, folder), hand, tuple(t.id for t in templates), truth,
                    n_results, engine_config, tuple(sorted(symmetries.items())))
    tasks = scene_tasks(sorted({t.source.object for t in templates}, key=objects.index), scenes, seed)
    with progress_bar(len(tasks), "align scenes", progress) as bar:
        trials = tuple(t for group in executor.map(job, tasks, bar) for t in group)
    rows = []
    for tid in dict.fromkeys(t.template_id for t in trials):
        mine = [t for t in trials if t.template_id == tid]
        rows.append({"object": mine[0].object, "template": tid, "cluster": mine[0].cluster,
                     "symmetry": mine[0].symmetry, **_align_stats(mine)})
    per_object = {o: _align_stats([t for t in trials if t.object == o]) for o in objects
                  if any(t.object == o for t in trials)}
    summary = {"rows": rows, "objects": per_object, "all": _align_stats(trials),
               "thresholds": {"translation_m": WITHIN_M, "rotation_deg": math.degrees(WITHIN_RAD)}}
    settings = {"objects": list(objects), "hand": hand, "cluster": cluster, "scenes": scenes,
                "seed": int(seed), "n_results": n_results, "symmetries": symmetries,
                "templates": [t.id for t in templates],
                "library": library_facts(lib, folder), "executor": executor.describe(),
                "engine_config": {k: v for k, v in asdict(engine_config).items() if k != "align"},
                "free_space": engine_config.align_config().free_space}
    return BenchResult("align", settings, summary, trials, format_align_table(summary),
                       machine_info(), time.perf_counter() - t0)

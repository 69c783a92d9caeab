"""The grasp-template experiments: grasp transfer, alignment accuracy and query speed.

Three runners, one per question (``graspmatch bench transfer|align|speed``):

- :func:`run_transfer`, the source's grasp experiment (its Table 1): every
  template of a part cluster is fitted to the part of each object in random
  scenes and its best feasible pose is judged, as is the engine's single best
  grasp per scene (the real use);
- :func:`run_align`, the pose accuracy of template alignment on the objects
  the templates were demonstrated on, where the true wrist pose is known;
- :func:`run_speed`, query latency by stage against scene and library size.

Scenes are independent, so :func:`run_transfer` and :func:`run_align` hand
them to an executor (:class:`SerialExecutor`, :class:`ProcessExecutor`,
:class:`RayExecutor`). Each scene's work is seeded from (seed, object, scene
index) only (:func:`derive_seed`), so the figures are the same whichever
executor ran them, with however many workers, in whatever order scenes finish.

Frames: ``world`` is the simulated scene's (z up), ``wrist`` the hand's, ``obj``
the object's. Metres and radians inside; tables print centimetres and degrees.
"""

from __future__ import annotations

import math
import os
import platform
import re
import sys
import time
import zlib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from graspmatch.exceptions import InputError, MissingDependencyError

__all__ = [
    "AlignTrial",
    "BenchResult",
    "ProcessExecutor",
    "RayExecutor",
    "SceneTask",
    "SceneTrial",
    "SerialExecutor",
    "TemplateTrial",
    "derive_seed",
    "judge_reason_class",
    "machine_info",
    "make_executor",
    "pose_error",
    "replicate_templates",
    "resize_cloud",
    "run_align",
    "run_speed",
    "run_transfer",
]

#: Alignment accuracy thresholds of the "within" share: 1 cm and 10 degrees.
WITHIN_M = 0.01
WITHIN_RAD = math.radians(10.0)


# --------------------------------------------------------------------------- seeds, machine


def derive_seed(seed, object_name, index, stream) -> int:
    """A seed in [0, 2**31) from (run seed, object, scene index, stream) only.

    Parameters
    ----------
    seed : int
        The run's seed, >= 0.
    object_name : str
    index : int
        The scene's index among the object's scenes.
    stream : str
        What the seed is for (``"scene"``, ``"query"``, ...), so that one
        scene's streams are independent.

    Returns
    -------
    int
        The same for the same inputs in any process (no salted ``hash``).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"Expected a seed as an integer >= 0, got {seed!r}")
    words = [int(seed), zlib.crc32(str(object_name).encode()), int(index),
             zlib.crc32(str(stream).encode())]
    state = np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)[0]
    return int(state & 0x7FFFFFFF)


def _version(dist):
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _source_state() -> dict:
    """The git commit of the package's checkout and whether it has local changes, if known."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {}
    if commit.returncode != 0:
        return {}
    return {"commit": commit.stdout.strip(),
            "modified": sorted(line[3:] for line in status.stdout.splitlines() if line)}


def machine_info() -> dict:
    """Versions and machine facts a benchmark figure depends on (JSON-ready)."""
    import numba

    import graspmatch

    return {
        "graspmatch": graspmatch.__version__,
        "source": _source_state(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": int(numba.get_num_threads()),
        "scipy": _version("scipy"),
        "open3d": _version("open3d"),
        "python-fcl": _version("python-fcl"),
        "pin": _version("pin"),
        "ray": _version("ray"),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
    }


def _progress(total, desc, enabled):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False,
                dynamic_ncols=True)


# --------------------------------------------------------------------------- executors

_WORKER = {}


def _worker_init(job, threads):
    """Process-pool initializer: remember the job; its engine is built on first use."""
    if threads:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    _WORKER.clear()
    _WORKER["job"] = job


def _worker_run(task):
    # Setting up here rather than in the initializer lets a setup error reach
    # the caller as itself, not as a broken pool.
    if "state" not in _WORKER:
        _WORKER["state"] = _WORKER["job"].setup()
    return _WORKER["job"].run(_WORKER["state"], task)


class SerialExecutor:
    """Runs every task in this process, in order (one engine, built once)."""

    name = "serial"
    workers = 1

    def map(self, job, tasks, progress=None) -> list:
        """``[job.run(state, t) for t in tasks]`` with ``state = job.setup()``, in task order."""
        tasks = list(tasks)
        if not tasks:
            return []
        state = job.setup()
        out = []
        for task in tasks:
            out.append(job.run(state, task))
            if progress is not None:
                progress.update(1)
        return out

    def describe(self) -> dict:
        return {"executor": self.name, "workers": 1}


class ProcessExecutor:
    """Runs tasks in worker processes on this machine.

    Parameters
    ----------
    workers : int, optional
        Worker processes (default the CPU count); never more than tasks.
    start_method : {"spawn", "forkserver"}
        How workers start: fresh interpreters, not forks of a process that has
        OpenMP threads and open native handles.
    threads_per_worker : int, optional
        numba threads in each worker (default: CPUs divided by workers, at
        least 1), so that workers do not oversubscribe the cores.

    Each worker builds its engine once (on its first task) and keeps it.
    """

    name = "process"

    def __init__(self, workers=None, start_method="spawn", threads_per_worker=None):
        workers = (os.cpu_count() or 1) if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
            raise InputError(f"Expected workers as an integer >= 1, got {workers!r}")
        if start_method not in ("spawn", "forkserver"):
            raise InputError(f"Expected start_method 'spawn' or 'forkserver', got {start_method!r}")
        self.workers = int(workers)
        self.start_method = start_method
        self.threads_per_worker = threads_per_worker

    def map(self, job, tasks, progress=None) -> list:
        """The results of ``job.run`` for each task, in task order."""
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        tasks = list(tasks)
        if not tasks:
            return []
        n = min(self.workers, len(tasks))
        threads = self.threads_per_worker or max(1, (os.cpu_count() or 1) // n)
        out = [None] * len(tasks)
        pool = ProcessPoolExecutor(n, mp_context=mp.get_context(self.start_method),
                                   initializer=_worker_init, initargs=(job, threads))
        try:
            futures = {pool.submit(_worker_run, t): i for i, t in enumerate(tasks)}
            for f in as_completed(futures):
                out[futures[f]] = f.result()
                if progress is not None:
                    progress.update(1)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return out

    def describe(self) -> dict:
        return {"executor": self.name, "workers": self.workers, "start_method": self.start_method,
                "threads_per_worker": self.threads_per_worker}


def _import_ray():
    try:
        import ray
    except ImportError:
        raise MissingDependencyError(
            "The ray executor needs Ray, which is not installed; install the extra with "
            "pip install 'graspmatch[distributed]', or use --executor process") from None
    return ray


class _RayWorker:
    """A Ray actor's body: one job, its engine built on the first task."""

    def __init__(self, job, threads):
        _worker_init(job, threads)

    def run(self, task):
        return _worker_run(task)


class RayExecutor:
    """Runs tasks on a Ray cluster (the optional extra ``graspmatch[distributed]``).

    Parameters
    ----------
    address : str, optional
        The cluster to join (``"auto"``, ``"ray://host:10001"``); None starts a
        local one. Every node needs graspmatch installed.
    workers : int, optional
        Actors, each with one engine (default the cluster's CPUs); never more
        than tasks.
    threads_per_worker : int
        numba threads in each actor (1: Ray gives each actor one CPU).
    """

    name = "ray"

    def __init__(self, address=None, workers=None, threads_per_worker=1):
        if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
            raise InputError(f"Expected workers as an integer >= 1, got {workers!r}")
        self.address = address
        self.workers = None if workers is None else int(workers)
        self.threads_per_worker = int(threads_per_worker)

    def map(self, job, tasks, progress=None) -> list:
        """The results of ``job.run`` for each task, in task order."""
        ray = _import_ray()
        from ray.util import ActorPool

        tasks = list(tasks)
        if not tasks:
            return []
        if not ray.is_initialized():
            env = {k: os.environ[k] for k in ("NUMBA_THREADING_LAYER",) if k in os.environ}
            if self.address is None and "NUMBA_CACHE_DIR" in os.environ:
                env["NUMBA_CACHE_DIR"] = os.environ["NUMBA_CACHE_DIR"]
            ray.init(address=self.address, ignore_reinit_error=True, log_to_driver=False,
                     runtime_env={"env_vars": env} if env else None)
        n = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        n = min(n, len(tasks))
        actor = ray.remote(num_cpus=1)(_RayWorker)
        actors = [actor.remote(job, self.threads_per_worker) for _ in range(n)]
        out = []
        try:
            for result in ActorPool(actors).map(lambda a, t: a.run.remote(t), tasks):
                out.append(result)
                if progress is not None:
                    progress.update(1)
        finally:
            for a in actors:
                ray.kill(a)
        return out

    def describe(self) -> dict:
        return {"executor": self.name, "workers": self.workers, "address": self.address}


def make_executor(name="process", workers=None, address=None):
    """An executor by name: ``"serial"``, ``"process"`` (default) or ``"ray"``."""
    if name == "serial":
        return SerialExecutor()
    if name == "process":
        return ProcessExecutor(workers)
    if name == "ray":
        _import_ray()
        return RayExecutor(address, workers)
    raise InputError(f"Expected an executor among ('serial', 'process', 'ray'), got {name!r}")


# --------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class _LibrarySource:
    """A template library in a form workers can receive: a folder, or templates."""

    path: str | None = None
    templates: tuple = ()
    clusters: tuple = ()
    meta: tuple = ()

    @classmethod
    def of(cls, library, path=None):
        if path is not None:
            return cls(path=str(path))
        return cls(templates=tuple(library.templates), clusters=tuple(library.clusters),
                   meta=tuple(sorted(dict(library.meta).items())))

    def load(self):
        from graspmatch.library.templates import TemplateLibrary

        if self.path is not None:
            return TemplateLibrary.load(self.path)
        return TemplateLibrary(self.templates, clusters=self.clusters, meta=dict(self.meta))


def _load_library(library):
    """(TemplateLibrary, folder or None) from a library, a folder or None (the bundled one)."""
    from graspmatch.library.templates import TemplateLibrary

    if isinstance(library, TemplateLibrary):
        return library, None
    if library is None:
        from graspmatch.data import default_library

        library = default_library()
    return TemplateLibrary.load(library), Path(library)


def _hand_name(hand) -> str:
    from graspmatch.robots.hands import load_hand

    return load_hand(hand).name


def _check_hand(library, hand):
    hands = sorted({t.hand for t in library})
    if hand not in hands:
        raise InputError(f"The library has no templates for hand {hand!r}; it has templates for "
                         f"{hands}; pass one of them as the hand")


def _check_cluster(library, hand, cluster):
    """The cluster's templates for the hand; InputError listing what there is otherwise."""
    _check_hand(library, hand)
    names = [c.name for c in library.clusters]
    try:
        c = library.cluster(int(cluster) if str(cluster).isdigit() else cluster)
    except KeyError:
        raise InputError(f"No cluster {cluster!r} in the library; clusters are {names}") from None
    templates = library.select(cluster=c.id, hand=hand)
    if not templates:
        counts = {x.name: len(library.select(cluster=x.id, hand=hand)) for x in library.clusters}
        raise InputError(f"The library has no {hand} templates in cluster {c.name!r}; {hand} "
                         f"templates per cluster: {counts}")
    return c, templates


def _check_objects(objects, default):
    from graspmatch.sim.objects import list_objects

    objects = list(default if objects is None else objects)
    names = []
    for o in objects:
        names.extend(s for s in str(o).split(",") if s)
    known = list_objects()
    bad = [o for o in names if o not in known]
    if bad:
        raise InputError(f"Unknown object(s) {bad}; objects are {list(known)}")
    if not names:
        raise InputError(f"No object given; objects are {list(known)}")
    return tuple(dict.fromkeys(names))


def _check_count(value, what):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"Expected {what} as an integer >= 1, got {value!r}")
    return int(value)


def part_mask(cloud, parts) -> np.ndarray:
    """Mask (N,) of the target's points labelled with any of ``parts`` (possibly all False).

    Parameters
    ----------
    cloud : graspmatch.sim.labelled.LabelledCloud
    parts : sequence of str
        Part names of the target (``"body"``, ``"rim"``).
    """
    mask = np.zeros(len(cloud.points), dtype=bool)
    for p in parts:
        full = f"{cloud.target}/{p}"
        if full in cloud.label_names:
            mask |= cloud.labels == cloud.label_names.index(full)
    return mask


def _set_of(name):
    from graspmatch.sim.objects import TRAINING_OBJECTS

    return "training" if name in TRAINING_OBJECTS else "novel"


@dataclass(frozen=True)
class SceneTask:
    """One scene: the ``index``-th random scene of ``object`` in a run seeded ``seed``."""

    object: str
    index: int
    seed: int


def _tasks(objects, scenes, seed):
    return [SceneTask(o, i, int(seed)) for o in objects for i in range(scenes)]


def _json_ready(value):
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# --------------------------------------------------------------------------- transfer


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
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["templates"] = [asdict(t) for t in self.templates]
        return _json_ready(d)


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
    library: _LibrarySource
    hand: str
    cluster: str
    parts: tuple
    arm: str | None
    engine_config: object
    judge_config: object

    def setup(self):
        from graspmatch.engine import GraspEngine

        library = self.library.load()
        engine = GraspEngine(library, self.hand, config=self.engine_config).prepare()
        return {"engine": engine, "templates": library.select(cluster=self.cluster, hand=self.hand)}

    def run(self, state, task: SceneTask) -> SceneTrial:
        from graspmatch.robots.arm import load_arm
        from graspmatch.sim.judge import GraspJudge
        from graspmatch.sim.labelled import simulated_view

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
            object=task.object, set=_set_of(task.object), index=task.index, scene_seed=s_seed,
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
    from graspmatch.sim.judge import JudgeConfig

    mu_sweep = JudgeConfig().mu_sweep if mu_sweep is None else mu_sweep
    order = list(dict.fromkeys(s.object for s in trials))
    rows = []
    for name in order:
        mine = [s for s in trials if s.object == name]
        rows.append({"object": name, "set": _set_of(name), **_tally(mine, mu_sweep)})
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


def _pct(x):
    return "-" if x is None else f"{100 * x:.0f}%"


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
                     f"{r['executed']} | {r['successful']} | {_pct(r['success_rate'])} | {mean} | "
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
                + ", ".join(f"{float(m):g}: {_pct(v)}" for m, v in by_mu.items()) + ".\n")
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


@dataclass(frozen=True)
class BenchResult:
    """A benchmark's figures: ``summary`` (what the table shows), ``trials`` (every
    measurement), the ``settings`` that produced them, ``machine`` facts and wall
    ``seconds``. ``table`` is the markdown printed by the CLI."""

    name: str
    settings: dict
    summary: dict
    trials: tuple
    table: str
    machine: dict
    seconds: float

    def to_dict(self) -> dict:
        trials = [t.to_dict() if hasattr(t, "to_dict") else t for t in self.trials]
        return _json_ready({"benchmark": self.name, "settings": self.settings,
                            "machine": self.machine, "seconds": self.seconds,
                            "summary": self.summary, "trials": trials})


def _library_facts(library, folder):
    return {"path": None if folder is None else str(folder), "templates": len(library),
            "generator": dict(library.meta).get("generator"),
            "objects": dict(library.meta).get("objects")}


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
    from graspmatch.engine import EngineConfig
    from graspmatch.sim.judge import JudgeConfig
    from graspmatch.sim.objects import list_objects

    t0 = time.perf_counter()
    lib, folder = _load_library(library)
    hand = _hand_name(hand)
    objects = _check_objects(objects, list_objects())
    scenes = _check_count(scenes, "scenes")
    derive_seed(seed, "", 0, "")  # checks the seed
    c, templates = _check_cluster(lib, hand, cluster)
    parts = tuple(c.parts or (c.name,)) if parts is None else tuple(parts)
    if not parts:
        raise InputError("Expected at least one part label, got none")
    engine_config = EngineConfig() if engine_config is None else engine_config
    judge_config = JudgeConfig() if judge_config is None else judge_config
    executor = ProcessExecutor() if executor is None else executor
    job = _TransferJob(_LibrarySource.of(lib, folder), hand, c.name, parts, arm, engine_config,
                       judge_config)
    tasks = _tasks(objects, scenes, seed)
    with _progress(len(tasks), "transfer scenes", progress) as bar:
        trials = tuple(executor.map(job, tasks, bar))
    summary = summarise_transfer(trials, judge_config.mu_sweep)
    settings = {"objects": list(objects), "hand": hand, "cluster": c.name, "parts": list(parts),
                "scenes": scenes, "seed": int(seed), "arm": arm,
                "templates": [t.id for t in templates],
                "library": _library_facts(lib, folder), "executor": executor.describe(),
                "engine_config": {k: v for k, v in asdict(engine_config).items() if k != "align"},
                "free_space": engine_config.align_config().free_space,
                "judge_config": asdict(judge_config)}
    return BenchResult("transfer", settings, summary, trials,
                       format_transfer_table(summary, judge_config.mu), machine_info(),
                       time.perf_counter() - t0)


# --------------------------------------------------------------------------- align accuracy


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
    from graspmatch.poses import as_transform, invert, rotation_angle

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
            from scipy.optimize import minimize_scalar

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
        d = self.to_dict()
        d.pop("seconds")
        return d

    def to_dict(self) -> dict:
        d = asdict(self)
        d["within"] = self.within
        d["within_flip"] = self.within_flip
        return _json_ready(d)


@dataclass(frozen=True)
class _AlignJob:
    library: _LibrarySource
    hand: str
    template_ids: tuple
    T_obj_wrist: dict
    n_results: int | None
    engine_config: object
    symmetries: tuple = ()

    def setup(self):
        from graspmatch.engine import GraspEngine

        library = self.library.load()
        templates = [library[i] for i in self.template_ids]
        engine = GraspEngine(library, self.hand, config=self.engine_config).prepare()
        return {"library": library, "templates": templates, "engine": engine}

    def run(self, state, task: SceneTask) -> tuple:
        from graspmatch.core.alignment import align
        from graspmatch.sim.judge import GraspJudge
        from graspmatch.sim.labelled import simulated_view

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
            obb, _ = engine._part(prepared, mask)
            a_seed = derive_seed(task.seed, task.object, task.index, f"align:{t.id}")
            al = align(engine._template_distribution(t), prepared.distribution, part=obb,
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
                     f"{r['within']}/{r['trials']} ({_pct(r['within_rate'])}) | "
                     f"{f(r['rotation_deg_median'])} | {f(r['translation_cm_median'], '{:.2f}')} | "
                     f"{f(r['contact_cm_median'], '{:.2f}')} | {f(r['rotation_deg_p90'])} | "
                     f"{f(r['translation_cm_p90'], '{:.2f}')} | "
                     f"{_pct(r['within_best_of_k_rate'])} | {_pct(r['within_flip_rate'])} | "
                     f"{_pct(r['truth_success_rate'])} | {_pct(r['top_success_rate'])} |")
    return "\n".join(lines) + "\n"


def _demonstrated_poses(library, folder, templates) -> dict:
    """template id -> T_obj_wrist of its source demonstration (4, 4)."""
    from graspmatch.library.demos import Demonstration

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
    from graspmatch.engine import EngineConfig
    from graspmatch.sim.objects import TRAINING_OBJECTS

    t0 = time.perf_counter()
    lib, folder = _load_library(library)
    hand = _hand_name(hand)
    objects = _check_objects(objects, TRAINING_OBJECTS)
    scenes = _check_count(scenes, "scenes")
    derive_seed(seed, "", 0, "")
    if cluster is None:
        _check_hand(lib, hand)
        templates = lib.select(hand=hand)
    else:
        _, templates = _check_cluster(lib, hand, cluster)
    templates = [t for t in templates if t.source.object in objects]
    if not templates:
        have = sorted({t.source.object for t in lib.select(hand=hand)})
        raise InputError(f"No {hand} template was demonstrated on {list(objects)}, so no true "
                         f"pose is known; the library's {hand} templates come from {have}")
    engine_config = EngineConfig() if engine_config is None else engine_config
    n_results = (engine_config.n_candidates if n_results is None
                 else _check_count(n_results, "n_results"))
    symmetries = dict(symmetries or {})
    for name, sym in symmetries.items():
        _check_objects([name], ())
        _symmetry_fold(sym)
    truth = _demonstrated_poses(lib, folder, templates)
    executor = ProcessExecutor() if executor is None else executor
    job = _AlignJob(_LibrarySource.of(lib, folder), hand, tuple(t.id for t in templates), truth,
                    n_results, engine_config, tuple(sorted(symmetries.items())))
    tasks = _tasks(sorted({t.source.object for t in templates}, key=objects.index), scenes, seed)
    with _progress(len(tasks), "align scenes", progress) as bar:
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
                "library": _library_facts(lib, folder), "executor": executor.describe(),
                "engine_config": {k: v for k, v in asdict(engine_config).items() if k != "align"},
                "free_space": engine_config.align_config().free_space}
    return BenchResult("align", settings, summary, trials, format_align_table(summary),
                       machine_info(), time.perf_counter() - t0)


# --------------------------------------------------------------------------- speed


def resize_cloud(points, mask, n, rng, jitter=0.001):
    """A scene of exactly ``n`` points made from a view, and its part mask.

    Up to the view's size: a random subset, in random order. More: the view repeated, each
    copy after the first moved by Gaussian noise of ``jitter`` metres per axis
    (about the sensor's own noise), so the surface stays where it was but is
    denser, as several views of a static scene merged would be.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        World frame, metres.
    mask : ndarray of bool, shape (N,)
    n : int
    rng : numpy.random.Generator
    jitter : float
        Metres.

    Returns
    -------
    (ndarray (n, 3), ndarray of bool (n,))
    """
    points = np.asarray(points, dtype=np.float64)
    n = _check_count(n, "the scene size")
    if n <= len(points):
        # unsorted: a cloud of the view's own size is the view reordered, new to any cache
        idx = rng.permutation(len(points))[:n]
        return points[idx], mask[idx]
    copies = -(-n // len(points))
    pts = np.concatenate([points] + [points + rng.normal(0.0, jitter, points.shape)
                                     for _ in range(copies - 1)])[:n]
    return pts, np.tile(mask, copies)[:n]


def replicate_templates(templates, n) -> list:
    """``n`` templates cycling through ``templates``, copies renamed ``<id>.r<k>``."""
    n = _check_count(n, "the library size")
    if not templates:
        raise InputError("Expected at least one template to replicate")
    out = []
    for i in range(n):
        t = templates[i % len(templates)]
        k = i // len(templates)
        out.append(t if k == 0 else replace(t, id=f"{t.id}.r{k}"))
    return out


def _slope(xs, ys):
    """Exponent b of y ~ x**b (least squares in log-log), None with fewer than 2 points."""
    ok = [(x, y) for x, y in zip(xs, ys) if x > 0 and y and y > 0]
    if len(ok) < 2:
        return None
    lx, ly = np.log([x for x, _ in ok]), np.log([y for _, y in ok])
    return float(np.polyfit(lx, ly, 1)[0])


def run_speed(library=None, hand="franka", cluster="body", object_name="box", seed=0,
              sizes=(10_000, 30_000, 100_000, 300_000, 1_000_000),
              library_sizes=(1, 3, 10, 30, 100), repeats=2, arm="panda",
              progress=False) -> BenchResult:
    """Query latency by stage and throughput against scene size and library size.

    One simulated view of ``object_name`` is resized (:func:`resize_cloud`)
    to each of ``sizes`` and queried with the cluster's templates; then the
    view as it is is queried with libraries of ``library_sizes`` templates
    (:func:`replicate_templates`). Every query is on a freshly resized cloud,
    so scene preparation (normals, collision model) is in each time, as for a
    new sensor frame. A first query, compiling and loading the kernels, is
    timed apart. Runs in this process, one query at a time.

    Returns
    -------
    BenchResult
        ``summary``: ``scene_size`` and ``library_size`` rows (median seconds
        per stage, per template, queries per second, grasps found) and the
        log-log growth exponent of the total time with each.
    """
    from graspmatch.engine import GraspEngine
    from graspmatch.library.templates import TemplateLibrary
    from graspmatch.robots.arm import load_arm
    from graspmatch.sim.labelled import simulated_view

    t0 = time.perf_counter()
    lib, folder = _load_library(library)
    hand = _hand_name(hand)
    objects = _check_objects([object_name], ())
    object_name = objects[0]
    derive_seed(seed, "", 0, "")
    c, templates = _check_cluster(lib, hand, cluster)
    repeats = _check_count(repeats, "repeats")
    sizes = [_check_count(int(n), "a scene size") for n in sizes]
    library_sizes = [_check_count(int(n), "a library size") for n in library_sizes]
    parts = tuple(c.parts or (c.name,))
    s_seed = derive_seed(seed, object_name, 0, "scene")
    _, _, cloud = simulated_view(object_name, seed=s_seed)
    mask = part_mask(cloud, parts)
    if mask.sum() < 3:
        raise InputError(f"The view of {object_name!r} shows no {'+'.join(parts)}; pick another "
                         "object or seed")
    arm_model = load_arm(arm, hand, T_world_base=cloud.T_world_base) if arm else None
    trials = []

    def measure(engine, sweep, value, n_points, n_templates):
        runs, error = [], ""
        for r in range(repeats):
            rng = np.random.default_rng(derive_seed(seed, object_name, r, f"{sweep}:{value}"))
            pts, m = resize_cloud(cloud.points, mask, n_points, rng)
            try:
                res = engine.query(pts, m, cluster=c.name, k=n_templates, seed=seed + r,
                                   viewpoint=cloud.viewpoint)
            except Exception as exc:  # recorded in the row: one size must not end the sweep
                error = f"{type(exc).__name__}: {exc}"
                bar.update(repeats - r)
                break
            runs.append(res)
            bar.update(1)
        if error:
            trials.append({"sweep": sweep, "points": int(n_points), "templates": int(n_templates),
                           "repeats": repeats, "error": error})
            return
        sec = {k: float(np.median([x.seconds[k] for x in runs])) for k in runs[0].seconds}
        row = {"sweep": sweep, "points": int(n_points), "templates": int(n_templates),
               "repeats": repeats, "seconds": sec, "error": "",
               "align_per_template_s": sec["align"] / n_templates,
               "queries_per_second": 1.0 / sec["total"] if sec["total"] > 0 else None,
               "grasps": [len(x) for x in runs],
               "feasible_templates": [x.rejection_counts()["feasible_templates"] for x in runs]}
        trials.append(row)

    total = repeats * (len(sizes) + len(library_sizes))
    with _progress(total, "speed queries", progress) as bar:
        engine = GraspEngine(TemplateLibrary(templates, clusters=lib.clusters), hand,
                             arm=arm_model).prepare()
        t = time.perf_counter()
        engine.query(cloud.points, mask, cluster=c.name, k=len(templates), seed=seed,
                     viewpoint=cloud.viewpoint)
        warmup = time.perf_counter() - t
        for n in sizes:
            measure(engine, "scene_size", n, n, len(templates))
        for m in library_sizes:
            sub = TemplateLibrary(replicate_templates(templates, m), clusters=lib.clusters)
            eng = GraspEngine(sub, hand, arm=arm_model).prepare()
            measure(eng, "library_size", m, len(cloud.points), m)
    scene_rows = [r for r in trials if r["sweep"] == "scene_size" and not r["error"]]
    lib_rows = [r for r in trials if r["sweep"] == "library_size" and not r["error"]]
    summary = {
        "object": object_name, "view_points": int(len(cloud.points)),
        "part_points": int(mask.sum()), "warmup_query_s": warmup,
        "scene_size": scene_rows, "library_size": lib_rows,
        "errors": [{k: r[k] for k in ("sweep", "points", "templates", "error")}
                   for r in trials if r["error"]],
        "growth_exponent": {
            "total_vs_points": _slope([r["points"] for r in scene_rows],
                                      [r["seconds"]["total"] for r in scene_rows]),
            "prepare_vs_points": _slope([r["points"] for r in scene_rows],
                                        [r["seconds"]["prepare"] for r in scene_rows]),
            "align_vs_points": _slope([r["points"] for r in scene_rows],
                                      [r["seconds"]["align"] for r in scene_rows]),
            "total_vs_templates": _slope([r["templates"] for r in lib_rows],
                                         [r["seconds"]["total"] for r in lib_rows]),
            "align_vs_templates": _slope([r["templates"] for r in lib_rows],
                                         [r["seconds"]["align"] for r in lib_rows]),
        },
    }
    settings = {"object": object_name, "hand": hand, "cluster": c.name, "parts": list(parts),
                "seed": int(seed), "sizes": sizes, "library_sizes": library_sizes,
                "repeats": repeats, "arm": arm, "base_templates": [t.id for t in templates],
                "library": _library_facts(lib, folder),
                "densify": "subsample below the view's size; above it, the view repeated with "
                           "1 mm Gaussian jitter per copy",
                "executor": {"executor": "in-process", "workers": 1}}
    return BenchResult("speed", settings, summary, tuple(trials), format_speed_table(summary),
                       machine_info(), time.perf_counter() - t0)


def format_speed_table(summary) -> str:
    """The speed summary as markdown: one table per sweep, then the growth exponents."""
    out = (f"Object {summary['object']!r}: view of {summary['view_points']} points "
           f"({summary['part_points']} on the part); first query (compile/load and warm-up) "
           f"{summary['warmup_query_s']:.2f} s, excluded below.\n\n")
    head = ("| points | templates | total (s) | prepare | align | collision | IK | "
            "align per template (s) | queries/s | feasible templates |\n"
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for key, title in (("scene_size", "Against scene size"),
                       ("library_size", "Against library size")):
        rows = summary[key]
        if not rows:
            continue
        out += f"{title} (median of {rows[0]['repeats']} queries)\n\n{head}\n"
        for r in rows:
            s = r["seconds"]
            qps = r["queries_per_second"]
            out += (f"| {r['points']} | {r['templates']} | {s['total']:.3f} | {s['prepare']:.3f} | "
                    f"{s['align']:.3f} | {s['collision']:.3f} | {s['ik']:.3f} | "
                    f"{r['align_per_template_s']:.3f} | {'-' if qps is None else f'{qps:.2f}'} | "
                    f"{'/'.join(str(x) for x in r['feasible_templates'])} |\n")
        out += "\n"
    for e in summary["errors"]:
        out += (f"Failed: {e['points']} points, {e['templates']} templates: {e['error']}\n")
    if summary["errors"]:
        out += "\n"
    g = summary["growth_exponent"]
    out += ("Growth exponents (time ~ size**b, log-log fit): " + ", ".join(
        f"{k.replace('_', ' ')} {'-' if v is None else f'{v:.2f}'}" for k, v in g.items()) + ".\n")
    return out


# --------------------------------------------------------------------------- plots


def plot_result(result: BenchResult, folder) -> Path:
    """A PNG of a result in ``folder``: ``bench_<name>.png``. Needs matplotlib."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"bench_{result.name}.png"
    s = result.summary
    if result.name == "transfer":
        rows = s["objects"]
        x = np.arange(len(rows))
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows) + 2), 4))
        w = 0.27
        ax.bar(x - w, [r["planned"] for r in rows], w, label="planned", color="#bbbbbb")
        ax.bar(x, [r["executed"] for r in rows], w, label="executed", color="#6f9fd8")
        ax.bar(x + w, [r["successful"] for r in rows], w, label="successful", color="#3a9a5b")
        ax2 = ax.twinx()
        ax2.plot(x, [r["best_success_rate"] or 0 for r in rows], "kD", label="best grasp success")
        ax2.set_ylabel("best grasp success rate")
        ax.set_xticks(x, [f"{r['object']}\n({r['set']})" for r in rows], fontsize=8)
        ax.set_ylabel("grasps")
        ax.set_title(f"Grasp transfer, {result.settings['hand']}, cluster "
                     f"{result.settings['cluster']}, {result.settings['scenes']} scene(s) each")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.set_ylim(0, 1.3 * max([r["planned"] for r in rows] + [1]))
        ax2.set_ylim(0, 1.3)
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper center", ncol=4)
    elif result.name == "align":
        ok = [t for t in result.trials if t.candidates > 0]
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        axes[0].hist(np.degrees([t.rotation_error for t in ok]), bins=30, color="#6f9fd8")
        axes[0].axvline(math.degrees(WITHIN_RAD), color="k", ls="--")
        axes[0].set_xlabel("rotation error (deg)")
        axes[1].hist([100 * t.translation_error for t in ok], bins=30, color="#6f9fd8",
                     label="wrist origin")
        axes[1].hist([100 * t.contact_error for t in ok], bins=30, color="#3a9a5b", alpha=0.6,
                     label="contacts' centre")
        axes[1].axvline(100 * WITHIN_M, color="k", ls="--")
        axes[1].set_xlabel("translation error (cm)")
        axes[1].legend(fontsize=8)
        for a in axes:
            a.set_ylabel("alignments")
        fig.suptitle(f"Alignment error of the top pose ({len(ok)} alignments)")
    elif result.name == "speed":
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for a, key, xkey, xlabel in ((axes[0], "scene_size", "points", "scene points"),
                                     (axes[1], "library_size", "templates", "templates")):
            rows = s[key]
            xs = [r[xkey] for r in rows]
            for stage, style in (("total", "k-o"), ("prepare", "-s"), ("align", "-^"),
                                 ("collision", "-v"), ("ik", "-x")):
                a.plot(xs, [max(r["seconds"][stage], 1e-4) for r in rows], style, label=stage)
            a.set_xscale("log")
            a.set_yscale("log")
            a.set_xlabel(xlabel)
            a.set_ylabel("seconds per query")
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=8)
        fig.suptitle(f"Query time, {s['object']}")
    else:
        raise InputError(f"No plot for benchmark {result.name!r}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_json(result: BenchResult, path) -> Path:
    """Write ``result.to_dict()`` to ``path`` (atomically: a temporary file, then a rename)."""
    import json

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n")
    tmp.replace(path)
    return path

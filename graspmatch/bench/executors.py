"""Executors: how the scenes of an experiment are run.

Scenes are independent, so :func:`graspmatch.bench.transfer.run_transfer` and
:func:`graspmatch.bench.accuracy.run_align` hand them to an executor: a job
(an object with ``setup() -> state`` and ``run(state, task) -> result``, both
picklable) and its tasks go to :class:`SerialExecutor` (this process),
:class:`ProcessExecutor` (worker processes on this machine) or
:class:`RayExecutor` (a Ray cluster). Every executor returns the results in
task order, and each worker sets its job up once and keeps the state.
"""

from __future__ import annotations

import os

import numpy as np

from graspmatch.exceptions import InputError, MissingDependencyError

__all__ = ["ProcessExecutor", "RayExecutor", "SerialExecutor", "make_executor"]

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
        """The executor's settings, as recorded in a result's ``settings["executor"]``."""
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
        """The executor's settings, as recorded in a result's ``settings["executor"]``."""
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
        """The executor's settings, as recorded in a result's ``settings["executor"]``."""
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

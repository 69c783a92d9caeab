"""``graspmatch align MODEL SCENE``: the pose of a model in a scene (Nuklei's ``pe``).

With ``GRASPMATCH_TIMINGS=1`` in the environment the command also prints the
wall time of each of its stages on stderr, one ``graspmatch: timing: STAGE
SECONDS s`` line each (:class:`StageClock`; docs/benchmarks.md, "Cold start").
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
import warnings

from graspmatch import _runtime
from graspmatch.cli.args import argument_type, numbers, positive_int, seed_int
from graspmatch.core.alignment import AlignConfig, align
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.obb import OrientedBox
from graspmatch.pointio import open3d_without_plotting, unit_scale

#: the stages :class:`StageClock` reports for ``align``, in order; ``total`` is their sum
STAGES = ("imports", "load", "kernels", "work", "output")


class StageClock:
    """Wall time of a command's consecutive stages, from the start of graspmatch's import.

    The stages of ``align`` (:data:`STAGES`): ``imports`` (graspmatch's import
    to the verb's handler: numpy, numba, graspmatch's modules, the parsing of
    the command line), ``load`` (both files read into surface distributions,
    Open3D's normal estimation and scipy's KD-tree with their imports),
    ``kernels`` (the part of the alignment call spent with numba's compiler
    lock held: numba's set-up in the process, each kernel loaded from its
    cache or compiled), ``work`` (the rest of the alignment call) and
    ``output``. The interpreter's start before graspmatch and its exit are
    outside them.

    Parameters
    ----------
    enabled : bool
        Whether :meth:`report` prints (:func:`graspmatch._runtime.timings_requested`);
        the clock runs either way, numba's lock is timed only when enabled.
    start : float, optional
        ``time.perf_counter()`` at the start of the first stage (default
        :data:`graspmatch._runtime.IMPORT_STARTED`).
    """

    def __init__(self, enabled: bool, start: float | None = None):
        self.enabled = bool(enabled)
        self.seconds: dict[str, float] = {}
        self._last = _runtime.IMPORT_STARTED if start is None else float(start)

    def mark(self, stage: str) -> float:
        """End ``stage`` now: its seconds since the last mark (or the start)."""
        now = time.perf_counter()
        self.seconds[stage] = now - self._last
        self._last = now
        return self.seconds[stage]

    @contextlib.contextmanager
    def kernel_stage(self, kernels: str, rest: str):
        """End the block as two stages: the time numba's compiler lock was held in it,
        and the remainder.

        Parameters
        ----------
        kernels : str
            The stage of the lock's time: numba's set-up in the process and
            the kernels it loaded from its cache or compiled in the block
            (measured only when enabled).
        rest : str
            The stage of the rest of the block (all of it when not enabled).
        """
        if not self.enabled:
            yield
            self.mark(rest)
            return
        from numba.core import event

        with event.install_timer("numba:compiler_lock", lambda seconds: None) as lock:
            yield
        held = lock.duration if lock.done else 0.0
        self.mark(rest)
        self.seconds[kernels] = held
        self.seconds[rest] -= held

    def report(self, stages=STAGES, stream=None) -> None:
        """Print one ``graspmatch: timing: STAGE SECONDS s`` line per stage, then ``total``
        (their sum); nothing unless enabled.

        Parameters
        ----------
        stages : sequence of str
            The stages to print, in order (a stage never marked prints 0).
        stream : file, optional
            Where to print (default ``sys.stderr``).
        """
        if not self.enabled:
            return
        stream = sys.stderr if stream is None else stream
        for stage in stages:
            print(f"graspmatch: timing: {stage} {self.seconds.get(stage, 0.0):.6f} s", file=stream)
        total = sum(self.seconds.get(stage, 0.0) for stage in stages)
        print(f"graspmatch: timing: total {total:.6f} s", file=stream)


def parse_viewpoint(text):
    """``X,Y,Z`` (``X Y Z`` on the command line) -> (3,) in the files' units, or InputError."""
    return numbers(text, "--viewpoint", (3,), "X Y Z (or X,Y,Z) in --units")


def add_arguments(parser):
    """Register the options of ``align`` on an argparse parser; returns the handler."""
    parser.add_argument("model", metavar="MODEL", help="model (template) point or mesh file")
    parser.add_argument("scene", metavar="SCENE", help="scene point file")
    parser.add_argument("--units", default="m", choices=("m", "cm", "mm"),
                        help="length unit of both files, the part box and the output (default m)")
    parser.add_argument("--seed", type=seed_int, default=None,
                        help="random seed, 0 to 2**32 - 1 (same seed, same answer)")
    parser.add_argument("--part-obb", metavar="FILE", default=None,
                        help='JSON box {"centre": [3], "rotation": 3x3, "extents": [3]} in the '
                             "scene frame: only poses whose model box meets it are returned")
    parser.add_argument("--n-results", type=positive_int, default=1, metavar="K",
                        help="distinct poses to return, best first, at least 1 (default 1)")
    parser.add_argument("--viewpoint", type=argument_type(parse_viewpoint, "--viewpoint"),
                        metavar="X Y Z", default=None,
                        help="the sensor position in the scene frame (--units) when SCENE is one "
                             "depth view: poses that put the model where the sensor saw through "
                             "are penalised (default: the .pcd file's VIEWPOINT, else none)")
    parser.add_argument("--no-free-space", action="store_true",
                        help="ignore the viewpoint: score the correlation alone")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return run


def _pose_in_units(T, scale):
    T = T.copy()
    T[:3, 3] /= scale
    return T


def run(args) -> int:
    """Handler of ``graspmatch align``: 0 on a pose found, 1 when none (reason on stderr).

    Under ``GRASPMATCH_TIMINGS=1`` the stage times follow on stderr (:class:`StageClock`).
    """
    clock = StageClock(_runtime.timings_requested())
    clock.mark("imports")
    try:
        return _align(args, clock)
    finally:
        clock.report()


def _align(args, clock) -> int:
    scale = unit_scale(args.units)
    t0 = time.perf_counter()
    with open3d_without_plotting():  # normals are estimated with Open3D; its plots are unused
        model = SurfaceDistribution.from_file(args.model, units=args.units)
        scene = SurfaceDistribution.from_file(args.scene, units=args.units,
                                              viewpoint=args.viewpoint)
    part = OrientedBox.load(args.part_obb, units=args.units) if args.part_obb else None
    t_load = time.perf_counter() - t0
    config = AlignConfig(free_space=0.0) if args.no_free_space else AlignConfig()
    clock.mark("load")
    with warnings.catch_warnings(record=True) as caught, clock.kernel_stage("kernels", "work"):
        warnings.simplefilter("always")
        result = align(model, scene, part=part, n_results=args.n_results, seed=args.seed,
                       config=config)
    for w in caught:  # one line each, without a source line
        print(f"graspmatch: warning: {w.message}", file=sys.stderr)
    seconds = result.seconds.get("total", 0.0)
    poses = [_pose_in_units(T, scale) for T in result.T_scene_template]
    if args.json:
        out = {
            "T_scene_model": poses[0].tolist() if poses else None,
            "score": float(result.scores[0]) if len(result) else None,
            "seconds": seconds,
            "seconds_load": t_load,
            "units": args.units,
            "results": [{"T_scene_model": T.tolist(), "score": float(s), "free_space": float(f)}
                        for T, s, f in zip(poses, result.scores, result.free_space)],
            "free_space": (float(result.free_space[0]) if len(result) and not result.free_space_off
                           else None),
            "free_space_off": result.free_space_off,
            "viewpoint": (None if scene.viewpoint is None
                          else (scene.viewpoint / scale).tolist()),
            "n_proposals": result.n_proposals,
            "n_constraint_rejected": result.n_constraint_rejected,
            "n_early_rejected": result.n_early_rejected,
            "h": result.h / scale,
            "phases": result.seconds,
            "reason": result.reason,
        }
        print(json.dumps(out))
    else:
        if len(result):
            print(f"{'rank':>4}  {'score':>7}  {'x':>10} {'y':>10} {'z':>10}  ({args.units})")
            for k, (T, s) in enumerate(zip(poses, result.scores)):
                x, y, z = T[:3, 3]
                print(f"{k + 1:>4}  {s:7.4f}  {x:10.3f} {y:10.3f} {z:10.3f}")
            print(f"best T_scene_model ({args.units}):")
            for row in poses[0]:
                print("  " + " ".join(f"{v:12.6f}" for v in row))
        print(f"{seconds:.3f} s alignment, {t_load:.3f} s loading", file=sys.stderr)
    if not len(result):
        if not args.json:
            print(f"graspmatch: no pose found: {result.reason}", file=sys.stderr)
        clock.mark("output")
        return 1
    clock.mark("output")
    return 0

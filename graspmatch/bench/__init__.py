"""bench: the experiments and their reports.

- ``transfer``: the grasp-transfer experiment (:func:`run_transfer`, the source's Table 1);
- ``accuracy``: pose accuracy of template alignment where the truth is known (:func:`run_align`);
- ``speed``: query latency by stage against scene and library size (:func:`run_speed`);
- ``sampler``: the grasp sampler against its baselines (:func:`run_sampler_benchmark`);
- ``executors``: how scenes are run (:class:`SerialExecutor`, :class:`ProcessExecutor`,
  :class:`RayExecutor`);
- ``inputs``: the checked inputs and the scenes' seeds (:func:`derive_seed`);
- ``report``: :class:`BenchResult`, JSON output, machine facts and plots (drawn by
  :mod:`graspmatch.viz.bench`).

Names are loaded lazily, so importing the package pulls in none of the layers
the experiments drive.
"""

from graspmatch.lazy import lazy_exports

_LAZY = {
    "ProcessExecutor": "graspmatch.bench.executors",
    "RayExecutor": "graspmatch.bench.executors",
    "SerialExecutor": "graspmatch.bench.executors",
    "make_executor": "graspmatch.bench.executors",
    "SceneTask": "graspmatch.bench.inputs",
    "derive_seed": "graspmatch.bench.inputs",
    "part_mask": "graspmatch.bench.inputs",
    "BenchResult": "graspmatch.bench.report",
    "best_of": "graspmatch.bench.report",
    "json_ready": "graspmatch.bench.report",
    "machine_info": "graspmatch.bench.report",
    "plot_result": "graspmatch.bench.report",
    "write_json": "graspmatch.bench.report",
    "SceneTrial": "graspmatch.bench.transfer",
    "TemplateTrial": "graspmatch.bench.transfer",
    "format_transfer_table": "graspmatch.bench.transfer",
    "judge_reason_class": "graspmatch.bench.transfer",
    "run_transfer": "graspmatch.bench.transfer",
    "summarise_transfer": "graspmatch.bench.transfer",
    "WITHIN_M": "graspmatch.bench.accuracy",
    "WITHIN_RAD": "graspmatch.bench.accuracy",
    "AlignTrial": "graspmatch.bench.accuracy",
    "demonstrated_poses": "graspmatch.bench.accuracy",
    "format_align_table": "graspmatch.bench.accuracy",
    "pose_error": "graspmatch.bench.accuracy",
    "run_align": "graspmatch.bench.accuracy",
    "format_speed_table": "graspmatch.bench.speed",
    "replicate_templates": "graspmatch.bench.speed",
    "resize_cloud": "graspmatch.bench.speed",
    "run_speed": "graspmatch.bench.speed",
    "run_sampler_benchmark": "graspmatch.bench.sampler",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())

"""graspmatch: grasp inference by aligning grasp templates to kernel-density surface distributions.

Data flow: points -> :class:`SurfaceDistribution` -> :func:`align` -> filters
(collision, reachability) -> ranked grasps.
"""

from graspmatch import _runtime

_runtime.configure()

__version__ = "0.1.0"

_LAZY = {
    "SurfaceDistribution": "graspmatch.surface",
    "OrientedBox": "graspmatch.obb",
    "align": "graspmatch.align",
    "AlignConfig": "graspmatch.align",
    "Alignment": "graspmatch.align",
    "load_hand": "graspmatch.hands",
    "Hand": "graspmatch.hands",
    "Environment": "graspmatch.collision",
    "check_hand": "graspmatch.collision",
    "load_arm": "graspmatch.robot",
    "Arm": "graspmatch.robot",
    "Demonstration": "graspmatch.demos",
    "make_template": "graspmatch.library",
    "TemplateLibrary": "graspmatch.library",
    "GraspEngine": "graspmatch.engine",
    "EngineConfig": "graspmatch.engine",
    "Grasp": "graspmatch.engine",
}

__all__ = ["__version__", *sorted(_LAZY)]


def __getattr__(name):
    # Lazy exports keep `import graspmatch` (and so `graspmatch --help`) light.
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'graspmatch' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

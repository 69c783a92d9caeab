"""graspmatch: grasp inference by aligning grasp templates to kernel-density surface distributions.

Data flow: points -> :class:`SurfaceDistribution` -> :func:`align` -> filters
(collision, reachability) -> ranked grasps.
"""

from graspmatch import _runtime
from graspmatch.lazy import lazy_exports

_runtime.configure()

__version__ = "0.1.0"

_LAZY = {
    "SurfaceDistribution": "graspmatch.core.surface",
    "OrientedBox": "graspmatch.obb",
    "align": "graspmatch.core.alignment",
    "AlignConfig": "graspmatch.core.alignment",
    "Alignment": "graspmatch.core.alignment",
    "load_hand": "graspmatch.robots.hands",
    "Hand": "graspmatch.robots.hands",
    "Environment": "graspmatch.robots.collision",
    "check_hand": "graspmatch.robots.collision",
    "load_arm": "graspmatch.robots.arm",
    "Arm": "graspmatch.robots.arm",
    "Demonstration": "graspmatch.library.demos",
    "make_template": "graspmatch.library.templates",
    "TemplateLibrary": "graspmatch.library.templates",
    "GraspEngine": "graspmatch.engine",
    "EngineConfig": "graspmatch.engine",
    "Grasp": "graspmatch.engine",
    "segment": "graspmatch.learn.parts",
    "PartClassifier": "graspmatch.learn.parts",
}

__all__ = ["__version__", *sorted(_LAZY)]


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())

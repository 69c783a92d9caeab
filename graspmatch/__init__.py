"""graspmatch: grasp inference by aligning grasp templates to kernel-density surface distributions.

Data flow: points -> :class:`SurfaceDistribution` -> :func:`align` -> filters
(collision, reachability) -> ranked grasps.
"""

from graspmatch import _runtime

_runtime.configure()

__version__ = "0.1.0"

_LAZY = {
    "SurfaceDistribution": "graspmatch.surface",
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

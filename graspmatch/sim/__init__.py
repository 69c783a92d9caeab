"""A simulated tabletop world: part-labelled objects, scenes, a depth sensor and a grasp judge.

Data flow: :func:`make_object` -> :func:`make_scene` -> :meth:`DepthCamera.capture`
(a :class:`DepthView` with ground-truth labels); :func:`graspmatch.viz.sensor.save_view_png`
draws what the sensor saw.
Names are loaded lazily, so importing the package pulls in neither Open3D nor matplotlib.
"""

_LAZY = {
    "NOVEL_OBJECTS": "graspmatch.sim.objects",
    "TRAINING_OBJECTS": "graspmatch.sim.objects",
    "SimObject": "graspmatch.sim.objects",
    "list_objects": "graspmatch.sim.objects",
    "make_object": "graspmatch.sim.objects",
    "object_parameters": "graspmatch.sim.objects",
    "part_mesh": "graspmatch.sim.objects",
    "TABLE_ID": "graspmatch.sim.scene",
    "Scene": "graspmatch.sim.scene",
    "make_scene": "graspmatch.sim.scene",
    "DepthCamera": "graspmatch.sim.sensor",
    "DepthNoise": "graspmatch.sim.sensor",
    "DepthView": "graspmatch.sim.sensor",
    "default_view": "graspmatch.sim.sensor",
    "look_at": "graspmatch.sim.sensor",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'graspmatch.sim' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

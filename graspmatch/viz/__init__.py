"""viz: every picture.

- ``query``: a grasp query's result as an HTML 3D view and a PNG snapshot;
- ``sensor``: what the simulated sensor saw;
- ``templates``: a grasp template in its wrist frame;
- ``bench``: the experiments' plots, drawn from plain data.

Names are loaded lazily, so importing the package pulls in neither matplotlib
nor trimesh.
"""

from graspmatch.lazy import lazy_exports

_LAZY = {
    "plot_alignment_errors": "graspmatch.viz.bench",
    "plot_speed": "graspmatch.viz.bench",
    "plot_transfer": "graspmatch.viz.bench",
    "build_scene": "graspmatch.viz.query",
    "write_html": "graspmatch.viz.query",
    "write_png": "graspmatch.viz.query",
    "save_view_png": "graspmatch.viz.sensor",
    "save_template_png": "graspmatch.viz.templates",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())

"""library: demonstrations, grasp templates, and the library format on disk.

Data flow: :class:`Demonstration` (an :class:`Observation` and a grasp) ->
:func:`make_template` -> :class:`TemplateLibrary` (``manifest.json`` and one
``.npy`` file per array). Demonstrations made in the simulator come from
:mod:`graspmatch.sim.heuristic`.
"""

from graspmatch.library.demos import (DEMO_FORMAT, DEMO_VERSION, OBSERVATION_KINDS,
                                      Demonstration, Observation, load_demonstrations,
                                      register_catalogue)
from graspmatch.library.templates import (DEFAULT_CLUSTERS, LIBRARY_FORMAT, LIBRARY_VERSION,
                                          Cluster, SparseTemplateWarning, Template,
                                          TemplateLibrary, TemplateSource, build_library,
                                          library_size, make_template, select_demonstrations)

__all__ = [
    "DEFAULT_CLUSTERS",
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "LIBRARY_FORMAT",
    "LIBRARY_VERSION",
    "OBSERVATION_KINDS",
    "Cluster",
    "Demonstration",
    "Observation",
    "SparseTemplateWarning",
    "Template",
    "TemplateLibrary",
    "TemplateSource",
    "build_library",
    "library_size",
    "load_demonstrations",
    "make_template",
    "register_catalogue",
    "select_demonstrations",
]

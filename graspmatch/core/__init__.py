"""core: surface distributions, the density and its cell index, and template alignment.

Data flow: points -> :class:`SurfaceDistribution` (``surface``) -> kernel-density
evaluation and correlation (``density``, over ``graspmatch.native``) -> the pose
search :func:`align` (``alignment``).
"""

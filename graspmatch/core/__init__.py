"""core: surface distributions, the density and its cell index, and template alignment.

Data flow: points -> :class:`SurfaceDistribution` (``surface``; its kernels in
``kernels``) -> kernel-density evaluation and correlation (``density``, over
``graspmatch.native``) -> the pose search :func:`align` (``alignment``), which
reads the scene at each bandwidth as a :class:`SceneLevel` (``levels``) with
the free space of a depth view (``views``). ``voxels`` holds the voxel keys of
point clouds.

The function :func:`align` lives in the module ``alignment``: a module named
like the function would be shadowed by it here.
"""

from graspmatch.core.alignment import (AlignConfig, Alignment, PreparedAlignScene, align,
                                       clear_scene_cache, prepare_scene)
from graspmatch.core.kernels import (KINDS, MODES, POSITION_KERNELS, coerce_orientations,
                                     concentration, support_radius)
from graspmatch.core.levels import SceneLevel
from graspmatch.core.plane import fit_support_plane, refine_plane
from graspmatch.core.surface import (CleaningReport, SurfaceDistribution, estimate_normals,
                                     suggest_bandwidth)
from graspmatch.core.views import ViewImage, view_image
from graspmatch.core.voxels import linear_keys, voxel_keys, voxel_means

__all__ = [
    "KINDS",
    "MODES",
    "POSITION_KERNELS",
    "AlignConfig",
    "Alignment",
    "CleaningReport",
    "PreparedAlignScene",
    "SceneLevel",
    "SurfaceDistribution",
    "ViewImage",
    "align",
    "clear_scene_cache",
    "coerce_orientations",
    "concentration",
    "estimate_normals",
    "fit_support_plane",
    "linear_keys",
    "prepare_scene",
    "refine_plane",
    "suggest_bandwidth",
    "support_radius",
    "view_image",
    "voxel_keys",
    "voxel_means",
]

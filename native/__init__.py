"""graspmatch's compiled core: numba kernels on contiguous arrays.

Every kernel here trusts its inputs (contiguous float64/int64 arrays of the
documented shapes); the public functions in :mod:`graspmatch` check and coerce
them first. Nothing in this package imports Open3D, trimesh, FCL or Pinocchio.
The kernel codes (position kernel, orientation kind, density mode) are
exported here; :mod:`graspmatch.core.kernels` names them.
"""

from . import _compile_notice
from ._flags import (MODE_MAX, MODE_SUM, ORIENT_S2, ORIENT_S2P, ORIENT_SO3, POSITION_GAUSSIAN,
                     POSITION_TRIANGLE)

__all__ = ["MODE_MAX", "MODE_SUM", "ORIENT_S2", "ORIENT_S2P", "ORIENT_SO3", "POSITION_GAUSSIAN",
           "POSITION_TRIANGLE"]

_compile_notice.install()

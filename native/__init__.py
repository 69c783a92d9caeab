"""graspmatch's compiled core: numba kernels on contiguous arrays.

Every kernel here trusts its inputs (contiguous float64/int64 arrays of the
documented shapes); the public functions in :mod:`graspmatch` check and coerce
them first. Nothing in this package imports Open3D, trimesh, FCL or Pinocchio.
"""

from graspmatch.native import _compile_notice

_compile_notice.install()

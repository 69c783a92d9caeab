"""Compilation flags shared by every kernel (one place, never per kernel)."""

#: fastmath lets LLVM reorder float sums and vectorise the inner loops. The
#: kernels avoid NaN and inf inputs (the Python side drops them), so the
#: "no NaN / no inf" assumptions it makes hold.
FASTMATH = True

#: Compiled kernels are cached on disk (NUMBA_CACHE_DIR when set).
CACHE = True

JIT = dict(cache=CACHE, fastmath=FASTMATH, nogil=True)
JIT_PARALLEL = dict(JIT, parallel=True)

# Kernel codes, exported by graspmatch.native and named in graspmatch.core.kernels.
POSITION_TRIANGLE = 0
POSITION_GAUSSIAN = 1
ORIENT_S2P = 0  # axial normals: n and -n are one
ORIENT_S2 = 1  # directed normals
ORIENT_SO3 = 2  # unit quaternions wxyz, q and -q are one
MODE_SUM = 0
MODE_MAX = 1

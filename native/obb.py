"""Oriented-box intersection by the separating axis theorem.

Two boxes are disjoint exactly when their projections on one of 15 axes do
not overlap: the 3 face normals of each box and the 9 cross products of an
edge of one with an edge of the other. Box A's frame is used throughout, so
its face normals are the unit axes and box B's are the columns of
``R = R_a^T R_b``. When two edges are (nearly) parallel their cross product
vanishes and that axis tests ``0 > 0 + eps``; the ``eps`` added to ``|R|``
keeps rounding from declaring such a degenerate axis separating (the face
axes already decide those cases). Touching boxes count as intersecting.
"""

import numba
import numpy as np

from ._flags import JIT, JIT_PARALLEL

#: added to |R_ij| so that the cross axes of parallel edges never separate
PARALLEL_EPS = 1e-9


@numba.njit(inline="always", **JIT)
def boxes_overlap_in_frame(R, t, ha, hb):
    """The separating axis test, in box A's frame: True when the boxes overlap or touch.

    Box A is centred at the origin with the unit axes; box B has centre ``t``
    (3,) and axes the columns of ``R``, read from its top-left (3, 3) block (a
    (4, 4) transform serves); ``ha``, ``hb`` (3,) are half side lengths. Same
    length unit for all; arrays or tuples. Allocates nothing.
    """
    # A's face normals
    for i in range(3):
        rb = (hb[0] * (abs(R[i, 0]) + PARALLEL_EPS) + hb[1] * (abs(R[i, 1]) + PARALLEL_EPS)
              + hb[2] * (abs(R[i, 2]) + PARALLEL_EPS))
        if abs(t[i]) > ha[i] + rb:
            return False
    # B's face normals
    for j in range(3):
        ra = (ha[0] * (abs(R[0, j]) + PARALLEL_EPS) + ha[1] * (abs(R[1, j]) + PARALLEL_EPS)
              + ha[2] * (abs(R[2, j]) + PARALLEL_EPS))
        tj = t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j]
        if abs(tj) > ra + hb[j]:
            return False
    # cross products a_i x b_j
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            ra = ha[i1] * (abs(R[i2, j]) + PARALLEL_EPS) + ha[i2] * (abs(R[i1, j]) + PARALLEL_EPS)
            rb = hb[j1] * (abs(R[i, j2]) + PARALLEL_EPS) + hb[j2] * (abs(R[i, j1]) + PARALLEL_EPS)
            tl = t[i2] * R[i1, j] - t[i1] * R[i2, j]
            if abs(tl) > ra + rb:
                return False
    return True


@numba.njit(**JIT)
def boxes_intersect(ca, Ra, ha, cb, Rb, hb):
    """True when two oriented boxes, given in one common frame, overlap or touch.

    ca, cb: centres (3,); Ra, Rb: rotations (3, 3) whose columns are the box
    axes; ha, hb: half side lengths (3,). Same length unit for all.
    """
    R = np.empty((3, 3))
    t = np.empty(3)
    for i in range(3):
        t[i] = (Ra[0, i] * (cb[0] - ca[0]) + Ra[1, i] * (cb[1] - ca[1])
                + Ra[2, i] * (cb[2] - ca[2]))
        for j in range(3):
            R[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
    return boxes_overlap_in_frame(R, t, ha, hb)


@numba.njit(**JIT)
def moved_box_intersects(centre_a, R_a, half_a, T, centre_b, R_b, half_b):
    """Box A (template frame) moved by T (4, 4) against box B (scene frame)."""
    ca = np.empty(3)
    Ra = np.empty((3, 3))
    for i in range(3):
        ca[i] = (T[i, 0] * centre_a[0] + T[i, 1] * centre_a[1] + T[i, 2] * centre_a[2]
                 + T[i, 3])
        for j in range(3):
            Ra[i, j] = T[i, 0] * R_a[0, j] + T[i, 1] * R_a[1, j] + T[i, 2] * R_a[2, j]
    return boxes_intersect(ca, Ra, half_a, centre_b, R_b, half_b)


@numba.njit(**JIT_PARALLEL)
def obb_intersects(centre_a, R_a, ext_a, T_scene_template, centre_b, R_b, ext_b):
    """For each pose p: does box A, moved by T_scene_template[p], meet box B?

    Box A is given in the template frame, box B in the scene frame; extents
    are full side lengths. Returns a bool array (P,).
    """
    n = T_scene_template.shape[0]
    out = np.empty(n, dtype=np.bool_)
    half_a = 0.5 * ext_a
    half_b = 0.5 * ext_b
    for p in numba.prange(n):
        out[p] = moved_box_intersects(centre_a, R_a, half_a, T_scene_template[p],
                                      centre_b, R_b, half_b)
    return out

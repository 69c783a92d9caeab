"""Kernel-density evaluation and Monte Carlo correlation of surface distributions.

A distribution is a weighted sum of kernels, each the product of a position
kernel and an orientation kernel:

- position: triangle ``max(0, 1 - d / (2 h))`` (support 2h) or truncated
  Gaussian ``exp(-d^2 / (2 h^2))`` for ``d < 3h``;
- orientation: ``exp(kappa (|mu . x| - 1))`` for axial normals and
  quaternions, ``exp(kappa (mu . x - 1))`` for directed normals.

The scene's kernels are stored in a grid (see :mod:`graspmatch.native.grid`)
with cells of the support radius; ``DensityIndex`` bundles its arrays.
"""

from typing import NamedTuple

import numba
import numpy as np

from ._flags import (JIT, JIT_PARALLEL, MODE_MAX, ORIENT_S2, ORIENT_SO3, POSITION_TRIANGLE)
from .fastexp import fast_exp, make_table
from .grid import build_dense_grid, build_grid, cell_of, find_cell

#: the dense layout is used while the bounding box has at most this many cells
#: per point (plus a constant), so its memory stays a small multiple of the cloud's
DENSE_CELLS_PER_POINT = 8
DENSE_CELLS_MIN = 1 << 20


class DensityIndex(NamedTuple):
    """The arrays of a gridded density, in the grid's point order.

    positions (N, 3), orientations (N, 4): quaternions wxyz, or normals padded
    with a zero so that one dot product serves every kind,
    weights (N,); the grid: ``dense`` selects the layout (see
    :mod:`graspmatch.native.grid`); dense uses ``origin``, ``dims`` and
    ``start`` (per cell, plus one); hashed uses ``keys``, ``start``, ``count``
    and ``mask``. Then the cell side and the kernel parameters.
    """

    positions: np.ndarray
    orientations: np.ndarray
    weights: np.ndarray
    dense: bool
    origin: np.ndarray
    dims: np.ndarray
    keys: np.ndarray
    start: np.ndarray
    count: np.ndarray
    mask: np.int64
    cell: float
    h: float
    kappa: float
    position_kernel: np.int64
    orientation_kind: np.int64
    exp_table: np.ndarray


def make_index(positions, orientations, weights, h, kappa, position_kernel, orientation_kind):
    """Grid the kernels. Inputs are trusted: contiguous float64, finite, unit orientations."""
    support = 2.0 * h if position_kernel == POSITION_TRIANGLE else 3.0 * h
    n = positions.shape[0]
    lo = positions.min(axis=0) - 1e-9 * (1.0 + np.abs(positions.min(axis=0)))
    hi = positions.max(axis=0)
    dims = (np.floor((hi - lo) / support).astype(np.int64) + 1)
    n_cells = float(np.prod(dims.astype(np.float64)))
    if n_cells <= DENSE_CELLS_PER_POINT * n + DENSE_CELLS_MIN:
        order, start = build_dense_grid(positions, support, lo, dims)
        keys = np.zeros((1, 3), dtype=np.int64)
        count = np.zeros(1, dtype=np.int64)
        mask, dense = 0, True
    else:
        order, keys, start, count, mask = build_grid(positions, support)
        dense = False
    ori4 = np.zeros((n, 4))
    ori4[:, :orientations.shape[1]] = orientations[order]
    return DensityIndex(
        np.ascontiguousarray(positions[order]),
        ori4,
        np.ascontiguousarray(weights[order]),
        dense, np.ascontiguousarray(lo), dims, keys, start, count, np.int64(mask),
        float(support), float(h), float(kappa),
        np.int64(position_kernel), np.int64(orientation_kind), make_table(),
    )


@numba.njit(inline="always", **JIT)
def position_kernel_at(d2, triangle, inv_two_h, g, table):
    """The position kernel at squared distance d2 (m^2) from its centre, inside its support.

    ``triangle``: ``1 - d / (2 h)`` with ``inv_two_h = 0.5 / h`` (1/m); otherwise the
    Gaussian ``exp(g d2)`` with ``g = -0.5 / h^2`` (1/m^2), by :func:`fast_exp` on
    ``table``. The caller keeps d2 below the squared support radius.
    """
    if triangle:
        return 1.0 - np.sqrt(d2) * inv_two_h
    return fast_exp(g * d2, table)


@numba.njit(inline="always", **JIT)
def _kernel_run(idx, b, e, x, y, z, o0, o1, o2, o3, total, peak, n_in):
    """Accumulate the kernels of points b..e: (sum, largest, count within support)."""
    r2 = idx.cell * idx.cell
    inv_two_h = 0.5 / idx.h
    g = -0.5 / (idx.h * idx.h)
    kappa = idx.kappa
    tri = idx.position_kernel == POSITION_TRIANGLE
    # |dot| for axial kinds, dot for directed normals, without a branch per kernel
    a = 1.0 if idx.orientation_kind != ORIENT_S2 else 0.0
    pos = idx.positions
    ori = idx.orientations
    w = idx.weights
    table = idx.exp_table
    for j in range(b, e):
        ex = pos[j, 0] - x
        ey = pos[j, 1] - y
        ez = pos[j, 2] - z
        d2 = ex * ex + ey * ey + ez * ez
        if d2 < r2:
            kp = position_kernel_at(d2, tri, inv_two_h, g, table)
            dot = ori[j, 0] * o0 + ori[j, 1] * o1 + ori[j, 2] * o2 + ori[j, 3] * o3
            dot = a * abs(dot) + (1.0 - a) * dot
            v = w[j] * kp * fast_exp(kappa * (dot - 1.0), table)
            n_in += 1
            total += v
            peak = max(peak, v)
    return total, peak, n_in


@numba.njit(inline="always", **JIT)
def point_density(idx, x, y, z, o, mode):
    """Density (mode 0: weighted sum, 1: largest weighted kernel) at one oriented point.

    ``o`` is the query orientation, length D (3 or 4), unit norm.
    Returns (value, number of kernels within support).
    """
    o0 = o[0]
    o1 = o[1]
    o2 = o[2]
    o3 = o[3] if o.shape[0] == 4 else 0.0
    inv = 1.0 / idx.cell
    total = 0.0
    peak = 0.0
    n_in = 0
    if idx.dense:
        nx, ny, nz = idx.dims[0], idx.dims[1], idx.dims[2]
        fx = (x - idx.origin[0]) * inv
        fy = (y - idx.origin[1]) * inv
        fz = (z - idx.origin[2]) * inv
        if fx < -1.0 or fy < -1.0 or fz < -1.0 or fx >= nx + 1 or fy >= ny + 1 or fz >= nz + 1:
            return 0.0, 0
        cx = np.int64(np.floor(fx))
        cy = np.int64(np.floor(fy))
        cz = np.int64(np.floor(fz))
        z0 = max(cz - 1, 0)
        z1 = min(cz + 1, nz - 1)
        if z0 > z1:
            return 0.0, 0
        for ix in range(max(cx - 1, 0), min(cx + 2, nx)):
            for iy in range(max(cy - 1, 0), min(cy + 2, ny)):
                base = (ix * ny + iy) * nz
                total, peak, n_in = _kernel_run(idx, idx.start[base + z0],
                                                idx.start[base + z1 + 1], x, y, z,
                                                o0, o1, o2, o3, total, peak, n_in)
        return (peak if mode == MODE_MAX else total), n_in
    cx, cy, cz = cell_of(x, y, z, inv)
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                s = find_cell(idx.keys, idx.count, idx.mask, cx + dx, cy + dy, cz + dz)
                if s < 0:
                    continue
                b = idx.start[s]
                total, peak, n_in = _kernel_run(idx, b, b + idx.count[s], x, y, z,
                                                o0, o1, o2, o3, total, peak, n_in)
    return (peak if mode == MODE_MAX else total), n_in


@numba.njit(**JIT_PARALLEL)
def evaluate(idx, positions, orientations, mode, out):
    """Density at each query point: out[i] = point_density(positions[i], orientations[i]).

    Returns the number of kernels within support, summed over queries.
    """
    n = positions.shape[0]
    counts = np.zeros(n, dtype=np.int64)
    for i in numba.prange(n):
        v, c = point_density(idx, positions[i, 0], positions[i, 1], positions[i, 2],
                             orientations[i], mode)
        out[i] = v
        counts[i] = c
    return counts.sum()


@numba.njit(**JIT)
def matrix_to_quat(R, q):
    """Unit quaternion wxyz (w >= 0) of a rotation matrix, written into q."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = np.sqrt(tr + 1.0) * 2.0
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        for k in range(4):
            q[k] = -q[k]
    nrm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] /= nrm


@numba.njit(**JIT)
def transform_orientation(R, qR, kind, src, dst):
    """Rotate one orientation: normals by R, quaternions by left-multiplying qR."""
    if kind == ORIENT_SO3:
        aw, ax, ay, az = qR[0], qR[1], qR[2], qR[3]
        bw, bx, by, bz = src[0], src[1], src[2], src[3]
        dst[0] = aw * bw - ax * bx - ay * by - az * bz
        dst[1] = aw * bx + ax * bw + ay * bz - az * by
        dst[2] = aw * by - ax * bz + ay * bw + az * bx
        dst[3] = aw * bz + ax * by - ay * bx + az * bw
    else:
        dst[0] = R[0, 0] * src[0] + R[0, 1] * src[1] + R[0, 2] * src[2]
        dst[1] = R[1, 0] * src[0] + R[1, 1] * src[1] + R[1, 2] * src[2]
        dst[2] = R[2, 0] * src[0] + R[2, 1] * src[1] + R[2, 2] * src[2]


@numba.njit(**JIT)
def pose_score(idx, T, positions, orientations, mode, begin, end):
    """Sum over samples begin..end of the density at T applied to each sample.

    Returns (sum, kernels within support).
    """
    kind = idx.orientation_kind
    d = orientations.shape[1]
    R = T[:3, :3]
    qR = np.empty(4)
    if kind == ORIENT_SO3:
        matrix_to_quat(R, qR)
    o = np.empty(d)
    total = 0.0
    n_in = 0
    for j in range(begin, end):
        px = positions[j, 0]
        py = positions[j, 1]
        pz = positions[j, 2]
        x = T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3]
        y = T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3]
        z = T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3]
        transform_orientation(R, qR, kind, orientations[j], o)
        v, c = point_density(idx, x, y, z, o, mode)
        total += v
        n_in += c
    return total, n_in


@numba.njit(**JIT_PARALLEL)
def correlate(idx, T_scene_template, positions, orientations, mode, out):
    """Monte Carlo correlation for P poses.

    out[p] = mean over the M samples (positions (M, 3), orientations (M, D),
    template frame) of the scene density at T_scene_template[p] applied to
    the sample, its orientation rotated too. Returns the kernels within support.
    """
    n_poses = T_scene_template.shape[0]
    m = positions.shape[0]
    counts = np.zeros(n_poses, dtype=np.int64)
    for p in numba.prange(n_poses):
        s, c = pose_score(idx, T_scene_template[p], positions, orientations, mode, 0, m)
        out[p] = s / m
        counts[p] = c
    return counts.sum()

"""The compiled core of template alignment: a search index of the scene's
density, pair proposals, pose scoring with exact early rejection, and
annealed Metropolis-Hastings refinement, each parallel over poses or chains.

The search index (:class:`SearchIndex`) stores, for each cell of a dense grid
over the region the template can reach, the list of the scene's kernels whose
support meets the cell, and an upper bound of the density anywhere in the
cell. A query reads one cell's list (no neighbour cells, few kernels beyond
the support), and the bound lets a pose be rejected from the cells its
samples fall into before any kernel is evaluated.

Every random number is drawn beforehand by the caller (from one seeded
generator) and passed in, and every output slot depends on its own inputs
only, so results do not depend on the number of threads.

Kernels trust their inputs: contiguous float64 arrays of the documented
shapes, unit normals, rigid transforms.
"""

from typing import NamedTuple

import numba
import numpy as np

from ._flags import JIT, JIT_PARALLEL, MODE_MAX, POSITION_TRIANGLE
from .density import position_kernel_at
from .fastexp import fast_exp, vexp
from .obb import moved_box_intersects

#: the range (metres) of a free-space image bin where the sensor saw nothing
NOTHING_SEEN = 1e9
#: the score of a move dropped by early rejection: below any reachable sum
REJECTED = -1e300


class SearchIndex(NamedTuple):
    """The scene's kernels gridded for the search (see the module docstring).

    positions (N, 3) metres, normals (N, 3) unit, weights (N,) summing to at
    most 1; the grid: cells of side ``cell`` metres on the lattice
    ``floor(p / cell)``, ``offset`` (3,) the lattice cell of the grid's first
    cell, ``dims`` (3,) cells per axis; cell ``(ix * ny + iy) * nz + iz``
    (counted from the offset) lists kernels
    ``items[start[c]:start[c + 1]]`` (indices into positions); ``bound``
    (ncell,) bounds the density at any point of the cell, whatever the query
    normal (the summed kernels, or the largest, as the index's ``mode``). Then the
    kernel parameters: ``h`` metres, ``support`` metres (2h triangle, 3h
    Gaussian), ``kappa``, ``position_kernel`` (0 triangle, 1 Gaussian),
    ``directed`` (1 for directed normals, 0 for axial) and fastexp's table.

    Last, the scene's free space when it is one depth view (see
    :func:`_seen_through`): the view frame ``view_rot`` (3, 3; rows x, y, z
    of the image, z the optical axis) and ``view_eye`` (3,) the sensor
    position; image coordinates ``(x/z, y/z)``, bins of ``1 / view_inv_bin``
    from ``view_lo`` (2,); ``view_range`` (nu, nv) the nearest range seen in
    each bin (inf where nothing was seen); a sample nearer than the range
    seen by more than ``view_margin`` metres costs ``view_penalty`` (raw
    density units; 0 turns free space off). Then a plane the moved template
    must keep points above: ``keep_points`` (K, 3) template frame (K = 0: no
    such constraint) and ``keep_plane`` (4,) = unit normal and offset, scene
    frame: a pose T is allowed when n . (T p) + offset >= 0 for every point.
    Bins where nothing was seen hold
    :data:`NOTHING_SEEN` (finite: the kernels compile with fastmath, which
    assumes no inf).
    """

    positions: np.ndarray
    normals: np.ndarray
    weights: np.ndarray
    offset: np.ndarray
    dims: np.ndarray
    cell: float
    start: np.ndarray
    items: np.ndarray
    bound: np.ndarray
    mode: np.int64
    h: float
    support: float
    kappa: float
    position_kernel: np.int64
    directed: np.int64
    exp_table: np.ndarray
    view_rot: np.ndarray
    view_eye: np.ndarray
    view_lo: np.ndarray
    view_inv_bin: float
    view_range: np.ndarray
    view_margin: float
    view_penalty: float
    keep_points: np.ndarray
    keep_plane: np.ndarray


# ------------------------------------------------------------------ the index
@numba.njit(**JIT)
def crop_merge(positions, normals, weights, voxel, lo, hi, axial):
    """The voxels meeting the box [lo, hi], merged (voxel side ``voxel``; 0: the points in it).

    Voxels are the cells ``floor(p / voxel)``; every point of a voxel that
    meets the box is kept, so a voxel merges the same whatever the box. Each
    kept voxel gives one kernel at the weighted mean position, the weighted
    mean normal (signs first aligned with the voxel's first point when
    ``axial``), normalised, and the summed weight; voxels come in the
    lexicographic order of their cells, points in a voxel in their input
    order. Returns (positions (K, 3), normals (K, 3), weights (K,)).
    """
    n = positions.shape[0]
    sel = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        inside = True
        for r in range(3):
            p = positions[i, r]
            if voxel > 0.0:
                c = np.floor(p / voxel)
                if not (c >= np.floor(lo[r] / voxel) and c <= np.floor(hi[r] / voxel)):
                    inside = False
            elif not (p >= lo[r] and p <= hi[r]):
                inside = False
        if inside:
            sel[m] = i
            m += 1
    if voxel <= 0.0:
        pos = np.empty((m, 3))
        nrm = np.empty((m, 3))
        w = np.empty(m)
        for a in range(m):
            i = sel[a]
            for r in range(3):
                pos[a, r] = positions[i, r]
                nrm[a, r] = normals[i, r]
            w[a] = weights[i]
        return pos, nrm, w
    cells = np.empty((m, 3), dtype=np.int64)
    cmin = np.full(3, np.iinfo(np.int64).max)
    cmax = np.full(3, np.iinfo(np.int64).min)
    for a in range(m):
        i = sel[a]
        for r in range(3):
            c = np.int64(np.floor(positions[i, r] / voxel))
            cells[a, r] = c
            cmin[r] = min(cmin[r], c)
            cmax[r] = max(cmax[r], c)
    keys = np.empty(m, dtype=np.int64)
    sy = cmax[1] - cmin[1] + 1
    sz = cmax[2] - cmin[2] + 1
    for a in range(m):
        keys[a] = ((cells[a, 0] - cmin[0]) * sy + (cells[a, 1] - cmin[1])) * sz + (
            cells[a, 2] - cmin[2])
    if float(cmax[0] - cmin[0] + 1) * sy * sz * m < 4e18:
        # unique composite keys: the fast unstable sort keeps input order within a voxel
        for a in range(m):
            keys[a] = keys[a] * m + a
        order = np.argsort(keys)
        for a in range(m):
            keys[a] = keys[a] // m
    else:
        order = np.argsort(keys, kind="mergesort")
    k = 0
    for b in range(m):
        if b == 0 or keys[order[b]] != keys[order[b - 1]]:
            k += 1
    pos = np.zeros((k, 3))
    osum = np.zeros((k, 3))
    w = np.zeros(k)
    ref = np.empty(3)
    v = -1
    for b in range(m):
        a = order[b]
        i = sel[a]
        if b == 0 or keys[a] != keys[order[b - 1]]:
            v += 1
            for r in range(3):
                ref[r] = normals[i, r]
        wi = weights[i]
        w[v] += wi
        sgn = 1.0
        if axial:
            if normals[i, 0] * ref[0] + normals[i, 1] * ref[1] + normals[i, 2] * ref[2] < 0.0:
                sgn = -1.0
        for r in range(3):
            pos[v, r] += wi * positions[i, r]
            osum[v, r] += wi * (sgn * normals[i, r])
    v = -1
    for b in range(m):
        a = order[b]
        if b == 0 or keys[a] != keys[order[b - 1]]:
            v += 1
            i = sel[a]
            for r in range(3):
                pos[v, r] /= w[v]
            nn = np.sqrt(osum[v, 0] ** 2 + osum[v, 1] ** 2 + osum[v, 2] ** 2)
            if nn < 1e-12:  # opposite normals cancelled: keep the first point's
                for r in range(3):
                    osum[v, r] = normals[i, r]
            else:
                for r in range(3):
                    osum[v, r] /= nn
    return pos, osum, w


@numba.njit(**JIT)
def _axis_gap(p, cell, k):
    """Distance along one axis from coordinate p to lattice cell k's interval."""
    a = k * cell
    b = (k + 1) * cell
    if p < a:
        return a - p
    if p > b:
        return p - b
    return 0.0


@numba.njit(**JIT)
def _cell_range(p, off, cell, support, n):
    i0 = np.int64(np.floor((p - support) / cell)) - off
    i1 = np.int64(np.floor((p + support) / cell)) - off
    return max(i0, 0), min(i1, n - 1)


@numba.njit(**JIT)
def _x_ranges(positions, offset, cell, support, nx):
    n = positions.shape[0]
    lo = np.empty(n, dtype=np.int64)
    hi = np.empty(n, dtype=np.int64)
    for j in range(n):
        lo[j], hi[j] = _cell_range(positions[j, 0], offset[0], cell, support, nx)
    return lo, hi


@numba.njit(inline="always", **JIT)
def _walk_plane(ix, positions, weights, xlo, xhi, offset, dims, cell, support, fill, counts,
                slot, items, bound, triangle, inv_two_h, g, table, mode):
    """The cell walk of both passes: every (kernel, cell) pair of plane ix (fixed x)
    whose distance is below ``support``, kernels in ascending order.

    The count pass (``fill`` False) adds one to ``counts[c]``. The fill pass
    writes kernel j at ``items[slot[c]]``, advances ``slot[c]`` and adds the
    kernel's bound to ``bound[c]`` (see :func:`fill_cell_items`); it reads
    ``weights`` and the kernel parameters, which the count pass ignores.
    """
    ny, nz = dims[1], dims[2]
    r2 = support * support
    for j in range(positions.shape[0]):
        if ix < xlo[j] or ix > xhi[j]:
            continue
        gx = _axis_gap(positions[j, 0], cell, offset[0] + ix)
        y0, y1 = _cell_range(positions[j, 1], offset[1], cell, support, ny)
        z0, z1 = _cell_range(positions[j, 2], offset[2], cell, support, nz)
        for iy in range(y0, y1 + 1):
            gy = _axis_gap(positions[j, 1], cell, offset[1] + iy)
            gxy = gx * gx + gy * gy
            if gxy >= r2:
                continue
            base = (ix * ny + iy) * nz
            for iz in range(z0, z1 + 1):
                gz = _axis_gap(positions[j, 2], cell, offset[2] + iz)
                d2 = gxy + gz * gz
                if d2 < r2:
                    c = base + iz
                    if not fill:
                        counts[c] += 1
                        continue
                    items[slot[c]] = j
                    slot[c] += 1
                    v = weights[j] * position_kernel_at(d2, triangle, inv_two_h, g, table)
                    if mode == MODE_MAX:
                        bound[c] = max(bound[c], v)
                    else:
                        bound[c] += v


@numba.njit(**JIT_PARALLEL)
def count_cell_items(positions, offset, dims, cell, support, counts):
    """counts[c] = number of kernels whose support meets cell c (counts (ncell,) int64, zeroed).

    A kernel at p meets a cell when the distance from p to the cell's box is
    below ``support`` (the kernels vanish at the support radius). Parallel
    over planes of cells (fixed x): each plane's cells are its own.
    """
    nx = dims[0]
    xlo, xhi = _x_ranges(positions, offset, cell, support, nx)
    unused_i = np.zeros(1, dtype=np.int64)
    unused_f = np.zeros(1)
    for ix in numba.prange(nx):
        _walk_plane(ix, positions, unused_f, xlo, xhi, offset, dims, cell, support, False,
                    counts, unused_i, unused_i, unused_f, True, 0.0, 0.0, unused_f, 0)
    return counts.sum()


@numba.njit(**JIT_PARALLEL)
def fill_cell_items(positions, weights, offset, dims, cell, support, h, position_kernel,
                    exp_table, mode, start, items, bound):
    """Write each cell's kernel list (ascending kernel index) and its density bound.

    ``start`` (ncell + 1,) int32 is the prefix sum of :func:`count_cell_items`;
    ``items`` (start[-1],) int32; ``bound`` (ncell,) zeroed; ``exp_table``
    fastexp's table. A kernel's bound in a cell is its weight times its
    position kernel at the cell's nearest point (the orientation kernel is at
    most 1); the cell's bound is their sum (mode 0) or their largest (mode 1).
    Parallel over planes of cells.
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    xlo, xhi = _x_ranges(positions, offset, cell, support, nx)
    slot = np.empty(nx * ny * nz, dtype=np.int64)  # each cell's next free slot
    for c in range(slot.shape[0]):
        slot[c] = start[c]
    unused = np.zeros(1, dtype=np.int64)
    triangle = position_kernel == POSITION_TRIANGLE
    inv_two_h = 0.5 / h
    g = -0.5 / (h * h)
    for ix in numba.prange(nx):
        _walk_plane(ix, positions, weights, xlo, xhi, offset, dims, cell, support, True,
                    unused, slot, items, bound, triangle, inv_two_h, g, exp_table, mode)


# -------------------------------------------------------------------- queries
@numba.njit(inline="always", **JIT)
def cell_index(si, x, y, z):
    """Cell of a point, or -1 outside the grid.

    The lattice cell ``floor(p / cell)`` comes from the point alone, so a point
    falls in the same cell of every index on the same lattice.
    """
    inv = 1.0 / si.cell
    ix = np.int64(np.floor(x * inv)) - si.offset[0]
    iy = np.int64(np.floor(y * inv)) - si.offset[1]
    iz = np.int64(np.floor(z * inv)) - si.offset[2]
    if (ix < 0 or iy < 0 or iz < 0 or ix >= si.dims[0] or iy >= si.dims[1]
            or iz >= si.dims[2]):
        return -1
    return (ix * si.dims[1] + iy) * si.dims[2] + iz


@numba.njit(inline="always", **JIT)
def density_in_cell(si, c, x, y, z, n0, n1, n2, mode):
    """Density at (x, y, z) with normal (n0, n1, n2) from cell c's list (c >= 0).

    mode 0: weighted sum of kernels; 1: the largest weighted kernel.
    """
    r2 = si.support * si.support
    inv_two_h = 0.5 / si.h
    kappa = si.kappa
    pos = si.positions
    nrm = si.normals
    w = si.weights
    items = si.items
    table = si.exp_table
    total = 0.0
    peak = 0.0
    b = si.start[c]
    e = si.start[c + 1]
    if mode != MODE_MAX and si.position_kernel == POSITION_TRIANGLE and not si.directed:
        # the common case, in its own loop: triangle kernel, axial normals, sum
        for k in range(b, e):
            j = items[k]
            ex = pos[j, 0] - x
            ey = pos[j, 1] - y
            ez = pos[j, 2] - z
            d2 = ex * ex + ey * ey + ez * ez
            if d2 < r2:
                dot = abs(nrm[j, 0] * n0 + nrm[j, 1] * n1 + nrm[j, 2] * n2)
                total += (w[j] * position_kernel_at(d2, True, inv_two_h, 0.0, table)
                          * fast_exp(kappa * (dot - 1.0), table))
        return total
    tri = si.position_kernel == POSITION_TRIANGLE
    g = -0.5 / (si.h * si.h)
    a = 0.0 if si.directed else 1.0
    for k in range(b, e):
        j = items[k]
        ex = pos[j, 0] - x
        ey = pos[j, 1] - y
        ez = pos[j, 2] - z
        d2 = ex * ex + ey * ey + ez * ez
        if d2 < r2:
            kp = position_kernel_at(d2, tri, inv_two_h, g, table)
            dot = nrm[j, 0] * n0 + nrm[j, 1] * n1 + nrm[j, 2] * n2
            dot = a * abs(dot) + (1.0 - a) * dot
            v = w[j] * kp * fast_exp(kappa * (dot - 1.0), table)
            total += v
            peak = max(peak, v)
    return peak if mode == MODE_MAX else total


@numba.njit(inline="always", **JIT)
def _seen_through(R, eye, lo, inv_bin, img, margin, x, y, z):
    """Whether the depth view saw through (x, y, z): the point lies in front of the
    sensor, inside the image, and nearer than the nearest surface seen in its bin
    by more than the margin (or in a bin where nothing was seen)."""
    qx = x - eye[0]
    qy = y - eye[1]
    qz = z - eye[2]
    cz = R[2, 0] * qx + R[2, 1] * qy + R[2, 2] * qz
    if cz <= 1e-9:
        return False
    inv = 1.0 / cz
    fu = ((R[0, 0] * qx + R[0, 1] * qy + R[0, 2] * qz) * inv - lo[0]) * inv_bin
    fv = ((R[1, 0] * qx + R[1, 1] * qy + R[1, 2] * qz) * inv - lo[1]) * inv_bin
    if not (fu >= 0.0 and fv >= 0.0 and fu < img.shape[0] and fv < img.shape[1]):
        return False
    near = img[np.int64(fu), np.int64(fv)] - margin  # truncation is floor here: fu >= 0
    return near > 0.0 and qx * qx + qy * qy + qz * qz < near * near


@numba.njit(**JIT)
def _free_weight(si, A, positions, weights):
    """Sum of weights[k] over the samples k that pose A puts in free space."""
    R = si.view_rot
    eye = si.view_eye
    lo = si.view_lo
    inv_bin = si.view_inv_bin
    img = si.view_range
    margin = si.view_margin
    total = 0.0
    for k in range(positions.shape[0]):
        px = positions[k, 0]
        py = positions[k, 1]
        pz = positions[k, 2]
        if _seen_through(R, eye, lo, inv_bin, img, margin,
                         A[0, 0] * px + A[0, 1] * py + A[0, 2] * pz + A[0, 3],
                         A[1, 0] * px + A[1, 1] * py + A[1, 2] * pz + A[1, 3],
                         A[2, 0] * px + A[2, 1] * py + A[2, 2] * pz + A[2, 3]):
            total += weights[k]
    return total


@numba.njit(**JIT_PARALLEL)
def free_space_fraction(si, T, positions, weights, out):
    """out[p] = sum_k weights[k] over samples k that T[p] puts in the view's free space."""
    for p in numba.prange(T.shape[0]):
        out[p] = _free_weight(si, T[p], positions, weights)


@numba.njit(**JIT_PARALLEL)
def evaluate(si, positions, normals, mode, out):
    """out[i] = density at positions[i] (Q, 3) with normals[i] (Q, 3); 0 outside the grid."""
    for i in numba.prange(positions.shape[0]):
        x = positions[i, 0]
        y = positions[i, 1]
        z = positions[i, 2]
        c = cell_index(si, x, y, z)
        out[i] = 0.0 if c < 0 else density_in_cell(si, c, x, y, z, normals[i, 0],
                                                   normals[i, 1], normals[i, 2], mode)


@numba.njit(**JIT)
def group_by_cell(si, positions):
    """The queries grouped by cell: (order (Q,), cells (G,), first (G + 1,)).

    ``order`` lists query indices cell by cell (a stable counting sort);
    group g holds ``order[first[g]:first[g + 1]]``, all in cell ``cells[g]``.
    Queries outside the grid are left out (``first[-1]`` <= Q).
    """
    n = positions.shape[0]
    ncell = si.start.shape[0] - 1
    cell = np.empty(n, dtype=np.int64)
    counts = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        c = cell_index(si, positions[i, 0], positions[i, 1], positions[i, 2])
        cell[i] = c
        if c >= 0:
            counts[c + 1] += 1
    groups = 0
    for c in range(ncell):
        if counts[c + 1] > 0:
            groups += 1
        counts[c + 1] += counts[c]
    cells = np.empty(groups, dtype=np.int64)
    first = np.empty(groups + 1, dtype=np.int64)
    g = 0
    for c in range(ncell):
        if counts[c + 1] > counts[c]:
            cells[g] = c
            first[g] = counts[c]
            g += 1
    first[groups] = counts[ncell]
    order = np.empty(counts[ncell], dtype=np.int64)
    for i in range(n):
        c = cell[i]
        if c >= 0:
            order[counts[c]] = i
            counts[c] += 1
    return order, cells, first


#: a group's kernel list is padded to a multiple of this with kernels that add 0,
#: so the vectorised loop over it needs no scalar remainder (4 lanes x 4 interleaved)
GROUP_PAD = 16


@numba.njit(inline="always", **JIT)
def _group_kernel(X, Y, Z, M0, M1, M2, W, k, x, y, z, n0, n1, n2, r2, inv_two_h, g2, kappa,
                  tri, a):
    """Weighted kernel k of a group's copied list at one query, without a branch: the
    triangle is 0 from 2h on, the Gaussian is cut at its support by a select.
    ``tri`` is constant in the callers' loops, which LLVM compiles once per value."""
    ex = X[k] - x
    ey = Y[k] - y
    ez = Z[k] - z
    d2 = ex * ex + ey * ey + ez * ez
    if tri:
        kp = max(0.0, 1.0 - np.sqrt(d2) * inv_two_h)
    else:
        kp = vexp(g2 * d2) if d2 < r2 else 0.0
    dot = M0[k] * n0 + M1[k] * n1 + M2[k] * n2
    dot = a * abs(dot) + (1.0 - a) * dot
    return W[k] * kp * vexp(kappa * (dot - 1.0))


@numba.njit(inline="always", **JIT)
def _group_density(L, X, Y, Z, M0, M1, M2, W, x, y, z, n0, n1, n2, r2, inv_two_h, g2, kappa,
                   tri, a, peak_mode):
    """Density at one query from a group's copied kernel list (length L): the sum, or
    the largest kernel (``peak_mode``). Each case is a loop of its own, so that each
    is a plain reduction LLVM vectorises."""
    total = 0.0
    if peak_mode:
        for k in range(L):
            total = max(total, _group_kernel(X, Y, Z, M0, M1, M2, W, k, x, y, z, n0, n1, n2,
                                             r2, inv_two_h, g2, kappa, tri, a))
    elif tri:
        for k in range(L):
            total += _group_kernel(X, Y, Z, M0, M1, M2, W, k, x, y, z, n0, n1, n2, r2,
                                   inv_two_h, g2, kappa, True, a)
    else:
        for k in range(L):
            total += _group_kernel(X, Y, Z, M0, M1, M2, W, k, x, y, z, n0, n1, n2, r2,
                                   inv_two_h, g2, kappa, False, a)
    return total


@numba.njit(inline="always", **JIT)
def _group_count(L, X, Y, Z, x, y, z, r2):
    """How many of a group's copied kernels (length L) reach the query (d^2 < r2)."""
    n = 0.0
    for k in range(L):
        ex = X[k] - x
        ey = Y[k] - y
        ez = Z[k] - z
        n += 1.0 if ex * ex + ey * ey + ez * ez < r2 else 0.0
    return n


@numba.njit(**JIT_PARALLEL)
def evaluate_grouped(si, positions, normals, order, cells, first, mode, out, count):
    """out[q] = density at positions[q] with normals[q] for the queries of
    :func:`group_by_cell`; the others are not written. Returns the (query,
    kernel) pairs within support (d^2 < support^2) when ``count``,
    else -1.

    A group's queries share their cell's kernel list: it is copied once per
    group into contiguous arrays (padded by :data:`GROUP_PAD` with kernels of
    weight 0 out of reach), and each query sums over them in a loop without
    branches, which LLVM vectorises (:func:`graspmatch.native.fastexp.vexp`
    for exp). Parallel over groups.
    """
    r2 = si.support * si.support
    inv_two_h = 0.5 / si.h
    g2 = -0.5 / (si.h * si.h)
    kappa = si.kappa
    tri = si.position_kernel == POSITION_TRIANGLE
    a = 0.0 if si.directed else 1.0
    peak_mode = mode == MODE_MAX
    pos = si.positions
    nrm = si.normals
    w = si.weights
    items = si.items
    far = 4.0 * si.support + 1.0
    in_support = np.zeros(cells.shape[0], dtype=np.int64)
    for g in numba.prange(cells.shape[0]):
        b = first[g]
        e = first[g + 1]
        c = cells[g]
        k0 = si.start[c]
        n_items = si.start[c + 1] - k0
        L = (n_items + GROUP_PAD - 1) // GROUP_PAD * GROUP_PAD
        buf = np.empty((7, L))
        X = buf[0]
        Y = buf[1]
        Z = buf[2]
        M0 = buf[3]
        M1 = buf[4]
        M2 = buf[5]
        W = buf[6]
        for k in range(n_items):
            j = items[k0 + k]
            X[k] = pos[j, 0]
            Y[k] = pos[j, 1]
            Z[k] = pos[j, 2]
            M0[k] = nrm[j, 0]
            M1[k] = nrm[j, 1]
            M2[k] = nrm[j, 2]
            W[k] = w[j]
        x0 = positions[order[b], 0] + far  # the padding: far from every query of the cell
        for k in range(n_items, L):
            X[k] = x0
            Y[k] = 0.0
            Z[k] = 0.0
            M0[k] = 1.0
            M1[k] = 0.0
            M2[k] = 0.0
            W[k] = 0.0
        for t in range(b, e):
            i = order[t]
            out[i] = _group_density(L, X, Y, Z, M0, M1, M2, W, positions[i, 0],
                                    positions[i, 1], positions[i, 2], normals[i, 0],
                                    normals[i, 1], normals[i, 2], r2, inv_two_h, g2, kappa,
                                    tri, a, peak_mode)
        if count:
            n = 0.0
            for t in range(b, e):
                i = order[t]
                n += _group_count(L, X, Y, Z, positions[i, 0], positions[i, 1],
                                  positions[i, 2], r2)
            in_support[g] = int(n)
    return in_support.sum() if count else -1


@numba.njit(**JIT_PARALLEL)
def transform_samples(T, positions, normals, out_positions, out_normals):
    """Row p * M + m of the outputs: sample m (positions, normals (M, 3)) moved by
    pose T[p] (P, 4, 4), its normal rotated; the queries of P poses' correlation."""
    m = positions.shape[0]
    for p in numba.prange(T.shape[0]):
        R = T[p]
        for k in range(m):
            i = p * m + k
            x = positions[k, 0]
            y = positions[k, 1]
            z = positions[k, 2]
            out_positions[i, 0] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + R[0, 3]
            out_positions[i, 1] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + R[1, 3]
            out_positions[i, 2] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + R[2, 3]
            x = normals[k, 0]
            y = normals[k, 1]
            z = normals[k, 2]
            out_normals[i, 0] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
            out_normals[i, 1] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
            out_normals[i, 2] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z


@numba.njit(**JIT)
def _pose_score(si, T, positions, normals, weights, mode):
    total = 0.0
    for k in range(positions.shape[0]):
        px = positions[k, 0]
        py = positions[k, 1]
        pz = positions[k, 2]
        x = T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3]
        y = T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3]
        z = T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3]
        c = cell_index(si, x, y, z)
        if c < 0:
            continue
        qx = normals[k, 0]
        qy = normals[k, 1]
        qz = normals[k, 2]
        n0 = T[0, 0] * qx + T[0, 1] * qy + T[0, 2] * qz
        n1 = T[1, 0] * qx + T[1, 1] * qy + T[1, 2] * qz
        n2 = T[2, 0] * qx + T[2, 1] * qy + T[2, 2] * qz
        total += weights[k] * density_in_cell(si, c, x, y, z, n0, n1, n2, mode)
    if si.view_penalty != 0.0:  # a loop of its own: faster than fused here
        total -= si.view_penalty * _free_weight(si, T, positions, weights)
    return total


@numba.njit(**JIT_PARALLEL)
def score_poses(si, T, positions, normals, weights, mode, out):
    """out[p] = sum_k weights[k] * (density - free-space cost) at T[p] applied to sample k.

    T (P, 4, 4); positions, normals (M, 3), template frame; weights (M,).
    """
    for p in numba.prange(T.shape[0]):
        out[p] = _pose_score(si, T[p], positions, normals, weights, mode)


@numba.njit(**JIT)
def keeps_above(si, T):
    """Whether pose T keeps every point of ``si.keep_points`` above ``si.keep_plane``."""
    P = si.keep_points
    if P.shape[0] == 0:
        return True
    pl = si.keep_plane
    # the plane's normal in the template frame, and the offset with T's translation
    a = pl[0] * T[0, 0] + pl[1] * T[1, 0] + pl[2] * T[2, 0]
    b = pl[0] * T[0, 1] + pl[1] * T[1, 1] + pl[2] * T[2, 1]
    c = pl[0] * T[0, 2] + pl[1] * T[1, 2] + pl[2] * T[2, 2]
    d = pl[3] + pl[0] * T[0, 3] + pl[1] * T[1, 3] + pl[2] * T[2, 3]
    for k in range(P.shape[0]):
        if a * P[k, 0] + b * P[k, 1] + c * P[k, 2] + d < 0.0:
            return False
    return True


@numba.njit(**JIT)
def _pose_bound(si, T, positions, bound):
    total = 0.0
    for k in range(positions.shape[0]):
        px = positions[k, 0]
        py = positions[k, 1]
        pz = positions[k, 2]
        c = cell_index(si, T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3],
                       T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3],
                       T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3])
        if c >= 0:
            total += bound[c]
    return total


@numba.njit(**JIT_PARALLEL)
def bound_poses(si, T, positions, mode, use_part, box_t_centre, box_t_rot, box_t_half,
                box_p_centre, box_p_rot, box_p_half, out):
    """out[p] = an upper bound of sum_k density at T[p] applied to sample k (unweighted;
    free-space costs only lower the sum).

    -1 where ``use_part`` and the template box moved by T[p] misses the part box,
    or where T[p] puts a keep point below the keep plane (:func:`keeps_above`).
    """
    bound = si.bound
    for p in numba.prange(T.shape[0]):
        if (use_part and not moved_box_intersects(box_t_centre, box_t_rot, box_t_half, T[p],
                                                  box_p_centre, box_p_rot, box_p_half)) \
                or not keeps_above(si, T[p]):
            out[p] = -1.0
        else:
            out[p] = _pose_bound(si, T[p], positions, bound)


@numba.njit(**JIT_PARALLEL)
def score_some(si, T, order, positions, normals, mode, out):
    """out[order[a]] = the unweighted sum over the M samples of the density (less the
    free-space cost) at T[order[a]]."""
    w = np.ones(positions.shape[0])
    for a in numba.prange(order.shape[0]):
        p = order[a]
        out[p] = _pose_score(si, T[p], positions, normals, w, mode)


# ---------------------------------------------------------------- proposals
@numba.njit(**JIT)
def frame_of_normal(n, sign, F):
    """A rotation F (3, 3) whose third column is sign * n (n unit, (3,))."""
    zx = sign * n[0]
    zy = sign * n[1]
    zz = sign * n[2]
    # helper axis: the world axis least aligned with z
    if abs(zx) < 0.9:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = 0.0, 1.0, 0.0
    xx = zy * az - zz * ay
    xy = zz * ax - zx * az
    xz = zx * ay - zy * ax
    nrm = np.sqrt(xx * xx + xy * xy + xz * xz)
    xx /= nrm
    xy /= nrm
    xz /= nrm
    F[0, 0] = xx
    F[1, 0] = xy
    F[2, 0] = xz
    F[0, 1] = zy * xz - zz * xy
    F[1, 1] = zz * xx - zx * xz
    F[2, 1] = zx * xy - zy * xx
    F[0, 2] = zx
    F[1, 2] = zy
    F[2, 2] = zz


@numba.njit(**JIT_PARALLEL)
def pair_proposals(t_pos, t_nrm, s_pos, s_nrm, t_index, s_index, flip, spin, out):
    """Poses that put template point t_index[p] on scene point s_index[p].

    The template normal (times flip[p], +-1) is turned onto the scene normal,
    then the template is spun by spin[p] radians about that normal:
    ``R = F_s Rz(spin) F_t^T``, ``t = p_s - R p_t``. Writes out (P, 4, 4).
    """
    n = t_index.shape[0]
    for p in numba.prange(n):
        Ft = np.empty((3, 3))
        Fs = np.empty((3, 3))
        i = t_index[p]
        j = s_index[p]
        frame_of_normal(t_nrm[i], flip[p], Ft)
        frame_of_normal(s_nrm[j], 1.0, Fs)
        c = np.cos(spin[p])
        s = np.sin(spin[p])
        # M = Fs Rz
        M = np.empty((3, 3))
        for r in range(3):
            M[r, 0] = Fs[r, 0] * c + Fs[r, 1] * s
            M[r, 1] = -Fs[r, 0] * s + Fs[r, 1] * c
            M[r, 2] = Fs[r, 2]
        T = out[p]
        for r in range(3):
            for k in range(3):
                T[r, k] = M[r, 0] * Ft[k, 0] + M[r, 1] * Ft[k, 1] + M[r, 2] * Ft[k, 2]
        for r in range(3):
            T[r, 3] = s_pos[j, r] - (T[r, 0] * t_pos[i, 0] + T[r, 1] * t_pos[i, 1]
                                     + T[r, 2] * t_pos[i, 2])
            T[3, r] = 0.0
        T[3, 3] = 1.0


@numba.njit(**JIT)
def pair_features(pos, nrm, a, b, q_dist, n_bins, keys, dist):
    """Quantised features of the oriented point pairs (a[i], b[i]).

    keys[i] combines the distance bin (``dist / q_dist``) with ``n_bins`` bins
    of each of |cos| between either normal and the joining line and between
    the normals; dist[i] is the distance (metres).
    """
    for i in range(a.shape[0]):
        p = a[i]
        q = b[i]
        dx = pos[q, 0] - pos[p, 0]
        dy = pos[q, 1] - pos[p, 1]
        dz = pos[q, 2] - pos[p, 2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        inv = 1.0 / max(d, 1e-12)
        ux = dx * inv
        uy = dy * inv
        uz = dz * inv
        c1 = abs(nrm[p, 0] * ux + nrm[p, 1] * uy + nrm[p, 2] * uz)
        c2 = abs(nrm[q, 0] * ux + nrm[q, 1] * uy + nrm[q, 2] * uz)
        c3 = abs(nrm[p, 0] * nrm[q, 0] + nrm[p, 1] * nrm[q, 1] + nrm[p, 2] * nrm[q, 2])
        k1 = min(np.int64(c1 * n_bins), n_bins - 1)
        k2 = min(np.int64(c2 * n_bins), n_bins - 1)
        k3 = min(np.int64(c3 * n_bins), n_bins - 1)
        kd = np.int64(d / q_dist)
        keys[i] = ((kd * n_bins + k1) * n_bins + k2) * n_bins + k3
        dist[i] = d


@numba.njit(**JIT)
def match_pairs(t_pos, t_nrm, ta, tb, s_pos, s_nrm, sj, cand, u, d_lo, d_hi, q_dist, n_bins,
                t_a, t_b, s_b, ok):
    """Template point pairs with the features of scene point pairs, for two-point proposals.

    The template pairs (ta[i], tb[i]) whose distance is within [d_lo, d_hi]
    form a table sorted by feature key (:func:`pair_features`). Scene point
    sj[p] is paired with the first of its candidates cand[p] (C,) at a
    fitting distance, and with the table entry at fraction u[p] (in [0, 1))
    of the entries sharing that pair's key. Writes (t_a[p], t_b[p], s_b[p]);
    ok[p] is False where no candidate fits or no table entry matches.
    """
    m = ta.shape[0]
    keys = np.empty(m, dtype=np.int64)
    dist = np.empty(m)
    pair_features(t_pos, t_nrm, ta, tb, q_dist, n_bins, keys, dist)
    n_keep = 0
    for i in range(m):
        if dist[i] >= d_lo and dist[i] <= d_hi:
            n_keep += 1
    kk = np.empty(n_keep, dtype=np.int64)
    ka = np.empty(n_keep, dtype=np.int64)
    kb = np.empty(n_keep, dtype=np.int64)
    j = 0
    for i in range(m):
        if dist[i] >= d_lo and dist[i] <= d_hi:
            kk[j] = keys[i]
            ka[j] = ta[i]
            kb[j] = tb[i]
            j += 1
    order = np.argsort(kk, kind="mergesort")
    kk = kk[order]
    ka = ka[order]
    kb = kb[order]
    one_a = np.empty(1, dtype=np.int64)
    one_b = np.empty(1, dtype=np.int64)
    one_k = np.empty(1, dtype=np.int64)
    one_d = np.empty(1)
    for p in range(sj.shape[0]):
        ok[p] = False
        t_a[p] = 0
        t_b[p] = 0
        s_b[p] = sj[p]
        a = sj[p]
        for c in range(cand.shape[1]):
            b = cand[p, c]
            dx = s_pos[b, 0] - s_pos[a, 0]
            dy = s_pos[b, 1] - s_pos[a, 1]
            dz = s_pos[b, 2] - s_pos[a, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d >= d_lo and d <= d_hi:
                s_b[p] = b
                ok[p] = True
                break
        if not ok[p] or n_keep == 0:
            ok[p] = False
            continue
        one_a[0] = a
        one_b[0] = s_b[p]
        pair_features(s_pos, s_nrm, one_a, one_b, q_dist, n_bins, one_k, one_d)
        lo = np.searchsorted(kk, one_k[0], side="left")
        hi = np.searchsorted(kk, one_k[0], side="right")
        if hi <= lo:
            ok[p] = False
            continue
        pick = min(lo + np.int64(u[p] * (hi - lo)), hi - 1)
        t_a[p] = ka[pick]
        t_b[p] = kb[pick]


@numba.njit(**JIT)
def _pair_frame(p1, n1, p2, F):
    """Frame (3, 3) of an oriented point pair: x along p2 - p1, y the part of n1
    orthogonal to it (n1's sign chosen so that n1 . (p2 - p1) >= 0). Returns False
    when n1 is (nearly) parallel to p2 - p1."""
    dx = p2[0] - p1[0]
    dy = p2[1] - p1[1]
    dz = p2[2] - p1[2]
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    if nd < 1e-12:
        return False
    dx /= nd
    dy /= nd
    dz /= nd
    c = n1[0] * dx + n1[1] * dy + n1[2] * dz
    s = 1.0 if c >= 0.0 else -1.0
    yx = s * n1[0] - s * c * dx
    yy = s * n1[1] - s * c * dy
    yz = s * n1[2] - s * c * dz
    ny = np.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 0.2:
        return False
    yx /= ny
    yy /= ny
    yz /= ny
    F[0, 0] = dx
    F[1, 0] = dy
    F[2, 0] = dz
    F[0, 1] = yx
    F[1, 1] = yy
    F[2, 1] = yz
    F[0, 2] = dy * yz - dz * yy
    F[1, 2] = dz * yx - dx * yz
    F[2, 2] = dx * yy - dy * yx
    return True


@numba.njit(**JIT_PARALLEL)
def pair2_proposals(t_pos, t_nrm, s_pos, s_nrm, t_a, t_b, s_a, s_b, out, ok):
    """Poses that put the template pair (t_a[p], t_b[p]) on the scene pair (s_a[p], s_b[p]).

    Each pair defines a frame (see ``_pair_frame``); ``R = F_s F_t^T`` and
    ``t = p_s - R p_t`` at the first point. ok[p] is False where a frame is
    degenerate (out[p] is then the identity).
    """
    n = t_a.shape[0]
    for p in numba.prange(n):
        Ft = np.empty((3, 3))
        Fs = np.empty((3, 3))
        T = out[p]
        good = (_pair_frame(t_pos[t_a[p]], t_nrm[t_a[p]], t_pos[t_b[p]], Ft)
                and _pair_frame(s_pos[s_a[p]], s_nrm[s_a[p]], s_pos[s_b[p]], Fs))
        ok[p] = good
        for r in range(4):
            for k in range(4):
                T[r, k] = 1.0 if r == k else 0.0
        if not good:
            continue
        i = t_a[p]
        j = s_a[p]
        for r in range(3):
            for k in range(3):
                T[r, k] = Fs[r, 0] * Ft[k, 0] + Fs[r, 1] * Ft[k, 1] + Fs[r, 2] * Ft[k, 2]
        for r in range(3):
            T[r, 3] = s_pos[j, r] - (T[r, 0] * t_pos[i, 0] + T[r, 1] * t_pos[i, 1]
                                     + T[r, 2] * t_pos[i, 2])


# ------------------------------------------------------------- refinement
@numba.njit(**JIT)
def _rotvec_matrix(wx, wy, wz, R):
    th = np.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-12:
        R[0, 0] = 1.0
        R[0, 1] = -wz
        R[0, 2] = wy
        R[1, 0] = wz
        R[1, 1] = 1.0
        R[1, 2] = -wx
        R[2, 0] = -wy
        R[2, 1] = wx
        R[2, 2] = 1.0
        return
    kx = wx / th
    ky = wy / th
    kz = wz / th
    c = np.cos(th)
    s = np.sin(th)
    v = 1.0 - c
    R[0, 0] = c + kx * kx * v
    R[0, 1] = kx * ky * v - kz * s
    R[0, 2] = kx * kz * v + ky * s
    R[1, 0] = ky * kx * v + kz * s
    R[1, 1] = c + ky * ky * v
    R[1, 2] = ky * kz * v - kx * s
    R[2, 0] = kz * kx * v - ky * s
    R[2, 1] = kz * ky * v + kx * s
    R[2, 2] = c + kz * kz * v


@numba.njit(**JIT)
def perturb(T, pivot, dt, dw, out):
    """out = a rotation by rotation vector dw about the moved pivot, then a shift dt.

    pivot is a point of the template frame (3,), dt and dw are (3,).
    """
    D = np.empty((3, 3))
    _rotvec_matrix(dw[0], dw[1], dw[2], D)
    c = np.empty(3)
    for r in range(3):
        c[r] = T[r, 0] * pivot[0] + T[r, 1] * pivot[1] + T[r, 2] * pivot[2] + T[r, 3]
    for r in range(3):
        for k in range(3):
            out[r, k] = D[r, 0] * T[0, k] + D[r, 1] * T[1, k] + D[r, 2] * T[2, k]
        # new t = D (t - c) + c + dt
        out[r, 3] = (D[r, 0] * (T[0, 3] - c[0]) + D[r, 1] * (T[1, 3] - c[1])
                     + D[r, 2] * (T[2, 3] - c[2]) + c[r] + dt[r])
        out[3, r] = 0.0
    out[3, 3] = 1.0


@numba.njit(**JIT)
def reorthonormalise(T):
    """Gram-Schmidt on the rotation columns of T (keeps long chains rigid)."""
    for k in range(3):
        for m in range(k):
            d = T[0, k] * T[0, m] + T[1, k] * T[1, m] + T[2, k] * T[2, m]
            for r in range(3):
                T[r, k] -= d * T[r, m]
        nrm = np.sqrt(T[0, k] * T[0, k] + T[1, k] * T[1, k] + T[2, k] * T[2, k])
        for r in range(3):
            T[r, k] /= nrm


@numba.njit(**JIT)
def _move_score(si, T, positions, normals, mode, bound, need, cells, costs, rest):
    """Sum over samples of the density less the free-space cost at T, or REJECTED as soon
    as it provably stays <= need.

    A first pass finds each sample's cell and free-space cost (no kernel is
    read); ``rest`` then bounds what the samples from k on can still add
    (their cell bounds less their costs), so a pose mostly in free space is
    dropped before any density is evaluated. ``cells`` (M,) int64, ``costs``
    (M,) and ``rest`` (M + 1,) are scratch. Returns (sum or REJECTED, rejected early).
    """
    m = positions.shape[0]
    R = si.view_rot
    eye = si.view_eye
    lo = si.view_lo
    inv_bin = si.view_inv_bin
    img = si.view_range
    margin = si.view_margin
    penalty = si.view_penalty
    for k in range(m):
        px = positions[k, 0]
        py = positions[k, 1]
        pz = positions[k, 2]
        x = T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3]
        y = T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3]
        z = T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3]
        cells[k] = cell_index(si, x, y, z)
        costs[k] = (penalty if penalty != 0.0
                    and _seen_through(R, eye, lo, inv_bin, img, margin, x, y, z) else 0.0)
    rest[m] = 0.0
    for k in range(m - 1, -1, -1):
        rest[k] = rest[k + 1] + (bound[cells[k]] if cells[k] >= 0 else 0.0) - costs[k]
    if rest[0] <= need:
        return REJECTED, True
    total = 0.0
    for k in range(m):
        c = cells[k]
        total -= costs[k]
        if c >= 0:
            px = positions[k, 0]
            py = positions[k, 1]
            pz = positions[k, 2]
            qx = normals[k, 0]
            qy = normals[k, 1]
            qz = normals[k, 2]
            total += density_in_cell(
                si, c,
                T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3],
                T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3],
                T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3],
                T[0, 0] * qx + T[0, 1] * qy + T[0, 2] * qz,
                T[1, 0] * qx + T[1, 1] * qy + T[1, 2] * qz,
                T[2, 0] * qx + T[2, 1] * qy + T[2, 2] * qz, mode)
        if total + rest[k + 1] <= need:
            return REJECTED, k < m - 1
    return total, False


@numba.njit(**JIT_PARALLEL)
def refine_chains(si, T_start, score_start, positions, normals, pivot, noise, log_u, step_t,
                  step_r, temperature, norm, mode, use_part, box_t_centre, box_t_rot,
                  box_t_half, box_p_centre, box_p_rot, box_p_half, T_best, score_best,
                  n_accept, n_early):
    """Annealed Metropolis-Hastings, one chain per starting pose, all on the same samples.

    Parameters (C chains, S steps, M samples)
    ----------
    T_start : (C, 4, 4) starting poses.
    score_start : (C,) their unweighted sample sums when known, or any
        negative value to have them scored here.
    positions, normals : (M, 3) the template samples every chain scores on.
    pivot : (3,) template-frame point the rotation steps turn about.
    noise : (C, S, 6) standard normals (translation, rotation vector).
    log_u : (C, S) logs of uniform draws for the acceptance test.
    step_t, step_r, temperature : (S,) the schedule: step sizes (metres,
        radians) and the temperature of the normalised score.
    norm : the score divisor (mean density at a perfect fit).
    use_part : whether a move must keep the template box meeting the part box (a move
        must also keep the index's keep points above its keep plane).

    A move is accepted when ``score' > score + temperature * log u`` (the MH
    test). That threshold is known before scoring, so a move is dropped as
    soon as its partial sum plus the cell bounds of the remaining samples
    cannot reach it (exact: the same moves are accepted as without it).
    Writes the best pose seen per chain into T_best, its normalised score
    into score_best, accepted moves into n_accept and early-rejected moves
    into n_early.
    """
    n_chain = T_start.shape[0]
    m = positions.shape[0]
    n_steps = noise.shape[1]
    bound = si.bound
    w = np.ones(m)
    scale = 1.0 / (m * norm)
    for c in numba.prange(n_chain):
        cells = np.empty(m, dtype=np.int64)
        costs = np.empty(m)
        rest = np.empty(m + 1)
        T = T_start[c].copy()
        Tn = np.empty((4, 4))
        dt = np.empty(3)
        dw = np.empty(3)
        s0 = score_start[c]
        if s0 < 0.0:
            s0 = _pose_score(si, T, positions, normals, w, mode)
        cur = s0 * scale
        best = cur
        T_best[c] = T
        acc = 0
        early = 0
        for st in range(n_steps):
            for r in range(3):
                dt[r] = noise[c, st, r] * step_t[st]
                dw[r] = noise[c, st, 3 + r] * step_r[st]
            perturb(T, pivot, dt, dw, Tn)
            if use_part and not moved_box_intersects(box_t_centre, box_t_rot, box_t_half, Tn,
                                                     box_p_centre, box_p_rot, box_p_half):
                continue
            if not keeps_above(si, Tn):
                continue
            need = (cur + temperature[st] * log_u[c, st]) / scale  # raw sum to beat
            total, dropped = _move_score(si, Tn, positions, normals, mode, bound, need, cells,
                                         costs, rest)
            if dropped:
                early += 1
            if total > need:
                T[:, :] = Tn
                cur = total * scale
                acc += 1
                if cur > best:
                    best = cur
                    T_best[c] = T
        reorthonormalise(T_best[c])
        score_best[c] = best
        n_accept[c] = acc
        n_early[c] = early


@numba.njit(**JIT)
def select_distinct(T_sorted, pivot, d_max, cos_max, k, out):
    """Greedy non-maximum suppression over poses sorted best first.

    Keeps a pose unless an already kept one moves the template-frame point
    ``pivot`` (3,) less than d_max metres away and turns by an angle whose
    cosine exceeds cos_max. Writes the kept indices (at most k) into out and
    returns how many.
    """
    n = T_sorted.shape[0]
    c = np.empty((n, 3))
    for i in range(n):
        for r in range(3):
            c[i, r] = (T_sorted[i, r, 0] * pivot[0] + T_sorted[i, r, 1] * pivot[1]
                       + T_sorted[i, r, 2] * pivot[2] + T_sorted[i, r, 3])
    d2max = d_max * d_max
    kept = 0
    for i in range(n):
        dup = False
        for a in range(kept):
            j = out[a]
            dx = c[i, 0] - c[j, 0]
            dy = c[i, 1] - c[j, 1]
            dz = c[i, 2] - c[j, 2]
            if dx * dx + dy * dy + dz * dz < d2max:
                tr = 0.0
                for r in range(3):
                    for s in range(3):
                        tr += T_sorted[i, r, s] * T_sorted[j, r, s]
                if (tr - 1.0) * 0.5 > cos_max:
                    dup = True
                    break
        if not dup:
            out[kept] = i
            kept += 1
            if kept == k:
                break
    return kept

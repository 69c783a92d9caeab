"""Grids over point positions, with cells of the kernel's support radius.

Every point within the support of a query lies in the 27 cells around the
query's cell. Two layouts:

- dense: cells numbered ``(ix * ny + iy) * nz + iz`` over the cloud's bounding
  box, points sorted by cell, ``start`` a prefix sum. The three cells of a
  z-column neighbourhood are then one contiguous run, so a query reads 9
  ranges and makes no lookups. Used when the box has few enough cells.
- hashed: occupied cells in an open-addressing hash table (linear probing),
  memory proportional to the number of points whatever the cloud's extent.
"""

import numba
import numpy as np

from ._flags import JIT

_P1 = np.int64(73856093)
_P2 = np.int64(19349663)
_P3 = np.int64(83492791)


@numba.njit(**JIT)
def cell_of(x, y, z, inv_cell):
    """Integer cell coordinates of a point (floor division by the cell side)."""
    return (np.int64(np.floor(x * inv_cell)), np.int64(np.floor(y * inv_cell)),
            np.int64(np.floor(z * inv_cell)))


@numba.njit(**JIT)
def slot_hash(ix, iy, iz, mask):
    return ((ix * _P1) ^ (iy * _P2) ^ (iz * _P3)) & mask


@numba.njit(**JIT)
def find_cell(keys, count, mask, ix, iy, iz):
    """Slot of cell (ix, iy, iz) in the table, or -1 when the cell is empty."""
    s = slot_hash(ix, iy, iz, mask)
    while True:
        c = count[s]
        if c < 0:
            return -1
        if keys[s, 0] == ix and keys[s, 1] == iy and keys[s, 2] == iz:
            return s
        s = (s + 1) & mask


@numba.njit(**JIT)
def build_grid(positions, cell):
    """Hash every point into its cell.

    Parameters
    ----------
    positions : (N, 3) float64, finite
    cell : float, the cell side (same unit as positions)

    Returns
    -------
    order : (N,) int64, the point order that makes each cell contiguous
    keys : (T, 3) int64, cell coordinates per table slot
    start : (T,) int64, first index (in ``order``) of each slot's points
    count : (T,) int64, points per slot; -1 marks an empty slot
    mask : int64, T - 1 (T is a power of two, at least twice the points)
    """
    n = positions.shape[0]
    size = 16
    while size < 2 * n:
        size *= 2
    mask = np.int64(size - 1)
    keys = np.zeros((size, 3), dtype=np.int64)
    count = np.full(size, -1, dtype=np.int64)
    slot_of = np.empty(n, dtype=np.int64)
    inv = 1.0 / cell
    for i in range(n):
        ix, iy, iz = cell_of(positions[i, 0], positions[i, 1], positions[i, 2], inv)
        s = slot_hash(ix, iy, iz, mask)
        while True:
            if count[s] < 0:
                keys[s, 0] = ix
                keys[s, 1] = iy
                keys[s, 2] = iz
                count[s] = 1
                break
            if keys[s, 0] == ix and keys[s, 1] == iy and keys[s, 2] == iz:
                count[s] += 1
                break
            s = (s + 1) & mask
        slot_of[i] = s
    start = np.zeros(size, dtype=np.int64)
    total = 0
    for s in range(size):
        start[s] = total
        if count[s] > 0:
            total += count[s]
    fill = start.copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        s = slot_of[i]
        order[fill[s]] = i
        fill[s] += 1
    return order, keys, start, count, mask


@numba.njit(**JIT)
def build_dense_grid(positions, cell, origin, dims):
    """Counting sort of points into a dense grid.

    Parameters
    ----------
    positions : (N, 3) float64, inside the box [origin, origin + dims * cell)
    cell : float
    origin : (3,) float64
    dims : (3,) int64, cells per axis

    Returns
    -------
    order : (N,) int64, the point order that makes each cell contiguous
    start : (nx * ny * nz + 1,) int64, first index of each cell's points
    """
    n = positions.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    ncell = nx * ny * nz
    inv = 1.0 / cell
    cid = np.empty(n, dtype=np.int64)
    start = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        ix = min(max(np.int64((positions[i, 0] - origin[0]) * inv), 0), nx - 1)
        iy = min(max(np.int64((positions[i, 1] - origin[1]) * inv), 0), ny - 1)
        iz = min(max(np.int64((positions[i, 2] - origin[2]) * inv), 0), nz - 1)
        c = (ix * ny + iy) * nz + iz
        cid[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cid[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, start

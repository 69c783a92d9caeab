"""The compiled core of the hand's collision checks: placing the links, bounding
them against the occupied voxels, freeing the target's voxels in the closing
region, and pairing links with single voxels.

Kernels trust their inputs (contiguous float64 / int64 / bool arrays of the
documented shapes, rigid transforms); ``graspmatch.robots.collision`` checks and
allocates. Each has a numpy twin in tests/naive.py.
"""

import numba
import numpy as np

from ._flags import JIT
from .obb import boxes_overlap_in_frame, moved_box_intersects

#: the lowest plane distance of a link with no hull vertex tested (finite: the
#: kernels compile with fastmath, which assumes no inf)
NO_PLANE = 1e300

#: the largest AABB (in cells) whose occupied cells are tested one by one
MAX_SCAN_CELLS = 1 << 14


@numba.njit(inline="always", **JIT)
def voxel_meets_box(T, c, hb, hw, cx, cy, cz, hv):
    """Does the axis-aligned cube (centre cx, cy, cz, half edge hv) meet an oriented box?

    The box: axes the columns of T[:3, :3], centre c (3,), half extents hb (3,),
    world half extents hw (3,). The world AABBs are compared first, then the
    separating axes (:func:`graspmatch.native.obb.boxes_overlap_in_frame`, in
    the cube's frame). Touching counts as meeting.
    """
    t = (c[0] - cx, c[1] - cy, c[2] - cz)
    if abs(t[0]) > hv + hw[0] or abs(t[1]) > hv + hw[1] or abs(t[2]) > hv + hw[2]:
        return False
    return boxes_overlap_in_frame(T, t, (hv, hv, hv), hb)


@numba.njit(**JIT)
def prefilter(T_world_wrist, T_wrist_links, center, half, table, occupancy, origin, factor, shape,
               resolution, vertices, vertex_link, plane, skip_plane, is_box, T_world_links, lo, hi,
               counts, exact, plane_min):
    """Place the links, bound them and find those near an occupied voxel.

    Trusts its inputs: T_world_wrist (4, 4); T_wrist_links (L, 4, 4); center, half
    (L, 3) link-frame AABBs; table the summed-volume table with cell ``factor``
    voxels, ``origin`` (3,) and ``shape`` (3,) in cells; occupancy the dense
    cell grid when factor is 1; vertices (Nv, 3) hull vertices in their link
    frames with vertex_link (Nv,); plane (4,) = normal, offset (all zeros when
    there is no plane); skip_plane, is_box (L,) bool (is_box: the hull is its
    link-frame AABB). Writes T_world_links (L, 4, 4), lo, hi (L, 3); counts (L,):
    occupied voxels in the link's AABB, or, when the cells were scanned, 1 if
    one meets the link's oriented box and 0 if none does; exact (L,): the scan
    found a voxel meeting a link that is its box, a collision; plane_min (L,),
    the lowest signed distance of each link's hull to the plane. Returns how
    many links have counts > 0.
    """
    L = T_wrist_links.shape[0]
    touching = 0
    cw = np.empty(3)
    hw = np.empty(3)
    for i in range(L):
        for r in range(4):
            for c in range(4):
                acc = 0.0
                for k in range(4):
                    acc += T_world_wrist[r, k] * T_wrist_links[i, k, c]
                T_world_links[i, r, c] = acc
        for r in range(3):
            cw[r] = T_world_links[i, r, 3]
            hw[r] = 0.0
            for k in range(3):
                cw[r] += T_world_links[i, r, k] * center[i, k]
                hw[r] += abs(T_world_links[i, r, k]) * half[i, k]
            lo[i, r] = cw[r] - hw[r]
            hi[i, r] = cw[r] + hw[r]
        i0 = np.empty(3, dtype=np.int64)
        i1 = np.empty(3, dtype=np.int64)
        for r in range(3):
            a = (np.int64(np.floor(lo[i, r] / resolution)) - origin[r]) // factor
            b = (np.int64(np.floor(hi[i, r] / resolution)) - origin[r]) // factor + 1
            a = min(max(a, 0), shape[r])
            b = min(max(b, a), shape[r])
            i0[r] = a
            i1[r] = b
        x0, y0, z0 = i0[0], i0[1], i0[2]
        x1, y1, z1 = i1[0], i1[1], i1[2]
        counts[i] = (table[x1, y1, z1] - table[x0, y1, z1] - table[x1, y0, z1]
                     - table[x1, y1, z0] + table[x0, y0, z1] + table[x0, y1, z0]
                     + table[x1, y0, z0] - table[x0, y0, z0])
        exact[i] = False
        if (counts[i] > 0 and factor == 1
                and (x1 - x0) * (y1 - y0) * (z1 - z0) <= MAX_SCAN_CELLS):
            met = False
            hv = 0.5 * resolution
            for x in range(x0, x1):
                for y in range(y0, y1):
                    for z in range(z0, z1):
                        if occupancy[x, y, z] and voxel_meets_box(
                                T_world_links[i], cw, half[i], hw,
                                (origin[0] + x + 0.5) * resolution,
                                (origin[1] + y + 0.5) * resolution,
                                (origin[2] + z + 0.5) * resolution, hv):
                            met = True
                            break
                    if met:
                        break
                if met:
                    break
            counts[i] = 1 if met else 0
            exact[i] = met and is_box[i]
        if counts[i] > 0:
            touching += 1
        plane_min[i] = NO_PLANE
    if plane[0] == 0.0 and plane[1] == 0.0 and plane[2] == 0.0:
        return touching
    for v in range(vertices.shape[0]):
        i = vertex_link[v]
        if skip_plane[i]:
            continue
        dist = plane[3]
        for r in range(3):
            p = T_world_links[i, r, 3]
            for k in range(3):
                p += T_world_links[i, r, k] * vertices[v, k]
            dist += plane[r] * p
        if dist < plane_min[i]:
            plane_min[i] = dist
    return touching


@numba.njit(**JIT)
def free_in_region(points, point_voxel, center, R, half, keep):
    """Mark the target voxels that hold a point inside an oriented box; returns how many.

    Trusts its inputs: points (N, 3); point_voxel (N,) the index of each point's
    voxel in ``keep`` (-1: none); the box's center (3,), R (3, 3) (columns are
    its axes) and half extents (3,); keep (T,) bool, written (False = freed).
    """
    keep[:] = True
    freed = 0
    for n in range(points.shape[0]):
        j = point_voxel[n]
        if j < 0 or not keep[j]:
            continue
        inside = True
        for a in range(3):
            d = ((points[n, 0] - center[0]) * R[0, a] + (points[n, 1] - center[1]) * R[1, a]
                 + (points[n, 2] - center[2]) * R[2, a])
            if abs(d) > half[a]:
                inside = False
                break
        if inside:
            keep[j] = False
            freed += 1
    return freed


@numba.njit(**JIT)
def voxel_pairs(T_world_links, center, half, lo, hi, keys, keep, resolution, pairs):
    """(link, voxel) pairs whose boxes meet: the link's box in its own frame against a voxel.

    Trusts its inputs: T_world_links (L, 4, 4); center, half (L, 3) link-frame
    AABBs; lo, hi (L, 3) the links' world AABBs; keys (T, 3) voxel keys; keep (T,)
    bool (False: skip); pairs (L * T, 2) written. Returns the number of pairs.
    """
    eye = np.eye(3)
    hv = np.full(3, 0.5 * resolution)
    cv = np.empty(3)
    m = 0
    for i in range(T_world_links.shape[0]):
        for j in range(keys.shape[0]):
            if not keep[j]:
                continue
            apart = False
            for a in range(3):
                v0 = keys[j, a] * resolution
                if v0 > hi[i, a] or v0 + resolution < lo[i, a]:
                    apart = True
                    break
                cv[a] = v0 + 0.5 * resolution
            if apart:
                continue
            if moved_box_intersects(center[i], eye, half[i], T_world_links[i], cv, eye, hv):
                pairs[m, 0] = i
                pairs[m, 1] = j
                m += 1
    return m

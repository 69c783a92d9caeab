"""Objects and parts of a one-sided depth view, by geometry alone.

The pipeline (docs/segmentation.md):

1. **Support plane.** The dominant plane (:func:`graspmatch.core.plane.fit_support_plane`)
   is the table; points within ``SegmentConfig.table_height`` of it, or below
   it, belong to no object.
2. **Voxels.** The rest is averaged into voxels of ``voxel`` metres; each voxel
   gets a normal by local PCA over its ``neighbours`` nearest voxels, turned to
   face the sensor, and a surface variation (curvature) ``l0 / (l0 + l1 + l2)``.
3. **Objects.** Voxels closer than ``object_gap`` are joined; the connected
   components are the objects. A component that rests on the table in two
   places that meet only at a concave edge is cut there
   (:func:`split_touching`): two objects standing in contact.
4. **Parts.** Locally convex connected patches (Stein et al. 2014, "Object
   partitioning using local convexity"): an edge between two adjacent voxels
   is kept when it is convex, or when its normals differ by less than
   ``smooth_deg``; the connected components of the kept edges are the parts.
   Patches smaller than ``min_part_voxels`` join the neighbour they share most
   edges with.

Everything is in the frame of the points given, in metres. Nothing here knows
about part clusters: :mod:`graspmatch.learn.parts` names the parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graspmatch.core.plane import check_points, fit_support_plane
from graspmatch.core.surface import check_viewpoint
from graspmatch.exceptions import InputError

__all__ = ["GeometricObject", "GeometricSegmentation", "SegmentConfig", "part_descriptors",
           "DESCRIPTOR_NAMES", "segment_geometry"]


@dataclass(frozen=True)
class SegmentConfig:
    """Settings of :func:`segment_geometry` (lengths in metres, angles in degrees).

    Attributes
    ----------
    plane_tolerance : RANSAC inlier distance of the support plane.
    table_height : points closer to the plane than this are the table's.
    voxel : voxel edge of the working grid.
    neighbours : voxels in each normal's PCA.
    object_gap : points closer than this belong to one object (a gap wider than
        it separates two objects).
    adjacency : voxels closer than this are neighbours for the convexity test.
    smooth_deg : a voxel edge whose normals differ by less than this is smooth
        (kept even when concave): gentle curvature.
    convex_margin : a voxel edge is convex when ``n_i . d - n_j . d`` exceeds
        this (``d`` the unit vector from j to i): a margin over the noise.
    supervoxel : supervoxel size; parts are unions of supervoxels.
    convex_vote : two neighbouring supervoxels join when more than this share
        of the voxel edges across their border are convex or smooth.
    footprint_overlap : two pieces whose outlines seen from above overlap by
        more than this share of the smaller are one object (a container's
        inside and outside, which its rim's sparse points may leave apart).
    min_border_edges : supervoxels with fewer voxel edges between them do
        not join (a bridge of sensor noise across a gap between two objects).
    object_vote : the same share for two parts to count as one piece when
        objects standing in contact are cut apart (:func:`split_touching`).
    min_object_points : objects with fewer points are dropped ("too small").
    min_part_voxels : patches with fewer voxels join a neighbour.
    min_part_fraction : patches with less than this share of their object's
        voxels join a neighbour.
    support_contact : a patch whose lowest point is within this of the plane
        rests on the table (the touching-objects split).
    fpfh_radius : neighbourhood of each voxel's FPFH histogram.
    attach_distance : a piece that does not reach the table (a handle whose
        joints the sensor did not see) joins the nearest object within this.
    """

    plane_tolerance: float = 0.005
    table_height: float = 0.006
    voxel: float = 0.004
    neighbours: int = 40
    object_gap: float = 0.0035
    adjacency: float = 0.0075
    smooth_deg: float = 8.0
    convex_margin: float = 0.1
    supervoxel: float = 0.018
    convex_vote: float = 0.7
    object_vote: float = 0.5
    footprint_overlap: float = 0.2
    min_border_edges: int = 6
    min_object_points: int = 200
    min_part_voxels: int = 25
    min_part_fraction: float = 0.04
    support_contact: float = 0.010
    fpfh_radius: float = 0.02
    attach_distance: float = 0.03

    def __post_init__(self):
        for name in ("plane_tolerance", "table_height", "voxel", "object_gap", "adjacency",
                     "support_contact", "attach_distance", "supervoxel", "fpfh_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InputError(f"SegmentConfig.{name} must be a positive length in metres, "
                                 f"got {v!r}")
        for name in ("neighbours", "min_object_points", "min_part_voxels", "min_border_edges"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise InputError(f"SegmentConfig.{name} must be a positive integer, got {v!r}")
        if not 0 <= self.min_part_fraction < 1:
            raise InputError(f"SegmentConfig.min_part_fraction must lie in [0, 1), got "
                             f"{self.min_part_fraction!r}")


@dataclass(frozen=True)
class GeometricObject:
    """One object: the rows of the input that hold it, and its parts as row sets.

    Attributes
    ----------
    indices : ndarray of int
        Rows of the input points (sorted).
    parts : tuple of ndarray of int
        Each part's rows (sorted), largest part first; together they are ``indices``.
    """

    indices: np.ndarray
    parts: tuple


@dataclass(frozen=True)
class GeometricSegmentation:
    """What :func:`segment_geometry` found.

    Attributes
    ----------
    support_plane : ndarray (4,) or None
        ``[a, b, c, d]`` with ``a x + b y + c z + d = 0``, unit normal towards the
        free side; None when no plane could be fitted.
    objects : tuple of GeometricObject
        Largest first.
    reason : str
        Why ``objects`` is empty ("" otherwise).
    normals : ndarray (N, 3)
        Per input row, the normal of its voxel (NaN for rows in no object).
    curvature : ndarray (N,)
        Per input row, its voxel's surface variation (NaN for rows in no object).
    fpfh : ndarray (N, 33)
        Per input row, its voxel's FPFH histogram (NaN for rows in no object).
    seconds : dict
    """

    support_plane: np.ndarray | None
    objects: tuple
    reason: str = ""
    normals: np.ndarray = field(default=None, repr=False)
    curvature: np.ndarray = field(default=None, repr=False)
    fpfh: np.ndarray = field(default=None, repr=False)
    seconds: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- union-find


def _components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Connected-component label of each of n nodes under the edges (i, j)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(i), np.int8), (i, j)), shape=(n, n))
    return connected_components(g, directed=False)[1]


def _relabel(labels: np.ndarray) -> np.ndarray:
    """Labels 0..k-1 in order of decreasing size."""
    uniq, inv, counts = np.unique(labels, return_inverse=True, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inv]


# --------------------------------------------------------------------------- voxels


def _voxelise(p: np.ndarray, voxel: float, group=None):
    """(centres, voxel of each point, counts); with ``group``, no voxel holds two groups."""
    keys = np.floor(p / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    code = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    if group is not None:
        code = code + np.asarray(group, np.int64) * int(span.prod())
    _, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    centres = np.zeros((len(counts), 3))
    np.add.at(centres, inv, p)
    centres /= counts[:, None]
    return centres, inv, counts


def _apart(centres, group, spacing=1000.0):
    """Centres moved so that groups lie kilometres apart: neighbour searches stay in a group."""
    out = centres.copy()
    out[:, 0] += spacing * np.asarray(group, np.float64)
    return out


def _normals(centres: np.ndarray, viewpoint: np.ndarray, k: int, facing=None):
    """Unit normals facing the viewpoint and surface variation, by PCA over k neighbours.

    ``facing`` (the true positions when ``centres`` were moved apart by group)
    is what the viewpoint test uses.
    """
    from scipy.spatial import cKDTree

    facing = centres if facing is None else facing
    k = int(min(k, len(centres)))
    _, nb = cKDTree(centres).query(centres, k=k)
    nb = nb.reshape(len(centres), k)
    q = centres[nb] - centres[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", q, q) / k
    w, v = np.linalg.eigh(cov)
    n = v[:, :, 0]
    flip = np.einsum("ni,ni->n", n, viewpoint - facing) < 0
    n[flip] *= -1
    total = w.sum(axis=1)
    curv = np.where(total > 0, w[:, 0] / np.where(total > 0, total, 1), 0.0)
    return n, curv


def _supervoxels(centres, normals, obj, size, rounds=3):
    """Supervoxel of each voxel: compact patches about ``size`` across that follow the normals.

    Seeds on a grid of ``size``; each round every voxel joins, of its 8 nearest
    seeds in its own object, the one that minimises (distance / size)^2 + (1 -
    cos of the normals' angle), and the seeds move to their members' mean (a
    k-means in position and normal, after Papon et al. 2013's VCCS).
    """
    from scipy.spatial import cKDTree

    # seeds per object so that no supervoxel spans two objects
    key = np.floor(centres / size).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    code = ((obj * span[0] + key[:, 0]) * span[1] + key[:, 1]) * span[2] + key[:, 2]
    label = np.unique(code, return_inverse=True)[1].ravel()
    for _ in range(rounds):
        m = label.max() + 1
        count = np.bincount(label, minlength=m).astype(np.float64)
        live = count > 0
        sc = np.zeros((m, 3))
        np.add.at(sc, label, centres)
        sn = np.zeros((m, 3))
        np.add.at(sn, label, normals)
        sc, sn = sc[live] / count[live, None], sn[live]
        sn /= np.maximum(np.linalg.norm(sn, axis=1, keepdims=True), 1e-12)
        s_obj = np.zeros(m, np.int64)
        s_obj[label] = obj
        s_obj = s_obj[live]
        k = min(8, len(sc))
        d, nb = cKDTree(sc).query(centres, k=k)
        d, nb = d.reshape(len(centres), k), nb.reshape(len(centres), k)
        cost = (d / size) ** 2 + (1.0 - np.einsum("nki,ni->nk", sn[nb], normals))
        cost[s_obj[nb] != obj[:, None]] = np.inf
        best = np.argmin(cost, axis=1)
        ok = np.isfinite(cost[np.arange(len(centres)), best])
        new = np.where(ok, nb[np.arange(len(centres)), best], -1)
        # a voxel with no seed of its own object near keeps a supervoxel of its own
        new[~ok] = len(sc) + np.arange((~ok).sum())
        label = np.unique(new, return_inverse=True)[1].ravel()
    return label


def _lccp(sv, i, j, kept, vote, min_edges=1) -> np.ndarray:
    """Parts from supervoxels: neighbours join when most voxel edges between them are kept.

    Deciding once per pair of supervoxels, by the share of convex or smooth
    voxel edges across their border, makes the cut robust to the sensor's
    noise on single normals (a few noisy edges no longer join two parts).
    """
    a, b = sv[i], sv[j]
    cross = a != b
    if not cross.any():
        return sv.copy()
    key = np.sort(np.stack([a[cross], b[cross]], axis=1), axis=1)
    pairs, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    share = np.bincount(inv.ravel(), weights=kept[cross]) / count
    # a handful of edges is a bridge of noise between two surfaces, not a shared border
    join = (share > vote) & (count >= min_edges)
    return _components(sv.max() + 1, pairs[join, 0], pairs[join, 1])[sv]


def _off_table(p, low, voxel) -> np.ndarray:
    """The low points that are not the table: pieces of the plane's height apart from it.

    A pot's inner floor lies within a few millimetres of the table's height,
    but walls cut it off from the table around it: of the low points, only the
    largest connected piece (voxels ``1.5 voxel`` or three of their median
    spacings apart, whichever is more) is the table.
    """
    out = np.zeros(len(p), bool)
    rows = np.flatnonzero(low)
    if len(rows) < 2:
        return out
    from scipy.spatial import cKDTree

    centres, inv, _ = _voxelise(p[rows], voxel)
    # a sparse table (far away, or thinned) is still one piece: link at 3 of its spacings
    sample = centres[:: max(1, len(centres) // 2000)]
    spacing = np.median(cKDTree(centres).query(sample, k=2)[0][:, 1]) if len(centres) > 1 else 0
    i, j = _edges(centres, max(1.5 * voxel, 3.0 * spacing))
    comp = _components(len(centres), i, j)
    table = np.argmax(np.bincount(comp))
    out[rows[comp[inv] != table]] = True
    return out


def _edges(centres: np.ndarray, radius: float):
    from scipy.spatial import cKDTree

    pairs = cKDTree(centres).query_pairs(float(radius), output_type="ndarray")
    return pairs[:, 0], pairs[:, 1]


def _convex_kept(centres, normals, i, j, smooth_deg, margin) -> np.ndarray:
    """Stein et al.'s test on each voxel edge: convex, or smooth, is kept; concave is cut."""
    d = centres[i] - centres[j]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    # convex when the normals open away from each other along the edge
    opening = np.einsum("ni,ni->n", normals[i], d) - np.einsum("ni,ni->n", normals[j], d)
    cos = np.clip(np.einsum("ni,ni->n", normals[i], normals[j]), -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    convex = opening > margin
    return convex | (angle < smooth_deg)


def _absorb_small(patch, obj, centres, min_voxels, fraction):
    """Give the voxels of patches below the limits to the nearest large patch of their object.

    An object whose patches are all small becomes one patch.
    """
    from scipy.spatial import cKDTree

    patch = patch.copy()
    size = np.bincount(patch)
    obj_size = np.bincount(obj)
    owner = np.zeros(len(size), np.int64)
    owner[patch] = obj
    small = ((size < min_voxels) | (size < fraction * obj_size[owner]))[patch]
    has_big = np.zeros(len(obj_size), bool)
    has_big[obj[~small]] = True
    # objects with no large patch: one patch each (the object's first voxel's)
    lone = small & ~has_big[obj]
    if lone.any():
        first = np.full(len(obj_size), -1, np.int64)
        rows = np.flatnonzero(lone)
        first[obj[rows[::-1]]] = rows[::-1]
        patch[lone] = patch[first[obj[lone]]]
    lost = np.flatnonzero(small & has_big[obj])
    if len(lost):
        big = np.flatnonzero(~small)
        moved = _apart(centres, obj)
        _, k = cKDTree(moved[big]).query(moved[lost], k=1)
        patch[lost] = patch[big[k]]
    return patch


# --------------------------------------------------------------------------- main


def segment_geometry(points, viewpoint, support_plane=None, config: SegmentConfig | None = None
                     ) -> GeometricSegmentation:
    """Split a one-sided view into objects, and each object into parts.

    Parameters
    ----------
    points : array-like, shape (N, 3)
        The view, metres; NaN/inf rows belong to nothing.
    viewpoint : array-like, shape (3,)
        The sensor position, same frame.
    support_plane : array-like (4,), optional
        ``[a, b, c, d]`` of the table (unit normal towards the objects); fitted
        by RANSAC when not given.
    config : SegmentConfig

    Returns
    -------
    GeometricSegmentation
        With ``objects`` empty and a ``reason`` for an empty view, a view that
        is only the table, or objects all too small.
    """
    import time

    cfg = config or SegmentConfig()
    t0 = time.perf_counter()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"Expected points with shape (N, 3), got {pts.shape}")
    viewpoint = check_viewpoint(viewpoint)
    n_rows = len(pts)
    normals_out = np.full((n_rows, 3), np.nan)
    curv_out = np.full(n_rows, np.nan)
    finite = np.flatnonzero(np.isfinite(pts).all(axis=1))
    seconds = {}

    def empty(reason, plane=None):
        seconds["total"] = time.perf_counter() - t0
        return GeometricSegmentation(plane, (), reason, normals_out, curv_out,
                                     np.full((n_rows, 33), np.nan), seconds)

    if len(finite) < 3:
        return empty(f"the view has {len(finite)} finite points")
    p = check_points(pts[finite])
    if support_plane is None:
        try:
            normal, offset, _ = fit_support_plane(p, distance_threshold=cfg.plane_tolerance)
        except InputError as exc:
            return empty(f"no support plane: {exc}")
        plane = np.array([*normal, offset])
    else:
        plane = np.asarray(support_plane, dtype=np.float64).reshape(-1)
        if plane.shape != (4,) or not np.isfinite(plane).all() or np.linalg.norm(plane[:3]) < 1e-9:
            raise InputError(f"Expected support_plane as 4 finite numbers [a, b, c, d] with "
                             f"(a, b, c) non-zero, got {plane.tolist()}")
        plane = plane / np.linalg.norm(plane[:3])
    if plane[:3] @ viewpoint + plane[3] < 0:  # the sensor sees the table from its free side
        plane = -plane
    seconds["plane"] = time.perf_counter() - t0
    height = p @ plane[:3] + plane[3]
    above = height > cfg.table_height
    above |= _off_table(p, ~above & (height > -cfg.table_height), cfg.voxel)
    if above.sum() < cfg.min_object_points:
        return empty(f"only the table: {int(above.sum())} points stand above the support plane "
                     f"(an object needs {cfg.min_object_points})", plane)
    rows = finite[above]
    q, h = p[above], height[above]

    t = time.perf_counter()
    # objects: points closer than the gap, joined (on the points: a voxel could bridge a gap)
    pi, pj = _edges(q, cfg.object_gap)
    point_obj = _components(len(q), pi, pj)
    centres, inv, counts = _voxelise(q, cfg.voxel, point_obj)
    obj = np.zeros(len(centres), np.int64)
    obj[inv] = point_obj
    apart = _apart(centres, obj)
    vh = centres @ plane[:3] + plane[3]
    normals, curv = _normals(apart, viewpoint, cfg.neighbours,
                             facing=centres)
    seconds["voxels"] = time.perf_counter() - t

    t = time.perf_counter()
    i, j = _edges(apart, cfg.adjacency)
    kept = _convex_kept(centres, normals, i, j, cfg.smooth_deg, cfg.convex_margin)
    same = obj[i] == obj[j]
    ai, aj, kept = i[same], j[same], kept[same]
    sv = _supervoxels(centres, normals, obj, cfg.supervoxel)
    patch = _lccp(sv, ai, aj, kept, cfg.convex_vote, cfg.min_border_edges)
    patch = _absorb_small(patch, obj, centres, cfg.min_part_voxels, cfg.min_part_fraction)
    obj = split_touching(obj, patch, vh, centres, normals, plane[:3], ai, aj, kept,
                         cfg.support_contact,
                         cfg.object_vote, cfg.min_part_voxels)
    obj = attach_floating(obj, centres, vh, cfg.support_contact, cfg.attach_distance,
                          cfg.min_part_voxels)
    obj = merge_overlapping(obj, centres, normals, plane[:3], cfg.object_gap * 3,
                            cfg.footprint_overlap)
    patch = _absorb_small(patch, obj, centres, cfg.min_part_voxels, cfg.min_part_fraction)
    seconds["parts"] = time.perf_counter() - t

    point_obj, point_patch = obj[inv], patch[inv]
    objects = []
    top = np.full(obj.max() + 1, -np.inf)
    np.maximum.at(top, obj, vh)
    for o in np.unique(point_obj):
        sel = point_obj == o
        if sel.sum() < cfg.min_object_points or top[o] < 2 * cfg.table_height:
            continue  # too small, or a flat piece of the table (seen through a handle)
        idx = rows[sel]
        parts = []
        for pa in np.unique(point_patch[sel]):
            parts.append(np.sort(idx[point_patch[sel] == pa]))
        parts.sort(key=len, reverse=True)
        objects.append(GeometricObject(np.sort(idx), tuple(parts)))
    objects.sort(key=lambda g: len(g.indices), reverse=True)
    normals_out[rows] = normals[inv]
    curv_out[rows] = curv[inv]
    fpfh_out = np.full((n_rows, 33), np.nan)
    fpfh_out[rows] = _fpfh(apart, normals, cfg.fpfh_radius)[inv]
    seconds["total"] = time.perf_counter() - t0
    reason = "" if objects else (f"every object is too small: fewer than "
                                 f"{cfg.min_object_points} points each")
    return GeometricSegmentation(plane, tuple(objects), reason, normals_out, curv_out, fpfh_out,
                                 seconds)


def _fpfh(centres, normals, radius) -> np.ndarray:
    """FPFH (Rusu et al. 2009, Open3D) of every voxel, 33 bins summing to 1."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
    pcd.normals = o3d.utility.Vector3dVector(normals)
    f = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=50)).data).T
    total = f.sum(axis=1, keepdims=True)
    return np.divide(f, total, out=np.zeros_like(f), where=total > 0)


def _plane_basis(normal):
    n = np.asarray(normal, np.float64)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def _inside_hull(points_2d, hull_points_2d) -> np.ndarray:
    """Which of the 2-D points lie inside the convex hull of the others."""
    from scipy.spatial import ConvexHull, Delaunay, QhullError

    try:
        corners = hull_points_2d[ConvexHull(hull_points_2d).vertices]
        return Delaunay(corners).find_simplex(points_2d) >= 0
    except (QhullError, ValueError):
        return np.zeros(len(points_2d), bool)


def _one_footprint(a, b, overlap) -> bool:
    """Whether two pieces seen from above (2-D points) overlap like parts of one object.

    True when either's centre lies inside the other's convex outline, or the
    outlines share more than ``overlap`` of the smaller one's area (areas
    counted on a 96 x 96 grid over both).
    """
    if len(a) < 3 or len(b) < 3:
        return True
    if _inside_hull(a.mean(axis=0)[None], b)[0] or _inside_hull(b.mean(axis=0)[None], a)[0]:
        return True
    both = np.vstack([a, b])
    lo, hi = both.min(axis=0), both.max(axis=0)
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 96), np.linspace(lo[1], hi[1], 96)),
                 -1).reshape(-1, 2)
    in_a, in_b = _inside_hull(g, a), _inside_hull(g, b)
    smaller = min(in_a.sum(), in_b.sum())
    return bool(smaller and (in_a & in_b).sum() > overlap * smaller)


def _facing(centres, normals, up, a, b) -> float:
    """How squarely piece ``a`` faces piece ``b`` across the table, from -1 to 1.

    The walls of a bowl seen from above face its middle, where its other
    pieces are; the sides of two convex objects standing side by side face
    away from each other. The mean, over ``a``'s voxels whose normals are at
    least 30 degrees from vertical, of the cosine between the horizontal
    normal and the horizontal direction to ``b``'s centre (-1 with too few
    such voxels).
    """
    up = np.asarray(up, np.float64)
    n = normals[a] - np.outer(normals[a] @ up, up)
    strong = np.linalg.norm(n, axis=1) > 0.5
    if strong.sum() < 3:
        return -1.0
    n = n[strong] / np.linalg.norm(n[strong], axis=1, keepdims=True)
    d = centres[b].mean(axis=0) - centres[a][strong]
    d -= np.outer(d @ up, up)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return float(np.einsum("ij,ij->i", n, d).mean())


def split_touching(obj, patch, height, centres, normals, normal, i, j, kept, contact, share,
                   min_voxels, overlap=0.2, float_share=0.5, strong_facing=0.8,
                   border_edges=40) -> np.ndarray:
    """Cut objects that stand on the table side by side and meet at a concave edge.

    Within each object, neighbouring parts join into groups when more than
    ``share`` of the voxel edges across their border are convex or smooth. A
    group that comes within ``contact`` of the table (and has ``min_voxels``)
    stands on it: a footing (so does one of at least ``float_share`` of the
    largest footing's size, whose contact the sensor may not have seen). Two
    footings are one object when, seen from above, the centre of one lies
    inside the other's outline or their outlines overlap by more than
    ``overlap`` (a pot's inner floor and its walls: :func:`_one_footprint`),
    when one faces the other squarely (more than ``strong_facing``: a bowl's
    far inner wall and its near outer wall, :func:`_facing`), or faces it
    (more than 0.5) across a border of at least ``border_edges`` voxel edges
    (a floor and its wall); otherwise each footing is an object. Groups that
    stand nowhere (handles, lids) join the footing they share most edges with.
    """
    obj = obj.copy()
    n_patch = int(patch.max()) + 1
    low = np.full(n_patch, np.inf)
    np.minimum.at(low, patch, height)
    size = np.bincount(patch, minlength=n_patch)
    pi, pj = patch[i], patch[j]
    cross = pi != pj
    a, b = np.minimum(pi[cross], pj[cross]), np.maximum(pi[cross], pj[cross])
    if not len(a):
        return obj
    pairs, inv, count = np.unique(np.stack([a, b], 1), axis=0, return_inverse=True,
                                  return_counts=True)
    kept_share = np.bincount(inv.ravel(), weights=kept[cross]) / count
    join = kept_share > share
    group = _components(n_patch, pairs[join, 0], pairs[join, 1])
    basis = _plane_basis(normal)
    flat = centres @ basis.T
    patch_obj = np.zeros(n_patch, np.int64)
    patch_obj[patch] = obj
    present = np.zeros(n_patch, bool)
    present[patch] = True
    next_id = int(obj.max()) + 1
    for o in np.unique(obj):
        mine = np.flatnonzero(present & (patch_obj == o))
        groups = np.unique(group[mine])
        if len(groups) < 2:
            continue
        g_low = {g: low[mine[group[mine] == g]].min() for g in groups.tolist()}
        g_size = {g: size[mine[group[mine] == g]].sum() for g in groups.tolist()}
        # a large piece stands on its own even where the sensor did not see it reach the table
        # (a ball touches it at one hidden point): one half of the largest footing or more
        biggest = max([g_size[g] for g in groups.tolist() if g_low[g] < contact] or [0])
        feet = [g for g in groups.tolist() if g_size[g] >= min_voxels and (
            g_low[g] < contact or g_size[g] >= float_share * biggest)]
        if len(feet) < 2:
            continue
        # one footing inside another's outline is the same object
        vox_of = {g: np.isin(patch, mine[group[mine] == g]) for g in feet}
        same = []
        patch_group = dict(zip(mine.tolist(), group[mine].tolist()))
        border = {}
        for (pa, pb), c in zip(pairs.tolist(), count.tolist()):
            ga, gb = patch_group.get(pa), patch_group.get(pb)
            if ga is not None and gb is not None and ga != gb:
                key = (min(ga, gb), max(ga, gb))
                border[key] = border.get(key, 0) + c
        for x in feet:
            for y in feet:
                if x >= y:
                    continue
                # facing each other across a long shared border (a container's floor and wall),
                # or squarely (its two walls, which may share no border at all)
                facing = max(_facing(centres, normals, normal, vox_of[x], vox_of[y]),
                             _facing(centres, normals, normal, vox_of[y], vox_of[x]))
                if (_one_footprint(flat[vox_of[x]], flat[vox_of[y]], overlap)
                        or facing > strong_facing
                        or (facing > 0.5 and border.get((x, y), 0) >= border_edges)):
                    same.append((feet.index(x), feet.index(y)))
        foot_of = _components(len(feet), np.array([s[0] for s in same], np.int64),
                              np.array([s[1] for s in same], np.int64))
        if len(np.unique(foot_of)) < 2:
            continue
        owner = {}
        for k, g in enumerate(feet):
            for pa in mine[group[mine] == g].tolist():
                owner[pa] = int(foot_of[k])
        rest = [pa for pa in mine.tolist() if pa not in owner]
        while rest:
            left = []
            for pa in rest:
                touch = (pairs[:, 0] == pa) | (pairs[:, 1] == pa)
                nb = np.where(pairs[touch, 0] == pa, pairs[touch, 1], pairs[touch, 0])
                w = count[touch]
                votes = {}
                for x, c in zip(nb.tolist(), w.tolist()):
                    if x in owner:
                        votes[owner[x]] = votes.get(owner[x], 0) + c
                if votes:
                    owner[pa] = max(votes, key=votes.get)
                else:
                    left.append(pa)
            if len(left) == len(rest):  # cut off from every footing: the largest takes them
                big = max(set(owner.values()), key=lambda f: sum(
                    size[p] for p, v in owner.items() if v == f))
                for pa in left:
                    owner[pa] = big
                break
            rest = left
        for f in sorted(set(owner.values()))[1:]:
            for pa, of in owner.items():
                if of == f:
                    obj[patch == pa] = next_id
            next_id += 1
    return obj


def merge_overlapping(obj, centres, normals, normal, distance, overlap) -> np.ndarray:
    """Join objects within ``distance`` of each other whose outlines from above overlap.

    Objects standing side by side have outlines apart and face away from each
    other; the inside and the outside of one container, cut apart where its
    rim's points are sparse, overlap (:func:`_one_footprint`) or one faces the
    other squarely (:func:`_facing` above 0.8).
    """
    from scipy.spatial import cKDTree

    obj = obj.copy()
    ids = [o for o in np.unique(obj).tolist() if (obj == o).sum() >= 3]
    if len(ids) < 2:
        return obj
    flat = centres @ _plane_basis(normal).T
    trees = {o: cKDTree(centres[obj == o]) for o in ids}
    pairs = []
    for x in range(len(ids)):
        for y in range(x + 1, len(ids)):
            a, b = ids[x], ids[y]
            if trees[a].count_neighbors(trees[b], distance) and (
                    _one_footprint(flat[obj == a], flat[obj == b], overlap)
                    or max(_facing(centres, normals, normal, obj == a, obj == b),
                           _facing(centres, normals, normal, obj == b, obj == a)) > 0.8):
                pairs.append((x, y))
    if not pairs:
        return obj
    comp = _components(len(ids), np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
    out = obj.copy()
    for k, o in enumerate(ids):
        out[obj == o] = ids[int(np.flatnonzero(comp == comp[k])[0])]
    return out


def attach_floating(obj, centres, height, contact, distance, min_voxels=1, max_share=0.5
                    ) -> np.ndarray:
    """Join each object that does not reach the table to the nearest one that does.

    A handle seen without its joints, or a lid, floats: it comes out as a piece
    of its own that stands nowhere. It joins the nearest resting object whose
    voxels come within ``distance``; with none near, it stays an object.
    Crumbs of fewer than ``min_voxels`` voxels (a sparse strip of a surface
    seen edge-on) count as floating wherever they are. A piece larger than
    ``max_share`` of the nearest object is an object of its own (a ball whose
    contact with the table the sensor did not see).
    """
    from scipy.spatial import cKDTree

    obj = obj.copy()
    ids = np.unique(obj)
    low = np.full(obj.max() + 1, np.inf)
    np.minimum.at(low, obj, height)
    resting = (low < contact) & (np.bincount(obj, minlength=len(low)) >= min_voxels)
    if resting[ids].all() or not resting[ids].any():
        return obj
    base = np.flatnonzero(resting[obj])
    tree = cKDTree(centres[base])
    size = np.bincount(obj, minlength=len(low))
    loose = np.flatnonzero(~resting[obj])
    d, k = tree.query(centres[loose], k=1, distance_upper_bound=distance)
    ok = np.isfinite(d)
    loose, d, k = loose[ok], d[ok], k[ok]
    order = np.lexsort((d, obj[loose]))  # per floating object, its nearest voxel first
    loose, k = loose[order], k[order]
    first = np.r_[True, obj[loose][1:] != obj[loose][:-1]]
    host = dict(zip(obj[loose[first]].tolist(), obj[base[k[first]]].tolist()))
    out = obj.copy()
    for o, h in host.items():
        if size[o] <= max_share * size[h]:  # a ball resting out of sight is no handle
            out[obj == o] = h
    obj = out
    return obj


# --------------------------------------------------------------------------- descriptors

#: The order of :func:`part_descriptors`' values (docs/segmentation.md).
DESCRIPTOR_NAMES = (
    ("extent_0", "extent_1", "extent_2", "pca_ratio_1", "pca_ratio_2",
     "curvature_mean", "curvature_std", "curvature_p90",
     "normal_spread_0", "normal_spread_1", "normal_spread_2", "normal_up_mean", "normal_up_std",
     "share_of_object", "extent_ratio", "bottom_height", "top_height", "centre_height",
     "centre_offset", "height_above_table")
    + tuple(f"fpfh_{k}" for k in range(33))
)


def part_descriptors(points, normals, curvature, fpfh, object_points, support_plane) -> np.ndarray:
    """A fixed-length descriptor of one part seen from one side (metres).

    Parameters
    ----------
    points, normals : ndarray (M, 3)
        The part's points and their normals.
    curvature : ndarray (M,)
        Surface variation of each point's voxel.
    fpfh : ndarray (M, 33)
        FPFH histogram of each point's voxel.
    object_points : ndarray (K, 3)
        The whole object's points (the part among them).
    support_plane : ndarray (4,)
        The table: heights are measured from it along its normal.

    Returns
    -------
    ndarray, shape (len(DESCRIPTOR_NAMES),)
        Extents along the part's principal axes (largest first), the PCA
        eigenvalue ratios, curvature statistics, the normals' spread (eigenvalues
        of their scatter) and their angle to the table's normal, the part's share
        of its object and its size relative to the object, its bottom, top and
        centre heights as fractions of the object's height, its centre's
        horizontal offset from the object's centre over the object's extent, its
        absolute height above the table, and the mean FPFH histogram (33 bins,
        Rusu et al. 2009) over the part.
    """
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    up, d0 = np.asarray(support_plane[:3], np.float64), float(support_plane[3])
    c = p.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((p - c).T) if len(p) > 1 else np.eye(3))
    w, v = w[::-1], v[:, ::-1]
    proj = (p - c) @ v
    extent = proj.max(axis=0) - proj.min(axis=0)
    ratios = w[1:] / max(w[0], 1e-12)
    curv = np.nan_to_num(np.asarray(curvature, np.float64))
    ns = np.linalg.eigvalsh(n.T @ n / max(len(n), 1))[::-1]
    cos_up = n @ up
    hp = p @ up + d0
    ho = object_points @ up + d0
    obj_h = max(ho.max(), 1e-6)
    oc = object_points.mean(axis=0)
    off = (c - oc) - ((c - oc) @ up) * up
    obj_extent = max(np.ptp(object_points - oc, axis=0).max(), 1e-6)
    fpfh_mean = np.nan_to_num(np.asarray(fpfh, np.float64)).mean(axis=0)
    values = [*extent, *ratios, curv.mean(), curv.std(), np.percentile(curv, 90), *ns,
              cos_up.mean(), cos_up.std(), len(p) / max(len(object_points), 1),
              extent.max() / obj_extent, hp.min() / obj_h, hp.max() / obj_h, hp.mean() / obj_h,
              np.linalg.norm(off) / obj_extent, hp.min(), *fpfh_mean]
    return np.asarray(values, dtype=np.float64)

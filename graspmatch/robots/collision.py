"""Collision of a hand (or an arm) with the environment, through python-fcl.

The environment is what a depth sensor saw, plus what is known:

- the scene point cloud, voxelised at a chosen resolution and held either as an
  octomap occupancy octree (python-fcl's ``OcTree``, fed octomap's binary
  stream, written here) or as a BVH of voxel boxes (runs of voxels merged into
  boxes one voxel thick);
- a support plane, given or fitted by RANSAC, treated as a solid
  half-space; the points on it leave the cloud;
- optional extra meshes (trimesh), each a named obstacle.

A hand or arm is a set of convex pieces (``fcl.Convex``, solid), one per URDF
collision element, each named by its link. Before any fcl call a compiled
prefilter counts the occupied voxels in each piece's world AABB (a
summed-volume table) and tests those voxels against the piece's oriented box:
a piece with none is clear, a box-shaped piece that meets one collides, and
only the others reach fcl. The octree is the default: in
``benchmarks/filters.py`` it answered faster than the voxel-box BVH and builds
in less time. Queries share work arrays: use one thread per Hand/Environment.

The closing-region rule
-----------------------
When the preshape is checked at a grasp pose, the target part sits between the
fingers. Points of the target part (``ignore_points_world``) that lie inside
the hand's closing region (:meth:`graspmatch.robots.hands.Hand.closing_region`, placed
at ``T_world_wrist``) are not obstacles: every occupied voxel that holds at
least one such point is freed for that query. Target points outside the region
(under the palm, beside the fingers) still collide, and so does every other
point of the scene, the support plane and the meshes.

Frames: ``T_a_b`` maps points of frame b into frame a; lengths in metres.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from graspmatch.core.plane import check_points as _check_points
from graspmatch.core.plane import fit_support_plane
from graspmatch.core.voxels import linear_keys, voxel_keys
from graspmatch.exceptions import InputError
from graspmatch.native import collide as _collide
from graspmatch.robots.hands import load_hand

__all__ = [
    "CollisionReport",
    "Environment",
    "Links",
    "check_arm",
    "check_hand",
    "check_links",
    "encode_octomap",
    "fit_support_plane",
    "hand_links",
]

_KEY_OFFSET = 32768  # octomap's key of the cell at the origin (tree depth 16)
_MAX_GRID_CELLS = 1 << 25  # summed-volume table cap; coarser cells beyond it


@dataclass(frozen=True)
class CollisionReport:
    """The answer of a collision query; ``bool(report)`` is ``collides``.

    Attributes
    ----------
    collides : bool
    link : str or None
        The first link found in collision.
    obstacle : str or None
        ``"points"``, ``"support_plane"`` or ``"mesh:<name>"``.
    depth : float
        For the support plane: how far the link reaches below it (metres); else 0.
    freed_voxels : int
        Occupied voxels freed by the closing-region rule for this query.
    exact_tests : int
        Link-obstacle pairs that reached an fcl test (the rest were cleared by
        bounding boxes).
    """

    collides: bool
    link: str | None = None
    obstacle: str | None = None
    depth: float = 0.0
    freed_voxels: int = 0
    exact_tests: int = 0

    def __bool__(self) -> bool:
        return self.collides


# --------------------------------------------------------------------------- voxels


def _check_T(T, what: str) -> np.ndarray:
    T = np.ascontiguousarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not math.isfinite(T.sum()):
        raise InputError(
            f"Expected {what} with shape (4, 4) and finite values, got shape {T.shape}"
        )
    return T


def encode_octomap(keys) -> bytes:
    """Octomap's binary tree data (``OcTree::writeBinaryData`` body) for occupied voxels.

    Parameters
    ----------
    keys : array-like of int, shape (K, 3)
        Voxel indices ``floor(p / resolution)``, each within [-32768, 32767].

    Returns
    -------
    bytes
        Two bytes per inner node, depth first, children in octomap's order
        (child index = x + 2 y + 4 z of the key bit at that depth); leaves at
        depth 16 are occupied. This is what ``fcl.OcTree(resolution, data)``
        reads.
    """
    k = np.asarray(keys, dtype=np.int64).reshape(-1, 3) + _KEY_OFFSET
    if len(k) == 0:
        raise InputError("Expected at least one occupied voxel to encode, got none")
    if k.min() < 0 or k.max() > 0xFFFF:
        raise InputError(
            "Expected voxel keys within [-32768, 32767] (octomap's depth-16 tree), got "
            f"[{k.min() - _KEY_OFFSET}, {k.max() - _KEY_OFFSET}]; use a coarser resolution"
        )
    code = np.zeros(len(k), dtype=np.int64)
    for level in range(16):
        b = 15 - level
        digit = ((k[:, 0] >> b) & 1) | (((k[:, 1] >> b) & 1) << 1) | (((k[:, 2] >> b) & 1) << 2)
        code |= digit << (3 * (15 - level))
    code = np.unique(code)
    sort_keys, levels, words = [], [], []
    for level in range(16):
        children = np.unique(code >> (3 * (15 - level)))
        parents, inverse = np.unique(children >> 3, return_inverse=True)
        status = 2 if level == 15 else 3  # 01 = occupied leaf, 11 = inner node (bit pairs)
        word = np.zeros(len(parents), dtype=np.int64)
        np.bitwise_or.at(word, inverse, status << (2 * (children & 7)))
        sort_keys.append(parents << (3 * (16 - level)))
        levels.append(np.full(len(parents), level))
        words.append(word)
    order = np.lexsort((np.concatenate(levels), np.concatenate(sort_keys)))  # depth-first
    w = np.concatenate(words)[order]
    out = np.empty(2 * len(w), dtype=np.uint8)
    out[0::2] = w & 0xFF
    out[1::2] = (w >> 8) & 0xFF
    return out.tobytes()


def _octree_object(keys: np.ndarray, resolution: float):
    import fcl

    data = encode_octomap(keys)
    # python-fcl converts to vector<char>: signed values.
    tree = fcl.OcTree(float(resolution), np.frombuffer(data, dtype=np.int8).tolist())
    return fcl.CollisionObject(tree)


def _merge_runs(keys: np.ndarray) -> np.ndarray:
    """Merge voxels into boxes: runs along x, then equal runs along y; (B, 2, 3) key bounds."""
    k = keys[np.lexsort((keys[:, 0], keys[:, 1], keys[:, 2]))]
    brk = np.ones(len(k), dtype=bool)
    brk[1:] = (np.diff(k[:, 0]) != 1) | (np.diff(k[:, 1]) != 0) | (np.diff(k[:, 2]) != 0)
    start = np.flatnonzero(brk)
    end = np.r_[start[1:], len(k)] - 1
    runs = np.column_stack([k[start, 0], k[end, 0], k[start, 1], k[start, 2]])  # x0 x1 y z
    runs = runs[np.lexsort((runs[:, 2], runs[:, 1], runs[:, 0], runs[:, 3]))]  # by z, x0, x1, y
    brk = np.ones(len(runs), dtype=bool)
    brk[1:] = ((runs[1:, 3] != runs[:-1, 3]) | (runs[1:, 0] != runs[:-1, 0])
               | (runs[1:, 1] != runs[:-1, 1]) | (runs[1:, 2] != runs[:-1, 2] + 1))
    start = np.flatnonzero(brk)
    end = np.r_[start[1:], len(runs)] - 1
    lo = np.column_stack([runs[start, 0], runs[start, 2], runs[start, 3]])
    hi = np.column_stack([runs[start, 1], runs[end, 2], runs[start, 3]])
    return np.stack([lo, hi + 1], axis=1)


def _boxes_object(keys: np.ndarray, resolution: float):
    import fcl

    boxes = _merge_runs(keys) * resolution  # (B, 2, 3) metres
    corners = np.array([[i, j, m] for i in (0, 1) for j in (0, 1) for m in (0, 1)])
    V = np.where(corners[None] == 0, boxes[:, None, 0, :], boxes[:, None, 1, :]).reshape(-1, 3)
    tri = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    F = (tri[None] + 8 * np.arange(len(boxes))[:, None, None]).reshape(-1, 3)
    model = fcl.BVHModel()
    model.beginModel(len(F), len(V))
    model.addSubModel(V, [tuple(f) for f in F.tolist()])
    model.endModel()
    return fcl.CollisionObject(model), len(boxes)


class _SummedVolume:
    """Summed-volume table of the occupied voxels, for counts inside axis-aligned boxes.

    Cells are single voxels unless the scene's box would exceed ``_MAX_GRID_CELLS``
    cells; then cells of ``factor``^3 voxels, and no dense ``occupancy``.
    """

    def __init__(self, keys: np.ndarray, resolution: float):
        self.resolution = float(resolution)
        if len(keys) == 0:  # a one-cell empty table: every count is 0
            self.origin = np.zeros(3, dtype=np.int64)
            self.factor = 1
            self.shape = np.ones(3, dtype=np.int64)
            self.table = np.zeros((2, 2, 2), dtype=np.int32)
            self.occupancy = np.zeros((1, 1, 1), dtype=np.uint8)
            return
        self.origin = keys.min(axis=0)
        span = keys.max(axis=0) - self.origin + 1
        f = 1
        while np.prod(-(-span // f)) > _MAX_GRID_CELLS:
            f *= 2
        self.factor = f
        idx = (keys - self.origin) // f
        shape = tuple(int(v) for v in -(-span // f))
        counts = np.zeros(shape, dtype=np.int32)
        np.add.at(counts, tuple(idx.T), 1)
        table = np.zeros(tuple(v + 1 for v in shape), dtype=np.int32)
        table[1:, 1:, 1:] = counts.cumsum(0).cumsum(1).cumsum(2)
        self.table = table
        self.shape = np.array(shape, dtype=np.int64)
        # one cell per voxel: the cells can be tested against a link's oriented box
        self.occupancy = (counts > 0).astype(np.uint8) if f == 1 else np.zeros((1, 1, 1), np.uint8)


# --------------------------------------------------------------------------- links


def trimesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed, outward-oriented triangle mesh (m^3)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


class Links:
    """Convex hulls of rigid links as fcl objects, with their local bounding boxes.

    Parameters
    ----------
    hulls : sequence of (str, ndarray (V, 3), ndarray (F, 3))
        Per link (or convex piece): its name, hull vertices in the link frame
        (metres) and triangle faces, as :meth:`graspmatch.robots.hands.Hand.collision_pieces`
        gives them.
    """

    def __init__(self, hulls):
        import fcl

        self.names = tuple(h[0] for h in hulls)
        self.objects = []
        for _, v, f in hulls:
            faces = np.column_stack([np.full(len(f), 3), f]).ravel().tolist()
            convex = fcl.Convex(np.asarray(v, dtype=np.float64), len(f), faces)
            self.objects.append(fcl.CollisionObject(convex))
        lo = np.array([v.min(axis=0) for _, v, _ in hulls])
        hi = np.array([v.max(axis=0) for _, v, _ in hulls])
        self.center = 0.5 * (lo + hi)  # (L, 3) link frame
        self.half = 0.5 * (hi - lo)
        self.vertices = np.vstack([v for _, v, _ in hulls])  # (Nv, 3) link frames
        self.vertex_link = np.concatenate([np.full(len(v), i, dtype=np.int64)
                                           for i, (_, v, _) in enumerate(hulls)])
        self.no_skip = np.zeros(len(hulls), dtype=bool)
        # a hull that is its own link-frame AABB: the oriented-box test is exact for it
        self.is_box = np.array([len(v) == 8 and abs(trimesh_volume(v, f) - np.prod(2 * h)) < 1e-12
                                for (_, v, f), h in zip(hulls, self.half)])
        L = len(hulls)
        self._buffers = (np.empty((L, 4, 4)), np.empty((L, 3)), np.empty((L, 3)),
                         np.empty(L, dtype=np.int64), np.empty(L, dtype=bool), np.empty(L))

    def buffers(self):
        """Work arrays of one query: T_world_links, lo, hi, counts, exact, plane_min (reused)."""
        return self._buffers

    def place(self, i: int, T_world_link: np.ndarray) -> object:
        """Link ``i``'s fcl object moved to ``T_world_link`` (4, 4); shared, one query at a time."""
        o = self.objects[i]
        o.setRotation(T_world_link[:3, :3])
        o.setTranslation(T_world_link[:3, 3])
        return o


@functools.lru_cache(maxsize=16)
def hand_links(hand) -> Links:
    """The :class:`Links` of a hand's collision pieces, built once per hand (the last 16)."""
    return Links(hand.collision_pieces())


# --------------------------------------------------------------------------- environment


class _Voxels:
    """Occupied voxels as one fcl object (octree or box BVH) and a summed-volume table."""

    def __init__(self, keys: np.ndarray, resolution: float, method: str):
        self.keys = keys
        self.n = len(keys)
        self.obj = None
        self.n_boxes = 0
        if self.n:
            if method == "octree":
                self.obj = _octree_object(keys, resolution)
            else:
                self.obj, self.n_boxes = _boxes_object(keys, resolution)
        self.grid = _SummedVolume(keys, resolution)


class Environment:
    """Obstacles of a scene: voxelised points, a support plane and meshes (world frame).

    Build it with :meth:`from_points`.

    Attributes
    ----------
    resolution : float
        Voxel edge (metres).
    method : str
        ``"octree"`` or ``"boxes"``.
    points_world : ndarray, shape (N, 3)
        The points that became voxels (support-plane points removed).
    support_plane : tuple (normal (3,), offset) or None
        Solid below: ``normal @ p + offset < 0``.
    mesh_names : tuple of str
    n_voxels : int
    n_boxes : int
        Merged boxes of the ``"boxes"`` method (0 for the octree).
    """

    def __init__(self):
        raise TypeError("Use Environment.from_points(...)")

    @classmethod
    def from_points(cls, points_world, resolution: float = 0.01, support_plane=None, meshes=(),
                    method: str = "octree", plane_tolerance: float | None = None,
                    ransac_seed: int = 0) -> Environment:
        """Build the obstacles.

        Parameters
        ----------
        points_world : array-like, shape (N, 3)
            Scene points in the world frame (metres); may be empty.
        resolution : float
            Voxel edge (metres), default 0.01: about a depth sensor's noise at 1 m.
        support_plane : None, (normal (3,), offset), or "ransac"
            ``normal @ p + offset = 0`` with the free side where it is positive;
            ``"ransac"`` fits it with :func:`fit_support_plane`.
        meshes : sequence of trimesh.Trimesh or (name, mesh) pairs, or dict name -> mesh
            Extra obstacles, in the world frame.
        method : {"octree", "boxes"}
            How the voxels are held: an octomap octree, or a BVH of merged voxel boxes.
        plane_tolerance : float, optional
            Points this close to the support plane (metres) are the plane's and are
            dropped from the cloud; default half the resolution (at least 5 mm for RANSAC).
        ransac_seed : int
            Seed of the RANSAC fit.
        """
        self = object.__new__(cls)
        pts = _check_points(points_world)
        resolution = float(resolution)
        if not resolution > 0:
            raise InputError(f"Expected a positive resolution in metres, got {resolution}")
        if method not in ("octree", "boxes"):
            raise InputError(f"Expected method 'octree' or 'boxes', got {method!r}")
        self.resolution = resolution
        self.method = method
        self.support_plane = None
        if isinstance(support_plane, str):
            if support_plane != "ransac":
                raise InputError(
                    "Expected support_plane None, (normal, offset) or 'ransac', "
                    f"got {support_plane!r}"
                )
            tol = max(0.5 * resolution, 0.005) if plane_tolerance is None else plane_tolerance
            n, d, _ = fit_support_plane(pts, distance_threshold=tol, seed=ransac_seed)
            self.support_plane = (n, d)
        elif support_plane is not None:
            try:
                n, d = support_plane
                n = np.asarray(n, dtype=np.float64).reshape(3)
                d = float(d)
            except (TypeError, ValueError):
                raise InputError(
                    f"Expected support_plane as (normal (3,), offset), got {support_plane!r}"
                ) from None
            norm = np.linalg.norm(n)
            if not norm > 0:
                raise InputError("Expected a non-zero support-plane normal, got zeros")
            self.support_plane = (n / norm, d / norm)
            tol = 0.5 * resolution if plane_tolerance is None else float(plane_tolerance)
        if self.support_plane is not None and len(pts):
            n, d = self.support_plane
            pts = pts[pts @ n + d > tol]
        self.points_world = pts
        self._keys = voxel_keys(pts, resolution)
        self._key_codes = (np.sort(linear_keys(self._keys)) if len(self._keys)
                           else np.zeros(0, np.int64))
        self.n_voxels = len(self._keys)
        self._voxels = _Voxels(self._keys, resolution, method)
        self.n_boxes = self._voxels.n_boxes
        self._split_cache: dict = {}
        import fcl

        self._plane = np.zeros(4)
        if self.support_plane is not None:
            self._plane[:3], self._plane[3] = self.support_plane
        self._request = fcl.CollisionRequest()
        self._voxel_probe = fcl.CollisionObject(fcl.Box(resolution, resolution, resolution))

        import fcl

        items = meshes.items() if isinstance(meshes, dict) else meshes
        self._meshes = []
        for i, item in enumerate(items):
            name, mesh = (item if isinstance(item, tuple) else (f"mesh{i}", item))
            v = np.asarray(mesh.vertices, dtype=np.float64)
            f = np.asarray(mesh.faces, dtype=np.int64)
            model = fcl.BVHModel()
            model.beginModel(len(f), len(v))
            model.addSubModel(v, [tuple(t) for t in f.tolist()])
            model.endModel()
            self._meshes.append((str(name), fcl.CollisionObject(model),
                                 v.min(axis=0), v.max(axis=0)))
        self.mesh_names = tuple(m[0] for m in self._meshes)
        return self

    def __repr__(self) -> str:
        return (f"Environment(method={self.method!r}, resolution={self.resolution}, "
                f"voxels={self.n_voxels}, "
                f"support_plane={self.support_plane is not None}, meshes={self.mesh_names})")

    def occupied(self, points_world) -> np.ndarray:
        """Mask of the points that fall in an occupied voxel, shape (N,)."""
        p = _check_points(points_world)
        if not self.n_voxels:
            return np.zeros(len(p), dtype=bool)
        codes = linear_keys(np.floor(p / self.resolution).astype(np.int64))
        i = np.searchsorted(self._key_codes, codes).clip(0, len(self._key_codes) - 1)
        return self._key_codes[i] == codes

    def _split(self, target_points: np.ndarray):
        """The voxels without the target's; the target's voxel keys, codes, and each point's voxel.

        Cached for the last few targets (by the array's identity, shape, sum and
        end rows): the candidates of one part are checked one after another
        with the same ``ignore_points_world``.
        """
        p = target_points
        key = (id(p), p.shape, float(p.sum()), p[:1].tobytes(), p[-1:].tobytes())
        hit = self._split_cache.get(key)
        if hit is not None:
            return hit
        point_codes = linear_keys(np.floor(p / self.resolution).astype(np.int64))
        codes = np.unique(point_codes)
        codes = codes[np.isin(codes, self._key_codes)] if self.n_voxels else codes[:0]
        all_codes = linear_keys(self._keys) if self.n_voxels else np.zeros(0, np.int64)
        is_target = np.isin(all_codes, codes)
        order = np.argsort(all_codes[is_target])
        # aligned with the sorted codes
        target_keys = np.ascontiguousarray(self._keys[is_target][order])
        if len(codes):
            idx = np.searchsorted(codes, point_codes).clip(0, len(codes) - 1)
            point_voxel = np.where(codes[idx] == point_codes, idx, -1)
        else:
            point_voxel = np.full(len(p), -1)
        rest = _Voxels(self._keys[~is_target], self.resolution, self.method)
        out = (rest, target_keys, codes, np.ascontiguousarray(point_voxel, dtype=np.int64))
        if len(self._split_cache) >= 4:
            self._split_cache.pop(next(iter(self._split_cache)))
        self._split_cache[key] = out
        return out


# --------------------------------------------------------------------------- queries


def check_links(env: Environment, links: Links, T_world_wrist: np.ndarray,
                T_wrist_links: np.ndarray,
                plane_clearance: float = 0.0, skip_plane=None, voxels: _Voxels | None = None,
                extra_keys=None, extra_keep=None, freed_voxels: int = 0) -> CollisionReport:
    """Check rigid links against the environment (the engine of :func:`check_hand`).

    Parameters
    ----------
    env : Environment
    links : Links
        The links' hulls (from a hand or an arm).
    T_world_wrist : ndarray, shape (4, 4)
        Pose of the frame the links are given in (the wrist, or an arm's base).
    T_wrist_links : ndarray, shape (L, 4, 4)
        The links in that frame.
    plane_clearance : float
        A link nearer than this to the support plane (metres) collides with it.
    skip_plane : ndarray of bool, shape (L,), optional
        Links exempt from the support plane and from the scene's points (an
        arm's base stands on the table, among the table's points, where it is
        mounted: it cannot move out of them).
    voxels : _Voxels, optional
        The point obstacles to use (default all of the environment's).
    extra_keys : ndarray of int64, shape (R, 3), optional
        More occupied voxels, tested one by one (a target's voxels).
    extra_keep : ndarray of bool, shape (R,), optional
        Which of ``extra_keys`` count (False: freed by the closing-region rule).
    freed_voxels : int
        Reported back as the number of voxels the closing-region rule freed.
    """
    import fcl

    T_world_links, lo, hi, counts, exact, plane_min = links.buffers()
    vox = env._voxels if voxels is None else voxels
    g = vox.grid
    touching = _collide.prefilter(T_world_wrist, T_wrist_links, links.center, links.half, g.table,
                          g.occupancy, g.origin, g.factor, g.shape, g.resolution, links.vertices,
                          links.vertex_link, env._plane,
                          links.no_skip if skip_plane is None else skip_plane, links.is_box,
                          T_world_links, lo, hi, counts, exact, plane_min)
    # 1. support plane: the lowest hull vertex of each link
    if env.support_plane is not None:
        j = int(np.argmin(plane_min))
        if plane_min[j] < plane_clearance:
            return CollisionReport(True, links.names[j], "support_plane",
                                   depth=float(-plane_min[j]), freed_voxels=freed_voxels)
    tests = 0
    request = env._request
    # 2. points: only links whose AABB touches an occupied voxel reach fcl
    fixed = np.zeros(len(links.names), bool) if skip_plane is None else np.asarray(skip_plane)
    if vox.obj is not None and touching:
        for i in np.flatnonzero((counts > 0) & ~fixed):
            if exact[i]:  # a box link meets an occupied voxel: no fcl call needed
                return CollisionReport(True, links.names[i], "points", freed_voxels=freed_voxels,
                                       exact_tests=tests)
            tests += 1
            obj = links.place(i, T_world_links[i])
            if fcl.collide(obj, vox.obj, request, fcl.CollisionResult()):
                return CollisionReport(True, links.names[i], "points", freed_voxels=freed_voxels,
                                       exact_tests=tests)
    if extra_keys is not None and len(extra_keys):
        keep = np.ones(len(extra_keys), dtype=bool) if extra_keep is None else extra_keep
        pairs = np.empty((len(links.names) * len(extra_keys), 2), dtype=np.int64)
        m = _collide.voxel_pairs(T_world_links, links.center, links.half, lo, hi, extra_keys, keep,
                         env.resolution, pairs)
        probe = env._voxel_probe
        r = env.resolution
        for i, j in pairs[:m].tolist():
            tests += 1
            probe.setTranslation((extra_keys[j] + 0.5) * r)
            if fcl.collide(links.place(i, T_world_links[i]), probe, request, fcl.CollisionResult()):
                return CollisionReport(True, links.names[i], "points", freed_voxels=freed_voxels,
                                       exact_tests=tests)
    # 3. meshes
    for name, mobj, mlo, mhi in env._meshes:
        overlap = np.all((lo <= mhi) & (hi >= mlo), axis=1)
        for i in np.flatnonzero(overlap):
            tests += 1
            if fcl.collide(links.place(i, T_world_links[i]), mobj, request, fcl.CollisionResult()):
                return CollisionReport(True, links.names[i], f"mesh:{name}",
                                       freed_voxels=freed_voxels, exact_tests=tests)

    return CollisionReport(False, freed_voxels=freed_voxels, exact_tests=tests)


def check_hand(env: Environment, hand, T_world_wrist, q, ignore_points_world=None, grasp_type=None,
               plane_clearance: float = 0.0) -> CollisionReport:
    """Check a hand at a wrist pose and finger configuration against the environment.

    Parameters
    ----------
    env : Environment
    hand : Hand or str
        A :class:`graspmatch.robots.hands.Hand`, or a name for
        :func:`graspmatch.robots.hands.load_hand`.
    T_world_wrist : array-like, shape (4, 4)
        Wrist pose in the world frame.
    q : array-like, shape (n,)
        Finger configuration.
    ignore_points_world : array-like, shape (M, 3), optional
        Points of the target part. Those inside ``hand.closing_region(grasp_type)``
        at ``T_world_wrist`` free their voxels for this query (the fingers close
        there); needs ``grasp_type``.
    grasp_type : str, optional
        Which closing region applies.
    plane_clearance : float
        Minimum distance to the support plane (metres); 0 allows touching.

    Returns
    -------
    CollisionReport
        ``bool(report)`` is True when the hand collides; ``report.link`` and
        ``report.obstacle`` say which link hit what.
    """
    hand = load_hand(hand)
    T_world_wrist = _check_T(T_world_wrist, "T_world_wrist")
    T_wrist_links = hand.collision_piece_poses(q)
    links = hand_links(hand)
    if ignore_points_world is None:
        return check_links(env, links, T_world_wrist, T_wrist_links, plane_clearance)
    if grasp_type is None:
        raise InputError(
            "Expected grasp_type with ignore_points_world (it picks the closing region), got None; "
            f"pass one of {hand.grasp_types}"
        )
    pts = _check_points(ignore_points_world, "ignore_points_world")
    rest, target_keys, target_codes, point_voxel = env._split(pts)
    # placed by hand: OrientedBox.transform would check T_world_wrist again and copy
    # (check_hand with a part: 42 against 185 us a call, on the engine's candidate path)
    box = hand.closing_region(grasp_type)
    R = T_world_wrist[:3, :3] @ box.rotation
    c = T_world_wrist[:3, :3] @ box.centre + T_world_wrist[:3, 3]
    e = box.extents
    keep = np.empty(len(target_codes), dtype=bool)
    freed = _collide.free_in_region(pts, point_voxel, c, np.ascontiguousarray(R), 0.5 * e, keep)
    return check_links(env, links, T_world_wrist, T_wrist_links, plane_clearance, voxels=rest,
                       extra_keys=target_keys, extra_keep=keep, freed_voxels=int(freed))


def check_arm(env: Environment, arm, q, hand_q=None, plane_clearance: float = 0.0,
              skip_plane_links=None, T_env_world=None) -> CollisionReport:
    """Check an arm's links (and optionally its mounted hand) against the environment.

    Parameters
    ----------
    env : Environment
    arm : graspmatch.robots.arm.Arm
    q : array-like, shape (7,)
        Arm configuration.
    hand_q : array-like, optional
        Finger configuration; when given, the hand's links are checked too.
    plane_clearance : float
        Minimum distance to the support plane (metres).
    skip_plane_links : tuple of str, optional
        Links exempt from the support-plane and the points tests (default the
        arm's base link, which stands on the table where it is mounted).
    T_env_world : array-like, shape (4, 4), optional
        Where the environment was built in another frame than the arm's world:
        the arm's world in the environment's frame (default identity).
    """
    if skip_plane_links is None:
        skip_plane_links = (getattr(arm, "base_link", ""),)
    links, T_world_base, T_base_links = arm.collision_links(q, hand_q)
    if T_env_world is not None:
        T_world_base = _check_T(T_env_world, "T_env_world") @ T_world_base
    skip = np.array([n in skip_plane_links for n in links.names])
    return check_links(env, links, T_world_base, T_base_links, plane_clearance, skip)

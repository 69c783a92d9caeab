"""Tabletop scenes: objects standing on a table at random positions and yaws.

World frame: z up, the table top is the plane z = ``table_height``, centred on
the world origin, ``table_size`` (x, y) in metres. Every object stands upright
on the table (its frame's z = 0 plane on the table top) and is turned about z
only. A scene keeps its ground truth: each object's pose ``T_world_obj``, its
mesh and its part labels.

Objects are kept apart by their footprints: the convex hull of the object's
outline seen from above, which is conservative for concave outlines (a pan and
its handle), so two objects placed here never touch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Sequence

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.sim.objects import SimObject, list_objects, make_object, part_mesh

if TYPE_CHECKING:
    import trimesh

__all__ = ["TABLE_ID", "Scene", "make_scene"]

TABLE_ID = -2
"""Object id of the table in labels (``-1`` means no object)."""


@dataclass(frozen=True, eq=False)
class Scene:
    """Objects on a table, with their ground-truth poses.

    Attributes
    ----------
    objects : tuple of SimObject
        The objects; ``objects[target_index]`` is the one to grasp.
    T_world_obj : ndarray, shape (n, 4, 4)
        Pose of each object in the world frame.
    table : trimesh.Trimesh
        The table top, a slab whose upper face is the plane z = ``table_height``.
    table_height : float
        Height of the table top in the world frame, metres.
    table_size : tuple of float
        Size of the table top along world x and y, metres.
    target_index : int
        Index of the target object (0 for scenes from :func:`make_scene`).
    seed : int or None
        The seed the scene was drawn with.
    """

    objects: tuple
    T_world_obj: np.ndarray
    table: trimesh.Trimesh
    table_height: float = 0.0
    table_size: tuple = (0.8, 0.6)
    target_index: int = 0
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.objects)

    @property
    def target(self) -> SimObject:
        """The object to grasp."""
        return self.objects[self.target_index]

    @property
    def T_world_target(self) -> np.ndarray:
        """Pose of the target in the world frame, shape (4, 4)."""
        return self.T_world_obj[self.target_index].copy()

    def _check_index(self, object_index: int) -> int:
        if not -len(self.objects) <= int(object_index) < len(self.objects):
            raise InputError(
                f"Expected an object index in [0, {len(self.objects)}), got {object_index}"
            )
        return int(object_index) % len(self.objects)

    def object_mesh_world(self, object_index: int) -> trimesh.Trimesh:
        """One object's mesh in the world frame (a new mesh, metres)."""
        i = self._check_index(object_index)
        mesh = self.objects[i].mesh.copy()
        mesh.apply_transform(self.T_world_obj[i])
        return mesh

    def part_mesh_world(self, object_index: int, part_name: str) -> trimesh.Trimesh:
        """One part of one object in the world frame (an open mesh, metres).

        Parameters
        ----------
        object_index : int
            Index into :attr:`objects`.
        part_name : str
            One of that object's ``part_names``.
        """
        i = self._check_index(object_index)
        mesh = part_mesh(self.objects[i], part_name)
        mesh.apply_transform(self.T_world_obj[i])
        return mesh

    @cached_property
    def world_arrays(self) -> tuple:
        """Everything in the scene (objects, then the table) as read-only arrays, world frame.

        Returns
        -------
        vertices : ndarray, shape (V, 3)
            Metres.
        faces : ndarray of int64, shape (F, 3)
        object_ids : ndarray of int64, shape (F,)
            Index into :attr:`objects`, or ``TABLE_ID`` for the table.
        part_ids : ndarray of int64, shape (F,)
            Index into that object's ``part_names``; -1 for the table.
        """
        vertices, faces, object_ids, part_ids = [], [], [], []
        offset = 0
        for i, (obj, T) in enumerate(zip(self.objects, self.T_world_obj)):
            v = obj.mesh.vertices @ T[:3, :3].T + T[:3, 3]
            vertices.append(v)
            faces.append(obj.mesh.faces + offset)
            object_ids.append(np.full(len(obj.mesh.faces), i, dtype=np.int64))
            part_ids.append(np.asarray(obj.face_parts, dtype=np.int64))
            offset += len(v)
        vertices.append(np.asarray(self.table.vertices, dtype=np.float64))
        faces.append(np.asarray(self.table.faces, dtype=np.int64) + offset)
        object_ids.append(np.full(len(self.table.faces), TABLE_ID, dtype=np.int64))
        part_ids.append(np.full(len(self.table.faces), -1, dtype=np.int64))
        arrays = tuple(np.concatenate(a) for a in (vertices, faces, object_ids, part_ids))
        for a in arrays:
            a.setflags(write=False)
        return arrays

    def world_mesh(self) -> trimesh.Trimesh:
        """Everything in the scene (objects, then the table) as one mesh, world frame.

        Its faces line up with :meth:`face_labels`.
        """
        import trimesh

        vertices, faces, _, _ = self.world_arrays
        return trimesh.Trimesh(vertices=vertices.copy(), faces=faces.copy(), process=False)

    def face_labels(self) -> tuple:
        """Ground-truth labels of the faces of :meth:`world_mesh`.

        Returns
        -------
        object_ids : ndarray of int64, shape (F,)
            Index into :attr:`objects`, or ``TABLE_ID`` (-2) for the table.
        part_ids : ndarray of int64, shape (F,)
            Index into that object's ``part_names``; -1 for the table.
        """
        _, _, object_ids, part_ids = self.world_arrays
        return object_ids, part_ids

    def object_index(self, name: str) -> int:
        """Index of the first object called ``name``."""
        for i, obj in enumerate(self.objects):
            if obj.name == name:
                return i
        raise InputError(
            f"Expected the name of an object in the scene, one of "
            f"{[o.name for o in self.objects]}, got {name!r}"
        )


def _table_mesh(size: tuple, height: float, thickness: float) -> trimesh.Trimesh:
    import trimesh

    box = trimesh.creation.box(extents=(size[0], size[1], thickness))
    vertices = np.array(box.vertices, dtype=np.float64)
    # set the top face exactly at the table height (no rounding from a translation)
    top = vertices[:, 2] > 0.0
    vertices[top, 2] = height
    vertices[~top, 2] = height - thickness
    return trimesh.Trimesh(vertices=vertices, faces=np.array(box.faces), process=False)


def _footprint(obj: SimObject) -> np.ndarray:
    """Convex outline of the object seen from above, object frame, shape (k, 2), CCW."""
    from scipy.spatial import ConvexHull

    xy = np.asarray(obj.mesh.vertices[:, :2], dtype=np.float64)
    hull = ConvexHull(xy)
    return xy[hull.vertices]


def _separated(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """True if convex polygons a and b are at least ``gap`` apart along some edge normal."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        pa = a @ normals.T
        pb = b @ normals.T
        apart = (pa.min(axis=0) - pb.max(axis=0) >= gap) | (pb.min(axis=0) - pa.max(axis=0) >= gap)
        if np.any(apart):
            return True
    return False


def _as_object(item) -> SimObject:
    if isinstance(item, SimObject):
        return item
    if isinstance(item, str):
        return make_object(item)
    raise InputError(
        f"Expected an object name from list_objects() or a SimObject, got {type(item).__name__}"
    )


def make_scene(
    target,
    seed: int | None = None,
    distractors: int | Sequence = 0,
    table_size: tuple = (0.8, 0.6),
    table_height: float = 0.0,
    *,
    margin: float = 0.02,
    gap: float = 0.02,
    table_thickness: float = 0.03,
    max_tries: int = 500,
) -> Scene:
    """Stand a target object, and optionally distractors, on a table.

    Parameters
    ----------
    target : str or SimObject
        The object to grasp: a name from :func:`list_objects` or a built object.
    seed : int, optional
        Seed of the placement (and of the choice of distractors); the same seed
        gives the same scene.
    distractors : int or sequence of (str or SimObject)
        How many other catalogue objects to add (drawn without replacement
        from the catalogue, the target's name excluded), or the objects themselves.
    table_size : tuple of float
        Size of the table top along world x and y, metres.
    table_height : float
        Height of the table top (world z), metres.
    margin : float
        Smallest distance from an object's outline to the table edge, metres.
    gap : float
        Smallest distance between two objects' outlines, metres.
    table_thickness : float
        Thickness of the table slab, metres.
    max_tries : int
        Placements drawn per object before giving up.

    Returns
    -------
    Scene
        ``objects[0]`` is the target.

    Raises
    ------
    InputError
        If an argument is malformed, or the objects do not fit on the table.
    """
    table_size = tuple(float(s) for s in np.broadcast_to(np.asarray(table_size, float), (2,)))
    if not all(math.isfinite(s) and s > 0 for s in table_size):
        raise InputError(f"Expected a positive table_size (x, y) in metres, got {table_size}")
    table_height = float(table_height)
    if not math.isfinite(table_height):
        raise InputError(f"Expected a finite table_height in metres, got {table_height}")
    rng = np.random.default_rng(seed)
    objects = [_as_object(target)]
    if isinstance(distractors, (int, np.integer)):
        if distractors < 0:
            raise InputError(f"Expected distractors >= 0, got {distractors}")
        pool = [n for n in list_objects() if n != objects[0].name]
        replace = distractors > len(pool)
        names = rng.choice(pool, size=int(distractors), replace=replace)
        objects += [make_object(str(n)) for n in names]
    else:
        objects += [_as_object(d) for d in distractors]

    half = np.array(table_size) / 2.0 - margin
    placed_outlines = []
    poses = []
    for obj in objects:
        outline = _footprint(obj)
        for _ in range(max_tries):
            yaw = rng.uniform(0.0, 2.0 * math.pi)
            c, s = math.cos(yaw), math.sin(yaw)
            rotated = outline @ np.array([[c, s], [-s, c]])
            lo = -half - rotated.min(axis=0)
            hi = half - rotated.max(axis=0)
            if np.any(lo > hi):
                continue
            xy = rng.uniform(lo, hi)
            world = rotated + xy
            if all(_separated(world, other, gap) for other in placed_outlines):
                break
        else:
            raise InputError(
                f"Could not place {obj.name!r} on a {table_size[0]:.2f} x {table_size[1]:.2f} m "
                f"table beside {len(placed_outlines)} other objects in {max_tries} tries; "
                "use fewer distractors or a bigger table"
            )
        placed_outlines.append(world)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = xy
        T[2, 3] = table_height
        poses.append(T)
    T_world_obj = np.stack(poses)
    T_world_obj.setflags(write=False)
    return Scene(
        objects=tuple(objects),
        T_world_obj=T_world_obj,
        table=_table_mesh(table_size, table_height, float(table_thickness)),
        table_height=table_height,
        table_size=table_size,
        target_index=0,
        seed=seed,
    )

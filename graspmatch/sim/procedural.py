"""Seeded shape generators for the procedural object catalogue.

The pieces :mod:`graspmatch.sim.objects` needs beyond plain solids: a smooth
seeded noise field and the warps that bend a solid by it without folding it
(organic shapes: stones, potatoes, fruit), random unions of boxes, cylinders
and spheres (compound shapes), and the stable resting pose of an arbitrary
solid on a table.

Everything here is deterministic: the same seed gives the same numbers, and so
the same shape, on every call. Lengths in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graspmatch.exceptions import InputError

__all__ = [
    "NoiseField",
    "random_pieces",
    "resting_transform",
    "warp_cylindrical",
    "warp_radial",
]


@dataclass(frozen=True)
class NoiseField:
    """A smooth scalar field on R^3: a seeded sum of plane waves, values in [-1, 1].

    Attributes
    ----------
    directions : ndarray, shape (k, 3)
        Unit propagation direction of each wave.
    frequencies : ndarray, shape (k,)
        Angular frequency of each wave, radians per unit of the input.
    phases : ndarray, shape (k,)
        Phase of each wave, radians.
    weights : ndarray, shape (k,)
        Positive amplitude of each wave; they sum to 1, so the field stays in [-1, 1].
    """

    directions: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_seed(cls, seed: int, frequency: float = 2.0, waves: int = 6) -> NoiseField:
        """A field with ``waves`` waves of frequencies between 0.5 and 1.5 times ``frequency``.

        Parameters
        ----------
        seed : int
            Seed of the directions, frequencies and phases.
        frequency : float
            Typical angular frequency, radians per unit of the input. On the
            unit sphere, 2 gives a few broad bumps, 5 a knobbly surface.
        waves : int
            Number of plane waves summed.
        """
        if not (math.isfinite(frequency) and frequency > 0.0) or int(waves) < 1:
            raise InputError(f"Expected a positive frequency and waves >= 1, got "
                             f"frequency={frequency!r}, waves={waves!r}")
        rng = np.random.default_rng(int(seed))
        directions = rng.normal(size=(int(waves), 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        frequencies = frequency * rng.uniform(0.5, 1.5, int(waves))
        phases = rng.uniform(0.0, 2.0 * math.pi, int(waves))
        weights = 1.0 / frequencies  # broad waves carry more of the shape than fine ones
        return cls(directions, frequencies, phases, weights / weights.sum())

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Field values at ``points``, shape (N, 3) -> (N,)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        arg = (points @ self.directions.T) * self.frequencies + self.phases
        return np.sin(arg) @ self.weights


def warp_radial(solid, field: NoiseField, amplitude: float, centre=(0.0, 0.0, 0.0)):
    """Scale each point's distance from ``centre`` by ``1 + amplitude * field(direction)``.

    The factor depends on the direction from ``centre`` only, so every ray from
    the centre is stretched by one positive factor: a solid that is
    star-shaped about ``centre`` (a sphere, an ellipsoid) stays a valid,
    unfolded solid for any ``amplitude`` below 1.

    Parameters
    ----------
    solid : manifold3d.Manifold
    field : NoiseField
        Evaluated on unit directions.
    amplitude : float
        Relative bump height, in [0, 1).
    centre : array-like, shape (3,)
        Centre of the rays, metres.

    Returns
    -------
    manifold3d.Manifold
    """
    _check_amplitude(amplitude)
    centre = np.asarray(centre, dtype=np.float64).reshape(3)

    def bend(points):
        offset = np.asarray(points, dtype=np.float64) - centre
        length = np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-12)
        scale = 1.0 + amplitude * field(offset / length)
        return centre + offset * scale[:, None]

    return solid.warp_batch(bend)


def warp_cylindrical(solid, field: NoiseField, amplitude: float, length: float):
    """Scale each point's distance from the z axis by ``1 + amplitude * field(u)``.

    ``u = (cos a, sin a, z / length)`` for a point at azimuth ``a`` and height ``z``.

    Heights are kept and every horizontal ray from the axis is stretched by one
    positive factor, so a solid of revolution about z (whose horizontal
    slices are discs) stays a valid solid for any ``amplitude`` below 1.

    Parameters
    ----------
    solid : manifold3d.Manifold
    field : NoiseField
    amplitude : float
        Relative bump height, in [0, 1).
    length : float
        Height over which the field changes by about one wave, metres.

    Returns
    -------
    manifold3d.Manifold
    """
    _check_amplitude(amplitude)
    length = float(length)

    def bend(points):
        points = np.asarray(points, dtype=np.float64)
        rho = np.maximum(np.linalg.norm(points[:, :2], axis=1), 1e-12)
        where = np.column_stack([points[:, 0] / rho, points[:, 1] / rho, points[:, 2] / length])
        scale = 1.0 + amplitude * field(where)
        out = points.copy()
        out[:, :2] *= scale[:, None]
        return out

    return solid.warp_batch(bend)


def _check_amplitude(amplitude: float) -> None:
    if not (math.isfinite(amplitude) and 0.0 <= amplitude < 1.0):
        raise InputError(f"Expected a warp amplitude in [0, 1), got {amplitude!r}")


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation matrix, shape (3, 3)."""
    w, x, y, z = rng.normal(size=4)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# per-axis fractions of a piece's half size that keep a point inside it (with a margin)
_INSIDE = {
    "box": np.array([0.9, 0.9, 0.9]),
    "cylinder": np.array([0.65, 0.65, 0.9]),  # a square in the disc has half side r / sqrt 2
    "sphere": np.array([0.55, 0.55, 0.55]),  # a cube in the ball has half side r / sqrt 3
}


def random_pieces(seed: int, count: int, size: float, max_extent: float, segments: int = 32):
    """A connected union of ``count`` random boxes, cylinders and spheres, as its pieces.

    Each piece after the first is centred at a random point inside an earlier
    piece, so the pieces overlap and their union is one solid. Draws are
    repeated (from the same generator, so still deterministic) until the
    union's bounding box is at most ``max_extent`` along every axis.

    Parameters
    ----------
    seed : int
        Seed of every draw; the same seed gives the same pieces.
    count : int
        Number of pieces, at least 1.
    size : float
        Typical size of a piece, metres: box sides and cylinder lengths are
        drawn between 0.4 and 1.2 times it, radii between 0.2 and 0.5 times it.
    max_extent : float
        Largest allowed size of the union along x, y and z, metres.
    segments : int
        Facets around cylinders and spheres.

    Returns
    -------
    list of manifold3d.Manifold
        The pieces, in an arbitrary frame near the origin.

    Raises
    ------
    InputError
        If no draw fits ``max_extent`` (it is too small for ``size``).
    """
    import manifold3d

    mf = manifold3d.Manifold
    if int(count) < 1 or not size > 0.0 or not max_extent > 0.0:
        raise InputError(f"Expected count >= 1, size > 0 and max_extent > 0, got count={count!r}, "
                         f"size={size!r}, max_extent={max_extent!r}")
    rng = np.random.default_rng(int(seed))
    for _ in range(200):
        pieces, shapes = [], []
        for k in range(int(count)):
            shape = ("box", "cylinder", "sphere")[int(rng.integers(3))]
            if shape == "box":
                half = 0.5 * size * rng.uniform(0.4, 1.2, 3)
                piece = mf.cube(tuple(2.0 * half), True)
            elif shape == "cylinder":
                radius = size * rng.uniform(0.2, 0.5)
                height = size * rng.uniform(0.4, 1.2)
                half = np.array([radius, radius, 0.5 * height])
                piece = mf.cylinder(height, radius, radius, segments, True)
            else:
                radius = size * rng.uniform(0.2, 0.5)
                half = np.full(3, radius)
                piece = mf.sphere(radius, segments)
            R = _random_rotation(rng)
            if k == 0:
                centre = np.zeros(3)
            else:
                j = int(rng.integers(k))
                R_j, centre_j, half_j, shape_j = shapes[j]
                # a point inside piece j: within its box, or within the box inscribed in it
                inside = half_j * _INSIDE[shape_j]
                centre = centre_j + R_j @ (inside * rng.uniform(-1.0, 1.0, 3))
            shapes.append((R, centre, half, shape))
            T = np.zeros((3, 4))
            T[:, :3] = R
            T[:, 3] = centre
            pieces.append(piece.transform(T))
        lo = np.min([p.bounding_box()[:3] for p in pieces], axis=0)
        hi = np.max([p.bounding_box()[3:] for p in pieces], axis=0)
        if np.all(hi - lo <= max_extent):
            return pieces
    raise InputError(f"Could not draw {count} pieces of size {size} m within {max_extent} m; "
                     "raise max_extent or lower size")


def resting_transform(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The pose in which a solid lies most stably on the table plane z = 0.

    Candidate poses put one face of the convex hull on the table; the centre
    of mass (uniform density) must project inside that face. Among them the
    one that needs the largest tilt to topple wins: the largest ratio of the
    centre of mass's distance to the face's edge over its height above the
    face. The winner is then turned about z so that its widest horizontal
    direction is x, and shifted so that the lowest point is at z = 0 and the
    horizontal bounding box is centred on the origin.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Vertices of a closed mesh, metres.
    faces : ndarray of int, shape (F, 3)
        Outward-wound triangles.

    Returns
    -------
    T_rest_mesh : ndarray, shape (4, 4)
        Rigid transform from the mesh's frame to the resting frame.

    Raises
    ------
    InputError
        If the mesh is not a closed solid of positive volume.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, dtype=np.float64),
                           faces=np.asarray(faces, dtype=np.int64), process=False)
    if not mesh.is_watertight or mesh.volume <= 0.0:
        raise InputError("Expected a closed solid of positive volume to rest on the table")
    com = np.asarray(mesh.center_mass, dtype=np.float64)
    hull = mesh.convex_hull
    corners = hull.vertices[hull.faces]  # (F, 3, 3), counter-clockwise seen from outside
    normals = np.asarray(hull.face_normals, dtype=np.float64)
    height = np.einsum("ij,ij->i", corners[:, 0] - com, normals)
    # distance of the centre of mass, seen along each face's normal, inside each edge
    inside = np.empty((len(corners), 3))
    for k in range(3):
        a, b = corners[:, k], corners[:, (k + 1) % 3]
        edge = b - a
        inside[:, k] = np.einsum("ij,ij->i", np.cross(edge, com - a), normals) / np.maximum(
            np.linalg.norm(edge, axis=1), 1e-300)
    margin = inside.min(axis=1)
    normal_of = normals.copy()
    # coplanar faces form one polygon: only its outline's edges count
    for facet in hull.facets:
        facet = np.asarray(facet)
        edges = {}
        for f in facet:
            for k in range(3):
                edges[(hull.faces[f, k], hull.faces[f, (k + 1) % 3])] = inside[f, k]
        outline = [d for (i, j), d in edges.items() if (j, i) not in edges]
        margin[facet] = min(outline)
        normal_of[facet] = normals[facet[0]]
    ok = (height > 0.0) & (margin > 0.0)
    if not np.any(ok):
        raise InputError("Found no face of the convex hull that the solid can rest on")
    score = np.where(ok, margin / np.where(ok, height, 1.0), -np.inf)
    best = normal_of[int(np.argmax(score))]
    T = trimesh.geometry.align_vectors(best, (0.0, 0.0, -1.0))
    placed = trimesh.transform_points(mesh.vertices, T)
    xy = placed[:, :2] - placed[:, :2].mean(axis=0)
    _, vectors = np.linalg.eigh(xy.T @ xy)
    widest = vectors[:, 1]
    yaw = -math.atan2(widest[1], widest[0])
    c, s = math.cos(yaw), math.sin(yaw)
    T_yaw = np.eye(4)
    T_yaw[:2, :2] = [[c, -s], [s, c]]
    T = T_yaw @ T
    placed = trimesh.transform_points(mesh.vertices, T)
    lo, hi = placed.min(axis=0), placed.max(axis=0)
    T_shift = np.eye(4)
    T_shift[:3, 3] = (-0.5 * (lo[0] + hi[0]), -0.5 * (lo[1] + hi[1]), -lo[2])
    return T_shift @ T

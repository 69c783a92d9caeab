"""Completing the unseen side of a part seen by one depth sensor.

A depth sensor sees the front of a part only. The grasp engine needs its back
too: as an obstacle for the open hand and as surface to close the fingers on.
:func:`complete_part` adds points on the hidden side in one of two ways.

``"symmetry"`` (after Bohg et al. 2011, "Mind the Gap - Robotic Grasping under
Incomplete Observation"): man-made parts standing on a table are often
mirror-symmetric about a plane that contains the table's normal. The visible
points are mirrored about candidate vertical planes and each candidate is
checked against the free space of the view (:class:`FreeSpace`). The best
plane wins if its added points are consistent enough; otherwise the part is
extruded.

``"extrude"``: the visible points are swept away from the sensor along the
horizontal viewing direction by the part's visible width and down to the
support plane, and the boundary of that solid behind the visible surface is
added: a conservative guess that assumes nothing about the shape.

Scoring a plane (:func:`score_planes`, :func:`pick_plane`). Each mirrored
point at range ``r`` from the sensor is compared with ``R``, the nearest range
the sensor observed within about two angular point spacings of its ray. It is
*seen through* when ``R > r + tolerance`` after the point is moved the
tolerance into the part against its mirrored normal (the sensor saw past
where it would be), *hidden* when ``r > R + tolerance`` (it lies behind the
observed surface, where a true completion must lie), and *unknown* when the
sensor saw nothing near its ray. A plane's evidence is ``hidden - 10 seen -
unknown`` (shares of the mirrored points). For each plane angle the nearest
offset whose evidence is within 0.03 of that angle's best is taken: beyond
the true plane the copy stays hidden, so the evidence stays flat, while
nearer planes push points in front of the visible surface or past its
silhouette, where the sensor saw through. Angles are compared by their best
evidence, less ``0.1 (angle / 60 degrees)^2`` so that of planes explaining the
view alike (a body of revolution has one at every angle) the one facing the
sensor, whose copy covers most of the back, wins. A plane through the front
surface adds nothing hidden and loses. The winner's completion is kept if its
consistency, the share of its added points not seen through (points the
sensor saw nothing near count as consistent), reaches ``min_consistency``.

The search: the plane's normal is turned about the vertical within +-60
degrees of the horizontal viewing direction (10 degree steps) and the plane
offset from the visible points' centroid away from the sensor by -E/4 to E
(E the visible horizontal extent, steps of E/16), then refined around the
winner: +-10 degrees in 2.5 degree steps, +-1 coarse step in steps of a
quarter of it or half the point spacing, whichever is finer. Up to 600 of the
visible points (thinned at the point spacing, a fixed draw) are scored;
points within 2 mm of the support plane are not, as the table there is at
the same range as the mirrored point.

The extrusion is cut by the same free space: each column of the swept solid
ends below the lowest point of it the sensor saw through, so the added
boundary follows the part's shadow rather than filling space seen empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graspmatch.core.voxels import linear_keys
from graspmatch.exceptions import InputError, brief

__all__ = ["COMPLETION_METHODS", "Completion", "FreeSpace", "PlaneScores", "complete_part",
           "mirror", "score_planes"]

#: methods of :func:`complete_part`
COMPLETION_METHODS = ("symmetry", "extrude", None)
#: plane normals searched: degrees about the vertical from the horizontal viewing direction
ANGLE_RANGE_DEG = 60.0
ANGLE_STEP_DEG = 10.0
#: plane offsets searched: steps over the visible horizontal extent E (from -E/4 to E)
OFFSET_STEPS = 16
#: weight of the share of mirrored points in seen-through free space, against the share
#: hidden behind the surface: a plane loses its whole gain once a tenth is seen through
SEEN_THROUGH_WEIGHT = 10.0
#: weight of the share of mirrored points where the sensor saw nothing: no evidence for
#: or against them, but a true completion lies behind the part, where the sensor saw it
UNKNOWN_WEIGHT = 1.0
#: a plane's offset is the nearest whose evidence is within this of the best at its
#: angle: free space cannot see how deep the back is (beyond the true plane the evidence
#: stays flat), while nearer planes put points where the sensor saw through. 0.01 to
#: 0.03 gave the same median error on simulated views (2.6-2.9 mm), 0.1 twice as many
#: completions off by more than 5 mm
KNEE_MARGIN = 0.03
#: weight of the squared plane angle (over ANGLE_RANGE_DEG): of planes alike (a body of
#: revolution has one through its axis at every angle), the one facing the sensor,
#: whose mirror covers the most of the back
ANGLE_WEIGHT = 0.1
#: visible points this close to the support plane (metres) are not scored
PLANE_MARGIN = 0.002
#: the most visible points mirrored per candidate plane while scoring (a fixed draw):
#: 500 and 800 gave the same errors on simulated views, 300 larger ones
SCORE_POINTS = 600
#: angular bins of the free-space image, in angular point spacings of the view
BIN_SPACINGS = 1.5
#: holes in the free-space image up to about twice this many bins across are filled:
#: surfaces seen at grazing angles give no returns (a 10 cm face seen at 80 degrees from
#: 0.6 m is an 11-bin strip), and what the sensor did not see is not free space
HOLE_BINS = 8
#: the most bins of a free-space image; beyond it the bins grow
MAX_BINS = 1 << 22
#: rays more than this angle (radians) off the view's axis are not imaged
MAX_OFF_AXIS = 1.35


@dataclass(frozen=True)
class Completion:
    """Points added on the unseen side of a part, all in the input frame.

    Attributes
    ----------
    points : ndarray, shape (K, 3)
        The added points only (not the observed ones), metres.
    normals : ndarray, shape (K, 3)
        Unit outward normals of the added points.
    method : {"symmetry", "extrude"} or None
        How they were made; None when nothing was added.
    consistency : float
        Share in [0, 1] of the added points not in free space the sensor saw
        through (1.0 when nothing was added).
    plane : tuple (ndarray (3,), float) or None
        The symmetry plane ``(n, d)`` with ``n . p + d = 0``, ``n`` a unit
        vector pointing away from the sensor, or None.
    candidates : int
        How many symmetry planes were scored.
    """

    points: np.ndarray
    normals: np.ndarray
    method: str | None
    consistency: float
    plane: tuple | None
    candidates: int

    def __len__(self):
        return self.points.shape[0]

    def to_dict(self) -> dict:
        """A JSON-ready summary: method, consistency, number of points, plane [nx, ny, nz, d]."""
        plane = None
        if self.plane is not None:
            plane = [float(v) for v in self.plane[0]] + [float(self.plane[1])]
        return {"method": self.method, "consistency": float(self.consistency),
                "points": int(len(self)), "plane": plane}


def _result(points, normals, method, consistency, plane, candidates) -> Completion:
    for a in (points, normals):
        a.setflags(write=False)
    return Completion(points, normals, method, float(consistency), plane, int(candidates))


def _empty(candidates=0) -> Completion:
    return _result(np.zeros((0, 3)), np.zeros((0, 3)), None, 1.0, None, candidates)


def _as_points(value, name, n=None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"Expected {name} as an (N, 3) array of numbers, got "
                         f"{brief(value)}") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"Expected {name} with shape (N, 3), got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise InputError(f"Expected {name} with shape ({n}, 3), one row per part point, got "
                         f"shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
        raise InputError(f"{name} holds {bad} rows with NaN or inf; drop them first")
    return np.ascontiguousarray(arr)


def _as_vector(value, name) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.isfinite(arr).all():
        raise InputError(f"Expected {name} as 3 finite numbers (x y z), got {brief(value)}")
    return arr


def _positive(value, name) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"Expected {name} as a positive length in metres, got {brief(value)}")
    return v


def _as_plane(support_plane, points, viewpoint):
    """The support plane (n, d), unit normal on the viewpoint's side; z-up under the points."""
    if support_plane is None:
        return np.array([0.0, 0.0, 1.0]), -float(points[:, 2].min())
    try:
        n, d = support_plane
        n = np.asarray(n, dtype=np.float64)
        d = float(d)
    except (TypeError, ValueError):
        raise InputError(f"Expected support_plane as (normal (3,), offset d) with n . p + d = 0, "
                         f"got {brief(support_plane)}") from None
    norm = np.linalg.norm(n) if n.shape == (3,) else 0.0
    if n.shape != (3,) or not np.isfinite(n).all() or not np.isfinite(d) or norm < 1e-9:
        raise InputError(f"Expected support_plane as (normal (3,), offset d) with a finite "
                         f"non-zero normal, got {brief(support_plane)}")
    n, d = n / norm, d / norm
    if n @ viewpoint + d < 0:  # the free side is the sensor's side
        n, d = -n, -d
    return n, d


def _voxel_thin(points, normals, voxel):
    """Mean point and mean (renormalised) normal per voxel of edge ``voxel`` metres."""
    if len(points) == 0:
        return points, normals
    keys = linear_keys(np.floor(points / voxel).astype(np.int64))
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    k = len(counts)
    p = np.stack([np.bincount(inverse, weights=points[:, i], minlength=k)
                  for i in range(3)], axis=1) / counts[:, None]
    n = np.stack([np.bincount(inverse, weights=normals[:, i], minlength=k)
                  for i in range(3)], axis=1)
    norm = np.linalg.norm(n, axis=1)
    first = np.full(k, -1)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    bad = norm < 1e-9
    n[bad] = normals[first[bad]]
    norm[bad] = 1.0
    return p, n / norm[:, None]


def _unit_rows(normals):
    norm = np.linalg.norm(normals, axis=1)
    if np.any(norm < 1e-9):
        raise InputError(f"part_normals holds {int(np.count_nonzero(norm < 1e-9))} zero-length "
                         "rows; pass unit outward normals")
    return normals / norm[:, None]


class FreeSpace:
    """The free space of one depth view: the nearest range observed around each ray.

    The scene points are binned by their direction from the sensor (a
    gnomonic image about the direction to their centroid, bins of
    ``BIN_SPACINGS`` angular point spacings) and each bin keeps the smallest
    range seen in it and its 8 neighbours. The angular bin matches the point
    spacing at every range, since a depth sensor samples angles evenly.

    Build it once per scene and pass it as ``scene_points`` to
    :func:`complete_part` for each part.

    Only what was observed proves free space: a ray with no return near it
    (beyond the table's edge, on a surface seen at a grazing angle, outside
    the points' field of view) is unknown. Holes up to about ``2 *
    HOLE_BINS`` bins across inside what was seen (dropouts, grazing strips)
    take the nearest range around them.

    Parameters
    ----------
    scene_points : array-like, shape (N, 3)
        Every point of one depth view, metres (finite rows only).
    viewpoint : array-like, shape (3,)
        The sensor position, same frame, metres.

    Attributes
    ----------
    eye : ndarray, shape (3,)
        The sensor position, metres.
    rot : ndarray, shape (3, 3)
        Rows x, y, z of the image frame, z from the sensor towards the points.
    lo : ndarray, shape (2,)
        Image coordinates ``(x / z, y / z)`` of the corner of bin (0, 0).
    bin : float
        Bin width in image coordinates (about radians).
    range : ndarray, shape (nu, nv)
        The nearest range observed around each bin, metres; NaN where nothing was.
    angular_spacing : float
        The median angular spacing of the points, radians.
    """

    def __init__(self, scene_points, viewpoint):
        from scipy.ndimage import maximum_filter, minimum_filter

        pts = _as_points(scene_points, "scene_points")
        eye = _as_vector(viewpoint, "viewpoint")
        if len(pts) < 3:
            raise InputError(f"Expected at least 3 scene points, got {len(pts)}")
        # column vectors and matrix products: reductions along the rows of (N, 3) arrays
        # are several times slower
        q = pts - eye
        r = np.sqrt(np.einsum("ij,ij->i", q, q))
        centre = (1.0 / np.maximum(r, 1e-12)) @ q
        if np.linalg.norm(centre) < 1e-6 * len(q):
            raise InputError("The scene points surround the viewpoint: not one depth view")
        ez = centre / np.linalg.norm(centre)
        helper = np.array([1.0, 0.0, 0.0]) if abs(ez[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        ex = np.cross(helper, ez)
        ex /= np.linalg.norm(ex)
        self.eye = eye
        self.rot = np.stack([ex, np.cross(ez, ex), ez])
        z = q @ ez
        keep = z > np.cos(MAX_OFF_AXIS) * r
        if np.count_nonzero(keep) < 3:
            raise InputError("Fewer than 3 scene points lie in front of the viewpoint")
        q, z, r = q[keep], z[keep], r[keep]
        u = (q @ ex) / z
        v = (q @ self.rot[1]) / z
        self.angular_spacing = _angular_spacing(u, v)
        b = BIN_SPACINGS * self.angular_spacing
        lo = np.array([u.min(), v.min()]) - 2 * b
        extent = np.array([u.max(), v.max()]) + 2 * b - lo
        b = max(b, float(np.sqrt(extent[0] * extent[1] / MAX_BINS)))
        shape = tuple(int(s) for s in np.ceil(extent / b) + 1)
        flat = ((u - lo[0]) / b).astype(np.int64) * shape[1] + ((v - lo[1]) / b).astype(np.int64)
        img = np.full(shape[0] * shape[1], np.inf)  # inf: no return in the bin
        np.minimum.at(img, flat, r)
        self.lo = lo
        self.bin = b
        self.shape = shape
        img = img.reshape(shape)
        # holes up to about 2 * HOLE_BINS bins across inside what was seen (dropouts, and
        # surfaces seen at grazing angles, which give no returns) take the nearest range
        # around them, not free space
        k = HOLE_BINS
        seen = np.pad(np.isfinite(img).astype(np.uint8), k)
        closed = minimum_filter(maximum_filter(seen, size=2 * k + 1, mode="constant", cval=0),
                                size=2 * k + 1, mode="constant", cval=0)
        holes = (closed > seen)[k:-k, k:-k]
        if holes.any():
            near = minimum_filter(img, size=2 * k + 1, mode="constant", cval=np.inf)
            img[holes] = near[holes]
        grown = minimum_filter(img, size=3, mode="constant", cval=np.inf)
        grown[np.isinf(grown)] = np.nan
        self.range = grown
        self._flat = grown.ravel()

    def observed_range(self, points) -> tuple:
        """(r, R): each point's range from the sensor and the nearest range observed around
        its ray, metres, shapes (Q,); R is NaN where the sensor saw nothing there."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.eye
        return self._lookup(q @ self.rot.T)

    def _lookup(self, local):
        return self._lookup_xyz(local[..., 0], local[..., 1], local[..., 2])

    def _lookup_xyz(self, x, y, z):
        """(r, R) of points at view-frame coordinates x, y, z (arrays of one shape)."""
        r = np.sqrt(x * x + y * y + z * z)
        front = z > np.cos(MAX_OFF_AXIS) * r
        inv = np.divide(1.0 / self.bin, z, out=np.zeros_like(z), where=front)
        fi = x * inv - self.lo[0] / self.bin
        fj = y * inv - self.lo[1] / self.bin
        n0, n1 = self.shape
        inside = front & (fi >= 0) & (fi < n0) & (fj >= 0) & (fj < n1)
        flat = (np.clip(fi, 0, n0 - 1).astype(np.int64) * n1
                + np.clip(fj, 0, n1 - 1).astype(np.int64))
        R = self._flat[flat]
        R[~inside] = np.nan
        return r, R

    def seen_through(self, points, tolerance=0.004, normals=None) -> np.ndarray:
        """Mask (Q,): the sensor observed something farther than the point, by more than
        ``tolerance`` metres, along every ray near the point's.

        With outward ``normals`` (Q, 3), each point is first moved ``tolerance``
        against its normal, into the part: a point on a thin wall seen at a
        grazing angle then counts as seen through only when it lies more than
        the tolerance off the surface, not when it is off by a millimetre.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if normals is not None:
            pts = pts - float(tolerance) * np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        r, R = self.observed_range(pts)
        return R > r + float(tolerance)  # False where R is NaN (unknown)


def _angular_spacing(u, v) -> float:
    """The median angular spacing of image points (u, v each (N,)), from the points per
    occupied cell."""
    lo = np.array([u.min(), v.min()])
    span = np.maximum(np.array([u.max(), v.max()]) - lo, 1e-9)
    cell = float(np.sqrt(max(span[0] * span[1], span.max() ** 2 * 1e-3) * 16.0 / len(u)))
    for _ in range(2):  # a cell of about 16 points, then of about 36 at the measured spacing
        cell = max(cell, float(np.sqrt(span[0] * span[1] / MAX_BINS)) * 1.01)
        n = (span / cell).astype(np.int64) + 1
        cells = ((u - lo[0]) / cell).astype(np.int64) * n[1] + ((v - lo[1]) / cell).astype(np.int64)
        counts = np.bincount(cells, minlength=int(n[0] * n[1]))
        spacing = cell / np.sqrt(max(float(np.median(counts[counts > 0])), 1.0))
        cell = 6.0 * spacing
    return float(max(spacing, 1e-9))


def mirror(points, normals, plane) -> tuple:
    """Points and normals mirrored about a plane.

    Parameters
    ----------
    points, normals : array-like, shape (N, 3)
        Metres; unit vectors.
    plane : tuple (normal (3,), d)
        The plane ``n . p + d = 0`` (n need not be unit length).

    Returns
    -------
    (points, normals) : ndarrays, shape (N, 3)
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    n = np.asarray(plane[0], dtype=np.float64)
    norm = float(np.linalg.norm(n))
    n, d = n / norm, float(plane[1]) / norm
    s = points @ n + d
    return points - 2.0 * s[:, None] * n, normals - 2.0 * (normals @ n)[:, None] * n


class PlaneScores(NamedTuple):
    """Shares of the mirrored points per candidate plane, each (A, B): ``hidden`` behind
    the observed surface, ``seen`` through (in free space), ``unknown`` (the sensor saw
    nothing near their rays)."""

    hidden: np.ndarray
    seen: np.ndarray
    unknown: np.ndarray

    @property
    def evidence(self) -> np.ndarray:
        """How well each plane explains the view: ``hidden - SEEN_THROUGH_WEIGHT * seen -
        UNKNOWN_WEIGHT * unknown``, (A, B)."""
        return self.hidden - SEEN_THROUGH_WEIGHT * self.seen - UNKNOWN_WEIGHT * self.unknown


def score_planes(points, normals, centre, directions, offsets, free, tolerance) -> PlaneScores:
    """Mirror visible points about vertical planes and compare them with the free space.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        The visible points scored, metres.
    normals : ndarray, shape (N, 3)
        Their outward unit normals.
    centre : ndarray, shape (3,)
        The point the offsets start from.
    directions : ndarray, shape (A, 3)
        Unit plane normals (away from the sensor).
    offsets : ndarray, shape (A, B)
        Offsets of the planes from ``centre`` along their normals, metres
        (ascending along B for :func:`pick_plane`).
    free : FreeSpace
    tolerance : float
        Free-space tolerance, metres (see :meth:`FreeSpace.seen_through`).

    Returns
    -------
    PlaneScores
    """
    local = (points - free.eye) @ free.rot.T
    local_n = normals @ free.rot.T
    tolerance = float(tolerance)
    out = [np.empty(offsets.shape) for _ in range(3)]
    for a, m in enumerate(directions):
        m_local = free.rot @ m
        s = (points - centre) @ m
        base = local - 2.0 * s[:, None] * m_local  # the mirror about the plane through centre
        base_n = local_n - 2.0 * (local_n @ m_local)[:, None] * m_local
        # the seen-through test on points moved into the part (FreeSpace.seen_through); the
        # mirrored points move by 2 * offset along m, so each coordinate is linear in it
        moved = base - tolerance * base_n
        shift = 2.0 * offsets[a][:, None]  # (B, 1)
        r, R = free._lookup_xyz(moved[:, 0] + shift * m_local[0], moved[:, 1] + shift * m_local[1],
                                moved[:, 2] + shift * m_local[2])
        # the hidden test on the mirrored points themselves: |base + shift m|
        r0 = np.sqrt(np.einsum("ij,ij->i", base, base) + shift * (2.0 * (base @ m_local))
                     + shift * shift)
        known = ~np.isnan(R)
        hidden = r0 > R + tolerance
        seen = R > r + tolerance
        out[0][a] = np.count_nonzero(hidden, axis=1) / len(points)
        out[1][a] = np.count_nonzero(seen, axis=1) / len(points)
        out[2][a] = 1.0 - np.count_nonzero(known, axis=1) / len(points)
    return PlaneScores(*out)


def pick_plane(scores: PlaneScores, angles) -> tuple:
    """(a, b, value): the chosen plane of a grid of candidates, ``angles`` (A,) degrees by
    offsets (B,) ascending, and the value of its angle; see the module docstring."""
    evidence = scores.evidence
    best = evidence.max(axis=1)
    # the nearest offset within KNEE_MARGIN of the best of its angle
    b = np.argmax(evidence >= best[:, None] - KNEE_MARGIN, axis=1)
    value = best - ANGLE_WEIGHT * (np.asarray(angles) / ANGLE_RANGE_DEG) ** 2
    a = int(np.argmax(value))
    return a, int(b[a]), float(value[a])


def complete_part(part_points, part_normals, viewpoint, support_plane, scene_points=None,
                  method="symmetry", spacing=0.003, min_consistency=0.9,
                  free_space_tolerance=0.004) -> Completion:
    """Points on the unseen side of a part seen by one depth sensor.

    Parameters
    ----------
    part_points : array-like, shape (M, 3)
        The part's observed points, metres.
    part_normals : array-like, shape (M, 3)
        Their outward normals (facing the sensor).
    viewpoint : array-like, shape (3,)
        The sensor position, metres.
    support_plane : tuple (normal (3,), d) or None
        The plane the part stands on, ``n . p + d = 0`` (either sign of n);
        None: the plane z = the part's lowest z.
    scene_points : array-like (N, 3) or FreeSpace, optional
        All points of the view, for the free-space test (default the part's
        own points); a :class:`FreeSpace` built once per scene saves its
        construction for each part.
    method : {"symmetry", "extrude", None}
        ``"symmetry"`` falls back to ``"extrude"`` when no mirror plane is
        consistent enough; None adds nothing.
    spacing : float
        Spacing of the added points, metres (voxel-thinned at it); added
        points within it of an observed point are dropped.
    min_consistency : float
        The least consistency of the symmetric completion; below it the part
        is extruded (above 1: always).
    free_space_tolerance : float
        How far (metres) in front of the observed surface along a ray a point
        may be before it counts as seen through.

    Returns
    -------
    Completion
        Empty (method None) when the part has fewer than 10 points above the
        support plane.

    Raises
    ------
    InputError
        Arrays of the wrong shape or with NaN or inf, zero normals, an unknown
        method, a malformed support plane, a non-positive spacing or tolerance.
    """
    from scipy.spatial import cKDTree

    if method not in COMPLETION_METHODS:
        raise InputError(f"Unknown completion method {method!r}; use one of {COMPLETION_METHODS}")
    pts = _as_points(part_points, "part_points")
    nrm = _unit_rows(_as_points(part_normals, "part_normals", len(pts)))
    eye = _as_vector(viewpoint, "viewpoint")
    spacing = _positive(spacing, "spacing")
    tol = _positive(free_space_tolerance, "free_space_tolerance")
    try:
        min_consistency = float(min_consistency)
    except (TypeError, ValueError):
        min_consistency = float("nan")
    if not np.isfinite(min_consistency):
        raise InputError(f"Expected min_consistency as a finite number (a share in [0, 1]; "
                         f"above 1 always extrudes), got {brief(min_consistency)}")
    n_up, d_up = _as_plane(support_plane, pts, eye) if len(pts) else (None, None)
    if method is None or len(pts) < 10:
        return _empty()
    if isinstance(scene_points, FreeSpace):
        free = scene_points
    else:
        free = FreeSpace(pts if scene_points is None else scene_points, eye)

    above = pts @ n_up + d_up >= 0.0  # points under the support plane are noise or table
    if np.count_nonzero(above) < 10:
        return _empty()
    pts, nrm = pts[above], nrm[above]
    vis, vis_n = _voxel_thin(pts, nrm, spacing)
    # the horizontal frame: x towards the sensor, y across, z up
    centre = vis.mean(axis=0)
    toward = eye - centre
    x = toward - (toward @ n_up) * n_up
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(n_up, [0.0, 1.0, 0.0]) if abs(n_up[1]) < 0.9 else np.cross(n_up, [1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(n_up, x)
    frame = (x, y, n_up, d_up)
    tree = cKDTree(pts)
    candidates = 0
    if method == "symmetry":
        best = _symmetry(vis, vis_n, centre, frame, free, tol, spacing)
        candidates = best[3]
        plane, added, added_n = best[0], best[1], best[2]
        added, added_n = _finish(added, added_n, tree, frame, spacing)
        if len(added):
            consistency = 1.0 - float(np.mean(free.seen_through(added, tol, added_n)))
            if consistency >= min_consistency:
                return _result(added, added_n, "symmetry", consistency, plane, candidates)
    added, added_n = _extrude(vis, frame, spacing, free, tol)
    added, added_n = _finish(added, added_n, tree, frame, spacing)
    if len(added) == 0:
        return _empty(candidates)
    consistency = 1.0 - float(np.mean(free.seen_through(added, tol, added_n)))
    return _result(added, added_n, "extrude", consistency, None, candidates)


def _finish(points, normals, tree, frame, spacing):
    """Added points above the support plane, thinned at ``spacing``, away from observed ones."""
    _, _, up, d = frame
    keep = points @ up + d >= 0.0
    points, normals = _voxel_thin(points[keep], normals[keep], spacing)
    if len(points):
        dist, _ = tree.query(points, k=1, distance_upper_bound=spacing)
        far = ~np.isfinite(dist)
        points, normals = points[far], normals[far]
    return np.ascontiguousarray(points), np.ascontiguousarray(normals)


def _symmetry(vis, vis_n, centre, frame, free, tol, spacing):
    """The best vertical mirror plane: (plane, points, normals, candidates scored)."""
    x, y, up, d_up = frame
    h = vis @ up + d_up
    scored = vis[h > PLANE_MARGIN]
    scored_n = vis_n[h > PLANE_MARGIN]
    if len(scored) < 10:
        scored, scored_n = vis, vis_n
    if len(scored) > SCORE_POINTS:
        pick = np.sort(np.random.default_rng(0).choice(len(scored), SCORE_POINTS, replace=False))
        scored, scored_n = scored[pick], scored_n[pick]
    flat = vis - np.outer(vis @ up, up)
    extent = float(max(np.ptp(flat @ x), np.ptp(flat @ y), 4 * spacing))

    def directions(angles):
        a = np.radians(angles)
        return -np.cos(a)[:, None] * x + np.sin(a)[:, None] * y

    def evaluate(angles, offsets):
        found = score_planes(scored, scored_n, centre, directions(angles), offsets, free, tol)
        return pick_plane(found, angles)

    # a coarse grid, then a finer one around its best
    angles = np.arange(-ANGLE_RANGE_DEG, ANGLE_RANGE_DEG + 1e-9, ANGLE_STEP_DEG)
    step = extent / OFFSET_STEPS
    coarse = np.arange(-OFFSET_STEPS // 4, OFFSET_STEPS + 1) * step
    offsets = np.broadcast_to(coarse, (len(angles), len(coarse)))
    a, b, _ = evaluate(angles, offsets)
    fine_angles = angles[a] + np.arange(-4, 5) * (ANGLE_STEP_DEG / 4)
    fine_step = min(step / 4, spacing / 2)
    k = np.floor(step / fine_step)
    fine = offsets[a, b] + np.arange(-k, k + 1) * fine_step
    fine_offsets = np.broadcast_to(fine, (len(fine_angles), len(fine)))
    fa, fb, _ = evaluate(fine_angles, fine_offsets)
    candidates = offsets.size + fine_offsets.size
    m, off = directions(fine_angles[fa:fa + 1])[0], fine_offsets[fa, fb]
    plane = (m, -float(m @ centre) - float(off))
    added, added_n = mirror(vis, vis_n, plane)
    return plane, added, added_n, candidates


def _extrude(vis, frame, spacing, free, tol):
    """The boundary, behind the visible surface, of the visible points swept away from the
    sensor by the part's visible width and down to the support plane, each column of the
    swept solid cut down to below the lowest point the sensor saw through."""
    x, y, up, d_up = frame
    u = vis @ y
    s = -(vis @ x)  # depth away from the sensor
    h = vis @ up + d_up
    width = max(float(np.ptp(u)), 2 * spacing)
    n_sweep = int(np.ceil(width / spacing))
    iu = np.floor((u - u.min()) / spacing).astype(np.int64)
    i_s = np.floor((s - s.min()) / spacing).astype(np.int64)
    nu, ns = int(iu.max()) + 1, int(i_s.max()) + n_sweep + 1
    H = np.zeros(nu * ns)
    k = np.arange(n_sweep + 1)
    np.maximum.at(H, (iu[:, None] * ns + i_s[:, None] + k[None]).ravel(),
                  np.repeat(h, n_sweep + 1))
    H = H.reshape(nu, ns)
    origin_u, origin_s = float(u.min()), float(s.min())
    occupied = np.argwhere(H > 0)
    # carve: test each column at heights 0, spacing, ... up to its top
    cu = origin_u + (occupied[:, 0] + 0.5) * spacing
    cs = origin_s + (occupied[:, 1] + 0.5) * spacing
    top = H[occupied[:, 0], occupied[:, 1]]
    levels = np.ceil(top / spacing).astype(np.int64) + 1
    col = np.repeat(np.arange(len(top)), levels)
    z = np.minimum((np.arange(len(col)) - np.repeat(np.cumsum(levels) - levels, levels))
                   * spacing, top[col])
    probe = np.outer(cu[col], y) - np.outer(cs[col], x) + np.outer(z - d_up, up)
    seen = free.seen_through(probe, tol)
    lowest = np.full(len(top), np.inf)
    np.minimum.at(lowest, col[seen], z[seen])
    cut = np.isfinite(lowest)
    top[cut] = np.maximum(lowest[cut] - spacing, 0.0)
    H[occupied[:, 0], occupied[:, 1]] = top
    occupied = np.argwhere(H > 0)
    pts, nrm = [], []
    # the top of each occupied cell
    cu = origin_u + (occupied[:, 0] + 0.5) * spacing
    cs = origin_s + (occupied[:, 1] + 0.5) * spacing
    top = H[occupied[:, 0], occupied[:, 1]]
    pts.append(np.stack([cu, cs, top], axis=1))
    nrm.append(np.tile([0.0, 0.0, 1.0], (len(occupied), 1)))
    # walls towards each lower neighbour, except those facing the sensor (the visible front)
    padded = np.pad(H, 1)
    for du, ds, normal in ((1, 0, (1.0, 0.0, 0.0)), (-1, 0, (-1.0, 0.0, 0.0)),
                           (0, 1, (0.0, 1.0, 0.0))):
        nb = padded[occupied[:, 0] + 1 + du, occupied[:, 1] + 1 + ds]
        lower = nb < top
        if not lower.any():
            continue
        lo, hi = nb[lower], top[lower]
        n_levels = np.ceil((hi - lo) / spacing).astype(np.int64) + 1
        idx = np.repeat(np.arange(len(lo)), n_levels)
        level = np.arange(len(idx)) - np.repeat(np.cumsum(n_levels) - n_levels, n_levels)
        z = np.minimum(lo[idx] + level * spacing, hi[idx])
        wu = cu[lower][idx] + 0.5 * du * spacing
        ws = cs[lower][idx] + 0.5 * ds * spacing
        pts.append(np.stack([wu, ws, z], axis=1))
        nrm.append(np.tile(normal, (len(idx), 1)))
    local = np.vstack(pts)
    local_n = np.vstack(nrm)
    # back to the input frame: p = u y - s x + (h - d) up
    points = np.outer(local[:, 0], y) - np.outer(local[:, 1], x) + np.outer(local[:, 2] - d_up, up)
    normals = np.outer(local_n[:, 0], y) - np.outer(local_n[:, 1], x) + np.outer(local_n[:, 2], up)
    return points, normals

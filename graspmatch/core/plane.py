"""The support plane: a seeded RANSAC fit, refined by least squares on its inliers.

The engine finds the table with it, and segmentation removes the table with it
before it clusters the rest into objects (:mod:`graspmatch.core.segmentation`).
"""

from __future__ import annotations

import numpy as np

from graspmatch.exceptions import InputError

__all__ = ["check_points", "fit_support_plane", "refine_plane"]


def check_points(points, what: str = "points_world") -> np.ndarray:
    """Points as a contiguous (N, 3) float64 array; InputError for another shape or NaN/inf."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"Expected {what} with shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"Expected finite {what}, got NaN or inf; drop invalid depth pixels first")
    return np.ascontiguousarray(p)


def _ransac_plane(p, threshold, iterations, rng, chunk=2048):
    """The plane through 3 of the points (drawn by rng) with the most inliers (the first
    such draw on ties): (unit normal, offset)."""
    idx = rng.integers(len(p), size=(max(int(iterations), 1), 3))
    a = p[idx[:, 0]]
    n = np.cross(p[idx[:, 1]] - a, p[idx[:, 2]] - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        raise InputError("The points are collinear: no plane fits them")
    n[ok] /= norm[ok, None]
    d = -np.einsum("ij,ij->i", n, a)
    counts = np.zeros(len(n), dtype=np.int64)
    for k in range(0, len(p), chunk):
        counts += np.count_nonzero(np.abs(p[k:k + chunk] @ n.T + d) <= threshold, axis=0)
    counts[~ok] = -1
    best = int(np.argmax(counts))
    return n[best].copy(), float(d[best])


def refine_plane(points, normal, offset, tol, rounds=5):
    """Least-squares refit of a plane (unit normal, offset) on its inliers within tol,
    repeated until the inliers settle (at most ``rounds`` times).

    Three points fix a plane only to within the noise, and RANSAC's draw differs
    for the same cloud moved; the refit converges to the same plane for the same
    points, moved or not.
    """
    inliers = None
    for _ in range(rounds):
        new = np.abs(points @ normal + offset) <= tol
        if new.sum() < 3 or (inliers is not None and np.array_equal(new, inliers)):
            break
        inliers = new
        p = points[inliers]
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        n = vt[2] if vt[2] @ normal >= 0 else -vt[2]
        normal, offset = n, float(-n @ c)
    return normal, offset


def fit_support_plane(points_world, distance_threshold: float = 0.005, num_iterations: int = 500,
                      seed: int = 0, max_points: int = 10_000):
    """Fit the dominant plane by RANSAC and orient it towards the free side.

    Parameters
    ----------
    points_world : array-like, shape (N, 3)
    distance_threshold : float
        Inlier distance (metres).
    num_iterations : int
        Candidate planes, each through 3 points drawn from the subsample.
    seed : int
        Seeds the subsample and the draws: the same points and seed give the
        same plane, bit for bit (Open3D's parallel ``segment_plane`` did not:
        2 different planes in 30 calls on one simulated view).
    max_points : int
        RANSAC runs on at most this many points (a seeded subsample); the
        inliers are then taken from all points.

    The RANSAC plane is refitted by least squares on its inliers among all the
    points (:func:`refine_plane`).

    Returns
    -------
    normal : ndarray, shape (3,)
        Unit normal; the free side is where ``normal @ p + offset > 0``. It points
        to the side holding most of the off-plane points (world +z when none).
    offset : float
    inliers : ndarray of int
        Indices of the points within ``distance_threshold`` of the plane.
    """
    p = check_points(points_world)
    if len(p) < 3:
        raise InputError(f"Expected at least 3 points to fit a support plane, got {len(p)}")
    rng = np.random.default_rng(seed)
    sample = p if len(p) <= max_points else p[rng.choice(len(p), max_points, replace=False)]
    normal, offset = _ransac_plane(sample, float(distance_threshold), int(num_iterations), rng)
    normal, offset = refine_plane(p, normal, offset, float(distance_threshold))
    dist = p @ normal + offset
    on_plane = np.abs(dist) <= distance_threshold
    side = np.median(dist[~on_plane]) if (~on_plane).any() else normal[2]
    if side < 0:
        normal, offset = -normal, -offset
    return normal, offset, np.flatnonzero(on_plane)

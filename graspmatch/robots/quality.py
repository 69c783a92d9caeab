"""Grasp quality from contacts: force closure with soft-finger contacts.

One implementation for every layer that judges a grasp from its contacts: the
simulated world's judge (:mod:`graspmatch.sim.judge`) uses it on the contacts
it finds on the true meshes, and a check on what the sensor saw can use it on
the contacts it finds there.

Each contact (a point and the inward surface normal, metres) contributes the
edges of its linearised friction cone (``cone_edges`` unit-normal forces
tilted by ``mu``) and two torsional wrenches (``+-mu * torsion_radius`` about
the normal: a soft finger). Torques are taken about ``centre`` and divided by
``radius`` so forces and torques weigh alike. The grasp is in force closure
when the convex hull of these wrenches holds the origin strictly inside; the
Ferrari-Canny epsilon is the distance from the origin to the nearest facet.
"""

from __future__ import annotations

import numpy as np

__all__ = ["contact_wrenches", "force_closure"]


def contact_wrenches(points, inward_normals, mu: float, centre, radius: float,
                     cone_edges: int = 8, torsion_radius: float = 0.005) -> np.ndarray:
    """The primitive wrenches of soft-finger contacts, (k * (cone_edges + 2), 6).

    Parameters
    ----------
    points : array-like, shape (k, 3)
        Contact points, metres.
    inward_normals : array-like, shape (k, 3)
        Surface normals pointing into the object (need not be unit).
    mu : float
        Coulomb friction coefficient.
    centre : array-like, shape (3,)
        The point torques are taken about (the object's centre of mass), metres.
    radius : float
        Torque scale, metres (the object's largest distance from ``centre``).
    cone_edges : int
        Edges of each linearised friction cone.
    torsion_radius : float
        Contact patch radius for the torsional friction, metres.

    Returns
    -------
    ndarray, shape (k * (cone_edges + 2), 6)
        Rows ``(force, torque / radius)``.
    """
    centre = np.asarray(centre, dtype=np.float64)
    rho = max(float(radius), 1e-6)
    angles = 2 * np.pi * np.arange(cone_edges) / cone_edges
    wrenches = []
    for c, n in zip(np.asarray(points, dtype=np.float64),
                    np.asarray(inward_normals, dtype=np.float64)):
        n = n / np.linalg.norm(n)
        t1 = np.cross(n, [1.0, 0, 0])
        if np.linalg.norm(t1) < 1e-6:
            t1 = np.cross(n, [0, 1.0, 0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        r = c - centre
        for a in angles:
            f = n + mu * (np.cos(a) * t1 + np.sin(a) * t2)
            wrenches.append(np.concatenate([f, np.cross(r, f) / rho]))
        for s in (-1.0, 1.0):
            tau = np.cross(r, n) + s * mu * torsion_radius * n
            wrenches.append(np.concatenate([n, tau / rho]))
    return np.array(wrenches).reshape(-1, 6)


def force_closure(points, inward_normals, mu: float, centre, radius: float,
                  cone_edges: int = 8, torsion_radius: float = 0.005, hold=None):
    """Ferrari-Canny epsilon of soft-finger contacts, and whether they hold a wrench.

    Parameters
    ----------
    points, inward_normals, mu, centre, radius, cone_edges, torsion_radius
        As for :func:`contact_wrenches`.
    hold : array-like, shape (6,), optional
        A wrench (force, torque / radius) per unit of total normal force, which the
        hull must contain (the object's weight divided by the grip force).

    Returns
    -------
    epsilon : float
        Distance from the origin to the hull's nearest facet; 0 when the contacts are
        not in force closure (the wrenches span fewer than 6 dimensions, or the origin
        is not inside).
    holds : bool
        Whether the hull contains ``hold`` (True when ``hold`` is None); False
        without force closure.
    """
    from scipy.spatial import ConvexHull, QhullError

    W = contact_wrenches(points, inward_normals, mu, centre, radius, cone_edges, torsion_radius)
    if len(W) == 0 or np.linalg.matrix_rank(W, tol=1e-9) < 6:
        return 0.0, False  # the wrenches span less than 6 dimensions
    try:
        hull = ConvexHull(W)
    except QhullError:  # nearly flat input: joggled, Qhull always gives a hull
        hull = ConvexHull(W, qhull_options="QJ")
    offsets = hull.equations[:, -1]
    if np.any(offsets >= 0):
        return 0.0, False
    eps = float(np.min(-offsets))
    if hold is None:
        return eps, True
    w = np.asarray(hold, dtype=np.float64)
    return eps, bool(np.all(hull.equations[:, :-1] @ w + offsets <= 0))

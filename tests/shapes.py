"""Small synthetic shapes shared by the tests."""

import numpy as np


def box_faces(rng, extents, n_per_face):
    """Points (N, 3) in metres on the faces of a box centred at the origin, outward normals."""
    extents = np.asarray(extents, dtype=np.float64)
    points, normals = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = rng.uniform(-0.5, 0.5, (n_per_face, 3)) * extents
            p[:, axis] = sign * extents[axis] / 2
            n = np.zeros((n_per_face, 3))
            n[:, axis] = sign
            points.append(p)
            normals.append(n)
    return np.vstack(points), np.vstack(normals)

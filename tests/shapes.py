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


TCP = 0.1034  # Franka hand: TCP along the wrist's +z


def top_down(x_axis_obj, tcp_obj):
    """T_obj_wrist of a top-down grasp: approach -z of the object, closing along x_axis_obj."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.asarray(x_axis_obj, float)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.asarray(tcp_obj, float) - TCP * z
    return T

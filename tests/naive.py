"""Slow, obvious numpy versions of the compiled kernels, for tests to compare against."""

import numpy as np


def kappa_of(sigma, kind):
    half = sigma / 2.0 if kind == "so3" else sigma
    return 1.0 / (1.0 - np.cos(half))


def density(positions, orientations, weights, h, sigma, kind, position_kernel,
            query_positions, query_orientations, mode="sum"):
    """Brute force over all (query, kernel) pairs."""
    w = weights / weights.sum()
    d = np.linalg.norm(query_positions[:, None, :] - positions[None, :, :], axis=2)
    if position_kernel == "triangle":
        kp = np.maximum(0.0, 1.0 - d / (2.0 * h))
    else:
        kp = np.where(d < 3.0 * h, np.exp(-d ** 2 / (2.0 * h * h)), 0.0)
    dot = query_orientations @ orientations.T
    if kind != "s2":
        dot = np.abs(dot)
    ko = np.exp(kappa_of(sigma, kind) * (dot - 1.0))
    k = w[None, :] * kp * ko
    return k.sum(axis=1) if mode == "sum" else k.max(axis=1)


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=1)


def mat_to_quat(R):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def correlate(scene_args, T_scene_template, sample_positions, sample_orientations, kind,
              mode="sum"):
    """Mean density at each pose's moved samples. scene_args: density()'s first six args."""
    out = []
    for T in T_scene_template:
        R, t = T[:3, :3], T[:3, 3]
        p = sample_positions @ R.T + t
        if kind == "so3":
            o = quat_mul(mat_to_quat(R), sample_orientations)
        else:
            o = sample_orientations @ R.T
        out.append(density(*scene_args, p, o, mode).mean())
    return np.array(out)


def read_golden_points(path):
    arr = np.loadtxt(path)
    return arr[:, :3], arr[:, 3:7]


def obb_intersects(centre_a, R_a, ext_a, T_scene_template, centre_b, R_b, ext_b):
    """Separating-axis test written out: 15 explicit unit axes, per pose."""
    out = []
    for T in T_scene_template:
        ca = T[:3, :3] @ centre_a + T[:3, 3]
        Ra = T[:3, :3] @ R_a
        axes = [Ra[:, i] for i in range(3)] + [R_b[:, j] for j in range(3)]
        axes += [np.cross(Ra[:, i], R_b[:, j]) for i in range(3) for j in range(3)]
        t = centre_b - ca
        hit = True
        for axis in axes:
            n = np.linalg.norm(axis)
            if n < 1e-9:  # parallel edges: the face axes decide
                continue
            axis = axis / n
            ra = np.sum(np.abs(Ra.T @ axis) * ext_a / 2.0)
            rb = np.sum(np.abs(R_b.T @ axis) * ext_b / 2.0)
            if abs(t @ axis) > ra + rb:
                hit = False
                break
        out.append(hit)
    return np.array(out, dtype=bool)


def pair_proposals(t_pos, t_nrm, s_pos, s_nrm, t_index, s_index, flip, spin):
    """Pair poses written out: frames from normals, spin about the scene normal."""
    def frame(n):
        helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
        x = np.cross(n, helper)
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(n, x), n])

    out = np.tile(np.eye(4), (len(t_index), 1, 1))
    for p, (i, j) in enumerate(zip(t_index, s_index)):
        c, s = np.cos(spin[p]), np.sin(spin[p])
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        R = frame(s_nrm[j]) @ Rz @ frame(flip[p] * t_nrm[i]).T
        out[p, :3, :3] = R
        out[p, :3, 3] = s_pos[j] - R @ t_pos[i]
    return out

"""Slow, obvious numpy versions of the compiled kernels, for tests to compare against."""

import numpy as np


def kappa_of(sigma, kind):
    half = sigma / 2.0 if kind == "so3" else sigma
    return 1.0 / (1.0 - np.cos(half))


def position_kernel(d, h, position_kernel):
    """The position kernel at distances d (metres), zero beyond its support."""
    if position_kernel == "triangle":
        return np.maximum(0.0, 1.0 - d / (2.0 * h))
    return np.where(d < 3.0 * h, np.exp(-d ** 2 / (2.0 * h * h)), 0.0)


def density(positions, orientations, weights, h, sigma, kind, position_kernel_name,
            query_positions, query_orientations, mode="sum"):
    """Brute force over all (query, kernel) pairs."""
    w = weights / weights.sum()
    d = np.linalg.norm(query_positions[:, None, :] - positions[None, :, :], axis=2)
    kp = position_kernel(d, h, position_kernel_name)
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


def pair_features(pos, nrm, a, b, q_dist, n_bins):
    """Quantised pair features written out: (keys, distances) of the pairs (a[i], b[i])."""
    d = pos[b] - pos[a]
    dist = np.linalg.norm(d, axis=1)
    u = d / np.maximum(dist, 1e-12)[:, None]
    cos = [np.abs(np.sum(nrm[a] * u, axis=1)), np.abs(np.sum(nrm[b] * u, axis=1)),
           np.abs(np.sum(nrm[a] * nrm[b], axis=1))]
    k = [np.minimum((c * n_bins).astype(np.int64), n_bins - 1) for c in cos]
    kd = (dist / q_dist).astype(np.int64)
    return ((kd * n_bins + k[0]) * n_bins + k[1]) * n_bins + k[2], dist


def rotvec_matrix(w):
    """Rotation matrix of a rotation vector (Rodrigues), first order below 1e-12 rad."""
    th = np.linalg.norm(w)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    K /= th
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K


def in_free_space(view, margin, points):
    """Whether each point (N, 3) lies in the free space of a ViewImage, written out."""
    q = points - view.eye
    c = q @ view.rot.T
    front = c[:, 2] > 1e-9
    uv = c[:, :2] / np.where(front, c[:, 2], 1.0)[:, None]
    f = np.floor((uv - view.lo) * view.inv_bin)
    inside = front & np.all(f >= 0, axis=1) & np.all(f < view.range.shape, axis=1)
    ij = np.where(inside[:, None], f, 0).astype(np.int64)
    seen = view.range[ij[:, 0], ij[:, 1]]
    return inside & (np.linalg.norm(q, axis=1) < seen - margin)


def refine_chains(scene_args, T_start, positions, normals, pivot, noise, log_u, step_t, step_r,
                  temperature, norm, kind, mode="sum", box_test=None, free=None, penalty=0.0):
    """Annealed MH written out, every move scored on every sample (no early rejection).

    scene_args: density()'s first seven args. box_test(T) -> bool, when given,
    must hold for a move to be scored. free(points) -> bool (N,), when given,
    marks samples in free space, each costing ``penalty`` (normalised score
    units). Returns (T_best, score_best, n_accept).
    """
    C, S = log_u.shape
    m = len(positions)
    T_best = np.empty((C, 4, 4))
    score_best = np.empty(C)
    n_acc = np.zeros(C, dtype=np.int64)

    def score(T):
        p = positions @ T[:3, :3].T + T[:3, 3]
        o = normals @ T[:3, :3].T
        s = density(*scene_args, p, o, mode).sum() / (m * norm)
        return s if free is None else s - penalty * free(p).sum() / m

    for c in range(C):
        T = T_start[c].copy()
        cur = best = score(T)
        T_best[c] = T
        for st in range(S):
            D = rotvec_matrix(noise[c, st, 3:] * step_r[st])
            centre = T[:3, :3] @ pivot + T[:3, 3]
            Tn = np.eye(4)
            Tn[:3, :3] = D @ T[:3, :3]
            Tn[:3, 3] = D @ (T[:3, 3] - centre) + centre + noise[c, st, :3] * step_t[st]
            if box_test is not None and not box_test(Tn):
                continue
            s = score(Tn)
            if s > cur + temperature[st] * log_u[c, st]:
                T, cur = Tn, s
                n_acc[c] += 1
                if cur > best:
                    best = cur
                    T_best[c] = T
        score_best[c] = best
    return T_best, score_best, n_acc


def suppress(T_sorted, pivot, d_max, a_max, k):
    """Greedy non-maximum suppression written out (indices kept, best first)."""
    from scipy.spatial.transform import Rotation

    centres = T_sorted[:, :3, :3] @ pivot + T_sorted[:, :3, 3]
    kept = []
    for i in range(len(T_sorted)):
        dup = False
        for j in kept:
            rel = Rotation.from_matrix(T_sorted[i, :3, :3].T @ T_sorted[j, :3, :3])
            if np.linalg.norm(centres[i] - centres[j]) < d_max and rel.magnitude() < a_max:
                dup = True
                break
        if not dup:
            kept.append(i)
            if len(kept) == k:
                break
    return np.array(kept, dtype=np.int64)


def keeps_above(points, plane, T):
    """Whether pose T keeps every point (K, 3) on the side plane[:3] . x + plane[3] >= 0."""
    x = points @ T[:3, :3].T + T[:3, 3]
    return bool(np.all(x @ plane[:3] + plane[3] >= 0.0))


# ------------------------------------------------------------------ collision
def link_box_meets_voxel(T_link, c_local, h_local, voxel_lo, res):
    """Separating-axis test on the corners of a link's box and one voxel cube."""
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    a = (c_local + signs * h_local) @ T_link[:3, :3].T + T_link[:3, 3]
    b = voxel_lo + (signs + 1) / 2 * res
    axes = [T_link[:3, j] for j in range(3)] + list(np.eye(3))
    axes += [np.cross(T_link[:3, i], e) for i in range(3) for e in np.eye(3)]
    for ax in axes:
        if np.linalg.norm(ax) < 1e-9:
            continue
        pa, pb = a @ ax, b @ ax
        if pa.max() < pb.min() - 1e-12 or pb.max() < pa.min() - 1e-12:
            return False
    return True


def free_in_region(points, point_voxel, center, R, half, n_voxels):
    """keep (n_voxels,) bool: False for the voxels holding a point inside the oriented box."""
    inside = np.all(np.abs((points - center) @ R) <= half, axis=1) & (point_voxel >= 0)
    keep = np.ones(n_voxels, dtype=bool)
    keep[point_voxel[inside]] = False
    return keep


def voxel_pairs(T_world_links, center, half, keys, keep, resolution):
    """The (link, voxel) pairs whose boxes meet, as a set."""
    return {(i, j) for i in range(len(T_world_links)) for j in range(len(keys))
            if keep[j] and link_box_meets_voxel(T_world_links[i], center[i], half[i],
                                                keys[j] * resolution, resolution)}


# ------------------------------------------------------------------------ IK
def rotation_log(E):
    """The rotation vector of a rotation matrix (scipy)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(E).as_rotvec()


def dls_step(J, R7, p7, R_jw, t_jw, R_des, p_des, q, lower, upper, damping, max_step):
    """One damped least-squares step with clamp-and-resolve at the joint limits, in
    numpy: returns (new q, position error, rotation error, joints stopped)."""
    q = q.copy()
    R, p = R7 @ R_jw, p7 + R7 @ t_jw
    e = np.r_[p_des - p, rotation_log(R_des @ R.T)]
    errs = (np.linalg.norm(e[:3]), np.linalg.norm(e[3:]))
    r = p - p7
    Jw = J.copy()
    Jw[:3] = J[:3] + np.cross(J[3:].T, r).T  # v_w = v_7 + w x r
    free = np.ones(len(q), dtype=bool)
    stopped = 0
    for _ in range(len(q) + 1):
        Jf = Jw[:, free]
        x = np.linalg.solve(Jf @ Jf.T + damping * np.eye(6), e)
        dq = np.zeros(len(q))
        dq[free] = Jf.T @ x
        big = np.abs(dq[free]).max() if free.any() else 0.0
        scale = 1.0 if big <= max_step else max_step / big
        v = q + scale * dq
        over = free & ((v < lower) | (v > upper))
        if not over.any():
            q[free] = v[free]
            break
        for j in np.flatnonzero(over):
            lim = lower[j] if v[j] < lower[j] else upper[j]
            e -= Jw[:, j] * (lim - q[j])
            q[j] = lim
            free[j] = False
            stopped += 1
    return q, errs[0], errs[1], stopped

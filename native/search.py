"""The compiled core of template alignment: pair proposals, scoring with early
rejection, and annealed Metropolis-Hastings refinement, each parallel over
poses or chains.

Every random number is drawn beforehand by the caller (from one seeded
generator) and passed in, and every output slot depends on its own inputs
only, so results do not depend on the number of threads.

Kernels trust their inputs: contiguous float64 arrays of the documented
shapes, unit normals, rigid transforms.
"""

import numba
import numpy as np

from ._flags import JIT, JIT_PARALLEL
from .density import pose_score
from .obb import moved_box_intersects


@numba.njit(**JIT)
def frame_of_normal(n, sign, F):
    """A rotation F (3, 3) whose third column is sign * n (n unit, (3,))."""
    zx = sign * n[0]
    zy = sign * n[1]
    zz = sign * n[2]
    # helper axis: the world axis least aligned with z
    if abs(zx) < 0.9:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = 0.0, 1.0, 0.0
    xx = zy * az - zz * ay
    xy = zz * ax - zx * az
    xz = zx * ay - zy * ax
    nrm = np.sqrt(xx * xx + xy * xy + xz * xz)
    xx /= nrm
    xy /= nrm
    xz /= nrm
    F[0, 0] = xx
    F[1, 0] = xy
    F[2, 0] = xz
    F[0, 1] = zy * xz - zz * xy
    F[1, 1] = zz * xx - zx * xz
    F[2, 1] = zx * xy - zy * xx
    F[0, 2] = zx
    F[1, 2] = zy
    F[2, 2] = zz


@numba.njit(**JIT_PARALLEL)
def pair_proposals(t_pos, t_nrm, s_pos, s_nrm, t_index, s_index, flip, spin, out):
    """Poses that put template point t_index[p] on scene point s_index[p].

    The template normal (times flip[p], +-1) is turned onto the scene normal,
    then the template is spun by spin[p] radians about that normal:
    ``R = F_s Rz(spin) F_t^T``, ``t = p_s - R p_t``. Writes out (P, 4, 4).
    """
    n = t_index.shape[0]
    for p in numba.prange(n):
        Ft = np.empty((3, 3))
        Fs = np.empty((3, 3))
        i = t_index[p]
        j = s_index[p]
        frame_of_normal(t_nrm[i], flip[p], Ft)
        frame_of_normal(s_nrm[j], 1.0, Fs)
        c = np.cos(spin[p])
        s = np.sin(spin[p])
        # M = Fs Rz
        M = np.empty((3, 3))
        for r in range(3):
            M[r, 0] = Fs[r, 0] * c + Fs[r, 1] * s
            M[r, 1] = -Fs[r, 0] * s + Fs[r, 1] * c
            M[r, 2] = Fs[r, 2]
        T = out[p]
        for r in range(3):
            for k in range(3):
                T[r, k] = M[r, 0] * Ft[k, 0] + M[r, 1] * Ft[k, 1] + M[r, 2] * Ft[k, 2]
        for r in range(3):
            T[r, 3] = s_pos[j, r] - (T[r, 0] * t_pos[i, 0] + T[r, 1] * t_pos[i, 1]
                                     + T[r, 2] * t_pos[i, 2])
            T[3, r] = 0.0
        T[3, 3] = 1.0


@numba.njit(**JIT_PARALLEL)
def constraint_mask(T, box_t_centre, box_t_rot, box_t_half, box_p_centre, box_p_rot,
                    box_p_half, out):
    """out[p] = the template box moved by T[p] meets the part box (half side lengths)."""
    for p in numba.prange(T.shape[0]):
        out[p] = moved_box_intersects(box_t_centre, box_t_rot, box_t_half, T[p],
                                      box_p_centre, box_p_rot, box_p_half)


@numba.njit(**JIT_PARALLEL)
def score_block(idx, T, alive, positions, orientations, mode, begin, end, partial):
    """partial[alive[a]] += density sum of samples begin..end at pose T[alive[a]].

    One round of early rejection: the caller scores every live proposal on
    the next block of samples, then drops those whose partial sum plus the
    best possible remainder is below the k-th best partial sum.
    """
    for a in numba.prange(alive.shape[0]):
        p = alive[a]
        s, _ = pose_score(idx, T[p], positions, orientations, mode, begin, end)
        partial[p] += s


@numba.njit(**JIT)
def _rotvec_matrix(wx, wy, wz, R):
    th = np.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-12:
        R[0, 0] = 1.0
        R[0, 1] = -wz
        R[0, 2] = wy
        R[1, 0] = wz
        R[1, 1] = 1.0
        R[1, 2] = -wx
        R[2, 0] = -wy
        R[2, 1] = wx
        R[2, 2] = 1.0
        return
    kx = wx / th
    ky = wy / th
    kz = wz / th
    c = np.cos(th)
    s = np.sin(th)
    v = 1.0 - c
    R[0, 0] = c + kx * kx * v
    R[0, 1] = kx * ky * v - kz * s
    R[0, 2] = kx * kz * v + ky * s
    R[1, 0] = ky * kx * v + kz * s
    R[1, 1] = c + ky * ky * v
    R[1, 2] = ky * kz * v - kx * s
    R[2, 0] = kz * kx * v - ky * s
    R[2, 1] = kz * ky * v + kx * s
    R[2, 2] = c + kz * kz * v


@numba.njit(**JIT)
def perturb(T, pivot, dt, dw, out):
    """out = a rotation by rotation vector dw about the moved pivot, then a shift dt.

    pivot is a point of the template frame (3,), dt and dw are (3,).
    """
    D = np.empty((3, 3))
    _rotvec_matrix(dw[0], dw[1], dw[2], D)
    c = np.empty(3)
    for r in range(3):
        c[r] = T[r, 0] * pivot[0] + T[r, 1] * pivot[1] + T[r, 2] * pivot[2] + T[r, 3]
    for r in range(3):
        for k in range(3):
            out[r, k] = D[r, 0] * T[0, k] + D[r, 1] * T[1, k] + D[r, 2] * T[2, k]
        # new t = D (t - c) + c + dt
        out[r, 3] = (D[r, 0] * (T[0, 3] - c[0]) + D[r, 1] * (T[1, 3] - c[1])
                     + D[r, 2] * (T[2, 3] - c[2]) + c[r] + dt[r])
        out[3, r] = 0.0
    out[3, 3] = 1.0


@numba.njit(**JIT)
def reorthonormalise(T):
    """Gram-Schmidt on the rotation columns of T (keeps long chains rigid)."""
    for k in range(3):
        for m in range(k):
            d = T[0, k] * T[0, m] + T[1, k] * T[1, m] + T[2, k] * T[2, m]
            for r in range(3):
                T[r, k] -= d * T[r, m]
        nrm = np.sqrt(T[0, k] * T[0, k] + T[1, k] * T[1, k] + T[2, k] * T[2, k])
        for r in range(3):
            T[r, k] /= nrm


@numba.njit(**JIT_PARALLEL)
def refine_chains(idx, T_start, positions, orientations, sample_index, pivot, noise, log_u,
                  step_t, step_r, temperature, norm, best_possible, block, mode, use_part,
                  box_t_centre, box_t_rot, box_t_half, box_p_centre, box_p_rot, box_p_half,
                  T_best, score_best, n_accept, n_early):
    """Annealed Metropolis-Hastings, one chain per starting pose.

    Parameters (C chains, S steps, M samples per chain)
    ----------
    T_start : (C, 4, 4) starting poses.
    positions, orientations : template points (N, 3), (N, D).
    sample_index : (C, M) int64, the template points each chain scores on.
    pivot : (3,) template-frame point the rotation steps turn about.
    noise : (C, S, 6) standard normals (translation, rotation vector).
    log_u : (C, S) logs of uniform draws for the acceptance test.
    step_t, step_r, temperature : (S,) the schedule: step sizes (metres,
        radians) and the temperature of the normalised score.
    norm : the score divisor (mean density at a perfect fit).
    best_possible : the largest density one sample can add.
    block : samples scored between early-rejection checks.
    use_part : whether a move must keep the template box meeting the part box.

    A move is accepted when ``score' > score + temperature * log u`` (the MH
    test). That threshold is known before scoring, so scoring stops as soon as
    the partial sum plus ``best_possible`` for every remaining sample cannot
    reach it. Writes the best pose seen per chain into T_best, its normalised
    score into score_best, accepted moves into n_accept and early-rejected
    moves into n_early.
    """
    n_chain = T_start.shape[0]
    m = sample_index.shape[1]
    n_steps = noise.shape[1]
    d = orientations.shape[1]
    for c in numba.prange(n_chain):
        pos = np.empty((m, 3))
        ori = np.empty((m, d))
        for k in range(m):
            i = sample_index[c, k]
            for r in range(3):
                pos[k, r] = positions[i, r]
            for r in range(d):
                ori[k, r] = orientations[i, r]
        T = T_start[c].copy()
        Tn = np.empty((4, 4))
        dt = np.empty(3)
        dw = np.empty(3)
        scale = 1.0 / (m * norm)
        s, _ = pose_score(idx, T, pos, ori, mode, 0, m)
        cur = s * scale
        best = cur
        T_best[c] = T
        acc = 0
        early = 0
        for st in range(n_steps):
            for r in range(3):
                dt[r] = noise[c, st, r] * step_t[st]
                dw[r] = noise[c, st, 3 + r] * step_r[st]
            perturb(T, pivot, dt, dw, Tn)
            if use_part and not moved_box_intersects(box_t_centre, box_t_rot, box_t_half, Tn,
                                                     box_p_centre, box_p_rot, box_p_half):
                continue
            need = (cur + temperature[st] * log_u[c, st]) / scale  # raw sum to beat
            total = 0.0
            b = 0
            dropped = False
            while b < m:
                e = min(m, b + block)
                s, _ = pose_score(idx, Tn, pos, ori, mode, b, e)
                total += s
                if total + (m - e) * best_possible <= need:
                    dropped = e < m
                    break
                b = e
            if dropped:
                early += 1
                continue
            if total > need:
                T[:, :] = Tn
                cur = total * scale
                acc += 1
                if cur > best:
                    best = cur
                    T_best[c] = T
        reorthonormalise(T_best[c])
        score_best[c] = best
        n_accept[c] = acc
        n_early[c] = early


@numba.njit(**JIT)
def _pair_frame(p1, n1, p2, F):
    """Frame (3, 3) of an oriented point pair: x along p2 - p1, y the part of n1
    orthogonal to it (n1's sign chosen so that n1 . (p2 - p1) >= 0). Returns False
    when n1 is (nearly) parallel to p2 - p1."""
    dx = p2[0] - p1[0]
    dy = p2[1] - p1[1]
    dz = p2[2] - p1[2]
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    if nd < 1e-12:
        return False
    dx /= nd
    dy /= nd
    dz /= nd
    c = n1[0] * dx + n1[1] * dy + n1[2] * dz
    s = 1.0 if c >= 0.0 else -1.0
    yx = s * n1[0] - s * c * dx
    yy = s * n1[1] - s * c * dy
    yz = s * n1[2] - s * c * dz
    ny = np.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 0.2:
        return False
    yx /= ny
    yy /= ny
    yz /= ny
    F[0, 0] = dx
    F[1, 0] = dy
    F[2, 0] = dz
    F[0, 1] = yx
    F[1, 1] = yy
    F[2, 1] = yz
    F[0, 2] = dy * yz - dz * yy
    F[1, 2] = dz * yx - dx * yz
    F[2, 2] = dx * yy - dy * yx
    return True


@numba.njit(**JIT_PARALLEL)
def pair2_proposals(t_pos, t_nrm, s_pos, s_nrm, t_a, t_b, s_a, s_b, out, ok):
    """Poses that put the template pair (t_a[p], t_b[p]) on the scene pair (s_a[p], s_b[p]).

    Each pair defines a frame (see ``_pair_frame``); ``R = F_s F_t^T`` and
    ``t = p_s - R p_t`` at the first point. ok[p] is False where a frame is
    degenerate (out[p] is then the identity).
    """
    n = t_a.shape[0]
    for p in numba.prange(n):
        Ft = np.empty((3, 3))
        Fs = np.empty((3, 3))
        T = out[p]
        good = (_pair_frame(t_pos[t_a[p]], t_nrm[t_a[p]], t_pos[t_b[p]], Ft)
                and _pair_frame(s_pos[s_a[p]], s_nrm[s_a[p]], s_pos[s_b[p]], Fs))
        ok[p] = good
        for r in range(4):
            for k in range(4):
                T[r, k] = 1.0 if r == k else 0.0
        if not good:
            continue
        i = t_a[p]
        j = s_a[p]
        for r in range(3):
            for k in range(3):
                T[r, k] = Fs[r, 0] * Ft[k, 0] + Fs[r, 1] * Ft[k, 1] + Fs[r, 2] * Ft[k, 2]
        for r in range(3):
            T[r, 3] = s_pos[j, r] - (T[r, 0] * t_pos[i, 0] + T[r, 1] * t_pos[i, 1]
                                     + T[r, 2] * t_pos[i, 2])

"""The compiled core of the arm's inverse kinematics: one damped least-squares
step on the wrist pose error, with joint limits, and the small SPD solve it
needs.

Kernels trust their inputs (contiguous float64 arrays of the documented
shapes); ``graspmatch.robots.arm`` checks and allocates. Each has a numpy twin in
tests/naive.py.
"""

import math

import numba
import numpy as np

from ._flags import JIT

@numba.njit(**JIT)
def cholesky_solve(A, b):
    """Solve A x = b for a symmetric positive-definite A (6, 6); trusts its inputs."""
    m = A.shape[0]
    Lc = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            if i == j:
                Lc[i, i] = math.sqrt(max(s, 1e-300))
            else:
                Lc[i, j] = s / Lc[j, j]
    y = np.empty(m)
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= Lc[i, k] * y[k]
        y[i] = s / Lc[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= Lc[k, i] * x[k]
        x[i] = s / Lc[i, i]
    return x


@numba.njit(**JIT)
def dls_step(J, R7, p7, R_jw, t_jw, R_des, p_des, q, lower, upper, damping, max_step, out):
    """One damped least-squares step on the wrist pose error; updates q in place.

    Trusts its inputs: J (6, n) the joint-7 Jacobian in LOCAL_WORLD_ALIGNED
    (linear rows first, at the joint origin); R7 (3, 3), p7 (3,) the joint pose;
    R_jw, t_jw the wrist in the joint frame; R_des, p_des the target; q, lower,
    upper (n,); damping and max_step (radians) scalars. Writes out (3,) =
    position error (m), rotation error (rad), number of joints the limits
    stopped, and returns nothing. Errors are those before the step.
    """
    n = q.shape[0]
    R = R7 @ R_jw
    p = p7 + R7 @ t_jw
    e = np.empty(6)
    for i in range(3):
        e[i] = p_des[i] - p[i]
    # rotation error: log3(R_des R^T), world frame
    E = R_des @ R.T
    tr = E[0, 0] + E[1, 1] + E[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    theta = math.acos(c)
    vx = E[2, 1] - E[1, 2]
    vy = E[0, 2] - E[2, 0]
    vz = E[1, 0] - E[0, 1]
    if theta < 1e-6:
        k = 0.5 + theta * theta / 12.0
        e[3], e[4], e[5] = k * vx, k * vy, k * vz
    elif theta > math.pi - 1e-4:
        # near pi: the axis from the symmetric part, signed by the skew part
        ax = math.sqrt(max(0.0, 0.5 * (E[0, 0] + 1.0)))
        ay = math.sqrt(max(0.0, 0.5 * (E[1, 1] + 1.0)))
        az = math.sqrt(max(0.0, 0.5 * (E[2, 2] + 1.0)))
        if ax >= ay and ax >= az:
            ay = math.copysign(ay, E[0, 1])
            az = math.copysign(az, E[0, 2])
        elif ay >= az:
            ax = math.copysign(ax, E[0, 1])
            az = math.copysign(az, E[1, 2])
        else:
            ax = math.copysign(ax, E[0, 2])
            ay = math.copysign(ay, E[1, 2])
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if ax * vx + ay * vy + az * vz < 0.0:  # the skew part is 2 sin(theta) * axis
            norm = -norm
        e[3], e[4], e[5] = theta * ax / norm, theta * ay / norm, theta * az / norm
    else:
        k = theta / (2.0 * math.sin(theta))
        e[3], e[4], e[5] = k * vx, k * vy, k * vz
    out[0] = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    out[1] = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
    # Jacobian of the wrist point: v_w = v_7 + w x (p - p7)
    r = p - p7
    Jw = np.empty((6, n))
    for j in range(n):
        wx, wy, wz = J[3, j], J[4, j], J[5, j]
        Jw[0, j] = J[0, j] + wy * r[2] - wz * r[1]
        Jw[1, j] = J[1, j] + wz * r[0] - wx * r[2]
        Jw[2, j] = J[2, j] + wx * r[1] - wy * r[0]
        Jw[3, j], Jw[4, j], Jw[5, j] = wx, wy, wz
    # Clamp-and-resolve: solve (J J^T + lambda I) x = e, dq = J^T x over the free
    # joints; a joint the step would carry past a limit is put at the limit, its
    # motion taken out of e, and the step solved again without it.
    free = np.ones(n, dtype=np.bool_)
    dq = np.zeros(n)
    stopped = 0
    for _ in range(n + 1):
        A = np.zeros((6, 6))
        for i in range(6):
            for k in range(6):
                acc = 0.0
                for j in range(n):
                    if free[j]:
                        acc += Jw[i, j] * Jw[k, j]
                A[i, k] = acc
            A[i, i] += damping
        x = cholesky_solve(A, e)
        big = 0.0
        for j in range(n):
            if free[j]:
                acc = 0.0
                for i in range(6):
                    acc += Jw[i, j] * x[i]
                dq[j] = acc
                big = max(big, abs(acc))
        scale = 1.0 if big <= max_step else max_step / big
        hit = False
        for j in range(n):
            if free[j]:
                v = q[j] + scale * dq[j]
                if v < lower[j] or v > upper[j]:
                    lim = lower[j] if v < lower[j] else upper[j]
                    for i in range(6):
                        e[i] -= Jw[i, j] * (lim - q[j])
                    q[j] = lim
                    free[j] = False
                    stopped += 1
                    hit = True
        if not hit:
            for j in range(n):
                if free[j]:
                    q[j] += scale * dq[j]
            break
    out[2] = stopped

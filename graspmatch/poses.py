"""Rigid transforms and rotations: T_a_b (4, 4) matrices, quaternions wxyz.

Conventions (see STYLE.md): ``p_a = T_a_b @ p_b``; quaternions are
scalar-first and stored with ``w >= 0`` (q and -q are one rotation).
"""

from __future__ import annotations

import numpy as np

from graspmatch.exceptions import InputError, brief


def as_transform(T, name="T", batch=False) -> np.ndarray:
    """Check and coerce a (4, 4) or (N, 4, 4) rigid transform.

    Rigid: finite, the last row ``[0, 0, 0, 1]``, the rotation block orthonormal
    (within 1e-5) with determinant +1. The error says which of these fails.
    """
    try:
        arr = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"Expected {name} as a (4, 4) rigid transform of numbers, got "
                         f"{brief(T)}") from None
    if arr.ndim == 2 and batch:
        arr = arr[None]
    shape_ok = arr.shape[-2:] == (4, 4) and arr.ndim == (3 if batch else 2)
    if not shape_ok:
        want = "(N, 4, 4)" if batch else "(4, 4)"
        raise InputError(f"Expected {name} with shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} holds NaN or inf")
    if arr.size and np.abs(arr[..., 3, :] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        last = arr[..., 3, :].reshape(-1, 4)
        bad = last[np.abs(last - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-9][0]
        raise InputError(f"Expected {name}'s last row to be [0, 0, 0, 1] (a rigid transform), "
                         f"got {brief(bad.tolist())}")
    R = arr[..., :3, :3]
    err = np.abs(np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)).max() if arr.size else 0.0
    if err > 1e-5:
        raise InputError(f"{name} is not a rigid transform: its rotation block is off "
                         f"orthonormal by {err:.2g}; orthonormalise it (see poses.orthonormalize)")
    if arr.size and np.any(np.linalg.det(R) < 0):
        raise InputError(f"Expected {name}'s rotation block to be a rotation (determinant +1), "
                         "got a reflection (determinant -1)")
    return np.ascontiguousarray(arr)


def make_transform(R=None, t=None) -> np.ndarray:
    """A (4, 4) transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def invert(T) -> np.ndarray:
    """Inverse of a rigid transform (4, 4) or a batch (N, 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_a_b, points_b) -> np.ndarray:
    """Apply T_a_b (4, 4) to points (N, 3) expressed in frame b."""
    T = np.asarray(T_a_b, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def rotate_vectors(T_a_b, vectors_b) -> np.ndarray:
    """Rotate direction vectors (N, 3) by the rotation of T_a_b (or a (3, 3) rotation)."""
    T = np.asarray(T_a_b, dtype=np.float64)
    return np.asarray(vectors_b, dtype=np.float64) @ T[:3, :3].T


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) wxyz."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat_wxyz(R) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz with w >= 0 of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    q[q[:, 0] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product a * b of quaternions (..., 4) wxyz."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def random_rotations(n, rng) -> np.ndarray:
    """n rotation matrices (n, 3, 3) drawn uniformly from SO(3)."""
    q = rng.standard_normal((n, 4))
    return quat_wxyz_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def random_transforms(n, rng, translation_scale=1.0) -> np.ndarray:
    """n rigid transforms (n, 4, 4): uniform rotation, Gaussian translation."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = random_rotations(n, rng)
    T[:, :3, 3] = rng.standard_normal((n, 3)) * translation_scale
    return T


def rotation_angle(R_a, R_b) -> np.ndarray:
    """Angle (radians) of the relative rotation between rotation matrices (..., 3, 3)."""
    R = np.einsum("...ji,...jk->...ik", np.asarray(R_a), np.asarray(R_b))
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def axis_angle_error(axis_a, axis_b, axial=True) -> np.ndarray:
    """Angle (radians) between direction vectors; axial: a and -a count as the same."""
    a = np.asarray(axis_a, dtype=np.float64)
    b = np.asarray(axis_b, dtype=np.float64)
    c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    if axial:
        c = np.abs(c)
    return np.arccos(np.clip(c, -1.0, 1.0))


def orthonormalize(R) -> np.ndarray:
    """The nearest rotation matrix to R (3, 3), by SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ D @ Vt


def rotation_to_align(a, b) -> np.ndarray:
    """A rotation matrix (3, 3) taking unit vector a onto unit vector b."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: rotate by pi about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)

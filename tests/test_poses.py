"""graspmatch.poses: transforms T_a_b, quaternions wxyz, rotation angles."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graspmatch import poses
from graspmatch.exceptions import InputError


def _assert_rotation(R):
    R = np.asarray(R)
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", R, R),
                               np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_matrix_quat_matrix_round_trip(rng):
    R = poses.random_rotations(200, rng)
    _assert_rotation(R)
    q = poses.matrix_to_quat_wxyz(R)
    assert q.shape == (200, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(poses.quat_wxyz_to_matrix(q), R, atol=1e-12)


def test_quat_matrix_quat_round_trip(rng):
    q = rng.standard_normal((200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = poses.matrix_to_quat_wxyz(poses.quat_wxyz_to_matrix(q))
    # the same rotation up to sign, stored with w >= 0
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(back, q * np.sign(q[:, :1]), atol=1e-12)


def test_quaternion_is_scalar_first(rng):
    angle = 0.7
    R = Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()
    np.testing.assert_allclose(poses.matrix_to_quat_wxyz(R),
                               [np.cos(angle / 2), 0, 0, np.sin(angle / 2)], atol=1e-12)
    # against scipy, whose quaternions are scalar-last
    q_xyzw = rng.standard_normal((50, 4))
    q_xyzw /= np.linalg.norm(q_xyzw, axis=1, keepdims=True)
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(poses.quat_wxyz_to_matrix(q_wxyz),
                               Rotation.from_quat(q_xyzw).as_matrix(), atol=1e-12)


def test_q_and_minus_q_are_one_rotation(rng):
    q = rng.standard_normal((100, 4))
    np.testing.assert_allclose(poses.quat_wxyz_to_matrix(-q), poses.quat_wxyz_to_matrix(q),
                               atol=1e-12)
    np.testing.assert_allclose(poses.matrix_to_quat_wxyz(poses.quat_wxyz_to_matrix(-q)),
                               poses.matrix_to_quat_wxyz(poses.quat_wxyz_to_matrix(q)),
                               atol=1e-12)


def test_quat_to_matrix_normalises():
    np.testing.assert_allclose(poses.quat_wxyz_to_matrix([2.0, 0, 0, 0]), np.eye(3), atol=1e-12)


def test_quat_multiply_composes_rotations(rng):
    a, b = rng.standard_normal((2, 30, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ab = poses.quat_multiply(a, b)
    np.testing.assert_allclose(poses.quat_wxyz_to_matrix(ab),
                               poses.quat_wxyz_to_matrix(a) @ poses.quat_wxyz_to_matrix(b),
                               atol=1e-12)


def test_invert_single_and_batch(rng):
    T = poses.random_transforms(50, rng, translation_scale=2.0)
    assert T.shape == (50, 4, 4)
    inv = poses.invert(T)
    np.testing.assert_allclose(inv @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(T @ inv, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(poses.invert(T[3]) @ T[3], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(inv, np.linalg.inv(T), atol=1e-12)


def test_make_transform_and_points(rng):
    R = poses.random_rotations(1, rng)[0]
    t = rng.standard_normal(3)
    T_a_b = poses.make_transform(R, t)
    np.testing.assert_array_equal(T_a_b[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(poses.make_transform(), np.eye(4))
    points_b = rng.standard_normal((20, 3))
    points_a = poses.transform_points(T_a_b, points_b)
    homogeneous = np.c_[points_b, np.ones(20)] @ T_a_b.T
    np.testing.assert_allclose(points_a, homogeneous[:, :3], atol=1e-12)
    np.testing.assert_allclose(poses.transform_points(poses.invert(T_a_b), points_a), points_b,
                               atol=1e-12)
    # directions rotate but do not move
    np.testing.assert_allclose(poses.rotate_vectors(T_a_b, points_b), points_b @ R.T, atol=1e-12)
    np.testing.assert_allclose(poses.rotate_vectors(R, points_b), points_b @ R.T, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 0.3, np.pi / 2, 2.5, np.pi])
def test_rotation_angle_known(rng, angle):
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    R_a = poses.random_rotations(1, rng)[0]
    R_b = R_a @ Rotation.from_rotvec(axis * angle).as_matrix()
    assert poses.rotation_angle(R_a, R_b) == pytest.approx(angle, abs=1e-6)
    assert poses.rotation_angle(R_b, R_a) == pytest.approx(angle, abs=1e-6)


def test_rotation_angle_batch(rng):
    angles = rng.uniform(0, np.pi, 40)
    axes = rng.standard_normal((40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R_a = poses.random_rotations(40, rng)
    R_b = R_a @ Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    out = poses.rotation_angle(R_a, R_b)
    assert out.shape == (40,)
    np.testing.assert_allclose(out, angles, atol=1e-6)


def test_axis_angle_error():
    x, y = np.array([1.0, 0, 0]), np.array([0, 2.0, 0])
    assert poses.axis_angle_error(x, y) == pytest.approx(np.pi / 2)
    assert poses.axis_angle_error(x, -x) == pytest.approx(0.0)
    assert poses.axis_angle_error(x, -x, axial=False) == pytest.approx(np.pi)
    assert poses.axis_angle_error(x, [1.0, 1.0, 0]) == pytest.approx(np.pi / 4)


def test_orthonormalize(rng):
    R = poses.random_rotations(1, rng)[0]
    noisy = R + 1e-3 * rng.standard_normal((3, 3))
    fixed = poses.orthonormalize(noisy)
    _assert_rotation(fixed)
    assert poses.rotation_angle(fixed, R) < 1e-2
    np.testing.assert_allclose(poses.orthonormalize(R), R, atol=1e-12)


def test_rotation_to_align(rng):
    for a, b in [rng.standard_normal((2, 3)) for _ in range(20)] + [
            (np.array([0, 0, 1.0]), np.array([0, 0, -1.0])),
            (np.array([1.0, 0, 0]), np.array([-3.0, 0, 0])),
            (np.array([0, 1.0, 0]), np.array([0, 1.0, 0]))]:
        R = poses.rotation_to_align(a, b)
        _assert_rotation(R)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b),
                                   atol=1e-9)


def test_as_transform_accepts_and_coerces(rng):
    T = poses.random_transforms(5, rng)
    out = poses.as_transform(T[0].tolist())
    assert out.dtype == np.float64 and out.shape == (4, 4) and out.flags.c_contiguous
    np.testing.assert_array_equal(out, T[0])
    assert poses.as_transform(T, batch=True).shape == (5, 4, 4)
    assert poses.as_transform(T[0], batch=True).shape == (1, 4, 4)
    np.testing.assert_array_equal(poses.as_transform(np.asfortranarray(T[1])), T[1])


@pytest.mark.parametrize("shape, batch", [((3, 3), False), ((4, 3), False), ((2, 4, 4), False),
                                          ((4,), True), ((2, 3, 4), True)])
def test_as_transform_rejects_shapes(shape, batch):
    with pytest.raises(InputError, match=r"T_world_obj with shape .*got \(" ):
        poses.as_transform(np.zeros(shape), name="T_world_obj", batch=batch)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_as_transform_rejects_non_finite(bad):
    T = np.eye(4)
    T[1, 3] = bad
    with pytest.raises(InputError, match="T_obj_wrist holds NaN or inf"):
        poses.as_transform(T, name="T_obj_wrist")
    with pytest.raises(InputError, match="NaN or inf"):
        poses.as_transform(np.stack([np.eye(4), T]), batch=True)


def test_as_transform_rejects_non_orthonormal(rng):
    T = np.eye(4)
    T[:3, :3] *= 1.01  # a scale, not a rotation
    with pytest.raises(InputError, match="not a rigid transform.*orthonormal"):
        poses.as_transform(T)
    sheared = poses.random_transforms(3, rng)
    sheared[2, 0, 1] += 0.05
    with pytest.raises(InputError, match="orthonormal"):
        poses.as_transform(sheared, batch=True)
    # what the error suggests fixes it
    T[:3, :3] = poses.orthonormalize(T[:3, :3])
    np.testing.assert_allclose(poses.as_transform(T), np.eye(4), atol=1e-12)


def test_input_error_is_a_value_error():
    with pytest.raises(ValueError):
        poses.as_transform(np.zeros((3, 3)))

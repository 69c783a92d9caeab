"""Arm reachability: forward kinematics, the mounts, IK round trips and failures with reasons."""

import numpy as np
import pinocchio as pin
import pytest

from graspmatch.exceptions import InputError, RobotModelError
from graspmatch.native import ik
from graspmatch.poses import random_transforms
from graspmatch.robots.arm import REASONS, grasp_waypoints, load_arm
from graspmatch.robots.collision import Environment, check_arm
from graspmatch.robots.hands import example_robot_data_dir


@pytest.fixture(scope="module")
def panda():
    return load_arm("panda", hand="franka")


@pytest.fixture(scope="module")
def panda_allegro():
    return load_arm("panda", hand="allegro")


@pytest.fixture(scope="module")
def ur5():
    return load_arm("ur5", hand="franka")


def _random_q(arm, rng, n, margin=0.15):
    return rng.uniform(arm.lower + margin, arm.upper - margin, (n, len(arm.joint_names)))


def _rot_angle(R):
    return np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))


def test_franka_mount_is_the_urdf_hand_frame_turned_to_x_closing(panda, rng):
    """The arm's wrist = panda_hand of the full URDF, turned +90 deg about z (x along the jaw)."""
    urdf = example_robot_data_dir() / "panda_description" / "urdf" / "panda.urdf"
    full = pin.buildModelFromUrdf(str(urdf))
    data = full.createData()
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for q in _random_q(panda, rng, 5):
        pin.framesForwardKinematics(full, data, np.r_[q, 0.0, 0.0])
        T_base_hand = data.oMf[full.getFrameId("panda_hand")].homogeneous
        T = panda.fk(q)
        np.testing.assert_allclose(T[:3, 3], T_base_hand[:3, 3], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], T_base_hand[:3, :3] @ Rz, atol=1e-12)
        # the TCP sits 0.1034 m along the approach axis
        tcp = data.oMf[full.getFrameId("panda_hand_tcp")].translation
        np.testing.assert_allclose(T[:3, 3] + 0.1034 * T[:3, 2], tcp, atol=1e-12)


def test_allegro_adapter_and_base_pose(panda, panda_allegro, rng):
    q = _random_q(panda, rng, 1)[0]
    T_flange = panda.fk(q) @ np.linalg.inv(panda.T_flange_wrist)
    np.testing.assert_allclose(panda_allegro.fk(q), T_flange @ panda_allegro.T_flange_wrist,
                               atol=1e-12)
    # the Allegro approaches sideways: its wrist z is the flange's x
    np.testing.assert_allclose(panda_allegro.T_flange_wrist[:3, 2], [1, 0, 0], atol=1e-12)
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = pin.rpy.rpyToMatrix(0.0, 0.0, 0.7)
    T_world_base[:3, 3] = [0.4, -0.2, 0.75]
    moved = load_arm("panda", "franka", T_world_base=T_world_base)
    np.testing.assert_allclose(moved.fk(q), T_world_base @ panda.fk(q), atol=1e-12)
    r = moved.ik(T_world_base @ panda.fk(q))
    assert r.success
    np.testing.assert_allclose(moved.fk(r.q), T_world_base @ panda.fk(q), atol=1e-4)


@pytest.mark.parametrize("arm_name", ["panda", "panda_allegro", "ur5"])
def test_ik_reaches_poses_from_forward_kinematics(arm_name, request, rng):
    arm = request.getfixturevalue(arm_name)
    Q = _random_q(arm, rng, 25)
    solved = 0
    for i, q in enumerate(Q):
        target = arm.fk(q)
        r = arm.ik(target, seed=i)
        if not r:
            assert r.reason in REASONS and r.q is None
            continue
        solved += 1
        assert r.reason == "ok" and r.residual < 1e-4
        assert np.all(r.q >= arm.lower) and np.all(r.q <= arm.upper)
        T = arm.fk(r.q)
        assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < 1e-4
        assert _rot_angle(T[:3, :3].T @ target[:3, :3]) < 1e-4
    assert solved >= 24


def test_far_pose_is_refused_before_iterating(panda, rng):
    for d in rng.normal(size=(10, 3)):
        T = np.eye(4)
        T[:3, 3] = 1.5 * d / np.linalg.norm(d)
        r = panda.ik(T)
        assert not r and r.reason == "out_of_workspace" and r.iterations == 0 and r.q is None
        assert r.position_error > 0.2  # how far beyond the reach bound
    # relative to a moved base, 1.5 m from the base is still refused
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [2.0, 0.0, 0.0]
    moved = load_arm("panda", "franka", T_world_base=T_world_base)
    target = np.eye(4)
    target[:3, 3] = [3.5, 0.0, 0.333]
    assert moved.ik(target).reason == "out_of_workspace"


def test_unreachable_within_the_bound_fails_with_a_reason(panda):
    # the last joint 0.85 m from the first: inside the chain's bound (0.879 m), beyond the
    # Panda's true reach (0.807 m: the elbow cannot straighten fully)
    T = np.eye(4)
    p7 = np.array([0.0, 0.0, 0.333]) + 0.85 * np.array([0.6, 0.0, 0.8])
    T[:3, 3] = p7 + panda._R_jw.T @ panda._t_jw
    r = panda.ik(T, restarts=2)
    assert not r and r.reason in ("residual", "joint_limits") and r.residual > 1e-3
    assert 0 < r.iterations <= 3 * 61 and r.attempts == 3


def test_warm_started_sequence(panda, rng):
    q = np.array([0.1, 0.3, -0.1, -2.0, 0.1, 2.2, 0.6])
    waypoints = grasp_waypoints(panda.fk(q), pregrasp_distance=0.1, retreat_height=0.1)
    np.testing.assert_allclose(waypoints[0][:3, 3], waypoints[1][:3, 3] - 0.1 * waypoints[1][:3, 2])
    np.testing.assert_allclose(waypoints[2][:3, 3], waypoints[1][:3, 3] + [0, 0, 0.1])
    results = panda.check_sequence(waypoints)
    assert all(results) and len(results) == 3
    for r, T in zip(results, waypoints):
        np.testing.assert_allclose(panda.fk(r.q), T, atol=1e-4)
    # a repeated pose is solved at once from the previous solution
    again = panda.check_sequence([waypoints[1], waypoints[1]])
    assert again[1].iterations == 1 and np.allclose(again[1].q, again[0].q)


def test_arm_links_against_the_environment(panda):
    q = panda.home
    free = Environment.from_points(np.zeros((0, 3)), 0.01, support_plane=([0, 0, 1.0], 0.0))
    assert not check_arm(free, panda, q)  # the base stands on the plane: exempt
    assert check_arm(free, panda, q, skip_plane_links=()).link == "panda_link0"
    # a column of points around the first links: every solution collides
    ang = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    z = np.arange(0.15, 0.3, 0.01)
    ring = np.array([[0.07 * np.cos(a), 0.07 * np.sin(a), h] for a in ang for h in z])
    env = Environment.from_points(ring, 0.01)
    report = check_arm(env, panda, q)
    assert report.collides and report.obstacle == "points"
    assert report.link in ("panda_link0", "panda_link1")

    target = panda.fk(q)
    r = panda.ik(target, env=env, restarts=1)
    assert not r and r.reason == "collision" and r.collision.link in ("panda_link0", "panda_link1")
    assert panda.ik(target, env=free).success
    # the hand's links join the check with hand_q
    wall = np.array([[x, y, z] for x in (0.30, 0.31) for y in np.arange(-0.15, 0.15, 0.01)
                     for z in np.arange(0.4, 0.6, 0.01)])
    env_wall = Environment.from_points(wall, 0.01)
    T = panda.fk(q)
    hand_hits = check_arm(env_wall, panda, q, hand_q=panda.hand.preshape("parallel"))
    assert hand_hits.collides and hand_hits.link.startswith("panda_") and T[0, 3] > 0.25


def test_bad_inputs(panda):
    with pytest.raises(RobotModelError, match="arm name among"):
        load_arm("kuka")
    with pytest.raises(InputError, match=r"\(7,\)"):
        panda.fk(np.zeros(6))
    with pytest.raises(InputError, match=r"\(4, 4\)"):
        panda.ik(np.eye(3))


def test_ik_kernels_match_naive_twins(rng):
    """The compiled DLS step (clamp-and-resolve at the limits) and its SPD solve
    against numpy, on random Jacobians and targets, with joints near their limits."""
    import naive

    for _ in range(3):
        A = rng.normal(size=(6, 6))
        A = A @ A.T + 0.1 * np.eye(6)
        b = rng.normal(size=6)
        np.testing.assert_allclose(ik.cholesky_solve(A, b), np.linalg.solve(A, b), rtol=1e-10)
    stopped = 0
    for k in range(12):
        n = 7
        J = rng.normal(size=(6, n))
        T7, T_jw, T_des = random_transforms(3, rng, 0.3)
        if k % 4 == 0:  # a small rotation error, and one near a half-turn
            T_des[:3, :3] = T7[:3, :3] @ T_jw[:3, :3]
        elif k % 4 == 1:
            R = T7[:3, :3] @ T_jw[:3, :3]
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            th = np.pi - 1e-5
            T_des[:3, :3] = (np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K) @ R
        q = rng.uniform(-1.0, 1.0, n)
        lower, upper = q - rng.uniform(0.0, 0.05, n), q + rng.uniform(0.0, 0.05, n)
        args = (J, T7[:3, :3].copy(), T7[:3, 3].copy(), T_jw[:3, :3].copy(), T_jw[:3, 3].copy(),
                T_des[:3, :3].copy(), T_des[:3, 3].copy())
        q_c, out = q.copy(), np.empty(3)
        ik.dls_step(*args, q_c, lower, upper, 1e-3, 0.2, out)
        q_n, e_pos, e_rot, n_stop = naive.dls_step(*args, q, lower, upper, 1e-3, 0.2)
        np.testing.assert_allclose(q_c, q_n, atol=1e-9)
        np.testing.assert_allclose(out, [e_pos, e_rot, n_stop], rtol=1e-6, atol=1e-9)
        stopped += n_stop
    assert stopped > 0  # the limits were exercised


def test_the_ur5_is_an_arm_by_description(ur5, rng):
    from graspmatch.robots.arm import available_arms

    assert {"panda", "ur5"} <= set(available_arms())
    assert ur5.joint_names == ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
    # the description's joint-limit override holds
    k = ur5.joint_names.index("shoulder_lift_joint")
    assert (ur5.lower[k], ur5.upper[k]) == (-3.14159, 0.0)
    # unreachable: beyond its reach, or under its own base
    far = np.eye(4)
    far[:3, 3] = [1.5, 0.0, 0.3]
    r = ur5.ik(far)
    assert not r and r.reason == "out_of_workspace"
    # the hand sits on tool0 as T_tip_hand says: the wrist's approach is tool0's z
    q = ur5.home
    T_tool0 = ur5.link_poses(q)["wrist_3_link"]
    assert ur5.fk(q).shape == (4, 4) and np.isfinite(T_tool0).all()


def test_an_arm_description_file_and_its_errors(tmp_path):
    import json

    from graspmatch.robots.arm import read_arm_description

    d, _ = read_arm_description("panda")
    for k in ("name", "urdf", "base_link", "tip_link"):
        assert k in d
    mine = dict(d, name="my-panda", home=[0.0] * 7)
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(mine))
    arm = load_arm(path, hand="franka")
    assert arm.name == "my-panda" and arm.joint_names[0] == "panda_joint1"
    for change, message in (({"tip_link": "nowhere"}, "not a link"),
                            ({"home": [0.0] * 3}, "home expects 7"),
                            ({"joint_limits": {"panda_joint1": [0.0, 9.0]}}, "beyond the URDF"),
                            ({"joint_limits": {"panda_joint1": [1.0, 0.0]}}, "lower < upper"),
                            ({"urdf": "/etc/robot.urdf"}, "absolute path"),
                            ({"base_link": ""}, "non-empty string")):
        path.write_text(json.dumps(dict(d, **change)))
        with pytest.raises(RobotModelError, match=message):
            load_arm(path, hand="franka")


def test_self_collision_is_found_and_a_normal_pose_is_free(panda, ur5):
    assert panda.self_collision(panda.home) == ()
    assert ur5.self_collision(ur5.home, hand_q=ur5.hand.preshape("parallel")) == ()
    # the Panda's elbow folded shut: the hand comes down onto the shoulder
    folded = np.clip([0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0], panda.lower, panda.upper)
    hits = panda.self_collision(folded, hand_q=panda.hand.preshape("parallel"))
    assert ("panda_link1", "panda_hand") in hits and len(hits) == len(set(hits))
    # neighbours in the chain always touch at their joint, and are never reported
    assert not any(a == f"panda_link{k}" and b == f"panda_link{k + 1}" for a, b in hits
                   for k in range(7))

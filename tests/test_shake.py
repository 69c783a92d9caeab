"""The shake judge holds firm grasps, drops loose ones, and is repeatable for a seed."""

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from graspmatch.exceptions import InputError
from graspmatch.poses import rotation_to_align
from graspmatch.robots.hands import load_hand
from graspmatch.sim import shake
from graspmatch.sim.judge import GraspJudge
from graspmatch.sim.objects import make_object
from graspmatch.sim.scene import make_scene
from graspmatch.sim.shake import ShakeConfig, ShakeJudge, convex_decomposition, make_judge
from shapes import TCP, top_down


def pads_on(hand, grasp_type, centre_obj, axis_obj):
    """T_obj_wrist putting the midpoint of the opposition pads (preshape) on ``centre_obj``,
    the pads opposing along ``axis_obj``, the approach turned as far down as it goes."""
    pads, _ = hand.contact_pads(hand.preshape(grasp_type), grasp_type,
                                links=hand.opposition_links(grasp_type))
    u = (pads[1] - pads[0]) / np.linalg.norm(pads[1] - pads[0])
    a = np.asarray(axis_obj, float)
    R0 = rotation_to_align(u, a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    spins = [np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K
             for t in np.linspace(0, 2 * np.pi, 72, endpoint=False)]
    R = min((S @ R0 for S in spins), key=lambda R: R[2, 2])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(centre_obj, float) - R @ (0.5 * (pads[0] + pads[1]))
    return T


@pytest.fixture(scope="module")
def box_scene():
    return make_scene(make_object("box"), seed=3)  # 6 x 15 x 11 cm, 0.4 kg


@pytest.fixture(scope="module")
def franka(box_scene):
    return ShakeJudge(box_scene, "franka")


def firm(scene):
    """Both jaws across the box's 6 cm width, 2.5 cm below its top."""
    return scene.T_world_target @ top_down([1, 0, 0], [0, 0, scene.target.extents[2] - 0.025])


@pytest.mark.parametrize("name", ["franka", "allegro"])
def test_the_model_follows_the_hands_kinematics(box_scene, name):
    import mujoco

    hand = load_hand(name)
    judge = ShakeJudge(box_scene, hand)
    m = judge.model
    d = mujoco.MjData(m)
    q = hand.lower + 0.37 * (hand.upper - hand.lower)
    T_world_wrist = np.eye(4)
    T_world_wrist[:3, 3] = [0.1, -0.2, 0.3]
    adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand_root")]
    d.qpos[adr:adr + 7] = [0.1, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0]
    for joint, value in zip(hand.joint_names, q):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = value
    mujoco.mj_kinematics(m, d)
    count = {}
    for (link, v, _), T in zip(hand.collision_pieces(), hand.collision_piece_poses(q)):
        k = count[link] = count.get(link, -1) + 1
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"hand/{link}/{k}")
        mesh = m.geom_dataid[g]
        start = m.mesh_vertadr[mesh]
        got = m.mesh_vert[start:start + m.mesh_vertnum[mesh]] @ d.geom_xmat[g].reshape(3, 3).T
        got += d.geom_xpos[g]
        want = (T_world_wrist @ T)[:3, :3] @ v.T + (T_world_wrist @ T)[:3, 3:4]
        gap = np.linalg.norm(want.T[:, None] - got[None], axis=2)
        assert gap.min(axis=1).max() < 1e-6 and gap.min(axis=0).max() < 1e-6, link
    assert len(count) == len(hand.link_names)


def test_a_firm_parallel_grasp_on_a_box_holds(box_scene, franka):
    v = franka.judge(firm(box_scene), "parallel")
    assert v.success and v.reason == "ok"
    assert {"panda_leftfinger", "panda_rightfinger"} <= set(v.contact_links)
    assert 0 <= v.displacement < 0.005 and v.rotation_deg < 5
    # the jaws stopped on the box's faces, 3 cm either side of the middle
    np.testing.assert_allclose(v.q_final, [0.03, 0.03], atol=1e-3)
    # contacts on those faces, normals pointing out of the box
    T = box_scene.T_world_target
    local = (v.contact_points - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(np.abs(local[:, 0]), 0.03, atol=1e-3)
    outward = v.contact_normals @ T[:3, :3]
    assert np.all(outward[:, 0] * np.sign(local[:, 0]) > 0.99)


def test_an_allegro_pinch_on_a_soap_bar_holds():
    hand = load_hand("allegro")
    bar = make_object("soap-bar")  # 9 x 6 x 3 cm, 0.16 kg
    scene = make_scene(bar, seed=1)
    T = scene.T_world_target @ pads_on(hand, "pinch", bar.com_obj, [0, 1, 0])
    v = ShakeJudge(scene, hand).judge(T, "pinch")
    assert v.success, v.reason
    assert set(hand.opposition_links("pinch")) <= set(v.contact_links)
    assert v.displacement < 0.02


def test_fingers_off_the_box_fail(box_scene, franka):
    """The jaws 2 cm above the box's top close on air."""
    T = box_scene.T_world_target @ top_down([1, 0, 0], [0, 0, box_scene.target.extents[2] + 0.02])
    v = franka.judge(T, "parallel")
    assert not v.success and v.reason.startswith("closed on nothing")
    assert v.displacement is None and len(v.contact_points) == 0


def test_a_heavy_box_slips_out_at_low_friction_but_not_at_the_default():
    """4 kg between two 70 N jaws: friction 0.6 holds 84 N, friction 0.1 only 14 N."""
    scene = make_scene(make_object("box", density=4000.0), seed=3)
    assert scene.target.mass == pytest.approx(3.96, abs=0.01)
    held = ShakeJudge(scene, "franka").judge(firm(scene), "parallel")
    assert held.success, held.reason
    slippery = make_judge("shake", scene, "franka", mu=0.1)
    assert slippery.config.mu == 0.1
    v = slippery.judge(firm(scene), "parallel")
    assert not v.success and v.reason.split(":")[0] in ("dropped", "slipped"), v.reason
    assert v.displacement > 0.02 and "cm" in v.reason
    # held, but by a tighter tolerance than the millimetre the box sags in the jaws
    strict = ShakeJudge(scene, "franka", config=ShakeConfig(tolerance=0.0005))
    v = strict.judge(firm(scene), "parallel")
    assert v.reason.startswith("slipped: ") and "still held" in v.reason
    assert v.displacement == pytest.approx(held.displacement)


def test_the_same_seed_gives_the_same_verdict(box_scene, franka):
    T = box_scene.T_world_target @ top_down([1, 0, 0], [0, 0.01, 0.08])
    a = franka.judge(T, "parallel", seed=7)
    franka.judge(firm(box_scene), "parallel", seed=1)  # another grasp in between
    b = franka.judge(T, "parallel", seed=7)
    assert a.success == b.success and a.reason == b.reason
    assert a.displacement == b.displacement and a.rotation_deg == b.rotation_deg
    np.testing.assert_array_equal(a.contact_points, b.contact_points)
    with pytest.raises(InputError, match="seed"):
        franka.judge(T, "parallel", seed=0.5)


def test_a_colliding_preshape_gives_the_preshape_reason(box_scene, franka):
    h = box_scene.target.extents[2]
    v = franka.judge(box_scene.T_world_target @ top_down([0, 1, 0], [0, 0, h - 0.025]), "parallel")
    assert not v.success and v.reason.startswith("preshape collides: ")
    assert v.collided_with == "target" and v.reason.endswith(f"{v.collided_link} with target")
    T = box_scene.T_world_target @ top_down([1, 0, 0], [0.2, 0.0, 0.0])
    T[2, 3] = box_scene.table_height + TCP - 0.03  # fingertips 3 cm under the table top
    v = franka.judge(T, "parallel")
    assert v.reason.startswith("preshape collides: ") and v.collided_with == "table"
    # the collision check a sampler draws against is this same first test
    check = franka.collision_check("parallel")
    poses = np.stack([top_down([0, 1, 0], [0, 0, h - 0.025]), top_down([1, 0, 0], [0, 0, 0.4])])
    np.testing.assert_array_equal(check(poses, np.full((2, 2), 0.04)), [True, False])


def test_postures_can_be_given(box_scene, franka):
    T = firm(box_scene)
    # jaws told to stop 5 mm short of the box's faces
    v = franka.judge(T, "parallel", q_closed=[0.035, 0.035])
    assert v.reason.startswith("closed on nothing")
    # a preshape narrower than the box puts the jaws inside it
    v = franka.judge(T, "parallel", q_preshape=[0.02, 0.02])
    assert v.reason.startswith("preshape collides") and v.collided_with == "target"
    with pytest.raises(InputError, match="joint limits"):
        franka.judge(T, "parallel", q_closed=[0.05, 0.05])
    with pytest.raises(InputError, match="shape"):
        franka.judge(T, "parallel", q_preshape=[0.04])


def test_make_judge_builds_either_kind(box_scene):
    static = make_judge("static", box_scene, "franka", mu=0.4)
    assert isinstance(static, GraspJudge) and static.config.mu == 0.4
    dynamic = make_judge("shake", box_scene, "franka")
    assert isinstance(dynamic, ShakeJudge) and dynamic.config.mu == ShakeConfig().mu
    for bad in ("dynamic", "Static", None):
        with pytest.raises(InputError, match="judge kind"):
            make_judge(bad, box_scene, "franka")
    with pytest.raises(InputError, match="mu"):
        make_judge("shake", box_scene, "franka", mu=-1.0)


def test_a_convex_mesh_is_its_own_hull(tmp_path):
    box = make_object("box").mesh
    pieces = convex_decomposition(box, cache_dir=tmp_path)
    assert len(pieces) == 1 and not pieces[0][0].flags.writeable
    assert trimesh.Trimesh(*pieces[0]).volume == pytest.approx(box.volume, rel=1e-3)
    assert list(tmp_path.iterdir()) == []  # nothing to cache


def test_a_concave_mesh_is_decomposed_and_cached(tmp_path, monkeypatch):
    bar = trimesh.creation.box((0.1, 0.02, 0.02))
    post = trimesh.creation.box((0.02, 0.02, 0.06))
    post.apply_translation((0.04, 0.0, 0.04))
    ell = trimesh.boolean.union([bar, post], engine="manifold")
    monkeypatch.setattr(shake, "_DECOMPOSITIONS", {})
    pieces = convex_decomposition(ell, cache_dir=tmp_path)
    assert len(pieces) >= 2
    assert sum(trimesh.Trimesh(v, f).volume for v, f in pieces) == pytest.approx(ell.volume,
                                                                                rel=0.05)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    # from memory, then from disk: no second decomposition
    import coacd

    def refuse(*args, **kwargs):
        raise AssertionError("decomposed again")

    monkeypatch.setattr(coacd, "run_coacd", refuse)
    assert convex_decomposition(ell, cache_dir=tmp_path) is pieces
    monkeypatch.setattr(shake, "_DECOMPOSITIONS", {})
    again = convex_decomposition(ell, cache_dir=tmp_path)
    for (v, f), (v2, f2) in zip(pieces, again, strict=True):
        np.testing.assert_array_equal(v, v2)
        np.testing.assert_array_equal(f, f2)
    # a damaged file is decomposed again and replaced
    good = files[0].read_bytes()
    monkeypatch.undo()
    for damaged in (b"not an npz", good[:len(good) // 2]):
        files[0].write_bytes(damaged)
        monkeypatch.setattr(shake, "_DECOMPOSITIONS", {})
        redone = convex_decomposition(ell, cache_dir=tmp_path)
        assert len(redone) >= 2
        with np.load(files[0]) as z:
            np.testing.assert_array_equal(z["vertices"], np.concatenate([v for v, _ in redone]))


def test_importing_the_shake_judge_leaves_mujoco_and_coacd_unloaded():
    code = ("import sys, graspmatch.sim, graspmatch.sim.shake; graspmatch.sim.make_judge; "
            "print(sorted({'mujoco', 'coacd'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"

"""The judge says yes to grasps a person accepts and no to those a person rejects."""

import numpy as np
import pytest

from graspmatch.exceptions import InputError
from graspmatch.sim.judge import GraspJudge, JudgeConfig, antipodal_margin
from graspmatch.sim.objects import make_object
from graspmatch.sim.scene import make_scene
from shapes import TCP, top_down


@pytest.fixture(scope="module")
def box_scene():
    return make_scene(make_object("box"), seed=3)


@pytest.fixture(scope="module")
def box_judge(box_scene):
    return GraspJudge(box_scene, "franka")


def world(scene, T_obj_wrist):
    return scene.T_world_target @ T_obj_wrist


def test_parallel_jaw_across_narrow_faces_succeeds(box_scene, box_judge):
    h = box_scene.target.extents[2]
    v = box_judge.judge(world(box_scene, top_down([1, 0, 0], [0, 0, h - 0.025])), "parallel")
    assert v.success, v.reason
    assert len(v.contact_points) >= 2 and v.epsilon > 0
    assert set(v.contact_parts) == {"body"}
    # contacts lie on the two narrow faces, on opposite sides
    local = (v.contact_points - box_scene.T_world_target[:3, 3]) @ box_scene.T_world_target[:3, :3]
    assert np.allclose(np.abs(local[:, 0]), box_scene.target.extents[0] / 2, atol=2e-3)
    assert local[:, 0].min() < 0 < local[:, 0].max()
    assert all(v.success_by_mu[m] for m in (0.6, 0.8, 1.0, 1.2))


def test_jaw_too_narrow_for_the_object_fails(box_scene, box_judge):
    h = box_scene.target.extents[2]
    v = box_judge.judge(world(box_scene, top_down([0, 1, 0], [0, 0, h - 0.025])), "parallel")
    assert not v.success
    assert v.reason.startswith("preshape collides") and v.collided_with == "target"


def test_fingers_in_the_air_fail(box_scene, box_judge):
    v = box_judge.judge(world(box_scene, top_down([1, 0, 0], [0, 0, 0.4])), "parallel")
    assert not v.success and v.reason.startswith("closed on nothing")


def test_hand_through_the_table_fails(box_scene, box_judge):
    T = world(box_scene, top_down([1, 0, 0], [0.2, 0.0, 0.0]))
    T[2, 3] = box_scene.table_height + TCP - 0.03  # fingertips 3 cm under the table top
    v = box_judge.judge(T, "parallel")
    assert not v.success and v.collided_with == "table"


def test_pinch_on_a_mug_rim_succeeds():
    mug = make_object("mug-tall")
    scene = make_scene(mug, seed=5)
    r, wall, h = mug.params["radius"], mug.params["wall"], mug.params["height"]
    # the rim point opposite the handle, closing radially
    handle_faces = mug.mesh.faces[mug.face_parts == mug.part_names.index("handle")]
    side = -np.sign(mug.mesh.vertices[np.unique(handle_faces), 0].mean())
    tcp = [side * (r - wall / 2), 0.0, h - 0.008]
    v = GraspJudge(scene, "franka").judge(world(scene, top_down([1, 0, 0], tcp)), "pinch")
    assert v.success, v.reason
    assert set(v.contact_parts) <= {"rim", "body"} and len(v.contact_parts) >= 2


def test_judge_is_deterministic(box_scene, box_judge):
    T = world(box_scene, top_down([1, 0, 0], [0.0, 0.01, 0.08]))
    a, b = box_judge.judge(T, "parallel"), box_judge.judge(T, "parallel")
    assert a.success == b.success and a.epsilon == b.epsilon
    np.testing.assert_array_equal(a.contact_points, b.contact_points)


def test_postures_can_be_given(box_scene, box_judge):
    h = box_scene.target.extents[2]
    T = world(box_scene, top_down([1, 0, 0], [0, 0, h - 0.025]))
    default = box_judge.judge(T, "parallel")
    same = box_judge.judge(T, "parallel", q_preshape=[0.04, 0.04], q_closed=[0.0, 0.0])
    assert same.success == default.success and same.epsilon == default.epsilon
    assert default.displacement is None and default.rotation_deg is None
    # jaws that stop 5 mm short of the box's faces close on nothing
    short = box_judge.judge(T, "parallel", q_closed=[0.035, 0.035])
    assert not short.success and short.reason.startswith("closed on nothing")
    np.testing.assert_allclose(short.q_final, [0.035, 0.035])
    # a preshape narrower than the box puts the jaws inside it
    narrow = box_judge.judge(T, "parallel", q_preshape=[0.02, 0.02])
    assert narrow.reason.startswith("preshape collides") and narrow.collided_with == "target"
    assert box_judge.preshape_collision(T, [0.02, 0.02])[1] == "target"
    assert box_judge.preshape_collision(T, [0.04, 0.04]) is None
    with pytest.raises(InputError, match="joint limits"):
        box_judge.judge(T, "parallel", q_preshape=[0.05, 0.04])
    with pytest.raises(InputError, match="shape"):
        box_judge.judge(T, "parallel", q_closed=[0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="grasp types"):
        box_judge.judge(T, "spherical")


def test_low_friction_loses_the_grasp(box_scene):
    h = box_scene.target.extents[2]
    judge = GraspJudge(box_scene, "franka", config=JudgeConfig(mu=0.2))
    T = world(box_scene, top_down([1, 0, 0], [0, 0, h - 0.025]))
    v = judge.judge(T, "parallel")
    # epsilon grows with mu
    eps = [v.epsilon_by_mu[m] for m in sorted(v.epsilon_by_mu)]
    assert all(b >= a for a, b in zip(eps, eps[1:])) and eps[-1] > eps[0]


# ------------------------------------------------------------------ strict antipodal criterion

FINGERS = ("panda_rightfinger", "panda_leftfinger")
HALF_ANGLE_05 = np.degrees(np.arctan(0.5))  # the friction cone's half angle at mu 0.5


def test_a_box_grasped_across_its_faces_is_antipodal(box_scene, box_judge):
    h = box_scene.target.extents[2]
    T = world(box_scene, top_down([1, 0, 0], [0, 0.03, h - 0.025]))
    v = box_judge.judge(T, "parallel")
    assert v.success and v.antipodal, v.reason
    assert set(FINGERS) <= set(v.contact_links)
    # the line between the pads runs along the faces' normals: nearly the whole cone is left
    assert 0 <= v.friction_margin_deg <= HALF_ANGLE_05
    assert v.friction_margin_deg > HALF_ANGLE_05 - 3
    # a cone narrower than the few tenths of a degree the pads are off fails it
    strict = GraspJudge(box_scene, "franka", config=JudgeConfig(antipodal_mu=1e-4)).judge(
        T, "parallel")
    assert strict.success and not strict.antipodal and strict.friction_margin_deg < 0


def test_a_grasp_on_a_corner_is_not_antipodal(box_scene, box_judge):
    """Closing at 45 degrees across a vertical edge: each finger meets one of two faces at
    right angles, so the line between the pads is 45 degrees off both normals."""
    w, d, h = box_scene.target.extents
    s = 0.01
    T = world(box_scene, top_down([1, -1, 0], [w / 2 - s, d / 2 - s, h - 0.025]))
    v = box_judge.judge(T, "parallel")
    assert set(FINGERS) <= set(v.contact_links)  # both fingers touch
    assert not v.antipodal
    assert v.friction_margin_deg == pytest.approx(HALF_ANGLE_05 - 45, abs=3)


def test_one_finger_touching_is_not_antipodal(box_scene, box_judge):
    """Closing at 30 degrees beside the box's end: one finger meets its corner, the other
    closes in the air."""
    h = box_scene.target.extents[2]
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    T = world(box_scene, top_down([c, s, 0], [0, box_scene.target.extents[1] / 2 + 0.015,
                                              h - 0.025]))
    v = box_judge.judge(T, "parallel")
    assert len(set(v.contact_links) & set(FINGERS)) == 1
    assert not v.antipodal and v.friction_margin_deg is None


def test_no_contact_or_a_colliding_preshape_is_not_antipodal(box_scene, box_judge):
    h = box_scene.target.extents[2]
    air = box_judge.judge(world(box_scene, top_down([1, 0, 0], [0, 0, 0.4])), "parallel")
    narrow = box_judge.judge(world(box_scene, top_down([0, 1, 0], [0, 0, h - 0.025])), "parallel")
    for v in (air, narrow):
        assert not v.success and not v.antipodal and v.friction_margin_deg is None


def test_antipodal_margin_on_hand_built_contacts():
    a, b = [-0.03, 0.0, 0.0], [0.03, 0.0, 0.0]
    out_a = [-1.0, 0.0, 0.0]
    tilt = np.radians(20)
    out_b = [np.cos(tilt), np.sin(tilt), 0.0]  # 20 degrees off the line between the contacts
    links = ["left", "right"]
    face = antipodal_margin([a, b], [out_a, [1.0, 0.0, 0.0]], links, ("left", "right"), 0.5)
    assert face == pytest.approx(HALF_ANGLE_05)
    tilted = antipodal_margin([a, b], [out_a, out_b], links, ("left", "right"), 0.5)
    assert tilted == pytest.approx(HALF_ANGLE_05 - 20)  # inside the cone at mu 0.5 ...
    assert antipodal_margin([a, b], [out_a, out_b], links, ("left", "right"), 0.3) < 0  # not 0.3
    # several contacts per link: centroids and mean normals
    pts = [a, [-0.03, 0.0, 0.01], b, [0.03, 0.0, 0.01]]
    nrm = [out_a, out_a, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    assert antipodal_margin(pts, nrm, ["left", "left", "right", "right"], ("left", "right"),
                            0.5) == pytest.approx(HALF_ANGLE_05)
    # pads pushing outward (normals the wrong way round), one finger only, a third link only
    assert antipodal_margin([a, b], [[1, 0, 0], out_a], links, ("left", "right"), 0.5) < -90
    assert antipodal_margin([a], [out_a], ["left"], ("left", "right"), 0.5) is None
    assert antipodal_margin([a, b], [out_a, out_b], ["palm", "right"], ("left", "right"),
                            0.5) is None


def test_collision_check_is_the_judges_first_test(box_scene, box_judge):
    h = box_scene.target.extents[2]
    across = top_down([1, 0, 0], [0, 0, h - 0.025])  # jaws across the narrow faces: free
    along = top_down([0, 1, 0], [0, 0, h - 0.025])  # jaws across the wide faces: inside
    T = np.stack([across, along, top_down([1, 0, 0], [0, 0, 0.4])])
    q = np.array([[0.04, 0.04], [0.04, 0.04], [0.02, 0.02]])
    fixed = box_judge.collision_check("parallel")(T, q)
    np.testing.assert_array_equal(fixed, [False, True, False])
    for Tk, hit in zip(T, fixed):  # the same answer as judging the grasp
        assert box_judge.judge(world(box_scene, Tk), "parallel").reason.startswith(
            "preshape collides") == hit
    # the drawn fingers instead of the type's preshape: a narrow preshape enters the box
    drawn = box_judge.collision_check("parallel", drawn_posture=True)
    np.testing.assert_array_equal(drawn(T[:1], [[0.02, 0.02]]), [True])
    # poses given in another frame: the world frame itself
    in_world = box_judge.collision_check("parallel", T_world_obj=np.eye(4))
    np.testing.assert_array_equal(in_world(np.stack([world(box_scene, Tk) for Tk in T]), q),
                                  fixed)

"""Hands: wrist-frame axes, presets, forward kinematics, geometry and description files."""

import json

import numpy as np
import pytest

from graspmatch.exceptions import InputError, RobotModelError
from graspmatch.robots.hands import GRASP_TYPES, Hand, example_robot_data_dir, load_hand


@pytest.fixture(scope="module")
def franka():
    return load_hand("franka")


@pytest.fixture(scope="module")
def allegro():
    return load_hand("allegro")


def test_example_robot_data_is_found():
    robots = example_robot_data_dir()
    assert (robots / "panda_description" / "urdf" / "panda.urdf").is_file()
    assert (robots / "allegro_hand_description" / "urdf" / "allegro_right_hand.urdf").is_file()


def test_shipped_hands_joints_and_limits(franka, allegro):
    assert franka.joint_names == ("panda_finger_joint1", "panda_finger_joint2")
    np.testing.assert_allclose(franka.lower, [0.0, 0.0])
    np.testing.assert_allclose(franka.upper, [0.04, 0.04])
    assert franka.grasp_types == ("pinch", "parallel")
    assert len(allegro.joint_names) == 16
    assert allegro.joint_names[0] == "joint_0.0" and allegro.joint_names[15] == "joint_15.0"
    assert allegro.lower.shape == allegro.upper.shape == (16,)
    assert np.all(allegro.lower < allegro.upper)
    assert allegro.grasp_types == GRASP_TYPES
    assert load_hand("franka") is franka  # loaded once


def test_franka_wrist_axes(franka):
    """Franka: origin at panda_hand, z out of the palm, x along the jaw (panda_hand's y)."""
    poses = franka.link_poses(franka.preshape("parallel"))
    T_wrist_hand = poses["panda_hand"]
    np.testing.assert_allclose(T_wrist_hand[:3, 3], 0.0, atol=1e-12)
    R = T_wrist_hand[:3, :3]
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, 1], atol=1e-12)   # approach = panda_hand z
    np.testing.assert_allclose(R @ [0, 1, 0], [1, 0, 0], atol=1e-12)   # closing = panda_hand y
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # y = z x x
    # the TCP is a pure translation along +z, between the pads
    np.testing.assert_allclose(franka.T_wrist_tcp[:3, :3], np.eye(3))
    np.testing.assert_allclose(franka.T_wrist_tcp[:3, 3], [0, 0, 0.1034])
    pts = franka.contact_points(franka.preshape("parallel"), "parallel")
    np.testing.assert_allclose(pts.mean(axis=0), franka.T_wrist_tcp[:3, 3], atol=1e-9)
    # fingers lie further along +z than the palm's centre, opposition link 0 -> 1 is +x
    assert np.all(pts[:, 2] > 0.09)
    assert pts[1, 0] - pts[0, 0] > 0.079


def test_allegro_wrist_axes(allegro):
    """Allegro: z along the palm normal (fingertips in front of the palm), x thumb -> index."""
    q = allegro.preshape("pinch")
    meshes = dict(allegro.collision_meshes(q))
    palm = meshes["palm_link"]
    pts = allegro.contact_points(q, "pinch")
    assert np.all(pts[:, 2] > palm.bounds[1, 2] + 0.05)  # pads in front of the palm
    axis = pts[1] - pts[0]
    assert axis[0] / np.linalg.norm(axis) > 0.95  # thumb -> index along +x
    np.testing.assert_allclose(allegro.T_wrist_tcp[:3, :3], np.eye(3))
    np.testing.assert_allclose(allegro.T_wrist_tcp[:3, 3], [0, 0, 0.1471])
    assert np.linalg.norm(pts.mean(axis=0) - allegro.T_wrist_tcp[:3, 3]) < 0.01
    # the palm's normal in the palm_link frame is +x: the wrist's z maps there
    T_wrist_palm = allegro.link_poses(q)["palm_link"]
    np.testing.assert_allclose(T_wrist_palm[:3, :3].T @ [0, 0, 1], [1, 0, 0], atol=1e-12)


@pytest.mark.parametrize("hand_name", ["franka", "allegro"])
def test_presets_put_opposition_pads_facing_each_other(hand_name):
    hand = load_hand(hand_name)
    cos_limit = np.cos(np.deg2rad(35))
    for gt in hand.grasp_types:
        a, b = hand.opposition_links(gt)
        pre = hand.preshape(gt)
        pts, nrm = hand.contact_pads(pre, gt, links=(a, b))
        u = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
        assert nrm[0] @ u > cos_limit, (gt, nrm[0] @ u)
        assert nrm[1] @ -u > cos_limit, (gt, nrm[1] @ -u)
        closed_pts, _ = hand.contact_pads(hand.closed(gt), gt, links=(a, b))
        gap_closed = np.linalg.norm(closed_pts[1] - closed_pts[0])
        assert gap_closed < np.linalg.norm(pts[1] - pts[0]) - 0.02
        assert np.all(pre >= hand.lower) and np.all(pre <= hand.upper)


def test_forward_kinematics_of_the_jaw(franka):
    for w in (0.0, 0.013, 0.04):
        pts = franka.contact_points([w, w], "parallel")
        np.testing.assert_allclose(pts, [[-w, 0, 0.1034], [w, 0, 0.1034]], atol=1e-9)
    poses = franka.link_poses([0.01, 0.03])
    # joint1 moves the left finger towards +x, joint2 the right finger towards -x
    np.testing.assert_allclose(poses["panda_leftfinger"][:3, 3], [0.01, 0, 0.0584], atol=1e-12)
    np.testing.assert_allclose(poses["panda_rightfinger"][:3, 3], [-0.03, 0, 0.0584], atol=1e-12)


def test_collision_meshes_follow_the_fingers(franka, allegro):
    open_ = dict(franka.collision_meshes([0.04, 0.04]))
    shut = dict(franka.collision_meshes([0.0, 0.0]))
    assert set(open_) == {"panda_hand", "panda_leftfinger", "panda_rightfinger"}
    for m in open_.values():
        assert m.is_watertight and m.is_convex
    shift = open_["panda_leftfinger"].vertices - shut["panda_leftfinger"].vertices
    np.testing.assert_allclose(shift, np.tile([0.04, 0, 0], (len(shift), 1)), atol=1e-12)
    np.testing.assert_allclose(open_["panda_hand"].vertices, shut["panda_hand"].vertices)
    assert len(allegro.collision_meshes(allegro.preshape("spherical"))) == 21
    # the collision checks use one convex piece per URDF element: four boxes per Franka finger
    pieces = franka.collision_pieces()
    finger = [v for n, v, _ in pieces if n == "panda_leftfinger"]
    assert len(finger) == 4 and all(len(v) == 8 for v in finger)
    hull = dict((n, v) for n, v, _ in franka.collision_hulls())["panda_leftfinger"]
    for v in finger:  # each piece lies inside its link's hull
        assert np.all(v.min(axis=0) >= hull.min(axis=0) - 1e-12)
        assert np.all(v.max(axis=0) <= hull.max(axis=0) + 1e-12)
    T_pieces = franka.collision_piece_poses([0.04, 0.04])
    assert T_pieces.shape == (len(pieces), 4, 4)
    np.testing.assert_allclose(T_pieces[[n for n, _, _ in pieces].index("panda_leftfinger")][:3, 3],
                               [0.04, 0, 0.0584], atol=1e-12)
    # the fingertip hull circumscribes the URDF's 12 mm sphere
    tip = dict(allegro.collision_meshes(allegro.preshape("pinch")))["link_3.0_tip"]
    centre = allegro.link_poses(allegro.preshape("pinch"))["link_3.0_tip"][:3, 3]
    radius = np.abs(tip.face_normals @ centre - np.einsum("ij,ij->i", tip.face_normals,
                                                          tip.vertices[tip.faces[:, 0]])).min()
    assert 0.012 - 1e-9 <= radius < 0.0125


@pytest.mark.parametrize("hand_name", ["franka", "allegro"])
def test_closing_region_lies_between_the_pads_not_in_the_fingers(hand_name):
    hand = load_hand(hand_name)
    for gt in hand.grasp_types:
        pre = hand.preshape(gt)
        region = hand.closing_region(gt)
        a, b = hand.opposition_links(gt)
        pts, _ = hand.contact_pads(pre, gt, links=(a, b))
        assert region.contains(pts.mean(axis=0)[None])[0]
        assert np.all(region.contains(pts, tol=1e-9))  # the opposition pads bound it
        assert not np.any(region.contains(pts, tol=-1e-6))
        for name, mesh in hand.collision_meshes(pre):
            if name in (a, b):  # the opposition fingers stay outside (their pads on the boundary)
                inside = region.contains(mesh.vertices, tol=-2e-3)
                assert not inside.any(), (gt, name)
    box = load_hand("franka").closing_region("parallel")
    # y: the pads' width grown by the preset's margin (0.015 each side)
    np.testing.assert_allclose(box.extents[:2], [0.08, 0.03], atol=1e-12)
    np.testing.assert_allclose(box.centre[:2], [0, 0], atol=1e-12)
    top = box.centre[2] + box.extents[2] / 2
    bottom = box.centre[2] - box.extents[2] / 2
    assert np.isclose(top, 0.1034 + 0.00925)  # past the pads by the preset's margin
    assert 0.055 < bottom < 0.062  # back to the fingers' base, 58.4 mm from the wrist


def test_bad_inputs(franka):
    with pytest.raises(InputError, match="grasp type"):
        franka.preshape("spherical")
    with pytest.raises(InputError, match="shape"):
        franka.link_poses([0.01, 0.01, 0.01])
    with pytest.raises(RobotModelError, match="hand name"):
        load_hand("no-such-hand")


_GRIPPER_URDF = """<?xml version="1.0"?>
<robot name="box_gripper">
  <link name="base"><collision><origin xyz="0 0 0.01"/>
    <geometry><box size="0.12 0.04 0.02"/></geometry></collision></link>
  <link name="jaw_a"><collision><origin xyz="0 0 0.03"/>
    <geometry><box size="0.01 0.03 0.06"/></geometry></collision></link>
  <link name="jaw_b"><collision><origin xyz="0 0 0.03"/>
    <geometry><box size="0.01 0.03 0.06"/></geometry></collision></link>
  <joint name="slide_a" type="prismatic"><parent link="base"/><child link="jaw_a"/>
    <origin xyz="-0.005 0 0.02"/><axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.05" effort="1" velocity="1"/></joint>
  <joint name="slide_b" type="prismatic"><parent link="base"/><child link="jaw_b"/>
    <origin xyz="0.005 0 0.02"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.05" effort="1" velocity="1"/></joint>
</robot>
"""


def _gripper_description(**over):
    d = {
        "name": "box_gripper",
        "urdf": "gripper.urdf",
        "root_link": "base",
        "joints": ["slide_a", "slide_b"],
        "wrist": {"link": "base"},
        "tcp_z": 0.07,
        "pads": {"jaw_a": {"point": [0.005, 0, 0.05], "normal": [1, 0, 0]},
                 "jaw_b": {"point": [-0.005, 0, 0.05], "normal": [-1, 0, 0]}},
        "grasp_types": {"parallel": {"preshape": [0.04, 0.04], "closed": [0, 0],
                                     "opposition": ["jaw_a", "jaw_b"], "region_margin": 0.015}},
    }
    d.update(over)
    return d


def test_a_third_hand_from_a_urdf_and_a_description(tmp_path):
    (tmp_path / "gripper.urdf").write_text(_GRIPPER_URDF)
    path = tmp_path / "gripper.json"
    path.write_text(json.dumps(_gripper_description()))
    hand = load_hand(str(path))
    assert isinstance(hand, Hand) and hand.name == "box_gripper"
    assert hand.grasp_types == ("parallel",)
    assert hand.link_names == ("base", "jaw_a", "jaw_b")
    pts = hand.contact_points([0.04, 0.04], "parallel")
    np.testing.assert_allclose(pts, [[-0.04, 0, 0.07], [0.04, 0, 0.07]], atol=1e-12)
    box = hand.closing_region("parallel")
    # z: from the jaws' base (0.02) to the pads (0.07) plus the 0.015 margin
    np.testing.assert_allclose(box.extents, [0.08, 0.03, 0.065], atol=1e-12)
    meshes = dict(hand.collision_meshes([0.0, 0.0]))
    np.testing.assert_allclose(meshes["jaw_b"].bounds, [[0.0, -0.015, 0.02], [0.01, 0.015, 0.08]],
                               atol=1e-12)



def test_description_errors_name_the_problem(tmp_path):
    (tmp_path / "gripper.urdf").write_text(_GRIPPER_URDF)
    bad_joint = tmp_path / "bad_joint.json"
    bad_joint.write_text(json.dumps(_gripper_description(joints=["slide_a", "nope"])))
    with pytest.raises(RobotModelError, match="'nope'"):
        load_hand(str(bad_joint))
    d = _gripper_description()
    d["grasp_types"]["parallel"]["preshape"] = [0.09, 0.04]
    limits = tmp_path / "limits.json"
    limits.write_text(json.dumps(d))
    with pytest.raises(RobotModelError, match="joint limits"):
        load_hand(str(limits))
    d = _gripper_description()
    d["grasp_types"]["parallel"]["opposition"] = ["jaw_a", "base"]
    nopad = tmp_path / "nopad.json"
    nopad.write_text(json.dumps(d))
    with pytest.raises(RobotModelError, match="pad"):
        load_hand(str(nopad))

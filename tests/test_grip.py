"""The engine's closing check (graspmatch.robots.grip) on surfaces known by points."""

import math

import numpy as np
import pytest

from graspmatch.robots.grip import close_on_points, points_in_hand
from graspmatch.robots.hands import load_hand


@pytest.fixture(scope="module")
def franka():
    return load_hand("franka")


def _frame(hand, grasp_type="parallel"):
    """(closing axis, an axis across it, pad height) of the hand at its preshape, wrist frame."""
    pads, _ = hand.contact_pads(hand.preshape(grasp_type), grasp_type,
                                links=hand.opposition_links(grasp_type))
    axis = pads[1] - pads[0]
    axis /= np.linalg.norm(axis)
    across = np.cross(axis, [0.0, 0.0, 1.0])
    return axis, across, float(pads[0][2])


def _slab(hand, half_width, faces=(-1, 1), spacing=0.002, tilt_deg=0.0):
    """Points and outward normals of the two faces of a slab between the fingers (faces
    tilted by ``tilt_deg`` about the axis across the closing axis: a parallelogram)."""
    axis, across, z = _frame(hand)
    pts, nrm = [], []
    t = math.radians(tilt_deg)
    normal = math.cos(t) * axis + math.sin(t) * np.array([0.0, 0.0, 1.0])
    rise = np.cross(across, normal)
    rise *= np.sign(rise[2])
    for s in faces:
        for a in np.arange(-0.02, 0.0201, spacing):
            for h in np.arange(-0.03, 0.03, spacing):
                pts.append(s * half_width * axis + [0.0, 0.0, z] + a * across + h * rise)
                nrm.append(s * normal)
    return np.array(pts), np.array(nrm)


def test_a_slab_between_the_pads_is_an_antipodal_grasp_in_force_closure(franka):
    pts, nrm = _slab(franka, 0.025)
    c = close_on_points(franka, np.eye(4), "parallel", pts, nrm, mu=0.5)
    assert c.ok and c.reason == ""
    assert c.epsilon > 0.05
    # flat faces facing each other: the whole cone's half-angle is left
    assert c.friction_margin_deg == pytest.approx(math.degrees(math.atan(0.5)), abs=1.0)
    assert c.holds and c.antipodal
    assert set(c.links) == set(franka.opposition_links("parallel"))
    # the fingers stopped at the slab: each about 25 mm from the centre
    assert np.all(np.abs(c.q - 0.025) < 0.003)
    q = c.quality()
    assert set(q) == {"epsilon", "contacts", "friction_margin_deg"} and q["contacts"] == len(c.points)


def test_the_margin_falls_with_the_surface_tilt_and_goes_negative_outside_the_cone(franka):
    cone = math.degrees(math.atan(0.5))
    margins = []
    for tilt in (0.0, 5.0, 35.0):
        pts, nrm = _slab(franka, 0.025, tilt_deg=tilt)
        margins.append(close_on_points(franka, np.eye(4), "parallel", pts, nrm, mu=0.5,
                                       epsilon=False).friction_margin_deg)
    assert margins[0] > margins[1] > margins[2]
    # faces tilted beyond the cone's half-angle: not antipodal
    assert margins[2] < 0 < margins[1] < cone - 4.0


def test_a_surface_seen_on_one_side_only_leaves_a_finger_without_contact(franka):
    pts, nrm = _slab(franka, 0.025, faces=(1,))
    c = close_on_points(franka, np.eye(4), "parallel", pts, nrm)
    assert not c.ok and c.reason.startswith("no contact on ")
    assert not c.holds


def test_a_part_as_wide_as_the_opening_stops_the_fingers_before_they_move(franka):
    pts, nrm = _slab(franka, 0.0399)
    c = close_on_points(franka, np.eye(4), "parallel", pts, nrm)
    assert not c.ok and c.reason == "wider than the hand opens"


def test_nothing_to_close_on_is_rejected(franka):
    c = close_on_points(franka, np.eye(4), "parallel", np.zeros((0, 3)), np.zeros((0, 3)))
    assert not c.ok
    far = np.array([[1.0, 1.0, 1.0]] * 5)
    c = close_on_points(franka, np.eye(4), "parallel", far, np.tile([0, 0, 1.0], (5, 1)))
    assert not c.ok and c.reason.startswith("no contact")


def test_closing_follows_the_wrist_pose(franka):
    pts, nrm = _slab(franka, 0.02)
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [0.3, -0.1, 0.5]
    moved = pts @ T[:3, :3].T + T[:3, 3]
    a = close_on_points(franka, np.eye(4), "parallel", pts, nrm)
    b = close_on_points(franka, T, "parallel", moved, nrm @ T[:3, :3].T)
    assert b.ok and np.allclose(a.q, b.q)
    assert b.epsilon == pytest.approx(a.epsilon, rel=1e-6)
    assert np.allclose(b.points, a.points @ T[:3, :3].T + T[:3, 3])


def test_points_in_hand_finds_a_point_inside_a_finger(franka):
    q = franka.preshape("parallel")
    T = np.asarray(franka.collision_link_poses(q))
    names = [n for n, _, _ in franka.collision_hulls()]
    li = names.index("panda_leftfinger")
    v = franka.collision_hulls()[li][1]
    inside_point = T[li][:3, :3] @ v.mean(axis=0) + T[li][:3, 3]
    mask, link = points_in_hand(franka, q, np.array([inside_point, [1.0, 1.0, 1.0]]))
    assert mask.tolist() == [True, False] and link == "panda_leftfinger"


def test_the_allegro_closes_its_fingers_on_a_slab():
    hand = load_hand("allegro")
    gt = "pinch" if "pinch" in hand.grasp_types else hand.grasp_types[0]
    pads, _ = hand.contact_pads(hand.preshape(gt), gt, links=hand.opposition_links(gt))
    mid = 0.5 * (pads[0] + pads[1])
    axis = pads[1] - pads[0]
    width = float(np.linalg.norm(axis))
    axis /= width
    across = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(across) < 1e-6:
        across = np.cross(axis, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    up = np.cross(axis, across)
    pts, nrm = [], []
    for s in (-1, 1):
        for a in np.arange(-0.01, 0.0101, 0.002):
            for h in np.arange(-0.01, 0.0101, 0.002):
                pts.append(mid + s * 0.3 * width * axis + a * across + h * up)
                nrm.append(s * axis)
    c = close_on_points(hand, np.eye(4), gt, np.array(pts), np.array(nrm))
    assert c.ok, c.reason
    assert c.antipodal
    assert not np.allclose(c.q, hand.preshape(gt))

"""Force closure of soft-finger contacts (graspmatch.robots.quality), shared with the judge."""

import numpy as np
import pytest

from graspmatch.poses import random_transforms
from graspmatch.robots.quality import contact_wrenches, force_closure

CENTRE = np.zeros(3)
RADIUS = 0.04


def _pinch(width=0.04, tilt=0.0):
    """Two pad contacts on either side of the centre, normals tilted by ``tilt`` rad."""
    points = np.array([[width / 2, 0, 0], [-width / 2, 0, 0]])
    c, s = np.cos(tilt), np.sin(tilt)
    inward = np.array([[-c, 0, s], [c, 0, s]])
    return points, inward


def test_an_antipodal_pinch_is_in_force_closure_and_contacts_on_one_side_are_not():
    points, inward = _pinch()
    eps, holds = force_closure(points, inward, 0.5, CENTRE, RADIUS)
    assert eps > 0 and holds
    one_side = np.array([[0.02, 0, 0], [0.02, 0.01, 0]]), np.array([[-1.0, 0, 0], [-1.0, 0, 0]])
    assert force_closure(*one_side, 0.5, CENTRE, RADIUS) == (0.0, False)


def test_a_pinch_holds_only_while_the_normals_stay_inside_the_friction_cones():
    # each normal tilted by 20 degrees from the line between the contacts:
    # inside the cone at mu = 0.5 (26.6 degrees), outside at mu = 0.2 (11.3 degrees)
    points, inward = _pinch(tilt=np.radians(20))
    assert force_closure(points, inward, 0.5, CENTRE, RADIUS)[0] > 0
    assert force_closure(points, inward, 0.2, CENTRE, RADIUS)[0] == 0.0


def test_epsilon_grows_with_friction():
    points, inward = _pinch()
    eps = [force_closure(points, inward, mu, CENTRE, RADIUS)[0] for mu in (0.3, 0.6, 1.0)]
    assert eps[0] < eps[1] < eps[2]


def test_a_heavy_load_is_not_held_although_the_grasp_is_in_closure():
    points, inward = _pinch()
    light = np.array([0, 0, 0.05, 0, 0, 0])
    heavy = np.array([0, 0, 5.0, 0, 0, 0])
    assert force_closure(points, inward, 0.5, CENTRE, RADIUS, hold=light)[1]
    eps, holds = force_closure(points, inward, 0.5, CENTRE, RADIUS, hold=heavy)
    assert eps > 0 and not holds


def test_closure_does_not_depend_on_the_frame(rng):
    points, inward = _pinch()
    points = np.vstack([points, [[0, 0.02, 0]]])
    inward = np.vstack([inward, [[0, -1.0, 0]]])
    eps = force_closure(points, inward, 0.5, CENTRE, RADIUS)[0]
    for T in random_transforms(3, rng=rng):
        moved = points @ T[:3, :3].T + T[:3, 3]
        eps_moved = force_closure(moved, inward @ T[:3, :3].T, 0.5, T[:3, 3], RADIUS)[0]
        # the linearised cones turn with the tangent basis: an 8-edge polygon spans its
        # circle to within 1 - cos(pi / 8) = 7.6%
        assert eps_moved > 0 and eps_moved == pytest.approx(eps, rel=0.08)


def test_wrench_rows_are_the_cone_edges_and_the_two_torsions():
    points, inward = _pinch()
    W = contact_wrenches(points, inward, 0.5, CENTRE, RADIUS, cone_edges=6)
    assert W.shape == (2 * (6 + 2), 6)
    # every cone edge has unit normal component and tangential part mu
    normal = inward[0] / np.linalg.norm(inward[0])
    forces = W[:6, :3]
    assert np.allclose(forces @ normal, 1.0)
    assert np.allclose(np.linalg.norm(forces - np.outer(forces @ normal, normal), axis=1), 0.5)

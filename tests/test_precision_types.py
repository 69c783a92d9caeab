"""The six precision grasp types on the Allegro hand, its self-collision check and the
posture distribution (docs/hands.md)."""

import copy
import json

import numpy as np
import pytest

from graspmatch.exceptions import InputError, RobotModelError
from graspmatch.robots import PRECISION_GRASP_TYPES as EXPORTED
from graspmatch.robots.hands import (GRASP_TYPES, PRECISION_GRASP_TYPES, check_description,
                                     load_hand)

ALLEGRO_JSON = load_hand("allegro").description_path


@pytest.fixture(scope="module")
def allegro():
    return load_hand("allegro")


def _facing(hand, q, grasp_type):
    """Pad normals' dot product and how far each normal points at the other pad."""
    pts, nrm = hand.contact_pads(q, grasp_type, links=hand.opposition_links(grasp_type))
    u = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    return nrm[0] @ nrm[1], nrm[0] @ u, -(nrm[1] @ u)


def test_the_names_and_their_order(allegro):
    assert PRECISION_GRASP_TYPES == ("tripod", "palmar_pinch", "parallel_extension",
                                     "writing_tripod", "lateral_tripod", "tip_pinch")
    assert EXPORTED == PRECISION_GRASP_TYPES
    assert GRASP_TYPES == ("pinch", "spherical", "parallel") + PRECISION_GRASP_TYPES
    assert allegro.grasp_types == GRASP_TYPES
    # the wrist's +x comes from the first grasp type, which stays the pinch
    assert allegro.grasp_types[0] == "pinch"
    assert load_hand("franka").grasp_types == ("pinch", "parallel")


@pytest.mark.parametrize("grasp_type", PRECISION_GRASP_TYPES)
def test_the_opposition_links_face_each_other_when_closed(allegro, grasp_type):
    dot, a_at_b, b_at_a = _facing(allegro, allegro.closed(grasp_type), grasp_type)
    assert dot < -0.6, dot
    assert a_at_b > 0.5 and b_at_a > 0.5, (a_at_b, b_at_a)


@pytest.mark.parametrize("grasp_type", PRECISION_GRASP_TYPES)
def test_the_fixed_postures_are_free_and_inside_the_limits(allegro, grasp_type):
    for q in (allegro.preshape(grasp_type), allegro.closed(grasp_type)):
        assert allegro.self_collisions(q) == ()
        assert np.all(q >= allegro.lower) and np.all(q <= allegro.upper)


@pytest.mark.parametrize("grasp_type", PRECISION_GRASP_TYPES)
def test_the_preshape_opens_to_a_precision_aperture(allegro, grasp_type):
    wide = allegro.opening(allegro.preshape(grasp_type), grasp_type)
    shut = allegro.opening(allegro.closed(grasp_type), grasp_type)
    assert 0.025 < wide < 0.08, wide  # a few centimetres
    assert shut < wide - 0.02
    assert shut > 0.004  # the closed pads stop short of each other


def test_the_types_are_distinct(allegro):
    pre = {gt: allegro.preshape(gt) for gt in PRECISION_GRASP_TYPES}
    for i, a in enumerate(PRECISION_GRASP_TYPES):
        for b in PRECISION_GRASP_TYPES[i + 1:]:
            assert np.abs(pre[a] - pre[b]).max() > 0.2, (a, b)
    ring = slice(8, 12)
    for gt in ("palmar_pinch", "tip_pinch", "tripod"):  # the ring finger tucked away
        assert np.all(pre[gt][ring][1:] > 0.9), gt
    assert np.allclose(pre["parallel_extension"][[2, 3, 6, 7, 10, 11]], 0.0)  # straight fingers
    assert allegro.opposition_links("lateral_tripod") == ("link_15.0_tip", "link_3.0")
    assert "link_7.0" in allegro.contact_links("writing_tripod")  # the middle finger's side


def test_self_collisions_finds_fingers_folded_into_each_other(allegro):
    q = allegro.preshape("pinch")
    q[[0, 1, 4, 5]] = [-0.47, 1.2, 0.47, 1.2]  # index and middle turned towards each other
    pairs = allegro.self_collisions(q)
    assert ("link_1.0", "link_5.0") in pairs
    assert all({a, b} <= {"link_1.0", "link_2.0", "link_5.0", "link_6.0"} for a, b in pairs)
    # the thumb's base below about 1.07 rad sinks into the palm box
    q = allegro.preshape("pinch")
    q[12] = 0.5
    assert ("palm_link", "link_13.0") in allegro.self_collisions(q)


def test_self_collisions_skips_a_link_and_its_parent(allegro, rng):
    assert allegro.parent_link("link_3.0_tip") == "link_3.0"
    assert allegro.parent_link("link_0.0") == "palm_link"
    assert allegro.parent_link("palm_link") is None
    with pytest.raises(InputError, match="link"):
        allegro.parent_link("no_such_link")
    found = 0
    for _ in range(40):
        q = rng.uniform(allegro.lower, allegro.upper)
        for a, b in allegro.self_collisions(q):
            found += 1
            assert allegro.parent_link(a) != b and allegro.parent_link(b) != a
            assert allegro.link_names.index(a) < allegro.link_names.index(b)
    assert found  # random postures do collide
    # the fingertip sphere's centre lies on its distal link's box, yet that is no collision
    q = allegro.preshape("pinch")
    poses = allegro.link_poses(q)
    centre_link = np.linalg.solve(poses["link_3.0"], poses["link_3.0_tip"][:, 3])[:3]
    box = dict((n, v) for n, v, _ in allegro.collision_pieces())["link_3.0"]
    assert np.all(centre_link >= box.min(axis=0) - 1e-9)
    assert np.all(centre_link <= box.max(axis=0) + 1e-9)
    assert allegro.self_collisions(q) == ()
    franka = load_hand("franka")
    assert franka.self_collisions([0.04, 0.04]) == ()
    assert franka.self_collisions([0.0, 0.0]) == (("panda_leftfinger", "panda_rightfinger"),)


@pytest.mark.parametrize("grasp_type", PRECISION_GRASP_TYPES)
def test_sample_postures(allegro, grasp_type):
    n = 6
    pre, closed = allegro.sample_postures(grasp_type, n, 7)
    assert pre.shape == closed.shape == (n, len(allegro.joint_names))
    for q in (pre, closed):
        assert np.all(q >= allegro.lower) and np.all(q <= allegro.upper)
    spread = allegro.posture_spread(grasp_type)
    assert np.all(np.abs(pre - allegro.preshape(grasp_type)) <= spread + 1e-12)
    delta = allegro.closed(grasp_type) - allegro.preshape(grasp_type)
    np.testing.assert_allclose(closed, np.clip(pre + delta, allegro.lower, allegro.upper))
    wide = allegro.opening(allegro.preshape(grasp_type), grasp_type)
    shut = allegro.opening(allegro.closed(grasp_type), grasp_type)
    for qp, qc in zip(pre, closed):
        assert allegro.self_collisions(qp) == () and allegro.self_collisions(qc) == ()
        # the pads stay apart: at least halfway between the fixed openings, and they close
        assert allegro.opening(qp, grasp_type) >= 0.5 * (wide + shut) - 1e-12
        assert allegro.opening(qc, grasp_type) < allegro.opening(qp, grasp_type)
    again = allegro.sample_postures(grasp_type, n, 7)
    np.testing.assert_array_equal(again[0], pre)
    np.testing.assert_array_equal(again[1], closed)
    other, _ = allegro.sample_postures(grasp_type, n, 8)
    assert not np.allclose(other, pre)
    assert len({tuple(q) for q in pre}) == n  # every draw differs
    g = np.random.default_rng(7)
    np.testing.assert_array_equal(allegro.sample_postures(grasp_type, n, g)[0], pre)


def test_sample_postures_without_a_distribution_repeats_the_fixed_pair(allegro):
    assert allegro.posture_spread("pinch") is None
    pre, closed = allegro.sample_postures("pinch", 3, 0)
    np.testing.assert_array_equal(pre, np.tile(allegro.preshape("pinch"), (3, 1)))
    np.testing.assert_array_equal(closed, np.tile(allegro.closed("pinch"), (3, 1)))
    pre, closed = allegro.sample_postures("tripod", 0, 0)
    assert pre.shape == closed.shape == (0, 16)


@pytest.mark.parametrize("grasp_type", ["tripod", "tip_pinch"])
def test_executed_postures_pair_a_proposal_as_the_distribution_does(allegro, grasp_type):
    pre, closed = allegro.sample_postures(grasp_type, 4, 3)
    # a drawn preshape is executed as drawn, with its own closed posture
    got_pre, got_closed = allegro.executed_postures(grasp_type, pre)
    np.testing.assert_array_equal(got_pre, pre)
    np.testing.assert_allclose(got_closed, closed)
    one_pre, one_closed = allegro.executed_postures(grasp_type, pre[0])
    assert one_pre.shape == one_closed.shape == (16,)
    np.testing.assert_allclose(one_closed, closed[0])
    # a proposal beyond the distribution's box is cut to it
    spread = allegro.posture_spread(grasp_type)
    base = allegro.preshape(grasp_type)
    far = base + 3.0 * spread + 0.2
    cut, cut_closed = allegro.executed_postures(grasp_type, far)
    assert np.all(cut <= np.minimum(base + spread, allegro.upper) + 1e-12)
    assert np.all(cut >= allegro.lower) and np.all(cut_closed <= allegro.upper)
    moved = np.flatnonzero(spread > 0)
    assert np.all(cut[moved] > base[moved]) or np.any(cut[moved] == allegro.upper[moved])


def test_the_closing_region_of_a_drawn_preshape_ends_at_its_pads(allegro):
    fixed = allegro.closing_region("tripod")
    same = allegro.closing_region("tripod", allegro.preshape("tripod"))
    np.testing.assert_allclose(same.centre, fixed.centre)
    np.testing.assert_allclose(same.extents, fixed.extents)
    q, _ = allegro.sample_postures("tripod", 2, 5)
    for qk in q:
        box = allegro.closing_region("tripod", qk)
        pads, _ = allegro.contact_pads(qk, "tripod", links=allegro.opposition_links("tripod"))
        x = box.rotation[:, 0]
        np.testing.assert_allclose(box.extents[0], abs((pads[1] - pads[0]) @ x), atol=1e-9)
        np.testing.assert_allclose((box.centre - 0.5 * (pads[0] + pads[1])) @ x, 0.0,
                                   atol=1e-9)
        assert not np.allclose(box.centre, fixed.centre)
    with pytest.raises(InputError, match="one preshape"):
        allegro.closing_region("tripod", q)


def test_executed_postures_of_a_type_without_a_distribution_are_its_fixed_pair(allegro):
    q = allegro.preshape("pinch") + 0.1
    pre, closed = allegro.executed_postures("pinch", np.stack([q, q]))
    np.testing.assert_array_equal(pre, np.tile(allegro.preshape("pinch"), (2, 1)))
    np.testing.assert_allclose(closed, np.tile(allegro.closed("pinch"), (2, 1)))
    with pytest.raises(InputError, match="preshape of 16 joints"):
        allegro.executed_postures("pinch", q[:3])
    with pytest.raises(InputError, match="finite"):
        allegro.executed_postures("pinch", np.full(16, np.nan))
    with pytest.raises(InputError, match="grasp type"):
        allegro.executed_postures("power_sphere", q)


def test_sample_postures_bad_inputs(allegro):
    with pytest.raises(InputError, match="grasp type"):
        allegro.sample_postures("power_sphere", 2, 0)
    for n in (-1, 1.5, True):
        with pytest.raises(InputError, match="n as an integer"):
            allegro.sample_postures("tripod", n, 0)
    with pytest.raises(RobotModelError, match="draws"):
        allegro.sample_postures("tripod", 3, 0, max_draws=2)


def _allegro_description():
    return json.loads(ALLEGRO_JSON.read_text())


@pytest.mark.parametrize("posture, message", [
    ([0.1] * 16, r"posture: expected \{\"spread\""),
    ({}, r"posture: expected \{\"spread\""),
    ({"spread": [0.1] * 16, "sigma": 0.1}, r"posture: expected .*'sigma'"),
    ({"spread": [0.1] * 15}, r"posture\.spread: expected a list of 16 half-ranges"),
    ({"spread": [0.1] * 15 + ["x"]}, r"posture\.spread\[15\]: expected a finite number"),
    ({"spread": [0.1] * 15 + [-0.1]}, r"posture\.spread\[15\]: expected a half-range >= 0"),
    ({"spread": [0.1] * 16, "min_opening": -0.01}, r"posture\.min_opening: expected a distance"),
    ({"spread": [0.1] * 16, "min_opening": "wide"}, r"posture\.min_opening: expected a finite"),
])
def test_check_description_rejects_a_malformed_posture(posture, message):
    d = _allegro_description()
    d["grasp_types"]["tripod"]["posture"] = posture
    with pytest.raises(RobotModelError, match=r"grasp_types\.tripod\." + message):
        check_description(d, "allegro.json")


def test_a_posture_that_cannot_open_enough_is_refused(tmp_path):
    d = _allegro_description()  # its URDF is named by package://, found from anywhere
    path = tmp_path / "fine.json"
    path.write_text(json.dumps(d))
    assert load_hand(str(path)).posture_spread("tripod") is not None
    wide = copy.deepcopy(d)
    wide["grasp_types"]["tripod"]["posture"]["min_opening"] = 0.2
    path = tmp_path / "wide.json"
    path.write_text(json.dumps(wide))
    with pytest.raises(RobotModelError, match=r"tripod\.posture\.min_opening .* at most"):
        load_hand(str(path))


def test_the_picture_of_the_types(allegro, tmp_path):
    pytest.importorskip("matplotlib")
    from graspmatch.viz.hands import draw_grasp_types

    path = draw_grasp_types(allegro, tmp_path / "types.png", grasp_types=["tip_pinch", "tripod"])
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("grasp_type", PRECISION_GRASP_TYPES)
def test_each_type_closes_on_a_slab_between_its_pads(allegro, grasp_type):
    from graspmatch.robots.grip import close_on_points

    pads, _ = allegro.contact_pads(allegro.preshape(grasp_type), grasp_type,
                                   links=allegro.opposition_links(grasp_type))
    mid = 0.5 * (pads[0] + pads[1])
    axis = pads[1] - pads[0]
    width = float(np.linalg.norm(axis))
    axis /= width
    across = np.cross(axis, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    up = np.cross(axis, across)
    grid = np.arange(-0.008, 0.0081, 0.002)
    pts = [mid + s * 0.3 * width * axis + a * across + h * up
           for s in (-1, 1) for a in grid for h in grid]
    nrm = [s * axis for s in (-1, 1) for _ in grid for _ in grid]
    c = close_on_points(allegro, np.eye(4), grasp_type, np.array(pts), np.array(nrm))
    assert c.ok, c.reason
    assert c.antipodal

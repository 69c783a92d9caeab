"""Hand collision with voxelised points, a support plane and meshes, on known geometry."""

import fcl
import numpy as np
import pytest
import trimesh

from graspmatch.core.voxels import linear_keys
from graspmatch.robots.collision import (Environment, hand_links, check_hand,
                                  encode_octomap, fit_support_plane)
import naive
from graspmatch.exceptions import InputError
from graspmatch.robots.hands import load_hand
from graspmatch.native import collide
from graspmatch.poses import random_transforms


@pytest.fixture(scope="module")
def franka():
    return load_hand("franka")


def _T(xyz, R=None):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = xyz
    return T


def _solid_box(lo, hi, step=0.005):
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


DOWN = np.diag([1.0, -1.0, -1.0])  # wrist z (approach) along world -z


@pytest.mark.parametrize("method", ["octree", "boxes"])
def test_voxels_are_where_the_points_are(rng, method):
    res = 0.01
    pts = rng.uniform(-0.2, 0.2, (300, 3))
    env = Environment.from_points(pts, res, method=method)
    keys = np.unique(np.floor(pts / res).astype(np.int64), axis=0)
    assert env.n_voxels == len(keys)
    assert env.occupied(pts).all()
    # a probe straddling a face of each occupied voxel hits; one in an empty voxel does not
    probe = fcl.CollisionObject(fcl.Box(res / 2, res / 2, res / 2))
    hits = 0
    for k in keys:
        probe.setTranslation((k + [0.5, 0.5, 0.0]) * res)
        hits += fcl.collide(probe, env._voxels.obj)
    assert hits == len(keys)
    occupied = set(map(tuple, keys))
    small = fcl.CollisionObject(fcl.Box(res / 4, res / 4, res / 4))
    for k in rng.integers(-20, 20, (400, 3)):
        if tuple(k) in occupied or any(tuple(k + d) in occupied for d in np.eye(3, dtype=int)):
            continue
        small.setTranslation((k + 0.5) * res)
        assert not fcl.collide(small, env._voxels.obj)


def test_octree_leaves_are_solid(rng):
    """A probe strictly inside an occupied octree cell collides (cells are solid boxes)."""
    env = Environment.from_points(np.array([[0.015, 0.025, -0.035]]), 0.01, method="octree")
    probe = fcl.CollisionObject(fcl.Box(0.002, 0.002, 0.002))
    probe.setTranslation(np.array([0.015, 0.025, -0.035]))
    assert fcl.collide(probe, env._voxels.obj)
    probe.setTranslation(np.array([0.025, 0.025, -0.035]))
    assert not fcl.collide(probe, env._voxels.obj)


def test_encode_octomap_rejects_out_of_range_keys():
    with pytest.raises(InputError, match="coarser resolution"):
        encode_octomap([[40000, 0, 0]])


@pytest.mark.parametrize("method", ["octree", "boxes"])
def test_hand_in_a_box_collides_beside_it_does_not(franka, method):
    box = _solid_box([0.2, -0.05, 0.0], [0.3, 0.05, 0.1])
    env = Environment.from_points(box, 0.01, method=method)
    q = franka.preshape("parallel")
    inside = check_hand(env, franka, _T([0.25, 0.0, -0.05]), q)
    assert inside and inside.obstacle == "points"
    # only the left finger (wrist +x) reaches into the box
    tip = check_hand(env, franka, _T([0.15, 0.0, -0.08]), q)
    assert tip.collides and tip.link == "panda_leftfinger" and tip.obstacle == "points"
    beside = check_hand(env, franka, _T([0.25, 0.3, 0.05]), q)
    assert not beside and beside.link is None and beside.obstacle is None
    above = check_hand(env, franka, _T([0.25, 0.0, 0.1 + 0.12], DOWN), q)
    assert not above


def test_support_plane_given(franka):
    env = Environment.from_points(np.zeros((0, 3)), 0.01, support_plane=([0, 0, 2.0], 0.0))
    q = franka.preshape("parallel")
    low = check_hand(env, franka, _T([0, 0, 0.05], DOWN), q)
    assert low.collides and low.obstacle == "support_plane"
    assert low.link in ("panda_leftfinger", "panda_rightfinger")
    # finger tips reach 0.113 m along the approach axis (hull of the URDF's boxes)
    assert low.depth == pytest.approx(0.113 - 0.05, abs=2e-3)
    assert not check_hand(env, franka, _T([0, 0, 0.12], DOWN), q)
    assert check_hand(env, franka, _T([0, 0, 0.12], DOWN), q, plane_clearance=0.01).collides
    # the plane's solid side is below: a hand upside down above it is free
    assert not check_hand(env, franka, _T([0, 0, 0.03]), q)


def test_support_plane_by_ransac(rng, franka):
    table = np.c_[rng.uniform(-0.3, 0.3, (6000, 2)), rng.normal(0.0, 0.001, 6000)]
    part = _solid_box([-0.03, -0.03, 0.005], [0.03, 0.03, 0.1], step=0.008)
    pts = np.vstack([table, part])
    n, d, inliers = fit_support_plane(pts, 0.005, seed=3)
    assert n @ [0, 0, 1] > 0.99999 and abs(d) < 2e-4  # refitted by least squares
    assert len(inliers) >= 5900
    # the same points and seed give the same plane, bit for bit, every time
    for _ in range(5):
        n2, d2, _ = fit_support_plane(pts, 0.005, seed=3)
        assert np.array_equal(n2, n) and d2 == d
    env = Environment.from_points(pts, 0.01, support_plane="ransac")
    assert env.support_plane[0] @ [0, 0, 1] > 0.999
    assert env.n_voxels < 1500  # the table left the cloud: ~3600 voxels otherwise
    q = franka.preshape("parallel")
    # fingertips 5 mm above the table, beside the part: free; 1 cm lower: the plane
    T = _T([0.2, 0.0, 0.118], DOWN)
    assert not check_hand(env, franka, T, q)
    T[2, 3] -= 0.01
    r = check_hand(env, franka, T, q)
    assert r.obstacle == "support_plane"
    # without the plane, the table's voxels make the first pose collide
    assert check_hand(Environment.from_points(pts, 0.01), franka, _T([0.2, 0.0, 0.118], DOWN), q)


def test_extra_meshes_are_named(franka):
    wall = trimesh.creation.box(extents=[0.02, 0.5, 0.5])
    wall.apply_translation([0.1, 0, 0])
    env = Environment.from_points(np.zeros((0, 3)), 0.01, meshes={"wall": wall})
    q = franka.preshape("parallel")
    r = check_hand(env, franka, _T([0.05, 0, -0.1]), q)  # the left finger crosses the wall
    assert r.collides and r.obstacle == "mesh:wall"
    assert not check_hand(env, franka, _T([-0.2, 0, -0.1]), q)


def test_closing_region_rule(franka):
    """Target points between the fingers are not collisions; beside or under the palm they are."""
    res = 0.02
    q = franka.preshape("parallel")  # pads at x = -0.04, +0.04 (wrist frame), z = 0.1034
    T = _T([0.005, 0.0, 0.0])  # voxel boundaries off the pads
    part = _solid_box([-0.038, -0.006, 0.096], [0.038, 0.006, 0.110], step=0.002)
    part_world = part + T[:3, 3]
    env = Environment.from_points(part_world, res)
    plain = check_hand(env, franka, T, q)
    assert plain.collides and plain.obstacle == "points"  # 2 cm voxels reach into the fingers
    r = check_hand(env, franka, T, q, ignore_points_world=part_world, grasp_type="parallel")
    assert not r and r.freed_voxels > 0
    # clutter outside the closing region still collides
    # (in a voxel of its own: a voxel holding a freed point is freed whole)
    clutter = _solid_box([0.062, -0.01, 0.09], [0.07, 0.01, 0.1])  # in the left finger's back
    env2 = Environment.from_points(np.vstack([part_world, clutter]), res)
    r2 = check_hand(env2, franka, T, q, ignore_points_world=part_world, grasp_type="parallel")
    assert r2.collides and r2.link == "panda_leftfinger"
    # target points outside the region (inside the palm, below the fingers' base) are
    # obstacles too
    tall = _solid_box([-0.02, -0.006, 0.02], [0.02, 0.006, 0.11], step=0.002) + T[:3, 3]
    env3 = Environment.from_points(tall, res)
    r3 = check_hand(env3, franka, T, q, ignore_points_world=tall, grasp_type="parallel")
    assert r3.collides and r3.link == "panda_hand"
    with pytest.raises(InputError, match="grasp_type"):
        check_hand(env, franka, T, q, ignore_points_world=part_world)


def test_octree_and_boxes_agree(rng, franka):
    table = np.c_[rng.uniform(-0.3, 0.3, (8000, 2)), rng.normal(0, 0.002, 8000)]
    blob = rng.normal([0.05, 0.0, 0.06], 0.03, (3000, 3))
    pts = np.vstack([table, blob])
    envs = [Environment.from_points(pts, 0.01, method=m) for m in ("octree", "boxes")]
    q = franka.preshape("pinch")
    agree, hits = 0, 0
    for _ in range(150):
        T = _T(rng.uniform([-0.2, -0.2, 0.05], [0.2, 0.2, 0.3]), DOWN)
        a, b = (check_hand(e, franka, T, q).collides for e in envs)
        agree += a == b
        hits += a
    assert agree == 150 and 20 < hits < 130


def test_prefilter_kernel_matches_numpy(rng):
    """The prefilter kernel against a direct numpy computation (its twin)."""
    allegro = load_hand("allegro")
    pts = rng.uniform(-0.12, 0.12, (1500, 3))
    env = Environment.from_points(pts, 0.01, support_plane=([0.1, 0.2, 1.0], 0.05))
    links = hand_links(allegro)
    T_wrist_links = np.ascontiguousarray(allegro.collision_piece_poses(allegro.preshape("pinch")))
    L = len(links.names)
    keys = env._keys
    assert links.is_box.sum() == 17  # the Allegro's links are boxes, its 4 fingertips are not
    for _ in range(6):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R *= np.sign(np.linalg.det(R))
        T = _T(rng.uniform(-0.1, 0.1, 3) + [0, 0, -0.08], R)
        out = (np.empty((L, 4, 4)), np.empty((L, 3)), np.empty((L, 3)), np.empty(L, np.int64),
               np.empty(L, bool), np.empty(L))
        g = env._voxels.grid
        touching = collide.prefilter(T, T_wrist_links, links.center, links.half, g.table, g.occupancy,
                                     g.origin, g.factor, g.shape, g.resolution, links.vertices,
                                     links.vertex_link, env._plane, links.no_skip, links.is_box,
                                     *out)
        Tw, lo, hi, counts, exact, plane_min = out
        np.testing.assert_allclose(Tw, T @ T_wrist_links, atol=1e-12)
        n, d = env.support_plane
        for i in range(L):
            v = links.vertices[links.vertex_link == i]
            vw = v @ Tw[i, :3, :3].T + Tw[i, :3, 3]
            # the bound is the AABB of the rotated local AABB: it holds every hull vertex
            assert np.all(lo[i] <= vw.min(axis=0) + 1e-12)
            assert np.all(hi[i] >= vw.max(axis=0) - 1e-12)
            c_world = Tw[i, :3, :3] @ links.center[i] + Tw[i, :3, 3]
            half_world = np.abs(Tw[i, :3, :3]) @ links.half[i]
            np.testing.assert_allclose(lo[i], c_world - half_world, atol=1e-12)
            np.testing.assert_allclose(hi[i], c_world + half_world, atol=1e-12)
            assert plane_min[i] == pytest.approx((vw @ n + d).min(), abs=1e-12)
            k0, k1 = np.floor(lo[i] / 0.01), np.floor(hi[i] / 0.01)
            near = keys[np.all((keys >= k0) & (keys <= k1), axis=1)]
            meets = any(naive.link_box_meets_voxel(Tw[i], links.center[i], links.half[i], k * 0.01, 0.01)
                        for k in near)
            assert counts[i] == int(meets), links.names[i]
            assert exact[i] == (meets and links.is_box[i])
        assert touching == np.count_nonzero(counts)


def test_compiled_answers_match_fcl_on_every_link(rng):
    """The prefiltered (and, for box links, fcl-free) answer equals fcl on all links."""
    allegro = load_hand("allegro")
    pts = np.vstack([np.c_[rng.uniform(-0.2, 0.2, (4000, 2)), rng.normal(0, 0.002, 4000)],
                     rng.normal([0.0, 0.0, 0.05], 0.03, (2000, 3))])
    env = Environment.from_points(pts, 0.01)
    links = hand_links(allegro)
    q = allegro.preshape("spherical")
    T_wrist_links = allegro.collision_piece_poses(q)
    hits = 0
    for _ in range(120):
        T = _T(rng.uniform([-0.15, -0.15, 0.02], [0.15, 0.15, 0.25]), DOWN)
        r = check_hand(env, allegro, T, q)
        T_links = T @ T_wrist_links
        by_fcl = [fcl.collide(links.place(i, T_links[i]), env._voxels.obj)
                  for i in range(len(links.names))]
        assert r.collides == any(by_fcl)
        if r.collides:
            assert by_fcl[links.names.index(r.link)]
        hits += r.collides
    assert 20 < hits < 110


def test_bad_inputs(franka):
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        Environment.from_points(np.zeros((5, 2)))
    with pytest.raises(InputError, match="method"):
        Environment.from_points(np.zeros((5, 3)), method="voxels")
    env = Environment.from_points(np.zeros((1, 3)))
    with pytest.raises(InputError, match=r"\(4, 4\)"):
        check_hand(env, franka, np.eye(3), franka.preshape("pinch"))
    assert len(np.unique(linear_keys(np.array([[1, 2, 3], [1, 2, 4], [-1, 2, 3]])))) == 3


def test_voxel_pairs_and_region_freeing_match_naive_twins(rng, franka):
    links = hand_links(franka)
    L = len(links.names)
    T_world_links = np.ascontiguousarray(random_transforms(L, rng, 0.05))
    res = 0.01
    keys = rng.integers(-8, 8, (300, 3)).astype(np.int64)
    keep = rng.random(300) < 0.8
    lo = np.empty((L, 3))
    hi = np.empty((L, 3))
    for i in range(L):
        c = T_world_links[i, :3, :3] @ links.center[i] + T_world_links[i, :3, 3]
        hw = np.abs(T_world_links[i, :3, :3]) @ links.half[i]
        lo[i], hi[i] = c - hw, c + hw
    pairs = np.empty((L * len(keys), 2), dtype=np.int64)
    m = collide.voxel_pairs(T_world_links, links.center, links.half, lo, hi, keys, keep, res,
                            pairs)
    want = naive.voxel_pairs(T_world_links, links.center, links.half, keys, keep, res)
    assert {tuple(x) for x in pairs[:m].tolist()} == want and len(want) > 5
    # the closing-region rule: voxels holding a point inside the box are freed
    pts = rng.uniform(-0.1, 0.1, (2000, 3))
    point_voxel = rng.integers(-1, 150, 2000).astype(np.int64)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    centre, half = np.array([0.01, -0.02, 0.0]), np.array([0.04, 0.02, 0.05])
    keep = np.empty(150, dtype=bool)
    freed = collide.free_in_region(pts, point_voxel, centre, np.ascontiguousarray(R), half, keep)
    want = naive.free_in_region(pts, point_voxel, centre, R, half, 150)
    np.testing.assert_array_equal(keep, want)
    assert freed == np.count_nonzero(~want) > 10

"""Completing the unseen side of a part from one depth view (graspmatch.core.completion).

The views come from the simulated depth camera (graspmatch.sim): shapes whose
hidden side is known stand on the table, and the added points are compared
with the true surface.
"""

import dataclasses
import json

import numpy as np
import pytest

from graspmatch.core.completion import (Completion, FreeSpace, complete_part, mirror,
                                        score_planes)
from graspmatch.exceptions import InputError

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("open3d")  # the simulated camera casts its rays with Open3D

TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)  # the table top, z = 0
EYE = np.array([0.5, 0.15, 0.4])  # the sensor, 0.5 m away and 0.4 m above the table
CYLINDER = (0.04, 0.12)  # radius, height (m)
BOX = (0.06, 0.1, 0.1)  # extents x, y, z (m)
BOX_YAW = 0.9  # rad


def simulated_view(mesh, eye=EYE, target=(0.0, 0.0, 0.05), seed=0):
    """(points, normals, part mask) of one noisy depth view of ``mesh`` standing on the table."""
    from graspmatch.sim.objects import SimObject
    from graspmatch.sim.scene import make_scene
    from graspmatch.sim.sensor import DepthCamera, look_at

    table = make_scene("box", seed=0)  # its table; the object is replaced by the mesh
    obj = SimObject(name="shape", kind="shape", mesh=mesh,
                    face_parts=np.zeros(len(mesh.faces), dtype=np.int64), part_names=("body",),
                    density=1.0, mass=1.0, T_obj_com=np.eye(4), inertia_com=np.eye(3),
                    symmetry="none")
    scene = dataclasses.replace(table, objects=(obj,), T_world_obj=np.eye(4)[None])
    T_world_camera = look_at(np.asarray(eye, float), np.asarray(target, float))
    view = DepthCamera(seed=seed).capture(scene, T_world_camera, seed=seed)
    points, object_ids, _ = view.cloud()
    return points, view.normals_world[view.valid], object_ids == 0


def cylinder_distance(p, radius, height):
    """Distance (m) of points (N, 3) to the surface of a closed upright cylinder on z = 0."""
    q = np.stack([np.hypot(p[:, 0], p[:, 1]) - radius, np.abs(p[:, 2] - height / 2) - height / 2],
                 axis=1)
    return np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0))


def box_distance(p, extents):
    """Distance (m) of points (N, 3) to the surface of a box standing on z = 0, centred on z."""
    q = np.abs(p - [0.0, 0.0, extents[2] / 2]) - np.asarray(extents) / 2
    return np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0))


def rot_z(angle):
    return trimesh.transformations.rotation_matrix(angle, [0.0, 0.0, 1.0])


def toward_sensor(points):
    """Horizontal unit vector from the points' centroid towards the sensor."""
    t = EYE - points.mean(axis=0)
    t[2] = 0.0
    return t / np.linalg.norm(t)


@pytest.fixture(scope="module")
def cylinder_view():
    mesh = trimesh.creation.cylinder(radius=CYLINDER[0], height=CYLINDER[1], sections=64)
    mesh.apply_translation([0.0, 0.0, CYLINDER[1] / 2])
    return simulated_view(mesh)


@pytest.fixture(scope="module")
def box_view():
    mesh = trimesh.creation.box(extents=BOX)
    mesh.apply_translation([0.0, 0.0, BOX[2] / 2])
    mesh.apply_transform(rot_z(BOX_YAW))
    return simulated_view(mesh)


@pytest.fixture(scope="module")
def wedge_view():
    """A ramp facing the sensor: a 10 cm wall in front, the top falling to 6 cm at the back.
    No vertical mirror explains it: a copy of the tall front wall anywhere behind stands
    where the sensor sees the top or the table."""
    depth, half = 0.12, 0.04
    corners = np.array([[x, y, z] for x, top in ((depth / 2, 0.10), (-depth / 2, 0.06))
                        for y in (-half, half) for z in (0.0, top)])
    mesh = trimesh.convex.convex_hull(corners)
    eye = np.array([0.4, 0.12, 0.5])
    mesh.apply_transform(rot_z(np.arctan2(eye[1], eye[0])))
    return simulated_view(mesh, eye=eye) + (eye,)


# ------------------------------------------------------------------------- symmetry
def test_symmetry_completes_the_back_of_a_cylinder(cylinder_view):
    points, normals, part = cylinder_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points)
    assert c.method == "symmetry"
    assert c.consistency >= 0.9
    assert c.candidates > 100
    d = cylinder_distance(c.points, *CYLINDER)
    assert np.median(d) < 0.005  # 1.2 mm measured
    assert np.percentile(d, 90) < 0.008
    # the far side is covered: the visible wall stops at the axis, the added one goes behind it
    x = toward_sensor(points[part])
    wall = (c.points[:, 2] > 0.01) & (c.points[:, 2] < CYLINDER[1] - 0.01)
    behind = c.points[wall] @ x < -CYLINDER[0] / 2
    seen_wall = (points[part][:, 2] > 0.01) & (points[part][:, 2] < CYLINDER[1] - 0.01)
    assert np.count_nonzero(points[part][seen_wall] @ x < -CYLINDER[0] / 2) == 0
    assert np.count_nonzero(behind) > 500
    # at every height of the wall, and round most of the back
    assert np.ptp(c.points[wall][behind][:, 2]) > CYLINDER[1] - 0.03
    lateral = c.points[wall][behind] @ np.cross([0.0, 0.0, 1.0], x)
    assert np.ptp(lateral) > 1.5 * CYLINDER[0]
    # outward normals: radial on the wall
    radial = c.points[wall].copy()
    radial[:, 2] = 0.0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.median(np.sum(c.normals[wall] * radial, axis=1)) > 0.95
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-9)
    # added points only: none repeats an observed one, and none is under the table
    from scipy.spatial import cKDTree

    assert cKDTree(points[part]).query(c.points)[0].min() >= 0.003 - 1e-12
    assert c.points[:, 2].min() >= 0.0


def test_symmetry_finds_the_mirror_plane_of_a_box(box_view):
    points, normals, part = box_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points)
    assert c.method == "symmetry"
    assert c.consistency >= 0.9
    d = box_distance(c.points @ rot_z(BOX_YAW)[:3, :3], BOX)
    assert np.median(d) < 0.005  # 2.2 mm measured
    n, d = c.plane
    assert abs(n[2]) < 1e-9  # vertical planes only
    faces = rot_z(BOX_YAW)[:3, :2].T  # the box's horizontal face normals
    assert np.degrees(np.arccos(np.abs(faces @ n).max())) < 5.0
    assert abs(d) < 0.005  # through the box's centre axis (the origin)


def test_planes_in_seen_through_free_space_are_rejected(box_view):
    points, normals, part = box_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points)
    n, d = c.plane
    wrong = (n, d - 0.03)  # 3 cm farther from the sensor: the copy lands on the visible table
    free = FreeSpace(points, EYE)
    copy, copy_n = mirror(points[part], normals[part], wrong)
    assert np.median(box_distance(copy @ rot_z(BOX_YAW)[:3, :3], BOX)) > 0.02
    assert np.mean(free.seen_through(copy, 0.004, copy_n)) > 0.3
    right, right_n = mirror(points[part], normals[part], c.plane)
    assert np.mean(free.seen_through(right, 0.004, right_n)) < 0.02
    # the evidence against the wrong plane is the table seen behind the box: a free space
    # of the box's own points cannot tell
    own = FreeSpace(points[part], EYE)
    assert np.mean(own.seen_through(copy, 0.004, copy_n)) < 0.05
    # and the scores say the same
    offsets = np.array([[-d, -d + 0.03]]) - n @ points[part].mean(axis=0)
    scores = score_planes(points[part], normals[part], points[part].mean(axis=0), n[None],
                          offsets, free, 0.004)
    assert scores.seen[0, 1] > 0.3 > 0.02 > scores.seen[0, 0]
    assert scores.evidence[0, 0] > scores.evidence[0, 1] + 1.0


# -------------------------------------------------------------------------- extrude
def test_extrude_when_no_mirror_fits(wedge_view):
    points, normals, part, eye = wedge_view
    c = complete_part(points[part], normals[part], eye, TABLE, points)
    assert c.method == "extrude"
    assert c.plane is None
    assert len(c) > 100
    assert c.consistency >= 0.9  # the sweep is cut down where the sensor saw through
    best_mirror = complete_part(points[part], normals[part], eye, TABLE, points,
                                min_consistency=0.0)
    assert best_mirror.method == "symmetry"
    assert best_mirror.consistency < 0.9


def test_forced_extrude_lies_behind_the_part_and_above_the_table(cylinder_view):
    points, normals, part = cylinder_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points, min_consistency=1.01)
    assert c.method == "extrude"
    assert c.candidates > 100  # the mirrors were scored first
    same = complete_part(points[part], normals[part], EYE, TABLE, points, method="extrude")
    assert same.method == "extrude" and same.candidates == 0
    np.testing.assert_array_equal(same.points, c.points)
    assert c.points[:, 2].min() >= 0.0
    assert c.points[:, 2].max() <= points[part][:, 2].max() + 1e-9
    x = toward_sensor(points[part])
    depth = -(c.points @ x)  # away from the sensor
    assert depth.min() >= (-(points[part] @ x)).min() - 0.003
    assert np.mean(depth > 0.0) > 0.8  # mostly behind the axis: the back and the far walls
    # hidden behind the visible part, where the sensor saw nothing
    free = FreeSpace(points, EYE)
    assert np.mean(free.seen_through(c.points, 0.004, c.normals)) < 0.05
    assert c.consistency >= 0.95
    # conservative: the swept solid holds the cylinder's back, its boundary lies at or
    # behind the true back along each line of sight across the part
    y = np.cross([0.0, 0.0, 1.0], x)
    lateral = c.points @ y
    for side in (-0.5, 0.0, 0.5):
        for z in (0.03, 0.06, 0.09):
            back = np.sqrt(1.0 - side ** 2) * CYLINDER[0]  # the true back's depth there
            near = (np.abs(lateral - side * CYLINDER[0]) < 0.004) & (np.abs(c.points[:, 2] - z)
                                                                   < 0.004)
            assert near.any() and depth[near].max() >= back - 0.003
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-9)
    back = c.normals @ -x > 0.9
    assert np.count_nonzero(back) > 50  # the back face, facing away from the sensor


# --------------------------------------------------------------------- the contract
def test_method_none_adds_nothing(cylinder_view):
    points, normals, part = cylinder_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points, method=None)
    assert isinstance(c, Completion)
    assert len(c) == 0 and c.points.shape == (0, 3) and c.normals.shape == (0, 3)
    assert c.method is None and c.plane is None and c.consistency == 1.0
    assert c.to_dict() == {"method": None, "consistency": 1.0, "points": 0, "plane": None}


def test_too_few_points_add_nothing():
    p = np.array([[0.0, 0.01 * i, 0.05] for i in range(9)])
    n = np.tile([1.0, 0.0, 0.0], (9, 1))
    c = complete_part(p, n, EYE, TABLE)
    assert c.method is None and len(c) == 0


def test_summary_is_json(cylinder_view):
    points, normals, part = cylinder_view
    c = complete_part(points[part], normals[part], EYE, TABLE, points)
    summary = json.loads(json.dumps(c.to_dict()))
    assert set(summary) == {"method", "consistency", "points", "plane"}
    assert summary["points"] == len(c) and summary["method"] == "symmetry"
    n, d = c.plane
    assert summary["plane"] == pytest.approx(list(n) + [d])
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert n @ (points[part].mean(axis=0) - EYE) > 0  # the normal points away from the sensor


def test_the_same_input_gives_the_same_output(cylinder_view):
    points, normals, part = cylinder_view
    a = complete_part(points[part], normals[part], EYE, TABLE, points)
    b = complete_part(points[part].copy(), normals[part].copy(), EYE.copy(), TABLE, points.copy())
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)
    assert a.to_dict() == b.to_dict()


def test_a_prepared_free_space_gives_the_same_result(cylinder_view):
    points, normals, part = cylinder_view
    raw = complete_part(points[part], normals[part], EYE, TABLE, points)
    prepared = complete_part(points[part], normals[part], EYE, TABLE, FreeSpace(points, EYE))
    np.testing.assert_array_equal(raw.points, prepared.points)
    assert raw.to_dict() == prepared.to_dict()


def test_default_support_plane_and_free_space(cylinder_view):
    points, normals, part = cylinder_view
    c = complete_part(points[part], normals[part], EYE, None)  # z-up plane, part-only free space
    assert c.method == "symmetry"
    assert np.median(cylinder_distance(c.points, *CYLINDER)) < 0.005
    flipped = complete_part(points[part], normals[part], EYE, (-TABLE[0], -TABLE[1]), points)
    assert flipped.to_dict() == complete_part(points[part], normals[part], EYE, TABLE,
                                              points).to_dict()


def _bad(**changes):
    rng = np.random.default_rng(0)
    args = dict(part_points=rng.uniform(-0.05, 0.05, (50, 3)) + [0, 0, 0.06],
                part_normals=np.tile([1.0, 0.0, 0.0], (50, 1)), viewpoint=EYE,
                support_plane=TABLE)
    args.update(changes)
    return args


@pytest.mark.parametrize("changes", [
    dict(part_points=np.zeros((50, 2))),
    dict(part_points=np.full((50, 3), np.nan)),
    dict(part_points="points"),
    dict(part_normals=np.ones((49, 3))),
    dict(part_normals=np.zeros((50, 3))),
    dict(viewpoint=[1.0, 2.0]),
    dict(viewpoint=[np.inf, 0.0, 1.0]),
    dict(support_plane=(np.zeros(3), 0.0)),
    dict(support_plane=(np.array([0.0, 1.0]), 0.0)),
    dict(support_plane="table"),
    dict(scene_points=np.zeros((100, 4))),
    dict(method="mirror"),
    dict(spacing=0.0),
    dict(spacing="fine"),
    dict(free_space_tolerance=-0.001),
    dict(min_consistency=np.nan),
], ids=lambda c: next(iter(c)))
def test_bad_input_raises(changes):
    with pytest.raises(InputError):
        complete_part(**_bad(**changes))


def test_bad_input_names_what_was_expected():
    with pytest.raises(InputError, match=r"part_normals with shape \(50, 3\)"):
        complete_part(**_bad(part_normals=np.ones((49, 3))))
    with pytest.raises(InputError, match="Unknown completion method"):
        complete_part(**_bad(method="mirror"))


# ------------------------------------------------------------------------ free space
def test_free_space_of_a_wall():
    # a wall at x = 1 m seen from the origin, with a hole of a few points in it
    yy, zz = np.meshgrid(np.arange(-0.3, 0.3, 0.002), np.arange(-0.3, 0.3, 0.002))
    wall = np.stack([np.ones(yy.size), yy.ravel(), zz.ravel()], axis=1)
    hole = np.linalg.norm(wall[:, 1:] - [0.1, 0.1], axis=1) < 0.005
    free = FreeSpace(wall[~hole], np.zeros(3))
    probe = np.array([[0.5, 0.0, 0.0],     # in front of the wall: the sensor saw through it
                      [1.5, 0.0, 0.0],     # behind the wall: hidden
                      [0.998, 0.0, 0.0],   # on the wall within the tolerance
                      [0.5, 0.05, 0.05],   # in front of the hole: its neighbours stand in
                      [0.5, 0.5, 0.0]])    # where the sensor saw nothing: unknown
    np.testing.assert_array_equal(free.seen_through(probe, 0.004),
                                  [True, False, False, True, False])
    r, R = free.observed_range(probe)
    np.testing.assert_allclose(r, np.linalg.norm(probe, axis=1))
    assert np.isnan(R[4]) and R[0] == pytest.approx(1.0, abs=0.003)
    # 6 mm in front of the wall is seen through; not when its normal says it is the wall's
    # own surface off by less than the tolerance
    near = np.array([[0.994, 0.0, 0.0]])
    assert free.seen_through(near, 0.004)[0]
    assert not free.seen_through(near, 0.004, normals=[[-1.0, 0.0, 0.0]])[0]


def test_free_space_rejects_bad_input():
    with pytest.raises(InputError):
        FreeSpace(np.zeros((2, 3)) + 1.0, np.zeros(3))
    with pytest.raises(InputError):
        FreeSpace(np.ones((10, 3)), [0.0, 0.0])
    with pytest.raises(InputError, match="surround"):
        FreeSpace(np.vstack([np.eye(3), -np.eye(3)]), np.zeros(3))


def test_mirror_is_an_involution(rng):
    p = rng.normal(size=(100, 3))
    n = rng.normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    plane = (np.array([0.6, 0.8, 0.0]), -0.2)
    q, qn = mirror(p, n, plane)
    np.testing.assert_allclose(q @ plane[0] + plane[1], -(p @ plane[0] + plane[1]), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(qn, axis=1), 1.0)
    back, back_n = mirror(q, qn, plane)
    np.testing.assert_allclose(back, p, atol=1e-12)
    np.testing.assert_allclose(back_n, n, atol=1e-12)


# -------------------------------------------------------------- a simulated mug, whole
def test_a_simulated_mug_is_completed():
    import open3d as o3d

    from graspmatch.sim.labelled import simulated_view as labelled_view

    scene, view, cloud = labelled_view("mug-tall", seed=0)
    points, object_ids, _ = view.cloud()
    normals = view.normals_world[view.valid]
    mug = object_ids == 0  # body, rim and handle: the handle has no mirror image
    c = complete_part(points[mug], normals[mug], cloud.viewpoint, TABLE, points)
    assert c.method == "symmetry"
    assert c.consistency >= 0.9
    mesh = scene.object_mesh_world(0)
    caster = o3d.t.geometry.RaycastingScene()
    caster.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                         o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    d = caster.compute_distance(o3d.core.Tensor(c.points.astype(np.float32))).numpy()
    assert np.median(d) < 0.005  # 2.1 mm measured

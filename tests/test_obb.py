import json

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

import naive
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.obb import OrientedBox, obb_intersects
from graspmatch.poses import random_rotations, random_transforms


def rot(axis, deg):
    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float)).as_matrix()


def box(centre=(0, 0, 0), R=None, ext=(2, 2, 2)):
    return OrientedBox(np.asarray(centre, float), np.eye(3) if R is None else R,
                       np.asarray(ext, float))


def hit(a, b):
    return bool(obb_intersects(a, np.eye(4), b)[0])


def lp_overlap(a, b, grow):
    """Is there a point inside both boxes, each grown by ``grow`` per half side? (linear program)"""
    rows, rhs = [], []
    for bx in (a, b):
        half = bx.extents / 2 + grow
        for i in range(3):
            axis = bx.rotation[:, i]
            c = axis @ bx.centre
            rows += [axis, -axis]
            rhs += [half[i] + c, half[i] - c]
    res = linprog(np.zeros(3), A_ub=np.array(rows), b_ub=np.array(rhs), bounds=[(None, None)] * 3,
                  method="highs")
    return res.status == 0


# ----------------------------------------------------------------- known cases
def test_identical_contained_and_face_separated():
    a = box()
    assert hit(a, box())
    assert hit(a, box(ext=(0.1, 0.1, 0.1)))  # contained
    assert hit(box(ext=(0.1, 0.1, 0.1)), a)
    assert not hit(a, box(centre=(2.01, 0, 0)))
    assert hit(a, box(centre=(1.99, 0, 0)))
    assert not hit(a, box(centre=(0, 0, -2.5), R=rot([0, 0, 1], 30)))


def test_touching_counts_as_intersecting():
    assert hit(box(), box(centre=(2.0, 0, 0)))
    assert hit(box(), box(centre=(2.0, 2.0, 2.0)))  # corner on corner


def test_only_an_edge_edge_axis_separates():
    # A's top is an edge along x at z = sqrt(2); B's bottom an edge along y at c - sqrt(2):
    # no face normal of either box is z, only the cross product x * y separates them.
    a = box(R=rot([1, 0, 0], 45))
    c = 2 * np.sqrt(2)
    assert not hit(a, box(centre=(0, 0, c + 0.01), R=rot([0, 1, 0], 45)))
    assert hit(a, box(centre=(0, 0, c - 0.01), R=rot([0, 1, 0], 45)))
    # with face axes only, the separated pair would pass: check none of them separates
    b = box(centre=(0, 0, c + 0.01), R=rot([0, 1, 0], 45))
    t = b.centre - a.centre
    for axis in list(a.rotation.T) + list(b.rotation.T):
        ra = np.sum(np.abs(a.rotation.T @ axis)) * 1.0
        rb = np.sum(np.abs(b.rotation.T @ axis)) * 1.0
        assert abs(t @ axis) <= ra + rb


@pytest.mark.parametrize("tiny", [0.0, 1e-13, 1e-8])
def test_parallel_and_nearly_parallel_edges(tiny):
    R = rot([0, 0, 1], 20) @ rot([1, 0, 0], tiny)
    a = box(R=rot([0, 0, 1], 20))
    # same axes (every cross product vanishes): only face axes can decide
    assert hit(a, box(centre=R @ [1.9, 0, 0], R=R))
    assert not hit(a, box(centre=R @ [2.1, 0, 0], R=R))
    assert not hit(a, box(centre=R @ [0, 0, 2.1], R=R))
    # one shared axis direction (z parallel), spun about it
    S = rot([0, 0, 1], 65) @ rot([1, 0, 0], tiny)
    assert hit(a, box(centre=(0, 0, 1.99), R=S))
    assert not hit(a, box(centre=(0, 0, 2.01), R=S))
    far = R @ [1.0 + np.sqrt(2) + 0.01, 0, 0]  # a 45-degree-spun cube's corner just short
    assert not hit(a, box(centre=far, R=rot([0, 0, 1], 65)))


def test_flat_boxes():
    # zero-thickness boxes (a selected planar patch) still intersect correctly
    a = box(ext=(2, 2, 0))
    assert hit(a, box(centre=(0, 0, 0.5), ext=(1, 1, 1)))
    assert not hit(a, box(centre=(0, 0, 0.51), ext=(1, 1, 1)))


# ----------------------------------------------------------- twins and the LP
def random_box(rng, spread=1.0):
    return OrientedBox(rng.normal(0, spread, 3), random_rotations(1, rng)[0],
                       rng.uniform(0.05, 1.5, 3))


def test_batched_matches_naive_twin(rng):
    a = random_box(rng, 0.2)
    b = random_box(rng, 0.2)
    T = random_transforms(2000, rng, translation_scale=0.6)
    got = obb_intersects(a, T, b)
    want = naive.obb_intersects(a.centre, a.rotation, a.extents, T, b.centre, b.rotation,
                                b.extents)
    assert got.dtype == bool and got.shape == (2000,)
    assert 200 < got.sum() < 1800  # both outcomes well represented
    np.testing.assert_array_equal(got, want)


def test_agrees_with_linear_program(rng):
    checked = 0
    for _ in range(300):
        a, b = random_box(rng, 0.6), random_box(rng, 0.6)
        inside = lp_overlap(a, b, -1e-6)
        outside = not lp_overlap(a, b, 1e-6)
        if inside == outside:  # within 1e-6 of touching: either answer is right
            continue
        assert hit(a, b) == inside
        checked += 1
    assert checked > 250


def test_moving_both_boxes_keeps_the_answer(rng):
    a, b = random_box(rng), random_box(rng)
    T = random_transforms(300, rng, 1.0)
    base = obb_intersects(a, T, b)
    G = random_transforms(1, rng, 3.0)[0]
    moved = obb_intersects(a, G[None] @ T, b.transform(G))
    np.testing.assert_array_equal(base, moved)


# --------------------------------------------------------------- OrientedBox
@pytest.mark.parametrize("method", ["pca", "tight"])
def test_from_points_bounds_all_points(rng, method):
    local = rng.uniform(-1, 1, (500, 3)) * [0.3, 0.1, 0.02]
    T = random_transforms(1, rng, 1.0)[0]
    pts = local @ T[:3, :3].T + T[:3, 3]
    b = OrientedBox.from_points(pts, method)
    assert b.contains(pts, tol=1e-9).all()
    assert np.isclose(np.linalg.det(b.rotation), 1.0)
    # a well-shaped cloud: the box is close to the generating one
    np.testing.assert_allclose(np.sort(b.extents), np.sort([0.6, 0.2, 0.04]), rtol=0.1)
    assert not b.contains(b.centre + 1.01 * b.rotation @ (b.extents / 2))[0]


def test_tight_box_is_not_larger_than_pca(rng):
    # a cube's corner sampling: PCA axes are arbitrary, the tight box is the cube
    pts = rng.uniform(-1, 1, (400, 3)) @ rot([1, 1, 0] / np.sqrt(2), 30).T
    tight = OrientedBox.from_points(pts, "tight")
    pca = OrientedBox.from_points(pts, "pca")
    assert tight.volume <= pca.volume * (1 + 1e-6)
    assert tight.volume < 8.2


def test_transform_corners_contains(rng):
    b = random_box(rng)
    T = random_transforms(1, rng, 2.0)[0]
    moved = b.transform(T)
    np.testing.assert_allclose(moved.corners(), b.corners() @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    inner = b.centre + (rng.uniform(-0.49, 0.49, (100, 3)) * b.extents) @ b.rotation.T
    assert b.contains(inner).all()
    assert moved.contains(inner @ T[:3, :3].T + T[:3, 3]).all()
    c = b.corners()
    assert len(np.unique(np.round(c, 9), axis=0)) == 8
    np.testing.assert_allclose(c.mean(0), b.centre, atol=1e-12)


def test_json_round_trip_with_units(tmp_path, rng):
    b = random_box(rng)
    path = tmp_path / "part.json"
    b.save(path, units="mm")
    d = json.loads(path.read_text())
    assert d["units"] == "mm"
    np.testing.assert_allclose(d["centre"], b.centre * 1000)
    back = OrientedBox.load(path)
    np.testing.assert_allclose(back.centre, b.centre, atol=1e-12)
    np.testing.assert_allclose(back.extents, b.extents, atol=1e-12)
    np.testing.assert_allclose(back.rotation, b.rotation, atol=1e-12)
    # a file that names no units takes the caller's
    path.write_text(json.dumps({"centre": [10, 20, 30], "rotation": np.eye(3).tolist(),
                                "extents": [40, 50, 60]}))
    mm = OrientedBox.load(path, units="mm")
    np.testing.assert_allclose(mm.centre, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(mm.extents, [0.04, 0.05, 0.06])


def test_bad_boxes(tmp_path):
    with pytest.raises(InputError, match="orthonormal"):
        OrientedBox(np.zeros(3), np.ones((3, 3)), np.ones(3))
    with pytest.raises(InputError, match="non-negative"):
        OrientedBox(np.zeros(3), np.eye(3), [1, -1, 1])
    with pytest.raises(InputError, match=r"shape \(3,\)"):
        OrientedBox(np.zeros(2), np.eye(3), np.ones(3))
    with pytest.raises(InputError, match="empty"):
        OrientedBox.from_points(np.zeros((0, 3)))
    p = tmp_path / "bad.json"
    p.write_text('{"centre": [0, 0, 0]}')
    with pytest.raises(FileFormatError, match="missing"):
        OrientedBox.load(p)
    p.write_text("not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        OrientedBox.load(p)
    with pytest.raises(FileFormatError, match="cannot read"):
        OrientedBox.load(tmp_path / "absent.json")


def test_box_arrays_are_own_read_only_copies():
    c = np.zeros(3)
    b = OrientedBox(c, np.eye(3), np.ones(3))
    c[0] = 5.0
    assert b.centre[0] == 0.0
    with pytest.raises(ValueError):
        b.centre[0] = 1.0

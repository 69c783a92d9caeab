"""What the sampler conditions on: the shape descriptor, the procedural shapes, the folds."""

from __future__ import annotations

import numpy as np
import pytest

from graspmatch.bench.sampler import _folds
from graspmatch.exceptions import InputError
from graspmatch.learn.sampler import (SHAPE_FEATURES, GraspDataset, GraspSampler,
                                      ObjectProperties, SamplerConfig, shape_descriptor,
                                      sorted_frame)
from graspmatch.sim.objects import PROCEDURAL_SHAPES, is_object_name, list_objects, make_object
from scipy.spatial.transform import Rotation


def _rod(rng, n=3000):
    return np.column_stack([rng.uniform(-0.1, 0.1, n), rng.normal(0, 0.004, n),
                            rng.normal(0, 0.004, n)])


def _sphere(rng, n=3000):
    v = rng.normal(size=(n, 3))
    return 0.04 * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_shape_descriptor_ignores_pose_and_tells_shapes_apart():
    rng = np.random.default_rng(0)
    rod, ball = _rod(rng), _sphere(rng)
    d = shape_descriptor(rod)
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    moved = shape_descriptor(rod @ R.T + [0.5, -0.2, 1.0])
    np.testing.assert_allclose(moved, d, atol=1e-9)
    b = shape_descriptor(ball)
    assert d.shape == (len(SHAPE_FEATURES),)
    assert d[0] < 0.1 and d[1] < 0.1  # a rod: one long axis
    assert b[0] > 0.9 and b[1] > 0.9  # a ball: three equal axes
    with pytest.raises(InputError):
        shape_descriptor(np.zeros((5, 3)))
    with pytest.raises(InputError):
        shape_descriptor(np.ones((50, 3)))


def test_the_shape_condition_needs_bounds_and_descriptor():
    bounds = np.array([[-0.02, -0.03, 0.0], [0.02, 0.03, 0.1]])
    p = ObjectProperties((0.1, 0.06, 0.04), 0.2, "x", bounds, (0.5, 0.3, 0.4, 0.2))
    np.testing.assert_allclose(p.features("shape"), [0.04, 0.06, 0.1, 0.2, 0.5, 0.3, 0.4, 0.2])
    np.testing.assert_allclose(p.features("size"), [0.1, 0.06, 0.04, 0.2])
    with pytest.raises(InputError, match="shape"):
        ObjectProperties((0.1, 0.06, 0.04), 0.2, "x", bounds).features("shape")
    with pytest.raises(InputError):
        ObjectProperties((0.1, 0.06, 0.04), 0.2, shape=(0.5, 0.3))
    with pytest.raises(InputError):
        p.features("identity")


def _dataset(with_shape):
    rng = np.random.default_rng(1)
    rows = 40
    heights = np.repeat([0.05, 0.08, 0.11, 0.14], rows // 4)
    T = np.tile(np.eye(4), (rows, 1, 1))
    T[:, 2, 3] = heights / 2 + rng.normal(0, 0.002, rows)  # grasp at half the height
    bounds = np.stack([np.stack([[-0.03, -0.03, 0.0], [0.03, 0.03, h]]) for h in heights])
    shape = np.column_stack([heights * 5, heights * 3, heights, heights]) if with_shape else None
    return GraspDataset("toy", ("j1",), [0.0], [0.04], {"pinch": np.zeros(3)},
                        ["pinch"] * rows, [f"o{i // 10}" for i in range(rows)],
                        np.column_stack([heights, np.full(rows, 0.06), np.full(rows, 0.06)]),
                        np.full(rows, 0.2), rng.uniform(0.01, 0.03, (rows, 1)), T, bounds, shape)


def test_auto_condition_uses_the_shape_where_every_grasp_has_it_and_carries_over():
    s = GraspSampler.fit(_dataset(True), "factorised", SamplerConfig(max_components=2))
    assert s.config.condition == "shape"
    assert GraspSampler.fit(_dataset(False), "factorised",
                            SamplerConfig(max_components=2)).config.condition == "size"
    # an unseen height between the training ones: the grasp centre follows it (linear
    # conditionals of the mixture), near half of the new height
    h = 0.095
    props = ObjectProperties((h, 0.06, 0.06), 0.2, "new",
                             [[-0.03, -0.03, 0.0], [0.03, 0.03, h]], (h * 5, h * 3, h, h))
    g = s.sample(props, "pinch", 200, seed=0)
    assert abs(np.median(g.positions_obj[:, 2]) - h / 2) < 0.012
    with pytest.raises(InputError, match="shape"):
        s.sample(ObjectProperties((h, 0.06, 0.06), 0.2), "pinch", 3)


def test_procedural_shapes_are_seeded_valid_and_outside_the_catalogue_list():
    assert len(PROCEDURAL_SHAPES) >= 20
    assert not set(PROCEDURAL_SHAPES) & set(list_objects())
    assert all(is_object_name(n) for n in PROCEDURAL_SHAPES)
    assert not is_object_name("shape-x") and not is_object_name("no-such-thing")
    a, b = make_object("shape-3"), make_object("shape-3")
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    kinds = {make_object(n).kind for n in PROCEDURAL_SHAPES[:6]}
    assert len(kinds) == 6
    for n in PROCEDURAL_SHAPES[:6]:
        o = make_object(n)
        assert o.mesh.is_watertight and o.mass > 0
        assert 0.015 < sorted(o.mesh.extents)[0] < 0.1  # pinchable across its narrow side


def test_folds_deal_every_object_once():
    objects = tuple(f"o{i}" for i in range(13))
    groups = _folds(objects, 5, seed=3)
    assert len(groups) == 5
    flat = [o for g in groups for o in g]
    assert sorted(flat) == sorted(objects)
    assert _folds(objects, 5, seed=3) == groups
    assert _folds(objects, 5, seed=4) != groups
    assert _folds(objects, None, 0) == [[o] for o in objects]
    with pytest.raises(InputError):
        _folds(objects, 1, 0)


def test_sorted_frame_centres_the_box_and_sorts_its_axes_by_a_rotation():
    bounds = np.array([[[-0.01, -0.03, 0.0], [0.01, 0.03, 0.1]],   # z, y, x largest first
                       [[0.0, 0.0, 0.0], [0.05, 0.02, 0.08]]])      # z, x, y
    S = sorted_frame(bounds)
    assert S.shape == (2, 4, 4)
    for Si, b in zip(S, bounds):
        P = Si[:3, :3]
        np.testing.assert_allclose(P @ P.T, np.eye(3), atol=0)
        assert np.linalg.det(P) == pytest.approx(1.0)
        assert set(np.abs(P).sum(axis=0)) == {1.0}  # a permutation with signs
        turned = np.abs(P) @ (b[1] - b[0])
        assert np.all(np.diff(turned) <= 0)  # largest along x, smallest along z
        corners = b @ P.T + Si[:3, 3]
        np.testing.assert_allclose(corners.sum(axis=0), 0.0, atol=1e-15)  # centred
        np.testing.assert_array_equal(Si[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(sorted_frame(bounds[0]), S[0])  # one box or many
    cube = sorted_frame(np.array([[0.0, 0, 0], [1, 1, 1]]))
    np.testing.assert_array_equal(cube[:3, :3], np.eye(3))  # ties keep the axes' order


def _turned(props, R):
    """The same object with its frame turned by the axis relabelling R (p' = R p)."""
    c = np.stack([R @ props.bounds[0], R @ props.bounds[1]])
    return ObjectProperties(props.extents, props.mass, props.name,
                            np.stack([c.min(axis=0), c.max(axis=0)]), props.shape)


def test_sorted_axes_give_the_same_grasps_whichever_way_the_frame_was_chosen():
    data = _dataset(True)
    s = GraspSampler.fit(data, "factorised", SamplerConfig(max_components=2, axes="sorted"))
    assert s.config.axes == "sorted"
    h = 0.095
    props = ObjectProperties((h, 0.06, 0.06), 0.2, "new",
                             [[-0.03, -0.03, 0.0], [0.03, 0.03, h]], (h * 5, h * 3, h, h))
    g = s.sample(props, "pinch", 100, seed=3)
    # the grasps still sit at half the height, along the object's own z
    assert abs(np.median(g.positions_obj[:, 2]) - h / 2) < 0.012
    # the same object with its axes relabelled (z -> x -> y -> z): the same grasps, turned
    R = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    g2 = s.sample(_turned(props, R), "pinch", 100, seed=3)
    np.testing.assert_allclose(g2.positions_obj, g.positions_obj @ R.T, atol=1e-12)
    np.testing.assert_allclose(g2.T_obj_wrist[:, :3, :3], R @ g.T_obj_wrist[:, :3, :3],
                               atol=1e-12)
    centre = np.einsum("nij,j->ni", g.T_obj_wrist[:, :3, :3], s.centres_wrist["pinch"])
    np.testing.assert_allclose(centre + g.T_obj_wrist[:, :3, 3], g.positions_obj, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(g.T_obj_wrist[:, :3, :3]), 1.0, atol=1e-9)
    # the density ranks the turned draws as it ranks the originals
    np.testing.assert_allclose(s.log_density(_turned(props, R), g2), s.log_density(props, g),
                               rtol=1e-9, atol=1e-9)
    # an object model in the object's own axes does not see the relabelled frame as the same
    o = GraspSampler.fit(data, "factorised", SamplerConfig(max_components=2))
    g3 = o.sample(_turned(props, R), "pinch", 100, seed=3)
    assert not np.allclose(g3.positions_obj, g.positions_obj @ R.T, atol=1e-3)
    with pytest.raises(InputError, match="bounds"):
        s.sample(ObjectProperties((h, 0.06, 0.06), 0.2), "pinch", 3)
    with pytest.raises(InputError, match="axes"):
        GraspSampler.fit(data, "factorised", SamplerConfig(axes="diagonal"))


def test_sorted_axes_survive_save_and_load(tmp_path):
    s = GraspSampler.fit(_dataset(True), "factorised",
                         SamplerConfig(max_components=2, axes="sorted"))
    path = s.save(tmp_path / "s.npz")
    t = GraspSampler.load(path)
    assert t.config.axes == "sorted"
    h = 0.07
    props = ObjectProperties((h, 0.06, 0.06), 0.2, "new",
                             [[-0.03, -0.03, 0.0], [0.03, 0.03, h]], (h * 5, h * 3, h, h))
    np.testing.assert_allclose(t.sample(props, "pinch", 20, seed=1).T_obj_wrist,
                               s.sample(props, "pinch", 20, seed=1).T_obj_wrist)

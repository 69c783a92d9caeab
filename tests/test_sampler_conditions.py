"""What the sampler conditions on: the shape descriptor, the procedural shapes, the folds."""

from __future__ import annotations

import numpy as np
import pytest

from graspmatch.bench.sampler import _folds
from graspmatch.exceptions import InputError
from graspmatch.learn.sampler import (SHAPE_FEATURES, GraspDataset, GraspSampler,
                                      ObjectProperties, SamplerConfig, shape_descriptor)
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

"""Grasp samplers: Gaussian-mixture conditioning, the factorised chain and its baselines,
files, the wrist-pose proposal, the heuristic dataset's cache and the benchmark."""

import argparse
import math

import numpy as np
import pytest

from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.poses import as_transform, quat_wxyz_to_matrix, rotation_angle
from graspmatch.learn.sampler import (
    VARIANTS,
    GaussianMixture,
    GraspDataset,
    GraspSampler,
    ObjectProperties,
    SamplerConfig,
    fit_gaussian_mixture,
    sample_wrist_poses,
)
from graspmatch.sim.grasp_data import heuristic_dataset, object_properties
from graspmatch.sim.judge import MIN_SQUEEZE
from graspmatch.robots.hands import load_hand

CENTRE = np.array([0.0, 0.0, 0.1])
SMALL = dict(extents=(0.1, 0.1, 0.12), mass=0.3)
LARGE = dict(extents=(0.2, 0.15, 0.05), mass=0.8)
RADIUS = {"small": 0.05, "large": 0.09}
HEIGHT = {"small": 0.12, "large": 0.05}
WIDTH = {"small": 0.010, "large": 0.020}
BOUNDS = {"small": [[-0.05, -0.05, 0.0], [0.05, 0.05, 0.12]],
          "large": [[-0.1, -0.075, 0.0], [0.1, 0.075, 0.05]]}
CONFIG = SamplerConfig(max_components=6, n_init=1, bandwidth_grid=(0.1, 0.4, 1.6))


def _rim_rotation(phi, flip):
    """Top-down approach, closing axis radial (flipped by pi about the approach if asked)."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([math.cos(phi), math.sin(phi), 0.0]) * (-1.0 if flip else 1.0)
    return np.column_stack([x, np.cross(z, x), z])


def _synthetic(rng, per_object=150):
    """Rim grasps of a small and a large round object: positions on a circle, two modes."""
    rows = dict(gt=[], name=[], ext=[], mass=[], q=[], T=[], bounds=[])
    for name, props in (("small", SMALL), ("large", LARGE)):
        for _ in range(per_object):
            phi = rng.uniform(0, 2 * math.pi)
            R = _rim_rotation(phi, rng.uniform() < 0.5)
            p = np.array([RADIUS[name] * math.cos(phi), RADIUS[name] * math.sin(phi),
                          HEIGHT[name]]) + rng.normal(0, 0.001, 3)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = p - R @ CENTRE
            rows["gt"].append("pinch")
            rows["name"].append(name)
            rows["ext"].append(props["extents"])
            rows["mass"].append(props["mass"])
            rows["q"].append(np.full(2, WIDTH[name] / 2) + rng.normal(0, 0.0005, 2))
            rows["T"].append(T)
            rows["bounds"].append(BOUNDS[name])
    return GraspDataset("toy", ("j1", "j2"), [0.0, 0.0], [0.04, 0.04], {"pinch": CENTRE},
                        rows["gt"], rows["name"], rows["ext"], rows["mass"], rows["q"], rows["T"],
                        rows["bounds"])


@pytest.fixture(scope="module")
def toy():
    return _synthetic(np.random.default_rng(7))


@pytest.fixture(scope="module")
def samplers(toy):
    return {v: GraspSampler.fit(toy, v, CONFIG) for v in VARIANTS}


def _rotation_errors(g):
    """Angle (rad) of each sampled rotation to the nearer rim mode at its own position."""
    phi = np.arctan2(g.positions_obj[:, 1], g.positions_obj[:, 0])
    R = g.T_obj_wrist[:, :3, :3]
    err = []
    for Ri, ph in zip(R, phi):
        err.append(min(rotation_angle(Ri, _rim_rotation(ph, f)) for f in (False, True)))
    return np.array(err)


# --------------------------------------------------------------------------- mixtures


def _random_mixture(rng, k=3, d=5):
    A = rng.standard_normal((k, d, d))
    cov = A @ np.swapaxes(A, 1, 2) + 0.3 * np.eye(d)
    return GaussianMixture(rng.uniform(0.2, 1.0, k), rng.standard_normal((k, d)) * 2, cov)


def test_conditional_density_is_joint_over_marginal(rng):
    gm = _random_mixture(rng)
    x = gm.sample(7, rng)
    given = [0, 3]
    rest = [1, 2, 4]
    got = gm.conditional_log_pdf(given, x[:, given], x[:, rest])
    want = gm.log_pdf(x) - gm.marginal(given).log_pdf(x[:, given])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_conditional_samples_of_one_gaussian_match_the_closed_form(rng):
    S = np.array([[1.0, 0.8, 0.2], [0.8, 1.0, 0.1], [0.2, 0.1, 0.5]])
    mu = np.array([1.0, -2.0, 0.5])
    gm = GaussianMixture(np.ones(1), mu[None], S[None])
    c = np.array([[2.0]])
    draws = gm.sample_conditional([0], np.repeat(c, 40_000, axis=0), rng)
    A = S[1:, :1] / S[0, 0]
    mean = mu[1:] + (A @ (c[0] - mu[:1]))
    cov = S[1:, 1:] - A @ S[:1, 1:]
    np.testing.assert_allclose(draws.mean(axis=0), mean, atol=0.02)
    np.testing.assert_allclose(np.cov(draws.T), cov, atol=0.02)


def test_fit_picks_several_components_for_separate_clusters(rng):
    x = np.vstack([rng.normal(-5, 0.3, (200, 2)), rng.normal(5, 0.3, (200, 2))])
    gm, scores = fit_gaussian_mixture(x, max_components=8, seed=0)
    assert len(gm) >= 2
    assert scores[1] > min(scores.values())
    fixed, _ = fit_gaussian_mixture(x, max_components=3, criterion="fixed")
    assert len(fixed) == 3
    with pytest.raises(InputError, match="criterion"):
        fit_gaussian_mixture(x, criterion="cv")


# --------------------------------------------------------------------------- samplers


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_returns_valid_grasps(samplers, variant):
    g = samplers[variant].sample(SMALL, "pinch", 40, seed=3)
    assert len(g) == 40 and g.variant == variant
    as_transform(g.T_obj_wrist, "T_obj_wrist", batch=True)  # rigid
    assert g.q.shape == (40, 2)
    assert np.all(g.q >= 0.0) and np.all(g.q <= 0.04)
    np.testing.assert_allclose(np.linalg.norm(g.quat_wxyz, axis=1), 1.0, atol=1e-12)
    assert np.all(g.quat_wxyz[:, 0] >= 0)
    np.testing.assert_allclose(quat_wxyz_to_matrix(g.quat_wxyz), g.T_obj_wrist[:, :3, :3],
                               atol=1e-12)
    # the grasp centre is where the sampled position says
    centre = np.einsum("nij,j->ni", g.T_obj_wrist[:, :3, :3], CENTRE) + g.T_obj_wrist[:, :3, 3]
    np.testing.assert_allclose(centre, g.positions_obj, atol=1e-12)
    if variant == "factorised":
        assert np.all(np.isfinite(g.kappa)) and np.all(g.kappa >= CONFIG.kappa_min)
    else:
        assert np.all(np.isnan(g.kappa))
    again = samplers[variant].sample(SMALL, "pinch", 40, seed=3)
    np.testing.assert_array_equal(again.T_obj_wrist, g.T_obj_wrist)


def test_the_chain_follows_the_condition(samplers):
    s = samplers["factorised"]
    for name, props in (("small", SMALL), ("large", LARGE)):
        g = s.sample(props, "pinch", 200, seed=1)
        r = np.linalg.norm(g.positions_obj[:, :2], axis=1)
        # positions on the right object's rim, postures of its width
        assert abs(np.median(r) - RADIUS[name]) < 0.01
        assert abs(np.median(g.positions_obj[:, 2]) - HEIGHT[name]) < 0.01
        assert abs(np.median(g.q.sum(axis=1)) - WIDTH[name]) < 0.003


def test_rotations_follow_the_position_and_keep_both_modes(samplers):
    g = samplers["factorised"].sample(SMALL, "pinch", 200, seed=2)
    err = _rotation_errors(g)
    assert np.median(err) < math.radians(10)
    # both 180-degree modes are drawn, none averaged into the 90-degree midpoint
    phi = np.arctan2(g.positions_obj[:, 1], g.positions_obj[:, 0])
    x_axis = g.T_obj_wrist[:, :3, 0]
    outward = (x_axis[:, 0] * np.cos(phi) + x_axis[:, 1] * np.sin(phi)) > 0
    assert 0.25 < outward.mean() < 0.75
    # a Gaussian mixture over quaternions renormalised does worse on the same chain
    g2 = samplers["factorised_no_vmf"].sample(SMALL, "pinch", 200, seed=2)
    assert np.median(_rotation_errors(g2)) > np.median(err)


def test_box_relative_positions_scale_with_the_box(toy):
    s = GraspSampler.fit(toy, "factorised", SamplerConfig(position_frame="box", max_components=4,
                                                           n_init=1, rotation_bandwidth=0.2))
    small = ObjectProperties(SMALL["extents"], SMALL["mass"], "small", BOUNDS["small"])
    twice = ObjectProperties(SMALL["extents"], SMALL["mass"], "twice",
                             2 * np.asarray(BOUNDS["small"]))
    a = s.sample(small, "pinch", 50, seed=5)
    b = s.sample(twice, "pinch", 50, seed=5)  # same condition, so the same draws in box units
    np.testing.assert_allclose(b.positions_obj, 2 * a.positions_obj, atol=1e-12)
    r = np.linalg.norm(a.positions_obj[:, :2], axis=1)
    assert abs(np.median(r) - RADIUS["small"]) < 0.01
    with pytest.raises(InputError, match="bounds"):
        s.sample(SMALL, "pinch", 3)
    unbounded = GraspDataset(toy.hand, toy.joint_names, toy.lower, toy.upper, toy.centres_wrist,
                             toy.grasp_type, toy.object_name, toy.extents, toy.mass, toy.q,
                             toy.T_obj_wrist)
    assert np.all(np.isnan(unbounded.bounds))
    with pytest.raises(InputError, match="bounds"):
        GraspSampler.fit(unbounded, "joint", SamplerConfig(position_frame="box"))


def test_sampler_round_trips_through_npz(tmp_path, samplers):
    for v, s in samplers.items():
        path = s.save(tmp_path / f"{v}.npz")
        back = GraspSampler.load(path)
        assert back.variant == v and back.grasp_types == s.grasp_types
        assert back.config == s.config and back.n_train == s.n_train
        a = s.sample(LARGE, "pinch", 25, seed=9)
        b = back.sample(LARGE, "pinch", 25, seed=9)
        np.testing.assert_array_equal(a.T_obj_wrist, b.T_obj_wrist)
        np.testing.assert_array_equal(a.q, b.q)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="bad.npz"):
        GraspSampler.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", meta=np.array('{"format": "something"}'))
    with pytest.raises(FileFormatError, match="expected graspmatch-grasp-sampler"):
        GraspSampler.load(tmp_path / "other.npz")


def test_broken_files_are_file_format_errors(tmp_path, samplers):
    """Truncated archives, empty files and unreadable headers, for every saved kind."""
    from graspmatch.learn.sampler import GraspDataset
    from graspmatch.sim.labelled import LabelledCloud

    good = next(iter(samplers.values())).save(tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[: len(good) // 2])  # a zip without its directory
    (tmp_path / "empty.npz").write_bytes(b"")
    np.savez(tmp_path / "nojson.npz", meta=np.array("{not json"))
    for load in (GraspSampler.load, GraspDataset.load, LabelledCloud.load):
        for name in ("cut.npz", "empty.npz"):
            with pytest.raises(FileFormatError, match=name):
                load(tmp_path / name)
    for load in (GraspSampler.load, GraspDataset.load):
        with pytest.raises(FileFormatError, match="no readable JSON header"):
            load(tmp_path / "nojson.npz")


def test_wrist_poses_move_with_the_object(samplers, rng):
    from graspmatch.poses import random_transforms

    s = samplers["factorised"]
    T_world_obj = random_transforms(1, rng, 0.5)[0]
    T_world_wrist, q = sample_wrist_poses(s, T_world_obj, SMALL, "pinch", 12, seed=4)
    g = s.sample(SMALL, "pinch", 12, seed=4)
    np.testing.assert_allclose(T_world_wrist, T_world_obj @ g.T_obj_wrist, atol=1e-12)
    np.testing.assert_array_equal(q, g.q)
    assert T_world_wrist.shape == (12, 4, 4)


def test_sample_free_keeps_only_what_the_check_passes(samplers):
    s = samplers["factorised"]
    calls = []

    def left_half_collides(T, q):  # a wall: grasp centres with x < 0 collide
        calls.append(len(T))
        centre = np.einsum("nij,j->ni", T[:, :3, :3], CENTRE) + T[:, :3, 3]
        return centre[:, 0] < 0

    g = s.sample_free(SMALL, "pinch", 20, left_half_collides, seed=5)
    assert len(g) == 20 and np.all(g.positions_obj[:, 0] >= 0)
    assert np.all(np.diff(g.draw_index) > 0) and g.draws == sum(calls) > 20
    assert all(c == 20 for c in calls[:-1])  # batches of n
    # the first batch is sample() with the same seed: its free draws come first, unchanged
    first = s.sample(SMALL, "pinch", 20, seed=5)
    free_first = np.flatnonzero(first.positions_obj[:, 0] >= 0)
    np.testing.assert_array_equal(g.draw_index[:len(free_first)], free_first)
    np.testing.assert_array_equal(g.T_obj_wrist[:len(free_first)],
                                  first.T_obj_wrist[free_first])
    np.testing.assert_array_equal(g.q[:len(free_first)], first.q[free_first])
    again = s.sample_free(SMALL, "pinch", 20, left_half_collides, seed=5)
    np.testing.assert_array_equal(again.T_obj_wrist, g.T_obj_wrist)
    # a check nothing passes spends max_draws and returns nothing
    none = s.sample_free(SMALL, "pinch", 5, lambda T, q: np.ones(len(T), bool), seed=1,
                         max_draws=12)
    assert len(none) == 0 and none.draws == 12
    # a check that passes everything is sample()
    everything = s.sample_free(SMALL, "pinch", 7, lambda T, q: np.zeros(len(T), bool), seed=2)
    np.testing.assert_array_equal(everything.T_obj_wrist,
                                  s.sample(SMALL, "pinch", 7, seed=2).T_obj_wrist)
    assert everything.draws == 7 and list(everything.draw_index) == list(range(7))
    with pytest.raises(InputError, match="max_draws"):
        s.sample_free(SMALL, "pinch", 5, left_half_collides, max_draws=4)
    with pytest.raises(InputError, match="callable"):
        s.sample_free(SMALL, "pinch", 5, None)
    with pytest.raises(InputError, match="booleans"):
        s.sample_free(SMALL, "pinch", 5, lambda T, q: np.zeros(2, bool))


def test_log_density_ranks_draws_and_ranked_sampling_keeps_the_most_probable(samplers):
    for v, s in samplers.items():
        g = s.sample(SMALL, "pinch", 60, seed=4)
        lp = s.log_density(SMALL, g)
        assert lp.shape == (60,) and np.all(np.isfinite(lp))
        # a grasp centre moved far from every training grasp is less probable
        far = g.moved(g.T_obj_wrist + np.pad(np.full((60, 3, 1), 0.5), ((0, 0), (0, 1), (3, 0))))
        assert np.all(s.log_density(SMALL, far) < lp), v
        assert s.log_density(SMALL, g.subset(slice(0, 0))).shape == (0,)

        def left_half_collides(T, q):
            centre = np.einsum("nij,j->ni", T[:, :3, :3], CENTRE) + T[:, :3, 3]
            return centre[:, 0] < 0

        r = s.sample_free(SMALL, "pinch", 5, left_half_collides, seed=4, max_draws=60, rank=True)
        assert len(r) == 5 and r.draws == 60
        # the same 60 draws: the five kept are the most probable of those that pass
        free = np.flatnonzero(~left_half_collides(g.T_obj_wrist, g.q))
        best = free[np.argsort(-lp[free], kind="stable")[:5]]
        np.testing.assert_array_equal(np.sort(r.draw_index), np.sort(best))
        np.testing.assert_allclose(r.T_obj_wrist, g.T_obj_wrist[r.draw_index])
        none = s.sample_free(SMALL, "pinch", 3, lambda T, q: np.ones(len(T), bool), seed=1,
                             max_draws=9, rank=True)
        assert len(none) == 0 and none.draws == 9


def test_sample_free_checks_the_adjusted_poses(samplers):
    s = samplers["factorised"]

    def to_the_right(T, q):  # slide every grasp 1 m along object +x
        out = np.array(T)
        out[:, 0, 3] += 1.0
        return out

    def left_half_collides(T, q):
        centre = np.einsum("nij,j->ni", T[:, :3, :3], CENTRE) + T[:, :3, 3]
        return centre[:, 0] < 0

    first = s.sample(SMALL, "pinch", 6, seed=3)
    g = s.sample_free(SMALL, "pinch", 6, left_half_collides, seed=3, adjust=to_the_right)
    # every slid draw passes: the first batch, moved, with its centres moved alike
    assert g.draws == 6 and list(g.draw_index) == list(range(6))
    np.testing.assert_allclose(g.T_obj_wrist[:, 0, 3], first.T_obj_wrist[:, 0, 3] + 1.0)
    np.testing.assert_allclose(g.positions_obj[:, 0], first.positions_obj[:, 0] + 1.0)
    np.testing.assert_allclose(g.positions_obj[:, 1:], first.positions_obj[:, 1:])
    np.testing.assert_array_equal(g.quat_wxyz, first.quat_wxyz)
    with pytest.raises(InputError, match="adjust"):
        s.sample_free(SMALL, "pinch", 2, left_half_collides, adjust=3)

    def turns(T, q):
        out = np.array(T)
        out[:, :3, :3] = out[:, :3, :3] @ quat_wxyz_to_matrix(np.array([0.0, 0.0, 0.0, 1.0]))
        return out

    with pytest.raises(InputError, match="rotations"):
        s.sample_free(SMALL, "pinch", 2, left_half_collides, adjust=turns)


def test_fit_and_sample_refuse_bad_input(toy, samplers):
    with pytest.raises(InputError, match="variant"):
        GraspSampler.fit(toy, "cvae")
    with pytest.raises(InputError, match="at least 2 grasps"):
        GraspSampler.fit(toy.subset(np.arange(1)), "joint")
    with pytest.raises(InputError, match="grasp type the sampler was trained on"):
        samplers["joint"].sample(SMALL, "parallel", 3)
    with pytest.raises(InputError, match="extents"):
        ObjectProperties.of({"mass": 1.0})
    with pytest.raises(InputError, match="positive mass"):
        ObjectProperties((0.1, 0.1, 0.1), 0.0)
    assert len(samplers["joint"].sample(SMALL, "pinch", 0)) == 0


def test_dataset_rows_files_and_subsets(tmp_path, toy):
    assert len(toy) == 300 and toy.objects == ("small", "large")
    np.testing.assert_allclose(toy.condition[0], [0.12, 0.1, 0.1, 0.3])  # extents sorted
    back = GraspDataset.load(toy.save(tmp_path / "ds.npz"))
    np.testing.assert_array_equal(back.T_obj_wrist, toy.T_obj_wrist)
    np.testing.assert_array_equal(back.object_name, toy.object_name)
    assert back.joint_names == toy.joint_names
    only = toy.without_objects(["small"])
    assert set(only.object_name) == {"large"} and len(only) == 150
    both = GraspDataset.concatenate([only, toy.subset(toy.object_name == "small")])
    assert len(both) == 300
    q = toy.quaternions()
    assert np.all(q[:, 0] >= 0)


def test_object_properties_of_a_catalogue_object():
    from graspmatch.sim.objects import make_object

    obj = make_object("mug-tall")
    p = ObjectProperties.of(obj)
    np.testing.assert_allclose(p.extents, np.sort(obj.extents)[::-1])
    assert p.mass == obj.mass and p.name == "mug-tall"
    assert object_properties("mug-tall").condition.tolist() == p.condition.tolist()


# --------------------------------------------------------------------------- heuristic data


@pytest.fixture(scope="module")
def can_cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sampler_data")
    ds = heuristic_dataset(["watering-can"], "franka", seed=0, grasp_types=["pinch"],
                           cache_dir=folder)
    return folder, ds


def test_heuristic_dataset_is_cached(can_cache, monkeypatch):
    import graspmatch.sim.grasp_data

    folder, ds = can_cache
    assert len(ds) > 5 and set(ds.grasp_type) == {"pinch"}
    assert len(list(folder.glob("franka-watering-can-s0-*.npz"))) == 1

    def boom(*a, **k):
        raise AssertionError("the cache was not used")

    monkeypatch.setattr(graspmatch.sim.grasp_data, "heuristic_demonstrations", boom)
    again = heuristic_dataset(["watering-can"], "franka", seed=0, grasp_types=["pinch"],
                              cache_dir=folder)
    np.testing.assert_array_equal(again.T_obj_wrist, ds.T_obj_wrist)
    with pytest.raises(AssertionError, match="cache"):  # another seed is another key
        heuristic_dataset(["watering-can"], "franka", seed=1, grasp_types=["pinch"],
                          cache_dir=folder)


def test_benchmark_runs_and_tabulates(can_cache):
    from graspmatch.bench.sampler import format_table, run_sampler_benchmark

    folder, ds = can_cache
    r = run_sampler_benchmark(["watering-can"], "franka", 4, 0, grasp_types=["pinch"],
                              progress=False, cache_dir=folder,
                              config=SamplerConfig(max_components=4))
    assert r["train_grasps"] == {"watering-can": {"pinch": len(ds)}}
    for v in VARIANTS:
        cell = r["seen"][v]["by_object"]["watering-can"]["pinch"]
        assert cell["n"] == 4 and 0 <= cell["success"] <= 4
        assert sum(cell["reasons"].values()) == 4
        assert r["seen"][v]["overall"]["n"] == 4
        # with the only object held out there is nothing to train on
        assert r["held_out"][v]["overall"]["n"] == 0
    table = format_table(r)
    for v in VARIANTS:
        assert f"| {v} |" in table
    assert "held out" in table


def _kept(r, v):
    return r["timing"][v]["free_grasps"]


def test_collision_free_benchmark_reports_free_and_raw_draws(can_cache, capsys):
    from graspmatch.bench.sampler import NO_FREE_DRAW, format_table, run_sampler_benchmark

    folder, ds = can_cache
    kw = dict(grasp_types=["pinch"], progress=False, cache_dir=folder, holdout=False,
              variants=["factorised", "joint"], config=SamplerConfig(max_components=4))
    plain = run_sampler_benchmark(["watering-can"], "franka", 6, 0, **kw)
    r = run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              max_draws=30, **{**kw, "progress": True})
    assert r["collision_free"] and r["max_draws"] == 30
    err = capsys.readouterr().err  # progress names the protocol's objects, one line a variant
    held = r["seen"]["factorised"]["by_object"]["watering-can"]["pinch"]["success"]
    assert f"seen (all objects): factorised: {held}/6 held" in err
    for v in ("factorised", "joint"):
        cell = r["seen"][v]["by_object"]["watering-can"]["pinch"]
        assert cell["n"] == 6 and "preshape collides" not in cell["reasons"]
        assert sum(cell["reasons"].values()) == 6
        assert cell["reasons"].get(NO_FREE_DRAW, 0) == 6 - _kept(r, v)
        # the raw figures are exactly those of the same draws judged without the check
        assert (r["raw"]["seen"][v]["by_object"]["watering-can"]["pinch"]
                == plain["seen"][v]["by_object"]["watering-can"]["pinch"])
        t = r["timing"][v]
        assert t["free_grasps"] <= 6 and t["free_draws"] >= t["free_grasps"]
    table = format_table(r)
    assert "collision-free draws" in table and "raw draws" in table
    # what a run did not measure (the plain draws' time here, the draws per kept
    # grasp of a plain run) reads "-", never nan
    assert "nan" not in table and "nan" not in format_table(plain)
    with pytest.raises(InputError, match="max_draws"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              max_draws=3, **kw)
    # the closing check: draws whose closing region misses the object are drawn again,
    # so no more grasps are judged than without it, each at least as late in the draws
    c = run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              max_draws=30, closing_check=True, **kw)
    assert c["closing_check"] and "raw" not in c
    for v in ("factorised", "joint"):
        assert _kept(c, v) <= _kept(r, v)
        assert c["timing"][v]["free_draws"] >= r["timing"][v]["free_draws"] or _kept(c, v) < 6
    assert "closing on the object" in format_table(c) and "raw draws" not in format_table(c)
    # the grip check: a kept draw's fingers, closed on the object held still, hold it
    g = run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              max_draws=30, grip_check=True, **kw)
    assert g["grip_check"] and "raw" not in g
    for v in ("factorised", "joint"):
        assert _kept(g, v) <= _kept(c, v)
    assert "holds the object antipodally" in format_table(g)
    assert g["grip_margin_deg"] == 0.0 and c["grip_margin_deg"] is None
    assert g["grip_squeeze"] == MIN_SQUEEZE and c["grip_squeeze"] is None
    # a wider margin asked of the opposition contacts keeps no more draws
    s = run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              max_draws=30, grip_check=True, grip_margin=30.0, **kw)
    assert s["grip_margin_deg"] == 30.0
    for v in ("factorised", "joint"):
        assert _kept(s, v) <= _kept(g, v)
    with pytest.raises(InputError, match="collision_free"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, grip_check=True, **kw)
    with pytest.raises(InputError, match="grip check"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              grip_margin=10.0, **kw)
    with pytest.raises(InputError, match="margin"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              grip_check=True, grip_margin=-1.0, **kw)
    with pytest.raises(InputError, match="squeeze"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              grip_squeeze=0.1, **kw)
    with pytest.raises(InputError, match="squeeze"):
        run_sampler_benchmark(["watering-can"], "franka", 6, 0, collision_free=True,
                              grip_check=True, grip_squeeze=2.0, **kw)


def test_cli_options():
    from graspmatch.bench.sampler import DEFAULT_OBJECTS, add_sampler_arguments

    p = argparse.ArgumentParser()
    add_sampler_arguments(p)
    a = p.parse_args([])
    assert a.json_out == "out/bench_sampler.json" and a.hand == "franka" and not a.json
    assert tuple(a.objects) == DEFAULT_OBJECTS
    a = p.parse_args(["--objects", "pot", "--n", "5", "--seed", "2", "--json"])
    assert a.objects == ["pot"] and a.n == 5 and a.seed == 2 and a.json
    assert not a.collision_free and a.max_draws is None
    a = p.parse_args(["--collision-free", "--max-draws", "50"])
    assert a.collision_free and a.max_draws == 50
    assert a.posture == "drawn" and not a.closing_check
    assert p.parse_args(["--posture", "fixed"]).posture == "fixed"
    a = p.parse_args(["--collision-free", "--closing-check", "--centre"])
    assert a.closing_check and a.centre and not p.parse_args([]).centre
    assert p.parse_args([]).variants is None
    assert p.parse_args(["--collision-free", "--rank"]).rank and not p.parse_args([]).rank
    assert (p.parse_args(["--collision-free", "--grip-check"]).grip_check
            and not p.parse_args([]).grip_check)
    assert p.parse_args(["--grip-check", "--grip-margin", "10"]).grip_margin == 10.0
    assert p.parse_args([]).grip_margin == 0.0
    assert p.parse_args(["--grip-check", "--grip-squeeze", "0.05"]).grip_squeeze == 0.05
    assert p.parse_args([]).grip_squeeze is None  # the benchmark's default: MIN_SQUEEZE
    assert p.parse_args([]).axes == "object" and p.parse_args(["--axes", "sorted"]).axes == "sorted"
    with pytest.raises(SystemExit):
        p.parse_args(["--axes", "pca"])
    assert p.parse_args(["--variants", "factorised", "joint"]).variants == ["factorised", "joint"]
    with pytest.raises(SystemExit):
        p.parse_args(["--variants", "cvae"])


def test_the_benchmark_executes_the_drawn_preshape_or_the_fixed_one():
    from graspmatch.bench.sampler import _JudgeJob, run_sampler_benchmark

    hand = load_hand("allegro")
    q, _ = hand.sample_postures("tripod", 3, 1)
    q = q + 0.5 * hand.posture_spread("tripod")  # partly beyond the box: executed cut to it
    pre, closed = _JudgeJob("allegro", "static", 0, posture="drawn")._executed("tripod", q)
    want = hand.executed_postures("tripod", q)
    np.testing.assert_array_equal(pre, want[0])
    np.testing.assert_array_equal(closed, want[1])
    assert not np.allclose(pre, hand.preshape("tripod"))
    pre, closed = _JudgeJob("allegro", "static", 0, posture="fixed")._executed("tripod", q)
    np.testing.assert_array_equal(pre, np.tile(hand.preshape("tripod"), (3, 1)))
    np.testing.assert_array_equal(closed, np.tile(hand.closed("tripod"), (3, 1)))
    with pytest.raises(InputError, match="posture"):
        run_sampler_benchmark(["watering-can"], "franka", 2, 0, posture="open", progress=False)
    for flag in ("closing_check", "centre", "rank"):
        with pytest.raises(InputError, match="collision_free"):
            run_sampler_benchmark(["watering-can"], "franka", 2, 0, progress=False,
                                  **{flag: True})


def test_feasible_summary_splits_the_cells_by_whether_the_heuristic_found_a_grasp():
    from graspmatch.bench.sampler import feasible_summary

    def cell(k, n):
        return dict(success=k, n=n, rate=k / n)

    by_object = {"a": {"t1": cell(3, 4), "t2": cell(1, 4)}, "b": {"t1": cell(2, 4),
                                                                    "t2": cell(0, 4)}}
    summary = dict(by_object=by_object, by_grasp_type={"t1": cell(5, 8), "t2": cell(1, 8)},
                   overall=cell(6, 16))
    result = dict(grasp_types=["t1", "t2"], seen={"factorised": summary},
                  train_grasps={"a": {"t1": 5, "t2": 2}, "b": {"t1": 3, "t2": 0}})
    f = feasible_summary(result)["seen"]["factorised"]
    assert f["feasible"] == cell(6, 12) and f["infeasible"] == dict(success=0, n=4, rate=0.0)
    assert f["by_grasp_type"]["t2"] == cell(1, 4)  # b cannot be grasped by t2
    assert f["mean_all"] == pytest.approx((5 / 8 + 1 / 8) / 2)
    assert f["mean_feasible"] == pytest.approx((5 / 8 + 1 / 4) / 2)
    assert "held_out" not in feasible_summary(result)

import json

import numba
import numpy as np
import pytest

import naive
from graspmatch.cli import main
from graspmatch.core.alignment import (AlignConfig, PreparedAlignScene, _box_arrays,
                                       _keep_arrays, _scoring_index, _suppress,
                                       _top_proposals, align, clear_scene_cache, prepare_scene,
                                       view_image)
from graspmatch.core.levels import SceneLevel
from graspmatch.core.surface import SurfaceDistribution
from graspmatch.exceptions import InputError
from graspmatch.native import search
from graspmatch.obb import OrientedBox, obb_intersects
from graspmatch.poses import random_transforms, rotation_angle
from graspmatch.sim import synthetic


# ----------------------------------------------------------- synthetic data
object_mesh = synthetic.asymmetric_mesh
raycast = synthetic.raycast_view
make_case = synthetic.one_sided_case
random_object_pose = synthetic.random_object_pose


def add_error(template, T_a, T_b):
    """Mean displacement (metres) of the template points between two poses."""
    return synthetic.add_error(template.positions, T_a, T_b)


# --------------------------------------------------------------- kernels
def test_pair_proposals_match_naive_twin(rng):
    tp = rng.normal(0, 0.05, (50, 3))
    tn = rng.normal(size=(50, 3))
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    sp = rng.normal(0, 0.2, (80, 3))
    sn = rng.normal(size=(80, 3))
    sn /= np.linalg.norm(sn, axis=1, keepdims=True)
    P = 200
    ti = rng.integers(50, size=P)
    sj = rng.integers(80, size=P)
    flip = np.where(rng.random(P) < 0.5, -1.0, 1.0)
    spin = rng.uniform(0, 2 * np.pi, P)
    got = np.empty((P, 4, 4))
    search.pair_proposals(tp, tn, sp, sn, ti, sj, flip, spin, got)
    want = naive.pair_proposals(tp, tn, sp, sn, ti, sj, flip, spin)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the template point lands on the scene point, its (flipped) normal on the scene normal
    moved = np.einsum("pij,pj->pi", got[:, :3, :3], tp[ti]) + got[:, :3, 3]
    np.testing.assert_allclose(moved, sp[sj], atol=1e-12)
    turned = np.einsum("pij,pj->pi", got[:, :3, :3], flip[:, None] * tn[ti])
    np.testing.assert_allclose(turned, sn[sj], atol=1e-12)


def test_two_point_proposals_put_both_points_in_place(rng):
    tp = rng.normal(0, 0.05, (60, 3))
    tn = rng.normal(size=(60, 3))
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    G = random_transforms(1, rng, 0.3)[0]
    sp = tp @ G[:3, :3].T + G[:3, 3]
    sn = -(tn @ G[:3, :3].T)  # axial normals: the sign must not matter
    a = rng.integers(60, size=100)
    b = (a + 1 + rng.integers(59, size=100)) % 60
    out = np.empty((100, 4, 4))
    ok = np.empty(100, dtype=bool)
    search.pair2_proposals(tp, tn, sp, sn, a, b, a, b, out, ok)
    assert ok.sum() > 80
    np.testing.assert_allclose(out[ok], np.broadcast_to(G, (ok.sum(), 4, 4)), atol=1e-9)


def test_crop_merge_equals_voxel_downsample(rng):
    """The levels' compiled voxel merge (no crop) against SurfaceDistribution's."""
    p = rng.uniform(-0.1, 0.1, (3000, 3))
    n = rng.normal(size=(3000, 3))
    d = SurfaceDistribution(p, n, rng.uniform(0.5, 2, 3000), h=0.01)
    a = d.voxel_downsample(0.013)
    inf = np.full(3, np.inf)
    b = d.replace(**dict(zip(("positions", "orientations", "weights"), search.crop_merge(
        d.positions, d.orientations, d.weights, 0.013, -inf, inf, True))))
    ia, ib = np.lexsort(a.positions.T), np.lexsort(b.positions.T)
    np.testing.assert_allclose(a.positions[ia], b.positions[ib], atol=1e-12)
    np.testing.assert_allclose(a.weights[ia], b.weights[ib], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(a.orientations[ia] * b.orientations[ib], 1)), 1.0,
                               atol=1e-9)


def _cloud(rng, n=400, kind="s2p", position_kernel="triangle", h=0.012):
    p = rng.uniform(-0.1, 0.1, (n, 3))
    nrm = rng.normal(size=(n, 3))
    return SurfaceDistribution(p, nrm, rng.uniform(0.5, 2.0, n), kind=kind, h=h,
                               position_kernel=position_kernel)


def _level(dist, part=None, margin=0.0, mode=0, cell_factor=1.0, voxel_factor=0.0):
    return SceneLevel(dist, dist.h, dist.sigma, voxel_factor, 1e-3, part, margin, mode, cell_factor)


def _queries(rng, dist, n=300):
    q = dist.positions[rng.integers(len(dist), size=n)] + rng.normal(0, dist.h, (n, 3))
    o = rng.normal(size=(n, 3))
    return q, o / np.linalg.norm(o, axis=1, keepdims=True)


@pytest.mark.parametrize("kind,position_kernel,mode", [
    ("s2p", "triangle", "sum"), ("s2p", "triangle", "max"), ("s2", "triangle", "sum"),
    ("s2p", "gaussian", "sum"), ("s2", "gaussian", "max")])
@pytest.mark.parametrize("cell_factor", [0.4, 1.0, 2.5])
def test_search_index_density_matches_naive_twin(rng, kind, position_kernel, mode, cell_factor):
    d = _cloud(rng, kind=kind, position_kernel=position_kernel)
    m = {"sum": 0, "max": 1}[mode]
    lev = _level(d, mode=m, cell_factor=cell_factor)
    q, o = _queries(rng, d)
    q[:20] += 0.5  # outside every kernel's support (and the grid)
    got = np.empty(len(q))
    search.evaluate(lev.index, q, o, m, got)
    want = naive.density(d.positions, d.orientations, d.weights, d.h, d.sigma, kind,
                         position_kernel, q, o, mode)
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-300)
    assert np.all(got[:20] == 0) and np.count_nonzero(got[20:]) > 200


def test_cell_bounds_bound_the_density_whatever_the_normal(rng):
    d = _cloud(rng, n=600)
    si = _level(d, cell_factor=1.0).index
    q, o = _queries(rng, d, 2000)
    cells = np.floor(q / si.cell).astype(np.int64) - si.offset
    ok = np.all((cells >= 0) & (cells < si.dims), axis=1)
    q, o, cells = q[ok], o[ok], cells[ok]
    c = (cells[:, 0] * si.dims[1] + cells[:, 1]) * si.dims[2] + cells[:, 2]
    for m in (0, 1):
        si = _level(d, mode=m, cell_factor=1.0).index
        got = np.empty(len(q))
        search.evaluate(si, q, o, m, got)
        assert np.all(got <= si.bound[c])
    # where every normal agrees, the bound is the position kernels at the cell's nearest
    # point: within a small factor of the density itself
    flat = d.replace(orientations=np.tile([0.0, 0.0, 1.0], (len(d), 1)))
    si = _level(flat, cell_factor=1.0).index
    got = np.empty(len(q))
    search.evaluate(si, q, np.tile([0.0, 0.0, 1.0], (len(q), 1)), 0, got)
    reached = si.bound[c] > 0
    ratio = got[reached] / si.bound[c][reached]
    assert reached.mean() > 0.9 and np.all(ratio <= 1.0) and np.median(ratio) > 0.2


def test_part_level_equals_the_whole_scene_around_the_part(rng):
    """Cropping the scene to whole voxels around the part changes no density there."""
    d = _cloud(rng, n=3000, h=0.008)
    part = OrientedBox(np.array([0.02, -0.01, 0.0]), random_transforms(1, rng)[0][:3, :3],
                       np.array([0.05, 0.03, 0.04]))
    margin = 0.03
    whole = _level(d, voxel_factor=0.7)
    near = _level(d, part, margin, voxel_factor=0.7)
    assert len(near.positions) < len(whole.positions)
    corners = part.corners()
    q = rng.uniform(corners.min(0) - margin, corners.max(0) + margin, (2000, 3))
    o = rng.normal(size=(2000, 3))
    o /= np.linalg.norm(o, axis=1, keepdims=True)
    a, b = np.empty(len(q)), np.empty(len(q))
    search.evaluate(whole.index, q, o, 0, a)
    search.evaluate(near.index, q, o, 0, b)
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-300)
    assert np.count_nonzero(a) > 100
    # a wider region holds the same densities inside the narrower one, bit for bit
    wider = _level(d, part, 2 * margin, voxel_factor=0.7)
    c = np.empty(len(q))
    search.evaluate(wider.index, q, o, 0, c)
    np.testing.assert_array_equal(c, b)
    # the merged kernels inside the part are the same ones
    a_in = whole.positions[part.contains(whole.positions)]
    b_in = near.positions[near.inside]
    np.testing.assert_allclose(b_in[np.lexsort(b_in.T)], a_in[np.lexsort(a_in.T)], atol=1e-15)


def _mh_schedule(rng, C, S):
    """Random draws and an annealing schedule for C chains of S MH steps."""
    return (rng.standard_normal((C, S, 6)), np.log(rng.random((C, S))),
            np.linspace(0.01, 0.002, S), np.linspace(0.2, 0.02, S), np.linspace(0.05, 0.001, S))


@pytest.mark.parametrize("use_part", [False, True])
def test_refine_chains_match_naive_twin_early_rejection_is_exact(rng, use_part):
    d = _cloud(rng, n=500, h=0.015)
    lev = _level(d)
    C, S, M = 6, 25, 24
    tp = rng.uniform(-0.03, 0.03, (M, 3))
    tn = rng.normal(size=(M, 3))
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    T0 = random_transforms(C, rng, 0.03)
    pivot = tp.mean(0)
    noise, log_u, step_t, step_r, temp = _mh_schedule(rng, C, S)
    norm = 0.5 * float(np.mean(d.evaluate(d.positions, d.orientations)))
    box_t = OrientedBox.from_points(tp)
    part = OrientedBox(np.zeros(3), np.eye(3), np.array([0.08, 0.08, 0.08]))
    bt, bp = _box_arrays(box_t), _box_arrays(part)
    T_best = np.empty((C, 4, 4))
    best = np.empty(C)
    acc = np.zeros(C, dtype=np.int64)
    early = np.zeros(C, dtype=np.int64)
    search.refine_chains(lev.index, T0, np.full(C, -1.0), tp, tn, pivot, noise, log_u, step_t,
                         step_r, temp, norm, 0, use_part, *bt, *bp, T_best, best, acc, early)
    box_test = (lambda T: bool(obb_intersects(box_t, T[None], part)[0])) if use_part else None
    args = (d.positions, d.orientations, d.weights, d.h, d.sigma, d.kind, d.position_kernel)
    T_n, best_n, acc_n = naive.refine_chains(args, T0, tp, tn, pivot, noise, log_u, step_t,
                                             step_r, temp, norm, d.kind, box_test=box_test)
    np.testing.assert_array_equal(acc, acc_n)
    np.testing.assert_allclose(best, best_n, rtol=1e-9)
    np.testing.assert_allclose(T_best, T_n, atol=1e-9)
    assert acc.sum() > 0
    if use_part:  # every accepted pose keeps the template's box on the part's box
        assert obb_intersects(box_t, T_best, part).all()
    else:  # some moves were cut short by the cell bounds
        assert early.sum() > 0


def test_keep_above_plane_matches_naive_twin(rng):
    """A pose that puts any keep point below the plane is never proposed nor accepted."""
    d = _cloud(rng, n=500, h=0.015)
    lev = _level(d)
    pts = rng.uniform(-0.05, 0.05, (40, 3))
    keep = _keep_arrays((pts, [0.3, -0.2, 1.0], 0.02))
    assert np.isclose(np.linalg.norm(keep[1][:3]), 1.0)
    idx = lev.index._replace(keep_points=keep[0], keep_plane=keep[1])
    T = random_transforms(400, rng, 0.05)
    want = np.array([naive.keeps_above(keep[0], keep[1], A) for A in T])
    got = np.array([search.keeps_above(idx, A) for A in T])
    np.testing.assert_array_equal(got, want)
    assert 50 < want.sum() < 350
    box = OrientedBox(np.zeros(3), np.eye(3), np.ones(3))
    bt = bp = _box_arrays(box)
    ub = np.empty(len(T))
    sp = np.ascontiguousarray(d.positions[:16])
    search.bound_poses(idx, T, sp, 0, False, *bt, *bp, ub)
    np.testing.assert_array_equal(ub >= 0, want)
    # MH chains: the same moves as the naive twin told the plane as its constraint
    C, S, M = 6, 25, 24
    tp = rng.uniform(-0.03, 0.03, (M, 3))
    tn = rng.normal(size=(M, 3))
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    T0 = T[want][:C]
    pivot = tp.mean(0)
    noise, log_u, step_t, step_r, temp = _mh_schedule(rng, C, S)
    norm = 0.5 * float(np.mean(d.evaluate(d.positions, d.orientations)))
    T_best = np.empty((C, 4, 4))
    best = np.empty(C)
    acc = np.zeros(C, dtype=np.int64)
    early = np.zeros(C, dtype=np.int64)
    search.refine_chains(idx, np.ascontiguousarray(T0), np.full(C, -1.0), tp, tn, pivot, noise,
                         log_u, step_t, step_r, temp, norm, 0, False, *bt, *bp, T_best, best,
                         acc, early)
    args = (d.positions, d.orientations, d.weights, d.h, d.sigma, d.kind, d.position_kernel)
    T_n, best_n, acc_n = naive.refine_chains(
        args, T0, tp, tn, pivot, noise, log_u, step_t, step_r, temp, norm, d.kind,
        box_test=lambda A: naive.keeps_above(keep[0], keep[1], A))
    np.testing.assert_array_equal(acc, acc_n)
    np.testing.assert_allclose(T_best, T_n, atol=1e-9)
    assert acc.sum() > 0 and all(naive.keeps_above(keep[0], keep[1], A) for A in T_best)


def test_top_proposals_are_the_exact_top_k(rng):
    d = _cloud(rng, n=800, h=0.01)
    lev = _level(d)
    P, M, K = 600, 20, 50
    T = random_transforms(P, rng, 0.05)
    sp = rng.uniform(-0.04, 0.04, (M, 3))
    so = rng.normal(size=(M, 3))
    so /= np.linalg.norm(so, axis=1, keepdims=True)
    ub = np.empty(P)
    z = np.zeros(3)
    search.bound_poses(lev.index, T, sp, 0, False, z, np.eye(3), z, z, np.eye(3), z, ub)
    full = np.empty(P)
    search.score_poses(lev.index, T, sp, so, np.ones(M), 0, full)
    assert np.all(full <= ub)
    alive = np.arange(P)
    top, scores, n_skipped = _top_proposals(lev.index, T, ub, alive, sp, so, 0, K, 2.0)
    np.testing.assert_allclose(scores, np.sort(full)[::-1][:K], rtol=1e-12)
    np.testing.assert_allclose(full[top], scores, rtol=1e-12)
    assert n_skipped > 0  # the bound saved some evaluations


def test_pair_features_match_naive_twin(rng):
    p = rng.normal(0, 0.05, (100, 3))
    n = rng.normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a, b = rng.integers(100, size=500), rng.integers(100, size=500)
    keys, dist = np.empty(500, dtype=np.int64), np.empty(500)
    search.pair_features(p, n, a, b, 0.01, 5, keys, dist)
    k2, d2 = naive.pair_features(p, n, a, b, 0.01, 5)
    np.testing.assert_array_equal(keys, k2)
    np.testing.assert_allclose(dist, d2, rtol=1e-12)


def test_non_maximum_suppression_matches_naive_twin(rng):
    from scipy.spatial.transform import Rotation

    base = random_transforms(10, rng, 0.05)
    near = np.tile(np.eye(4), (30, 1, 1))
    near[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.15, (30, 3))).as_matrix()
    near[:, :3, 3] = rng.normal(0, 0.004, (30, 3))
    T = np.concatenate([base, base[np.arange(30) % 10] @ near])
    pivot = np.array([0.01, 0.0, 0.02])
    for k in (3, 8, 40):
        got = _suppress(T, pivot, 0.01, 0.3, k)
        np.testing.assert_array_equal(got, naive.suppress(T, pivot, 0.01, 0.3, k))
    assert len(_suppress(T, pivot, 0.01, 0.3, 40)) < len(T)


# ------------------------------------------------------------ free space
def _one_view(rng):
    T = random_object_pose(rng)
    return make_case(rng, T)[1]


def test_view_image_marks_what_the_sensor_saw_through(rng):
    scene = _one_view(rng)
    prep = PreparedAlignScene(scene)
    view = prep.view
    assert view is not None and prep.view_problem == ""
    eye = scene.viewpoint
    p = scene.positions[::5]
    ray = (p - eye) / np.linalg.norm(p - eye, axis=1, keepdims=True)

    def free(x):
        return naive.in_free_space(view, 0.005, x)

    assert free(eye + 0.5 * (p - eye)).mean() > 0.95  # between the sensor and a seen surface
    assert free(p).mean() < 0.03  # on it
    assert not free(p + 0.03 * ray).any()  # behind it: hidden, not free
    # beside the object, where the sensor saw nothing: free
    empty = np.argwhere(view.range >= 1e8)
    assert len(empty) > 20
    uv = view.lo + (empty + 0.5) / view.inv_bin
    d = np.column_stack([uv, np.ones(len(uv))]) @ view.rot  # view frame to scene frame
    beside = eye + 0.5 * d / np.linalg.norm(d, axis=1, keepdims=True)
    assert free(beside).all()
    # outside the image, or behind the sensor: unknown, not free
    assert not free(np.array([eye - (p[0] - eye), eye + 5.0 * np.cross(ray[0], [0, 0, 1.0])])).any()
    # grown by 8 mm, what the sensor saw covers the empty bins within 8 mm, not beyond
    from scipy.ndimage import distance_transform_edt

    radius = 0.008
    grown = view.grown(radius)
    assert view.grown(0.0) is view and np.all(grown.range <= view.range)
    rb = radius / view.bin_metres
    assert 1.0 < rb < 4.0
    dist = distance_transform_edt(view.range >= 1e8)[empty[:, 0], empty[:, 1]]
    seen = grown.range[empty[:, 0], empty[:, 1]]
    at = np.where(seen < 1e8, seen, 0.6)  # as far as the surface seen within the radius
    still = naive.in_free_space(grown, 0.005, eye + at[:, None] * (beside - eye) / 0.5)
    near, far = dist < rb - 0.01, dist > rb + 0.01
    assert near.sum() > 10 and far.sum() > 10
    assert not still[near].any() and still[far].all()


def test_free_space_kernels_match_naive_twin(rng):
    scene = _one_view(rng)
    prep = PreparedAlignScene(scene)
    lev = SceneLevel(scene, 0.008, 0.4, 1.0, prep.spacing, None, 0.0, 0, 1.0, prep.view)
    cfg = AlignConfig()
    idx = _scoring_index(lev, cfg)
    assert idx.view_margin == pytest.approx(0.008) and idx.view_penalty == pytest.approx(lev.norm)
    assert lev.index.view_penalty == 0.0  # the kept level stays without a cost
    view = prep.view.grown(idx.view_margin)  # the margin applies across the rays too
    np.testing.assert_array_equal(idx.view_range, view.range)
    assert _scoring_index(lev, cfg).view_range is idx.view_range  # kept per level
    c = scene.positions.mean(0)
    T = random_transforms(40, rng, 0.05)
    T[:, :3, 3] += c
    away = (c - scene.viewpoint) / np.linalg.norm(c - scene.viewpoint)
    T[:10, :3, 3] = scene.viewpoint - 0.3 * away  # behind the sensor: unknown, never free
    M = 60
    tp = rng.normal(0, 0.03, (M, 3))
    tn = rng.normal(size=(M, 3))
    tn /= np.linalg.norm(tn, axis=1, keepdims=True)
    w = rng.uniform(0.5, 1.5, M)
    frac = np.empty(len(T))
    search.free_space_fraction(idx, T, tp, w, frac)
    moved = [tp @ A[:3, :3].T + A[:3, 3] for A in T]
    want = np.array([w[naive.in_free_space(view, idx.view_margin, x)].sum() for x in moved])
    np.testing.assert_allclose(frac, want, rtol=1e-12, atol=1e-15)
    assert np.all(want[:10] == 0) and np.count_nonzero(want[10:]) > 20
    got = np.empty(len(T))
    search.score_poses(idx, T, tp, tn, w, 0, got)
    plain = np.empty(len(T))
    search.score_poses(lev.index, T, tp, tn, w, 0, plain)
    dens = np.array([w @ naive.density(lev.positions, lev.normals, lev.weights, lev.h, 0.4,
                                       scene.kind, "triangle", x, tn @ A[:3, :3].T)
                     for x, A in zip(moved, T)])
    np.testing.assert_allclose(plain, dens, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(got, dens - idx.view_penalty * want, rtol=1e-8, atol=1e-12)


def test_refine_chains_with_free_space_match_naive_twin(rng):
    T_true = random_object_pose(rng)
    template, scene = make_case(rng, T_true)
    prep = PreparedAlignScene(scene)
    lev = SceneLevel(scene, 0.009, 0.4, 1.0, prep.spacing, None, 0.0, 0, 1.0, prep.view)
    idx = _scoring_index(lev, AlignConfig())
    C, S, M = 5, 20, 30
    sel = rng.choice(len(template), M, replace=False)
    tp, tn = template.positions[sel], template.orientations[sel]
    T0 = np.array([T_true @ D for D in random_transforms(C, rng, 0.03)])
    pivot = tp.mean(0)
    noise, log_u, step_t, step_r, temp = _mh_schedule(rng, C, S)
    box = OrientedBox(np.zeros(3), np.eye(3), np.ones(3))
    bt = bp = _box_arrays(box)
    T_best = np.empty((C, 4, 4))
    best = np.empty(C)
    acc = np.zeros(C, dtype=np.int64)
    early = np.zeros(C, dtype=np.int64)
    search.refine_chains(idx, np.ascontiguousarray(T0), np.full(C, -1.0), tp, tn, pivot, noise,
                         log_u, step_t, step_r, temp, lev.norm, 0, False, *bt, *bp, T_best,
                         best, acc, early)
    args = (lev.positions, lev.normals, lev.weights, lev.h, 0.4, scene.kind, "triangle")
    T_n, best_n, acc_n = naive.refine_chains(
        args, T0, tp, tn, pivot, noise, log_u, step_t, step_r, temp, lev.norm, scene.kind,
        free=lambda x: naive.in_free_space(prep.view.grown(idx.view_margin), idx.view_margin, x),
        penalty=1.0)
    np.testing.assert_array_equal(acc, acc_n)
    np.testing.assert_allclose(best, best_n, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(T_best, T_n, atol=1e-9)
    assert acc.sum() > 0 and early.sum() > 0


def test_moving_the_view_moves_its_free_space(rng):
    scene = _one_view(rng)
    G = random_transforms(1, rng, 1.0)[0]
    a = PreparedAlignScene(scene).view
    b = PreparedAlignScene(scene.transform(G)).view
    np.testing.assert_allclose(b.eye, G[:3, :3] @ scene.viewpoint + G[:3, 3], atol=1e-12)
    x = scene.positions.mean(0) + rng.normal(0, 0.08, (3000, 3))
    fa = naive.in_free_space(a, 0.005, x)
    fb = naive.in_free_space(b, 0.005, x @ G[:3, :3].T + G[:3, 3])
    assert fa.mean() > 0.2 and np.mean(fa == fb) > 0.99


def test_a_viewpoint_that_does_not_fit_turns_free_space_off(tmp_path, capsys):
    """A whole sampled mesh is no depth view: half of it hides behind the other half."""
    mesh = object_mesh()
    whole = SurfaceDistribution.from_mesh(mesh, n_points=4000, seed=2)
    seen = whole.replace(viewpoint=np.array([0.35, -0.25, 0.4]))
    template = SurfaceDistribution.from_mesh(mesh, n_points=600, seed=3)
    with pytest.warns(UserWarning, match="behind others seen along the same rays"):
        prep = PreparedAlignScene(seen)
    assert prep.view is None
    res = align(template, prep, seed=0)
    assert "behind others" in res.free_space_off and not res.free_space.any()
    assert view_image(whole.positions, whole.positions.mean(0), prep.spacing)[0] is None
    # the command line says so on stderr, one line, and in the JSON
    np.savetxt(tmp_path / "whole.xyz", np.column_stack([whole.positions, whole.orientations]))
    np.savetxt(tmp_path / "model.xyz", np.column_stack([template.positions, template.orientations]))
    rc = main(["align", str(tmp_path / "model.xyz"), str(tmp_path / "whole.xyz"), "--seed", "0",
               "--viewpoint", "0.35", "-0.25", "0.4", "--json"])
    cap = capsys.readouterr()
    assert rc == 0 and cap.err.startswith("graspmatch: warning: The scene's viewpoint does not fit")
    assert "behind others" in json.loads(cap.out)["free_space_off"]


# ----------------------------------------------------------- the search
@pytest.fixture(scope="module")
def synthetic_cases():
    return synthetic.cases(20, seed=7)


def test_synthetic_one_sided_views_at_least_95_percent(synthetic_cases):
    """The issue's requirement: 95% of one-sided noisy views of a mesh at random poses.

    Measured with free space: 100 of 100 (these 20 cases x 5 seeds) and 100 of 100
    on 50 other cases x 2 seeds; without it 83 and 80 (docs/alignment.md).
    """
    ok = 0
    for k, (T_true, template, scene) in enumerate(synthetic_cases):
        res = align(template, scene, seed=k)
        assert len(res) == 1 and res.reason == "" and res.free_space_off == ""
        ok += add_error(template, res.best, T_true) < 0.01
    assert ok >= 19, f"{ok} of 20 synthetic alignments within 10 mm"


def test_free_space_rejects_the_flipped_placement(synthetic_cases):
    """Case 2's view fits the template turned over as well as the truth (the
    correlation alone prefers it); that pose puts the template where the sensor
    saw nothing, and free space ranks the truth first."""
    T_true, template, scene = synthetic_cases[2]
    off = align(template, scene, seed=0, config=AlignConfig(free_space=0.0))
    assert off.free_space_off == "AlignConfig.free_space is 0" and off.free_space[0] == 0.0
    assert add_error(template, off.best, T_true) > 0.05
    on = align(template, scene, seed=0)
    assert add_error(template, on.best, T_true) < 0.01

    lev = prepare_scene(scene).level(on.h, 0.4, 1.0)
    idx = _scoring_index(lev, AlignConfig())
    free = np.empty(2)
    search.free_space_fraction(idx, np.stack([off.best, on.best]), template.positions,
                               template.weights, free)
    assert free[0] > 0.04 and free[1] < 0.01  # the flipped pose: 6.7%, the truth: 0
    assert on.free_space[0] == pytest.approx(free[1], abs=0.005)


def test_same_seed_same_answer_whatever_the_threads(synthetic_cases):
    T_true, template, scene = synthetic_cases[0]
    a = align(template, scene, seed=3, n_results=3)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        b = align(template, scene, seed=3, n_results=3)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(a.T_scene_template, b.T_scene_template)
    np.testing.assert_array_equal(a.scores, b.scores)
    c = align(template, scene, seed=4, n_results=3)
    assert not np.array_equal(a.T_scene_template, c.T_scene_template)


def test_moving_the_scene_moves_the_answer(synthetic_cases, rng):
    T_true, template, scene = synthetic_cases[1]
    G = random_transforms(1, rng, 1.0)[0]
    a = align(template, scene, seed=5)
    b = align(template, scene.transform(G), seed=5)
    assert add_error(template, a.best, T_true) < 0.01
    assert add_error(template, b.best, G @ T_true) < 0.01
    assert add_error(template, G @ a.best, b.best) < 0.01


@pytest.mark.parametrize("with_part", [False, True])
def test_a_prepared_scene_gives_the_same_answer_as_a_fresh_one(synthetic_cases, rng, with_part):
    T_true, template, scene = synthetic_cases[4]
    part = (OrientedBox(T_true[:3, 3], np.eye(3), np.array([0.12, 0.12, 0.12])) if with_part
            else None)
    clear_scene_cache()
    a = align(template, scene, part=part, seed=2, n_results=2)  # prepares and keeps the scene
    kept = prepare_scene(scene)
    assert prepare_scene(scene) is kept and isinstance(kept, PreparedAlignScene)
    other = template.subset(np.arange(0, len(template), 2))
    align(other, scene, part=part, seed=3)  # another template on the kept scene
    b = align(template, scene, part=part, seed=2, n_results=2)
    c = align(template, PreparedAlignScene(scene), part=part, seed=2, n_results=2)
    for r in (b, c):
        np.testing.assert_array_equal(r.T_scene_template, a.T_scene_template)
        np.testing.assert_array_equal(r.scores, a.scores)
    assert b.seconds["prepare"] < a.seconds["prepare"] or b.seconds["prepare"] < 0.005
    moved = scene.transform(random_transforms(1, rng, 0.1)[0])
    assert prepare_scene(moved) is not kept


def test_results_are_distinct_sorted_and_normalised(synthetic_cases):
    T_true, template, scene = synthetic_cases[2]
    cfg = AlignConfig()
    res = align(template, scene, seed=0, n_results=4, config=cfg)
    assert 2 <= len(res) <= 4
    assert np.all(np.diff(res.scores) <= 0)
    np.testing.assert_allclose(res.scores * res.normaliser, res.raw_scores)
    assert res.free_space.shape == res.scores.shape and res.free_space_off == ""
    assert np.all((res.free_space >= 0) & (res.free_space < 0.2))
    diag = np.linalg.norm(np.ptp(template.positions, axis=0))
    T = res.T_scene_template
    c = T[:, :3, :3] @ template.positions.mean(0) + T[:, :3, 3]
    for i in range(len(res)):
        for j in range(i):
            far = np.linalg.norm(c[i] - c[j]) >= cfg.nms_translation * diag
            turned = rotation_angle(res.T_scene_template[i, :3, :3],
                                    res.T_scene_template[j, :3, :3]) >= cfg.nms_rotation
            assert far or turned
    assert res.seconds["total"] > 0 and res.n_proposals == cfg.n_proposals


def test_template_against_itself_scores_about_one():
    mesh = object_mesh()
    dense = SurfaceDistribution.from_mesh(mesh, n_points=4000, seed=2)
    template = SurfaceDistribution.from_mesh(mesh, n_points=600, seed=3)
    res = align(template, dense, seed=0)
    assert add_error(template, res.best, np.eye(4)) < 0.005
    assert 0.8 < res.scores[0] < 1.2


def test_keep_above_keeps_every_pose_above_the_plane(synthetic_cases):
    """A table under the true pose that cuts through the object: the answer stays above it."""
    T_true, template, scene = synthetic_cases[0]
    z = (template.positions @ T_true[:3, :3].T + T_true[:3, 3])[:, 2]
    cut = float(np.quantile(z, 0.5))  # half the object would sink below
    res = align(template, scene, seed=1, n_results=4, keep_above=(template.positions,
                                                                 [0, 0, 1.0], -cut))
    assert len(res) >= 1 and res.n_constraint_rejected > 0
    for T in res.T_scene_template:
        assert (template.positions @ T[:3, :3].T + T[:3, 3])[:, 2].min() >= cut - 1e-9
    assert add_error(template, res.best, T_true) > 0.005  # the truth is out of bounds


def test_part_box_selects_the_second_copy(rng):
    mesh = object_mesh()
    T1 = np.eye(4)
    T2 = np.eye(4)
    T2[:3, 3] = (0.0, 0.25, 0.0)
    copies = []
    for T in (T1, T2):
        m = mesh.copy()
        m.apply_transform(T)
        copies.append(m)
    eye = (0.4, 0.1, 0.4)
    pts = raycast(copies, eye=eye, n_px=140, rng=rng, center=(0.0, 0.125, 0.0), fov=45.0)
    scene = SurfaceDistribution.from_arrays(pts, viewpoint=eye)
    template = SurfaceDistribution.from_mesh(mesh, n_points=600, seed=1)
    part = OrientedBox(np.array([0.0, 0.25, 0.0]), np.eye(3), np.array([0.1, 0.1, 0.1]))
    res = align(template, scene, part=part, seed=0, n_results=3)
    assert len(res) >= 1
    box_t = OrientedBox.from_points(template.positions, AlignConfig().obb_method)
    assert obb_intersects(box_t, res.T_scene_template, part).all()
    assert add_error(template, res.best, T2) < 0.01


# ------------------------------------------------------------- bad input
def test_bad_inputs(rng):
    template = SurfaceDistribution(rng.normal(0, 0.05, (200, 3)), rng.normal(size=(200, 3)))
    scene = SurfaceDistribution(rng.normal(0, 0.2, (2000, 3)), rng.normal(size=(2000, 3)))
    with pytest.raises(InputError, match="at least 10"):
        align(template.subset(np.arange(5)), scene)
    with pytest.raises(InputError, match="units"):
        align(template.replace(positions=template.positions * 1000), scene)  # m vs mm
    with pytest.raises(InputError, match="units"):
        align(template.replace(positions=template.positions * 1e-3), scene)
    with pytest.raises(InputError, match="kind"):
        align(template.replace(kind="s2"), scene)
    with pytest.raises(InputError, match="n_results"):
        align(template, scene, n_results=0)
    with pytest.raises(InputError, match="OrientedBox"):
        align(template, scene, part=np.eye(4))
    far = OrientedBox(np.array([5.0, 5.0, 5.0]), np.eye(3), np.array([0.1, 0.1, 0.1]))
    res = align(template, scene, part=far, seed=0)
    assert len(res) == 0 and "holds no scene point" in res.reason
    with pytest.raises(IndexError, match="holds no scene point"):
        res.best
    with pytest.raises(InputError, match="free_space"):
        align(template, scene, config=AlignConfig(free_space=-1.0))
    with pytest.raises(InputError, match="keep_above"):
        align(template, scene, keep_above=(np.zeros((3, 2)), [0, 0, 1.0], 0.0))
    with pytest.raises(InputError, match="keep_above"):
        align(template, scene, keep_above=(np.zeros((3, 3)), [0, 0, 0.0], 0.0))
    res = align(template, scene, seed=0, keep_above=(template.positions, [0, 0, 1.0], -9.0))
    assert len(res) == 0 and "above the plane" in res.reason
    with pytest.raises(InputError, match="viewpoint"):
        scene.replace(viewpoint=[0.0, 1.0])


# -------------------------------------------------------------------- CLI
def test_cli_align_json_in_millimetres(tmp_path, capsys, synthetic_cases):
    T_true, template, scene = synthetic_cases[3]
    np.savetxt(tmp_path / "scene.xyz", np.column_stack([scene.positions, scene.orientations])
               * np.r_[1000, 1000, 1000, 1, 1, 1])
    model_file = tmp_path / "model.txt"
    np.savetxt(model_file, np.column_stack([template.positions * 1000, template.orientations]))
    rc = main(["align", str(model_file), str(tmp_path / "scene.xyz"), "--units", "mm",
               "--seed", "1", "--n-results", "2", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    T = np.array(out["T_scene_model"])
    T_m = T.copy()
    T_m[:3, 3] /= 1000
    assert add_error(template, T_m, T_true) < 0.01
    assert 1 <= len(out["results"]) <= 2 and out["score"] == out["results"][0]["score"]
    assert out["seconds"] > 0
    assert out["viewpoint"] is None and out["free_space"] is None
    assert "no viewpoint" in out["free_space_off"]
    # the sensor position, in millimetres, turns free space on
    rc = main(["align", str(model_file), str(tmp_path / "scene.xyz"), "--units", "mm",
               "--seed", "1", "--viewpoint", "350", "-250", "400", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["viewpoint"] == pytest.approx([350.0, -250.0, 400.0])
    assert out["free_space_off"] == "" and 0.0 <= out["free_space"] < 0.05
    T_m = np.array(out["T_scene_model"])
    T_m[:3, 3] /= 1000
    assert add_error(template, T_m, T_true) < 0.01
    rc = main(["align", str(model_file), str(tmp_path / "scene.xyz"), "--units", "mm",
               "--seed", "1", "--viewpoint", "350", "-250", "400", "--no-free-space", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["free_space"] is None and "free_space is 0" in out["free_space_off"]
    # a part box that holds nothing: exit code 1, the reason in the JSON
    box = tmp_path / "part.json"
    OrientedBox(np.array([9.0, 9.0, 9.0]), np.eye(3), np.ones(3)).save(box, units="m")
    rc = main(["align", str(model_file), str(tmp_path / "scene.xyz"), "--units", "mm",
               "--part-obb", str(box), "--json"])
    assert rc == 1
    out = json.loads(capsys.readouterr().out)
    assert out["T_scene_model"] is None and "no scene point" in out["reason"]


# -------------------------------------------------------------- real data
def _reference(nuklei_dir, key, model_file, scene_file):
    ref = json.loads((nuklei_dir / "reference.json").read_text())[key]
    T = np.array(ref["T_scene_model"])
    T[:3, 3] *= 1e-3
    model = SurfaceDistribution.from_file(nuklei_dir / model_file, units="mm")
    scene = SurfaceDistribution.from_file(nuklei_dir / scene_file, units="mm")
    return model, scene, T


def _correct(model, T, T_ref):
    p = model.positions
    c = p.mean(0)
    _, vecs = np.linalg.eigh(np.cov((p - c).T))
    axis = vecs[:, 2]
    d = np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_ref[:3, :3] @ c + T_ref[:3, 3]))
    a = np.degrees(np.arccos(min(1.0, abs((T[:3, :3] @ axis) @ (T_ref[:3, :3] @ axis)))))
    return d, a


@pytest.mark.parametrize("key,model_file,scene_file", [
    ("bottle_in_tabletop", "bottle.xyz", "tabletop.xyz"),
    ("spray_in_spray_view", "spray.ply", "spray_view.pcd"),
])
def test_real_sensor_data(nuklei_dir, key, model_file, scene_file):
    """The issue's requirement: at least 19 of 20 seeds find Nuklei's reference pose
    (centroid within 10 mm, long axis within 10 degrees), 10 on the scene as
    recorded and 10 on the scene moved by random rigid transforms.

    Over 150 seeds the bottle failed 2 times and the spray can 1 time in 100
    (docs/alignment.md): 19 of 20 leaves room for one such failure.
    """
    model, scene, T_ref = _reference(nuklei_dir, key, model_file, scene_file)
    rng = np.random.default_rng(11)
    ok = 0
    near = 0
    for seed in range(20):
        if seed % 2:
            G = random_transforms(1, rng, 0.5)[0]
            s, Tr = scene.transform(G), G @ T_ref
        else:
            s, Tr = scene, T_ref
        res = align(model, s, seed=seed)
        d, a = _correct(model, res.best, Tr)
        ok += d < 0.010 and a < 10
        near += d < 0.030 and a < 10
    assert ok >= 19, f"{ok} of 20 within 10 mm and 10 degrees"
    assert near == 20, f"{near} of 20 within 30 mm and 10 degrees"

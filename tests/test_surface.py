import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import naive
from graspmatch.core import density as native_api
from graspmatch.core.surface import SurfaceDistribution, concentration
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.native import search
from graspmatch.native.density import position_kernel_at
from graspmatch.native.fastexp import VEXP_MIN, fast_exp, make_table, vexp
from graspmatch.poses import (invert, matrix_to_quat_wxyz, quat_multiply, quat_wxyz_to_matrix,
                              random_transforms)


def random_cloud(rng, n, kind):
    p = rng.uniform(-0.1, 0.1, (n, 3))
    o = rng.standard_normal((n, 4 if kind == "so3" else 3))
    o /= np.linalg.norm(o, axis=1, keepdims=True)
    w = rng.uniform(0.5, 2.0, n)
    return p, o, w


@pytest.mark.parametrize("kind", ["s2p", "s2", "so3"])
@pytest.mark.parametrize("position_kernel", ["triangle", "gaussian"])
@pytest.mark.parametrize("mode", ["sum", "max"])
def test_density_matches_naive(rng, kind, position_kernel, mode):
    p, o, w = random_cloud(rng, 400, kind)
    dist = SurfaceDistribution(p, o, w, kind=kind, h=0.02, sigma=0.5,
                               position_kernel=position_kernel)
    qp, qo, _ = random_cloud(rng, 300, kind)
    qp[:50] = p[:50] + 0.003 * rng.standard_normal((50, 3))  # some queries close to kernels
    got = dist.evaluate(qp, qo, mode=mode)
    want = naive.density(p, o, w, 0.02, 0.5, kind, position_kernel, qp, qo, mode)
    assert np.count_nonzero(want) > 50
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("kind", ["s2p", "s2", "so3"])
@pytest.mark.parametrize("mode", ["sum", "max"])
def test_correlation_matches_naive(rng, kind, mode):
    p, o, w = random_cloud(rng, 500, kind)
    scene = SurfaceDistribution(p, o, w, kind=kind, h=0.015, sigma=0.6)
    tp, to, _ = random_cloud(rng, 60, kind)
    template = SurfaceDistribution(tp, to, kind=kind, h=0.015, sigma=0.6)
    T = random_transforms(25, rng, translation_scale=0.02)
    got = scene.correlate(template, T, n_samples=1000, mode=mode)  # >= N: every point once
    want = naive.correlate((p, o, w, 0.015, 0.6, kind, "triangle"), T, template.positions,
                           template.orientations, kind, mode)
    assert np.count_nonzero(want) > 5
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)


def test_correlation_peaks_at_true_pose(rng):
    p, o, _ = random_cloud(rng, 2000, "s2p")
    scene = SurfaceDistribution(p, o, kind="s2p", h=0.01)
    T_true = random_transforms(1, rng, 0.05)[0]

    template = scene.subset(np.arange(300)).transform(invert(T_true))
    near = np.repeat(T_true[None], 20, axis=0)
    near[1:, :3, 3] += rng.normal(0, 0.01, (19, 3))
    s = scene.correlate(template, near, n_samples=300, seed=0)
    assert np.argmax(s) == 0


def test_grid_far_from_origin_and_spread(rng):
    # huge coordinates and a cloud spanning many cells exercise the hash table
    p, o, w = random_cloud(rng, 300, "s2p")
    p = p * 50 + 1e4
    dist = SurfaceDistribution(p, o, w, h=0.5)
    got = dist.evaluate(p[:100], o[:100])
    want = naive.density(p, o, w, 0.5, 0.4, "s2p", "triangle", p[:100], o[:100])
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_golden_nuklei_density(nuklei_dir):
    """Nuklei's kde_evaluate on SE(3) points: h = 40 mm, sigma = 0.4 rad."""
    p1, q1 = naive.read_golden_points(nuklei_dir / "points1.txt")
    p2, q2 = naive.read_golden_points(nuklei_dir / "points2.txt")
    want = np.loadtxt(nuklei_dir / "kde_evaluate.output")
    dist = SurfaceDistribution(p1, q1, kind="so3", h=40.0, sigma=0.4, units="mm",
                               h_in_units=True)
    got = dist.evaluate(p2 * 1e-3, q2)
    assert got.shape == (100,)
    np.testing.assert_allclose(got, want, rtol=5e-3)


def test_from_file_golden_points_are_so3(nuklei_dir):
    dist = SurfaceDistribution.from_file(nuklei_dir / "points1.txt", units="mm", h=0.04)
    assert dist.kind == "so3" and len(dist) == 100
    assert np.all(dist.orientations[:, 0] >= 0)


@pytest.mark.parametrize("name", ["bottle.xyz", "spray.ply", "spray_view.pcd", "tabletop.xyz"])
def test_reads_real_files_in_mm(nuklei_dir, name):
    dist = SurfaceDistribution.from_file(nuklei_dir / name, units="mm")
    assert len(dist) > 400
    extent = np.ptp(dist.positions, axis=0).max()
    assert 0.05 < extent < 3.0  # metres, not millimetres
    np.testing.assert_allclose(np.linalg.norm(dist.orientations, axis=1), 1.0)


def test_pcd_normals_face_the_sensor(nuklei_dir):
    dist = SurfaceDistribution.from_file(nuklei_dir / "spray_view.pcd", units="mm", kind="s2")
    to_sensor = -dist.positions  # camera at the origin
    assert np.all(np.sum(dist.orientations * to_sensor, axis=1) >= -1e-9)


def test_viewpoint_is_kept_only_when_known(tmp_path, rng):
    p = rng.normal(0, 50.0, (300, 3)) + (0.0, 0.0, 800.0)  # millimetres, sensor 0.8 m away
    d = SurfaceDistribution.from_arrays(p, units="mm")
    assert d.viewpoint is None  # normals face the origin, but nothing says a sensor sat there
    d = SurfaceDistribution.from_arrays(p, viewpoint=(10.0, 0.0, 0.0), units="mm")
    np.testing.assert_allclose(d.viewpoint, [0.01, 0.0, 0.0])
    np.testing.assert_array_equal(d.subset(np.arange(10)).viewpoint, d.viewpoint)
    assert d.replace(viewpoint=None).viewpoint is None
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (1.0, 2.0, 3.0)
    np.testing.assert_allclose(d.transform(T).viewpoint, [1.0, 2.01, 3.0])
    # a .pcd file records its sensor pose; an .xyz file does not
    lines = ["# .PCD v.7", "VERSION .7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F",
             "COUNT 1 1 1", f"WIDTH {len(p)}", "HEIGHT 1", "VIEWPOINT 5 6 7 1 0 0 0",
             f"POINTS {len(p)}", "DATA ascii"] + [f"{a} {b} {c}" for a, b, c in p]
    (tmp_path / "v.pcd").write_text("\n".join(lines) + "\n")
    np.savetxt(tmp_path / "v.xyz", p)
    np.testing.assert_allclose(SurfaceDistribution.from_file(tmp_path / "v.pcd", units="mm")
                               .viewpoint, [0.005, 0.006, 0.007])
    assert SurfaceDistribution.from_file(tmp_path / "v.pcd", viewpoint=False).viewpoint is None
    assert SurfaceDistribution.from_file(tmp_path / "v.xyz", units="mm").viewpoint is None
    given = SurfaceDistribution.from_file(tmp_path / "v.xyz", units="mm", viewpoint=(0, 0, 1))
    np.testing.assert_allclose(given.viewpoint, [0.0, 0.0, 0.001])
    with pytest.raises(InputError, match="viewpoint"):
        SurfaceDistribution(p, -p, viewpoint=(0.0, np.nan, 0.0))


def test_file_formats_roundtrip(tmp_path, rng):
    p, o, _ = random_cloud(rng, 50, "s2p")
    np.savetxt(tmp_path / "a.xyz", np.hstack([p, o]))
    np.save(tmp_path / "a.npy", np.hstack([p, o]))
    for name in ("a.xyz", "a.npy"):
        d = SurfaceDistribution.from_file(tmp_path / name, h=0.01)
        np.testing.assert_allclose(d.positions, p)
        np.testing.assert_allclose(d.orientations, o)


def test_nonfinite_rows_dropped_and_counted(rng):
    p, o, _ = random_cloud(rng, 20, "s2p")
    p[3] = np.nan
    o[5] = np.inf
    o[7] = 0.0
    o[8] *= 3.0
    d = SurfaceDistribution(p, o, h=0.01)
    assert len(d) == 17
    assert d.cleaning.nonfinite == 2 and d.cleaning.zero_orientation == 1
    assert d.cleaning.renormalised == 1
    np.testing.assert_allclose(np.linalg.norm(d.orientations, axis=1), 1.0)


def test_bad_input_messages(rng, tmp_path):
    p, o, _ = random_cloud(rng, 10, "s2p")
    q = rng.standard_normal((10, 4))
    with pytest.raises(InputError, match='kind="so3"'):
        SurfaceDistribution(p, q)
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        SurfaceDistribution(p[:, :2], o)
    with pytest.raises(InputError, match="numeric"):
        SurfaceDistribution(np.array([["a", "b", "c"]]), o[:1])
    with pytest.raises(InputError, match="bandwidth h must be positive"):
        SurfaceDistribution(p, o, h=-1.0)
    with pytest.raises(InputError, match="sigma"):
        SurfaceDistribution(p, o, h=0.1, sigma=0.0)
    with pytest.raises(InputError, match="empty"):
        SurfaceDistribution(np.full((4, 3), np.nan), o[:4], h=0.1)
    with pytest.raises(InputError, match="kind"):
        SurfaceDistribution(p, o, kind="normals")
    with pytest.raises(FileFormatError, match="unknown"):
        SurfaceDistribution.from_file(tmp_path / "x.foo")
    (tmp_path / "bad.xyz").write_text("1 2 three\n")
    with pytest.raises(FileFormatError, match="bad.xyz"):
        SurfaceDistribution.from_file(tmp_path / "bad.xyz")
    with pytest.raises(FileFormatError, match="no such file"):
        SurfaceDistribution.from_file(tmp_path / "missing.ply")
    with pytest.raises(FileFormatError, match="units"):
        SurfaceDistribution(p, o, units="inch")


def test_transform_moves_density(rng):
    p, o, w = random_cloud(rng, 300, "so3")
    d = SurfaceDistribution(p, o, w, kind="so3", h=0.02)
    T = random_transforms(1, rng, 0.1)[0]
    moved = d.transform(T)
    qp, qo, _ = random_cloud(rng, 50, "so3")
    qp[:20] = p[:20]
    before = d.evaluate(qp, qo)
    R = T[:3, :3]

    after = moved.evaluate(qp @ R.T + T[:3, 3], quat_multiply(matrix_to_quat_wxyz(R)[None], qo))
    np.testing.assert_allclose(after, before, rtol=1e-9, atol=1e-15)


def test_voxel_downsample_keeps_mass_and_extent(rng):
    p, o, _ = random_cloud(rng, 5000, "s2p")
    d = SurfaceDistribution(p, o, h=0.01)
    small = d.voxel_downsample(0.02)
    assert 900 <= len(small) <= 1000  # a 10 x 10 x 10 grid of voxels, nearly all occupied
    np.testing.assert_allclose(small.weights.sum(), 1.0)
    assert np.all(np.abs(small.positions).max(0) <= 0.1 + 1e-12)


def test_mesh_sampling_normals_point_out():
    import trimesh

    box = trimesh.creation.box((0.1, 0.2, 0.3))
    d = SurfaceDistribution.from_mesh(box, n_points=500, kind="s2", h=0.01)
    assert len(d) >= 250
    assert np.all(np.sum(d.positions * d.orientations, axis=1) > 0)


def test_concentration_and_quaternion_helpers(rng):
    assert np.isclose(np.exp(-concentration(0.3, "s2p") * (1 - np.cos(0.3))), np.exp(-1))
    q = rng.standard_normal((10, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)

    back = matrix_to_quat_wxyz(quat_wxyz_to_matrix(q))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("position_kernel", ["triangle", "gaussian"])
def test_position_kernel_matches_naive(rng, position_kernel):
    h = 0.01
    support = (2.0 if position_kernel == "triangle" else 3.0) * h
    d = rng.uniform(0.0, support, 500)
    table = make_table()
    got = np.array([position_kernel_at(v * v, position_kernel == "triangle", 0.5 / h,
                                       -0.5 / (h * h), table) for v in d])
    np.testing.assert_allclose(got, naive.position_kernel(d, h, position_kernel), rtol=1e-9,
                               atol=1e-15)


def test_fast_exp_matches_exp():
    table = make_table()
    x = np.concatenate([-np.logspace(-12, np.log10(739.0), 2000), [0.0, 1e-12, -745.0]])
    got = np.array([fast_exp(v, table) for v in x])
    want = np.exp(np.minimum(x, 0.0))
    np.testing.assert_allclose(got[:-1], want[:-1], rtol=2e-10)
    assert got[-1] == 0.0


def test_vexp_matches_exp_without_a_table():
    x = np.concatenate([-np.logspace(-12, np.log10(-VEXP_MIN), 3000), [0.0, -0.5 * np.log(2.0)]])
    got = np.array([vexp(v) for v in x])
    np.testing.assert_allclose(got, np.exp(x), rtol=1e-12)
    # below its range it holds exp(-708) (a tiny normal double), never inf, nan or garbage
    assert vexp(-1e6) == pytest.approx(np.exp(VEXP_MIN), rel=1e-12)


@pytest.mark.parametrize("kind,position_kernel,mode", [
    ("s2p", "triangle", "sum"), ("s2", "gaussian", "max"), ("so3", "triangle", "sum"),
    ("s2p", "gaussian", "sum"), ("s2", "triangle", "max")])
def test_large_query_batches_keep_their_order(rng, kind, position_kernel, mode):
    """Large batches are evaluated in cell order (and, on normals, on the cell lists
    of graspmatch.native.search); every value comes back to its query."""
    p, o, w = random_cloud(rng, 2000, kind)
    dist = SurfaceDistribution(p, o, w, kind=kind, h=0.01, position_kernel=position_kernel)
    n = max(native_api.SORT_QUERIES_ABOVE, native_api.CELL_LISTS_ABOVE) + 10
    qp, qo, _ = random_cloud(rng, n, kind)
    qp *= 0.2  # inside the cloud
    big, pairs = native_api.evaluate(dist, qp, qo, mode)
    parts = [native_api.evaluate(dist, qp[i:i + 5000], qo[i:i + 5000], mode)
             for i in range(0, len(qp), 5000)]
    small = np.concatenate([v for v, _ in parts])
    # the grid's kernels take exp from fastexp's table (relative error below 1e-10),
    # the cell lists' from vexp (below 3e-13): they agree to the sum of the two
    np.testing.assert_allclose(big, small, rtol=2e-10, atol=1e-300)
    assert pairs == sum(c for _, c in parts) and np.count_nonzero(big) > n // 2
    assert (dist._cells is None) == (kind == "so3")
    sel = rng.choice(n, 300, replace=False)
    want = naive.density(dist.positions, dist.orientations, dist.weights, dist.h, dist.sigma,
                         kind, position_kernel, qp[sel], qo[sel], mode)
    np.testing.assert_allclose(big[sel], want, rtol=1e-8, atol=1e-300)


def test_queries_are_grouped_by_cell_in_a_stable_sort(rng):
    p, o, w = random_cloud(rng, 3000, "s2p")
    dist = SurfaceDistribution(p, o, w, h=0.01)
    si = native_api.cell_lists(dist)
    q = rng.uniform(-0.15, 0.15, (5000, 3))  # some outside the grid
    order, cells, first = search.group_by_cell(si, q)
    c = np.floor(q / si.cell).astype(np.int64) - si.offset
    inside = np.all((c >= 0) & (c < si.dims), axis=1)
    cell = np.where(inside, (c[:, 0] * si.dims[1] + c[:, 1]) * si.dims[2] + c[:, 2], -1)
    want = np.argsort(np.where(inside, cell, np.iinfo(np.int64).max), kind="stable")
    np.testing.assert_array_equal(order, want[:np.count_nonzero(inside)])
    np.testing.assert_array_equal(cells, np.unique(cell[inside]))
    assert first[0] == 0 and first[-1] == len(order) and np.all(np.diff(first) > 0)
    for g in range(len(cells)):
        assert np.all(cell[order[first[g]:first[g + 1]]] == cells[g])
    assert 0 < np.count_nonzero(~inside) < len(q)


@pytest.mark.parametrize("kind,position_kernel,mode", [
    ("s2p", "triangle", "sum"), ("s2", "gaussian", "max"), ("s2p", "gaussian", "sum")])
def test_many_pose_correlations_on_cell_lists_match_the_grid(rng, monkeypatch, kind,
                                                              position_kernel, mode):
    """Above CORRELATE_CELL_LISTS_ABOVE pairs, correlate() moves the samples into the scene
    and evaluates them grouped by cell, in chunks: same scores and counts as the grid."""
    p, o, w = random_cloud(rng, 3000, kind)
    scene = SurfaceDistribution(p, o, w, kind=kind, h=0.01, position_kernel=position_kernel)
    template = scene.subset(np.linalg.norm(p - p[0], axis=1) < 0.05)
    T = np.tile(np.eye(4), (60, 1, 1))  # near the truth, as late in a search
    T[:, :3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.1, (60, 3))).as_matrix()
    T[:, :3, 3] = rng.normal(0.0, 0.005, (60, 3))
    T[:5, :3, 3] += 1.0  # some poses carry every sample off the scene's grid
    grid, n_grid = native_api.correlate(scene, template, T, 200, seed=3, mode=mode)
    assert scene._cells is None
    monkeypatch.setattr(native_api, "CORRELATE_CELL_LISTS_ABOVE", 1000)
    monkeypatch.setattr(native_api, "CORRELATE_CHUNK", 2100)  # 10 poses a chunk, the last short
    cells, n_cells = native_api.correlate(scene, template, T, 200, seed=3, mode=mode)
    assert scene._cells is not None
    np.testing.assert_allclose(cells, grid, rtol=2e-10, atol=1e-300)
    assert n_cells == n_grid > 0
    assert np.all(cells[:5] == 0.0) and np.count_nonzero(cells[5:]) > 40


def test_normals_are_open3d_s_without_its_import(rng, monkeypatch):
    from graspmatch.core import surface

    # a wavy sheet and a sphere, in millimetres, a sensor above them
    u = rng.uniform(-50.0, 50.0, (3000, 2))
    sheet = np.column_stack([u, 5.0 * np.sin(u[:, 0] / 10.0)])
    ball = rng.normal(size=(1500, 3))
    ball = 30.0 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + (0.0, 0.0, 120.0)
    viewpoint = (20.0, -10.0, 400.0)
    for cloud in (sheet, ball):
        _, ours = surface.estimate_normals(cloud, viewpoint, 20)
        theirs = surface._open3d_normals(cloud, np.asarray(viewpoint), 20)
        np.testing.assert_allclose(ours, theirs, atol=1e-8)
        np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0)
        assert np.all(np.sum(ours * (np.asarray(viewpoint) - cloud), axis=1) >= 0.0)
    # rows that are not finite keep NaN; a cloud above the limit goes to Open3D
    holed = sheet.copy()
    holed[7] = np.nan
    _, n = surface.estimate_normals(holed, viewpoint)
    assert np.isnan(n[7]).all() and np.isfinite(np.delete(n, 7, axis=0)).all()
    monkeypatch.setattr(surface, "NUMPY_NORMALS_MAX", 100)
    called = []
    real = surface._open3d_normals
    monkeypatch.setattr(surface, "_open3d_normals",
                        lambda *a: called.append(len(a[0])) or real(*a))
    _, big = surface.estimate_normals(holed, viewpoint)
    assert called == [len(sheet) - 1]
    np.testing.assert_allclose(big, n, atol=1e-8, equal_nan=True)
    # a point whose neighbours coincide with it faces the viewpoint
    _, flat = surface.estimate_normals(np.zeros((5, 3)) + (1.0, 2.0, 3.0), (1.0, 2.0, 13.0), 3)
    np.testing.assert_allclose(flat, np.tile([0.0, 0.0, 1.0], (5, 1)))
    with pytest.raises(InputError, match="neighbours"):
        surface.estimate_normals(sheet, viewpoint, 0)

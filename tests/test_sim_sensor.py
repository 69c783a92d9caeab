"""The simulated depth camera and its pictures."""

import math

import numpy as np
import pytest

from graspmatch.exceptions import InputError
from graspmatch.viz.sensor import save_view_png
from graspmatch.sim.scene import TABLE_ID, make_scene
from graspmatch.sim.sensor import DepthCamera, DepthNoise, default_view, look_at


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def scene():
    return make_scene("mug-tall", seed=3, distractors=3)


@pytest.fixture(scope="module")
def T_world_camera(scene):
    return default_view(scene, seed=1)


@pytest.fixture(scope="module")
def exact_view(scene, T_world_camera):
    return DepthCamera(noise=None).capture(scene, T_world_camera)


@pytest.fixture(scope="module")
def noisy_view(scene, T_world_camera):
    return DepthCamera().capture(scene, T_world_camera, seed=7)


def _closest_point_on_triangles(p, a, b, c):
    """Exact (float64) closest points on triangles a, b, c (T, 3) to point p (3,)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        out = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    # Ericson's Voronoi-region tests, applied in reverse so that his earlier
    # (early-return) tests win: A, B, AB, C, AC, BC, then the interior
    cases = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + (c - b) * t_bc[:, None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[:, None]),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[:, None]),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d1 <= 0) & (d2 <= 0), a),
    ]
    for mask, value in cases:
        out[mask] = value[mask]
    return out


def _exact_distances(points, mesh):
    tri = mesh.triangles
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    return np.array(
        [np.linalg.norm(_closest_point_on_triangles(p, a, b, c) - p, axis=1).min() for p in points]
    )


def _open3d_closest(points, mesh):
    """Distance and closest face of each point, via Open3D (float32, near the origin)."""
    import open3d as o3d

    centre = points.mean(axis=0)
    caster = o3d.t.geometry.RaycastingScene()
    caster.add_triangles(
        o3d.core.Tensor((mesh.vertices - centre).astype(np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    result = caster.compute_closest_points(o3d.core.Tensor((points - centre).astype(np.float32)))
    closest = result["points"].numpy().astype(np.float64) + centre
    faces = result["primitive_ids"].numpy().astype(np.int64)
    return np.linalg.norm(closest - points, axis=1), faces


def _incidence_deg(view):
    valid = view.valid
    rays = view.points_world[valid] - view.T_world_camera[:3, 3]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", rays, view.normals_world[valid]))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


# ---------------------------------------------------------------- geometry


def test_look_at_gives_an_opencv_camera(rng):
    eye = np.array([0.5, -0.4, 0.6])
    target = np.array([0.05, 0.02, 0.05])
    T = look_at(eye, target)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(T[:3, 3], eye)
    forward = (target - eye) / np.linalg.norm(target - eye)
    assert np.allclose(R[:, 2], forward)
    assert abs(R[:, 0] @ (0, 0, 1)) < 1e-12  # x stays horizontal
    assert R[2, 1] < 0.0  # image y points down in the world
    camera = DepthCamera(noise=None)
    # the target projects onto the principal point
    p_camera = np.linalg.inv(T) @ np.append(target, 1.0)
    uv = camera.K @ (p_camera[:3] / p_camera[2])
    assert np.allclose(uv[:2], camera.K[:2, 2])
    with pytest.raises(InputError):
        look_at(eye, eye)
    with pytest.raises(InputError, match="up"):
        look_at((0, 0, 1), (0, 0, 0))


def test_intrinsics_match_the_field_of_view():
    camera = DepthCamera()
    assert camera.K[0, 0] == pytest.approx(320.0 / math.tan(math.radians(29.0)))
    assert camera.K[0, 0] == camera.K[1, 1]
    assert camera.vfov_deg == pytest.approx(2 * math.degrees(math.atan(240 / camera.K[0, 0])))
    assert 44.0 < camera.vfov_deg < 46.0


def test_default_view_looks_down_at_the_target(scene):
    centre = scene.object_mesh_world(0).bounds.mean(axis=0)
    azimuths = []
    for seed in range(12):
        T = default_view(scene, seed=seed)
        offset = T[:3, 3] - centre
        distance = np.linalg.norm(offset)
        assert 0.6 <= distance <= 0.9
        elevation = math.degrees(math.asin(offset[2] / distance))
        assert 30.0 <= elevation <= 50.0
        assert np.allclose(T[:3, 2], -offset / distance)
        azimuths.append(math.atan2(offset[1], offset[0]))
    assert np.ptp(azimuths) > 1.0
    assert np.array_equal(default_view(scene, seed=4), default_view(scene, seed=4))


# ---------------------------------------------------------------- capture


def test_view_shapes_and_consistency(exact_view, scene):
    view = exact_view
    assert view.depth.shape == (480, 640)
    assert view.points_world.shape == (480, 640, 3)
    assert view.object_ids.shape == view.part_ids.shape == (480, 640)
    valid = view.valid
    assert np.all(np.isnan(view.points_world[~valid]))
    assert np.all(view.object_ids[~valid] == -1) and np.all(view.part_ids[~valid] == -1)
    assert np.all(view.object_ids[valid] >= TABLE_ID)
    assert np.all(view.object_ids[valid] != -1)
    # depth is the camera-frame z of the world point
    points_camera, object_ids, part_ids = view.cloud(frame="camera")
    assert np.allclose(points_camera[:, 2], view.depth[valid], atol=1e-9)
    # and the pixel it projects into is its own
    uv = points_camera @ view.K.T
    uv = uv[:, :2] / uv[:, 2:]
    rows, cols = np.nonzero(valid)
    assert np.allclose(uv[:, 0], cols, atol=1e-6) and np.allclose(uv[:, 1], rows, atol=1e-6)
    points, object_ids2, _ = view.cloud()
    assert np.array_equal(object_ids, object_ids2) and len(points) == len(view)
    # every object of the scene and the table are seen; the target's parts too
    assert set(np.unique(object_ids)) == {TABLE_ID, 0, 1, 2, 3}
    for part in scene.target.part_names:
        assert len(view.part_points(0, part)) > 0, part
    assert len(view.object_points(TABLE_ID)) > 0
    with pytest.raises(InputError):
        view.part_points(0, "spout")


def test_exact_returns_lie_on_the_meshes(exact_view, scene, rng):
    points, object_ids, _ = exact_view.cloud()
    world = scene.world_mesh()
    pick = rng.choice(len(points), size=60, replace=False)
    # exact float64 distances to the labelled object's surface
    for obj in np.unique(object_ids[pick]):
        mesh = scene.table if obj == TABLE_ID else scene.object_mesh_world(obj)
        sel = pick[object_ids[pick] == obj]
        assert _exact_distances(points[sel], mesh).max() < 1e-6
    # and all points, within the float32 precision of Open3D's distance query
    distances, _ = _open3d_closest(points, world)
    assert np.median(distances) < 1e-6
    assert np.percentile(distances, 99) < 2e-5


def test_labels_name_the_closest_part(exact_view, scene):
    points, object_ids, part_ids = exact_view.cloud()
    face_objects, face_parts = scene.face_labels()
    distances, faces = _open3d_closest(points, scene.world_mesh())
    agree = (face_objects[faces] == object_ids) & (face_parts[faces] == part_ids)
    assert agree.mean() > 0.995
    # per part of the target, nearly all of its points lie closest to its faces
    for k, part in enumerate(scene.target.part_names):
        mine = (object_ids == 0) & (part_ids == k)
        assert agree[mine].mean() > 0.99, part


def test_noise_is_on_the_surface_within_its_sigma(noisy_view, exact_view, scene):
    noise = DepthNoise()
    points, _, _ = noisy_view.cloud()
    distances, _ = _open3d_closest(points, scene.world_mesh())
    working_depth = 0.75
    sigma = noise.sigma(working_depth)
    assert np.median(distances) < 3 * sigma
    assert np.median(distances) > 0.1 * sigma  # the noise is really there
    # depth residuals against the exact view follow sigma(z)
    both = noisy_view.valid & exact_view.valid
    z = exact_view.depth[both]
    standardised = (noisy_view.depth[both] - z) / noise.sigma(z)
    assert abs(np.mean(standardised)) < 0.02
    assert np.std(standardised) == pytest.approx(1.0, abs=0.03)
    # rays that return keep their labels
    assert np.array_equal(noisy_view.object_ids[both], exact_view.object_ids[both])


def test_grazing_rays_give_no_return(scene):
    # low over the table: its far part is seen at grazing angles
    T = look_at((0.0, -0.45, 0.06), (0.0, 0.3, 0.0))
    exact = DepthCamera(noise=None).capture(scene, T)
    grazing = DepthCamera(noise=DepthNoise(0.0, 0.0, max_incidence_deg=75.0, dropout=0.0))
    view = grazing.capture(scene, T, seed=0)
    assert _incidence_deg(exact).max() > 80.0
    assert _incidence_deg(view).max() <= 75.0 + 1e-6
    lost = exact.valid & ~view.valid
    assert np.count_nonzero(lost) > 1000
    # exactly the steep rays were lost; the others are unchanged
    inc = np.full(exact.depth.shape, np.nan)
    inc[exact.valid] = _incidence_deg(exact)
    assert np.all(inc[lost] > 75.0 - 1e-6)
    kept = exact.valid & view.valid
    assert np.allclose(view.depth[kept], exact.depth[kept], atol=1e-12)


def test_random_dropouts_at_their_rate(scene, T_world_camera):
    exact = DepthCamera(noise=None).capture(scene, T_world_camera)
    noise = DepthNoise(0.0, 0.0, max_incidence_deg=90.0, dropout=0.2)
    view = DepthCamera(noise=noise).capture(scene, T_world_camera, seed=3)
    lost = np.count_nonzero(exact.valid & ~view.valid) / np.count_nonzero(exact.valid)
    assert lost == pytest.approx(0.2, abs=0.01)


def test_rays_into_the_sky_are_nan(scene):
    # looking out over the table edge towards the horizon
    T = look_at((0.0, -0.3, 0.15), (0.0, 2.0, 0.15))
    view = DepthCamera().capture(scene, T, seed=0)
    top_rows = view.depth[:200]
    assert np.all(np.isnan(top_rows))
    assert np.all(np.isnan(view.points_world[:200]))
    assert np.all(view.object_ids[:200] == -1)
    assert np.any(view.valid)  # the table below the horizon returns


def test_capture_is_deterministic_for_a_seed(scene, T_world_camera):
    camera = DepthCamera()
    a = camera.capture(scene, T_world_camera, seed=5)
    b = camera.capture(scene, T_world_camera, seed=5)
    c = camera.capture(scene, T_world_camera, seed=6)
    assert np.array_equal(a.depth, b.depth, equal_nan=True)
    assert np.array_equal(a.part_ids, b.part_ids)
    assert not np.array_equal(a.depth, c.depth, equal_nan=True)
    # without a seed, the camera's own seeded generator
    first = DepthCamera(seed=9).capture(scene, T_world_camera)
    again = DepthCamera(seed=9).capture(scene, T_world_camera)
    assert np.array_equal(first.depth, again.depth, equal_nan=True)


def test_bad_inputs_are_refused(scene):
    with pytest.raises(InputError, match="rotation"):
        DepthCamera().capture(scene, np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(InputError):
        DepthCamera().capture(scene, np.eye(3))
    with pytest.raises(InputError):
        DepthNoise(dropout=1.5)
    with pytest.raises(InputError):
        DepthCamera(hfov_deg=200.0)


# ---------------------------------------------------------------- pictures


def test_picture_shows_the_parts(noisy_view, scene, tmp_path):
    from matplotlib.image import imread

    path = save_view_png(noisy_view, scene, tmp_path / "sub" / "view.png", max_points=5000)
    assert path.exists()
    with open(path, "rb") as handle:
        assert handle.read(8) == b"\x89PNG\r\n\x1a\n"
    image = imread(path)[..., :3]
    assert image.shape[0] > 300 and image.shape[1] > 900
    # the handle's orange (shaded) and the table's grey are both drawn
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    orange = (r > 0.5) & (g > 0.2) & (g < 0.6 * r) & (b < 0.2)
    grey = (np.abs(r - g) < 0.02) & (np.abs(g - b) < 0.02) & (r > 0.3) & (r < 0.7)
    assert np.count_nonzero(orange) > 50
    assert np.count_nonzero(grey) > 1000

"""Part-labelled objects and tabletop scenes of the simulated world."""

import math

import numpy as np
import pytest

from graspmatch.exceptions import InputError
from graspmatch.sim.objects import (
    NOVEL_OBJECTS,
    TRAINING_OBJECTS,
    list_objects,
    make_object,
    object_parameters,
    part_mesh,
)
from graspmatch.sim.scene import TABLE_ID, make_scene

EXPECTED_PARTS = {
    "mug-tall": {"body", "handle", "rim"},
    "container": {"body", "rim"},
    "pot": {"body", "handle", "rim"},
    "mug-squat": {"body", "handle", "rim"},
    "box": {"body"},
    "funnel": {"body", "rim", "spout"},
    "frying-pan": {"body", "handle", "rim"},
    "watering-can": {"body", "handle", "spout"},
    "plate": {"body", "rim"},
}

# plausible masses of the real household objects, kg
MASS_RANGE = {
    "mug-tall": (0.2, 0.5),
    "mug-squat": (0.2, 0.5),
    "container": (0.05, 0.5),
    "pot": (0.4, 1.5),
    "box": (0.1, 1.0),
    "funnel": (0.02, 0.3),
    "frying-pan": (0.4, 1.5),
    "watering-can": (0.1, 1.0),
    "plate": (0.3, 0.8),
}


@pytest.fixture(scope="module")
def built():
    return {name: make_object(name) for name in list_objects()}


def test_catalogue_names():
    assert TRAINING_OBJECTS == ("mug-tall", "container", "pot")
    assert NOVEL_OBJECTS == ("mug-squat", "box", "funnel", "frying-pan", "watering-can", "plate")
    assert list_objects() == TRAINING_OBJECTS + NOVEL_OBJECTS
    assert set(EXPECTED_PARTS) == set(list_objects())


@pytest.mark.parametrize("name", TRAINING_OBJECTS + NOVEL_OBJECTS)
def test_object_is_a_labelled_closed_solid(built, name):
    obj = built[name]
    mesh = obj.mesh
    assert obj.name == name
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0.0
    assert obj.part_names[0] == "body"
    assert set(obj.part_names) == EXPECTED_PARTS[name]
    assert obj.face_parts.shape == (len(mesh.faces),)
    # every part owns faces, and every face has a valid part
    counts = np.bincount(obj.face_parts, minlength=len(obj.part_names))
    assert len(counts) == len(obj.part_names) and np.all(counts > 0)
    # stands on z = 0 with its bottom centred on the origin
    assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
    body = part_mesh(obj, "body")
    body_xy_centre = body.bounds[:, :2].mean(axis=0)
    if name != "funnel":  # the funnel stands on its rim
        base = mesh.vertices[np.abs(mesh.vertices[:, 2]) < 1e-9, :2]
        assert np.allclose(0.5 * (base.min(axis=0) + base.max(axis=0)), 0.0, atol=1e-3)
    assert np.allclose(body_xy_centre, 0.0, atol=1e-3)
    # mass and centre of mass
    lo, hi = MASS_RANGE[name]
    assert lo <= obj.mass <= hi, f"{name}: {obj.mass:.3f} kg"
    assert obj.mass == pytest.approx(obj.density * mesh.volume, rel=1e-9)
    com = obj.com_obj
    assert np.all(com > mesh.bounds[0]) and np.all(com < mesh.bounds[1])
    assert np.allclose(obj.T_obj_com[:3, :3], np.eye(3))
    assert np.all(np.linalg.eigvalsh(obj.inertia_com) > 0.0)
    assert obj.symmetry in ("none", "z", "z4")


def test_symmetric_objects_are_round(built):
    for name, obj in built.items():
        if obj.symmetry == "z":
            assert np.allclose(obj.com_obj[:2], 0.0, atol=1e-4), name
            ext = obj.extents
            assert ext[0] == pytest.approx(ext[1], rel=1e-3), name
    assert built["funnel"].symmetry == "z" and built["plate"].symmetry == "z"
    assert built["mug-tall"].symmetry == "none"
    # the square container maps onto itself by quarter turns about z
    c = built["container"]
    assert c.symmetry == "z4"
    v = c.mesh.vertices - [c.com_obj[0], c.com_obj[1], 0.0]
    quarter = v @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]).T
    from scipy.spatial import cKDTree

    assert cKDTree(v).query(quarter)[0].max() < 2e-4  # 0.1 mm construction offsets


def test_parts_are_where_they_belong(built):
    for name in ("mug-tall", "mug-squat"):
        obj = built[name]
        p = obj.params
        centroids = obj.mesh.triangles_center
        radial = np.linalg.norm(centroids[:, :2], axis=1)
        handle = obj.face_parts == obj.part_index("handle")
        rim = obj.face_parts == obj.part_index("rim")
        body = obj.face_parts == obj.part_index("body")
        # the handle is outside the cup's wall, on +x
        assert np.all(centroids[handle, 0] > p["radius"] - p["wall"])
        assert np.all(radial[handle] > p["radius"] - 1e-3)
        # the rim is the top band, the body below it
        assert np.all(centroids[rim, 2] > p["height"] - p["rim_height"] - 1e-3)
        assert np.all(centroids[body, 2] < p["height"] - p["rim_height"] + 1e-3)
    can = built["watering-can"]
    spout = can.mesh.triangles_center[can.face_parts == can.part_index("spout")]
    assert np.all(spout[:, 0] > 0.0)
    handle = can.mesh.triangles_center[can.face_parts == can.part_index("handle")]
    assert np.all(handle[:, 2] > can.params["height"] - 0.01)


def _first_hit_down(mesh, xy=(0.0, 0.0)):
    """Height where a ray straight down at ``xy`` first meets the mesh."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    ray = np.array([[xy[0], xy[1], 1.0, 0.0, 0.0, -1.0]], dtype=np.float32)
    return 1.0 - float(scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])


def test_hollow_objects_are_open_on_top(built):
    for name in ("mug-tall", "mug-squat", "pot", "frying-pan", "container"):
        obj = built[name]
        # a ray straight down the middle first meets the inner floor, not a lid
        assert _first_hit_down(obj.mesh) == pytest.approx(obj.params["bottom"], abs=1e-5), name
        # much lighter than the solid it encloses
        body = part_mesh(obj, "body")
        assert obj.mesh.volume < 0.5 * np.prod(body.extents), name
    plate = built["plate"]
    assert _first_hit_down(plate.mesh) == pytest.approx(plate.params["thickness"], abs=1e-5)
    # the closed shapes are met at their top
    box = built["box"]
    assert _first_hit_down(box.mesh) == pytest.approx(box.params["height"], abs=1e-5)


def test_sizes_fit_a_parallel_jaw_gripper(built):
    max_opening = 0.08
    mug = built["mug-tall"]
    assert 0.07 <= 2 * mug.params["radius"] <= 0.08
    container = built["container"].extents
    assert np.allclose(container, (0.07, 0.07, 0.12), atol=1e-6)
    assert built["box"].extents[:2].min() <= 0.07
    assert 2 * built["funnel"].params["stem_radius"] < max_opening
    for name, obj in built.items():
        if "handle" in obj.part_names:
            handle = part_mesh(obj, "handle")
            # a bar across y no thicker than a finger can close on
            assert 0.012 <= handle.extents[1] <= 0.03, name
        if name == "plate":  # pinched at the rim, whose lip is a few mm thick
            assert obj.params["rim_thickness"] < 0.01
            continue
        # at least one part of the object has a side narrower than the gripper
        narrow = [
            part_mesh(obj, part).extents[:2].min()
            for part in obj.part_names
            if part in ("body", "handle", "spout")
        ]
        assert min(narrow) < max_opening, name


def test_training_and_novel_variants_differ(built):
    tall, squat = built["mug-tall"], built["mug-squat"]
    assert tall.kind == squat.kind == "mug"
    assert tall.extents[2] / (2 * tall.params["radius"]) > 1.4
    assert squat.extents[2] / (2 * squat.params["radius"]) < 1.0
    pot, pan = built["pot"], built["frying-pan"]
    assert pot.kind == pan.kind == "pan"
    assert pot.params["height"] > 2 * pan.params["height"]
    assert pan.params["radius_top"] > pot.params["radius_top"]
    assert pan.params["handle_length"] != pot.params["handle_length"]


def test_parameters_change_the_shape():
    taller = make_object("mug-tall", height=0.13)
    assert taller.extents[2] == pytest.approx(0.13, abs=1e-9)
    assert taller.params["height"] == 0.13
    defaults = object_parameters("mug-tall")
    assert defaults["height"] == pytest.approx(0.115)
    assert set(defaults) == set(taller.params)
    heavy = make_object("box", density=800.0)
    assert heavy.mass == pytest.approx(2 * make_object("box").mass, rel=1e-9)


def test_objects_are_deterministic():
    a, b = make_object("watering-can"), make_object("watering-can")
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.face_parts, b.face_parts)


def test_part_meshes_partition_the_surface(built):
    obj = built["pot"]
    parts = [part_mesh(obj, p) for p in obj.part_names]
    assert sum(len(p.faces) for p in parts) == len(obj.mesh.faces)
    assert sum(p.area for p in parts) == pytest.approx(obj.mesh.area, rel=1e-9)
    with pytest.raises(InputError, match="handle"):
        part_mesh(built["box"], "handle")


def test_bad_object_requests_are_refused():
    with pytest.raises(InputError, match="list_objects"):
        make_object("teapot")
    with pytest.raises(ValueError, match="unknown"):
        make_object("mug-tall", colour=1.0)
    with pytest.raises(InputError, match="positive"):
        make_object("mug-tall", height=-0.1)
    with pytest.raises(InputError, match="wall"):
        make_object("mug-tall", wall=0.03)


# ---------------------------------------------------------------- scenes


def test_scene_is_deterministic_for_a_seed():
    a = make_scene("mug-tall", seed=11, distractors=3)
    b = make_scene("mug-tall", seed=11, distractors=3)
    c = make_scene("mug-tall", seed=12, distractors=3)
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    assert np.array_equal(a.T_world_obj, b.T_world_obj)
    assert not np.allclose(a.T_world_obj[0], c.T_world_obj[0])
    assert a.target.name == "mug-tall" and a.target_index == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_objects_stand_on_the_table_apart(seed):
    import trimesh

    table_height = 0.72
    scene = make_scene("pot", seed=seed, distractors=3, table_height=table_height)
    assert len(scene) == 4
    names = [o.name for o in scene.objects]
    assert names[0] == "pot" and len(set(names)) == 4
    assert scene.table.bounds[1, 2] == pytest.approx(table_height, abs=1e-12)
    half = np.array(scene.table_size) / 2
    manager = trimesh.collision.CollisionManager()
    for i, T in enumerate(scene.T_world_obj):
        # upright, turned about z only
        assert np.allclose(T[:3, 2], (0, 0, 1)) and np.allclose(T[2, :3], (0, 0, 1))
        mesh = scene.object_mesh_world(i)
        assert mesh.bounds[0, 2] == pytest.approx(table_height, abs=1e-6)
        assert np.all(np.abs(mesh.vertices[:, :2]) <= half)
        manager.add_object(str(i), mesh)
    assert not manager.in_collision_internal()
    assert manager.min_distance_internal() >= 0.02 - 1e-6


def test_world_mesh_and_labels_line_up():
    scene = make_scene("mug-squat", seed=5, distractors=2)
    mesh = scene.world_mesh()
    object_ids, part_ids = scene.face_labels()
    assert len(object_ids) == len(part_ids) == len(mesh.faces)
    assert np.count_nonzero(object_ids == TABLE_ID) == len(scene.table.faces)
    assert np.all(part_ids[object_ids == TABLE_ID] == -1)
    handle = scene.target.part_index("handle")
    faces = (object_ids == 0) & (part_ids == handle)
    from_labels = mesh.triangles[faces]
    handle_world = scene.part_mesh_world(0, "handle")
    assert np.allclose(np.sort(from_labels.reshape(-1, 3), axis=0),
                       np.sort(handle_world.triangles.reshape(-1, 3), axis=0))


def test_distractors_by_name_and_crowded_tables():
    scene = make_scene(make_object("mug-tall", height=0.1), seed=3, distractors=["box", "plate"])
    assert [o.name for o in scene.objects] == ["mug-tall", "box", "plate"]
    assert scene.target.extents[2] == pytest.approx(0.1)
    with pytest.raises(InputError, match="bigger table"):
        make_scene("frying-pan", seed=0, distractors=["pot", "plate"], table_size=(0.45, 0.3))
    with pytest.raises(InputError):
        make_scene("mug-tall", distractors=-1)
    with pytest.raises(InputError):
        make_scene("mug-tall", table_size=(0.0, 0.5))


def test_random_yaw_covers_the_circle():
    yaws = [
        math.atan2(s.T_world_obj[0][1, 0], s.T_world_obj[0][0, 0])
        for s in (make_scene("box", seed=k) for k in range(40))
    ]
    hist, _ = np.histogram(yaws, bins=4, range=(-math.pi, math.pi))
    assert np.all(hist > 0)

"""Part-labelled objects and tabletop scenes of the simulated world."""

import math

import numpy as np
import pytest

from graspmatch.exceptions import InputError
from graspmatch.sim.objects import (
    NOVEL_OBJECTS,
    NOVEL_WIDE_OBJECTS,
    OBJECT_SETS,
    PROCEDURAL_SHAPES,
    TRAINING_OBJECTS,
    list_objects,
    make_object,
    object_parameters,
    part_mesh,
)
from graspmatch.sim.procedural import NoiseField, random_pieces, resting_transform
from graspmatch.sim.scene import TABLE_ID, make_scene

# the original catalogue, whose objects stand upright on a base centred on the origin
ORIGINAL = ("mug-tall", "container", "pot", "mug-squat", "box", "funnel", "frying-pan",
            "watering-can", "plate")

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
    assert TRAINING_OBJECTS[:3] == ("mug-tall", "container", "pot")
    assert NOVEL_OBJECTS == ("mug-squat", "box", "funnel", "frying-pan", "watering-can", "plate")
    assert list_objects() == TRAINING_OBJECTS + NOVEL_OBJECTS + NOVEL_WIDE_OBJECTS
    assert set(EXPECTED_PARTS) == set(ORIGINAL)


@pytest.mark.parametrize("name", ORIGINAL)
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
    from scipy.spatial import cKDTree

    for name, obj in built.items():
        if obj.symmetry == "z":
            assert np.allclose(obj.com_obj[:2], 0.0, atol=1e-4), name
            ext = obj.extents
            assert ext[0] == pytest.approx(ext[1], rel=1e-3), name
        elif obj.symmetry != "none":
            # N-fold: a turn of 360/N degrees about the object's z axis maps it onto itself
            fold = int(obj.symmetry[1:])
            assert fold >= 2, name
            assert np.allclose(obj.com_obj[:2], 0.0, atol=1e-4), name
            a = 2.0 * math.pi / fold
            turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                             [0.0, 0.0, 1.0]])
            v = obj.mesh.vertices
            assert cKDTree(v).query(v @ turn.T)[0].max() < 2e-4, name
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
        if name not in ORIGINAL:
            continue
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


# ---------------------------------------------------------------- the wider catalogue

LYING = ("hammer", "screwdriver", "wrench", "spatula", "scrub-brush", "dumbbell", "stone",
         "pebble", "potato")
COMPOUNDS = tuple(n for n in NOVEL_WIDE_OBJECTS if n.startswith("compound-"))


def _support_margin(vertices, com):
    """Distance (m) from the centre of mass, seen from above, to the edge of the convex hull
    of the points touching z = 0; negative or -inf when the object would topple."""
    from scipy.spatial import ConvexHull, QhullError

    contact = vertices[np.abs(vertices[:, 2]) < 1e-6, :2]
    if len(contact) < 3:
        return -math.inf
    try:
        hull = ConvexHull(contact)
    except QhullError:  # all contact points on a line: an edge, not a face
        return -math.inf
    # hull equations: n . x + d <= 0 inside, unit n
    return float(-(hull.equations[:, :2] @ com[:2] + hull.equations[:, 2]).max())


def test_object_sets():
    assert set(OBJECT_SETS) == {"training", "novel", "novel-wide", "shapes"}
    assert OBJECT_SETS["shapes"] == PROCEDURAL_SHAPES
    assert OBJECT_SETS["training"] == TRAINING_OBJECTS
    assert OBJECT_SETS["novel"] == NOVEL_OBJECTS
    assert OBJECT_SETS["novel-wide"] == NOVEL_WIDE_OBJECTS
    assert len(TRAINING_OBJECTS) >= 15 and len(NOVEL_OBJECTS) == 6
    assert len(NOVEL_WIDE_OBJECTS) >= 20
    names = list_objects()
    assert len(set(names)) == len(names)  # the three sets are disjoint, no name twice
    for name in names:
        assert name == name.lower() and " " not in name and "_" not in name, name
    for name in names:
        if name not in ORIGINAL:
            # new names do not lean on the novel set's names
            assert not any(name == n or name.startswith(n + "-") for n in NOVEL_OBJECTS), name
    assert len(COMPOUNDS) >= 3


@pytest.mark.parametrize("name", list_objects())
def test_every_object_is_a_labelled_solid_resting_on_the_table(built, name):
    obj = built[name]
    mesh = obj.mesh
    assert obj.name == name
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0.0
    assert mesh.body_count == 1  # one shell: no loose pieces, no hollow shut inside
    assert obj.part_names[0] == "body" and len(set(obj.part_names)) == len(obj.part_names)
    assert obj.face_parts.shape == (len(mesh.faces),)
    assert obj.face_parts.min() >= 0 and obj.face_parts.max() < len(obj.part_names)
    assert np.all(np.bincount(obj.face_parts, minlength=len(obj.part_names)) > 0)
    # resting on z = 0, stably: the centre of mass above the contact's convex hull
    assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
    assert _support_margin(mesh.vertices, obj.com_obj) > 1e-3, name
    # hand-sized (long-handled pans aside), with a plausible mass
    largest = 0.25 if name in NOVEL_WIDE_OBJECTS else 0.45
    assert 0.03 <= obj.extents.max() <= largest, (name, obj.extents)
    assert obj.mass > 0.0 and 0.01 <= obj.mass <= 2.5, (name, obj.mass)
    assert obj.mass == pytest.approx(obj.density * mesh.volume, rel=1e-9)
    assert np.all(np.linalg.eigvalsh(obj.inertia_com) > 0.0)
    assert obj.symmetry == "none" or obj.symmetry == "z" or (
        obj.symmetry[0] == "z" and obj.symmetry[1:].isdigit())
    assert set(object_parameters(name)) == set(obj.params)


def test_new_objects_fit_a_parallel_jaw_gripper(built):
    def body_width(name):
        return part_mesh(built[name], "body").extents[:2].min()

    new_training = [n for n in TRAINING_OBJECTS if n not in ORIGINAL]
    assert len(new_training) >= 12
    fitting = [n for n in new_training if 0.03 <= body_width(n) <= 0.075]
    assert len(fitting) >= 2 * len(new_training) // 3, fitting
    narrow = [n for n in NOVEL_WIDE_OBJECTS if body_width(n) < 0.075]
    assert 2 * len(narrow) >= len(NOVEL_WIDE_OBJECTS), narrow


def test_tools_lie_flat_and_toys_stand(built):
    for name in LYING:
        ext = built[name].extents
        assert ext[2] < ext[:2].min(), (name, ext)
    # a lying tool's graspable part is its long handle or shaft, and the head is apart from it
    hammer = built["hammer"]
    shaft, head = part_mesh(hammer, "body"), part_mesh(hammer, "head")
    assert shaft.extents[0] > 3 * shaft.extents[1] and head.extents[1] > 2 * shaft.extents[1]
    assert head.bounds[0, 0] > shaft.bounds[0, 0] + 0.5 * shaft.extents[0]
    # the car stands on its wheels only, the stacker's post rises above its rings
    car = built["toy-car"]
    low = car.mesh.triangles_center[:, 2] < 1e-6
    assert np.all(car.face_parts[low] == car.part_index("wheel"))
    stacker = built["ring-stacker"]
    assert part_mesh(stacker, "body").bounds[1, 2] > part_mesh(stacker, "ring").bounds[1, 2] + 0.02
    for name in ("bottle", "bottle-small"):
        obj = built[name]
        assert part_mesh(obj, "rim").bounds[0, 2] > 0.5 * obj.extents[2], name
        assert part_mesh(obj, "rim").extents[:2].max() < part_mesh(obj, "body").extents[:2].min()
    basket = built["basket"]
    arch = part_mesh(basket, "handle")
    assert arch.bounds[1, 2] > basket.params["height"] + 0.03
    assert arch.extents[0] > basket.params["width"]


def test_compound_shapes_are_the_same_on_every_build():
    for name in (COMPOUNDS[0], COMPOUNDS[-1], "stone", "pear"):
        a, b = make_object(name), make_object(name)
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices), name
        assert np.array_equal(a.mesh.faces, b.mesh.faces), name
        assert np.array_equal(a.face_parts, b.face_parts), name
    # and the seed is what makes them differ
    one = make_object(COMPOUNDS[0])
    other = make_object(COMPOUNDS[0], seed=one.params["seed"] + 100)
    assert other.volume != pytest.approx(one.volume, rel=1e-3)


def test_new_families_refuse_bad_parameters():
    with pytest.raises(InputError, match="seed"):
        make_object("compound-1", seed=1.5)
    with pytest.raises(InputError, match="pieces"):
        make_object("compound-1", pieces=20)
    with pytest.raises(InputError, match="wall"):
        make_object("bowl", wall=0.05)
    with pytest.raises(InputError, match="flat"):
        make_object("ball", flat=0.02)
    with pytest.raises(InputError, match="handle_reach"):
        make_object("basket", handle_reach=0.01)
    with pytest.raises(InputError, match="waist"):
        make_object("pear", waist=1.5)
    with pytest.raises(InputError, match="noise"):
        make_object("stone", noise=0.9)
    with pytest.raises(InputError, match="positive"):
        make_object("hammer", head_size=-0.01)


def test_support_margin_sees_a_toppling_object():
    import trimesh

    box = trimesh.creation.box((0.04, 0.06, 0.1))
    box.apply_translation((0.0, 0.0, 0.05))
    assert _support_margin(box.vertices, box.center_mass) == pytest.approx(0.02)
    # stood on an edge it touches the table along a line only
    T = trimesh.transformations.rotation_matrix(math.pi / 4, (1.0, 0.0, 0.0))
    edge = box.copy()
    edge.apply_transform(T)
    edge.apply_translation((0.0, 0.0, -edge.bounds[0, 2]))
    assert _support_margin(edge.vertices, edge.center_mass) == -math.inf
    # shifted over the edge of its own footprint it topples
    leaning = np.array(box.vertices)
    assert _support_margin(leaning, box.center_mass + (0.03, 0.0, 0.0)) < 0.0


def test_resting_transform_lays_a_solid_on_its_broadest_face():
    import trimesh

    slab = trimesh.creation.box((0.1, 0.06, 0.02))
    T_tilt = trimesh.transformations.rotation_matrix(1.0, (1.0, 2.0, 0.5))
    slab.apply_transform(T_tilt)
    T_rest = resting_transform(slab.vertices, slab.faces)
    rested = slab.copy()
    rested.apply_transform(T_rest)
    assert rested.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(rested.extents, (0.1, 0.06, 0.02), atol=1e-9)  # widest along x
    assert np.allclose(rested.bounds.mean(axis=0)[:2], 0.0, atol=1e-12)
    with pytest.raises(InputError):
        resting_transform(slab.vertices, slab.faces[:-1])  # not closed


def test_noise_field_and_random_pieces_are_seeded(rng):
    field = NoiseField.from_seed(7)
    points = rng.normal(size=(500, 3))
    values = field(points)
    assert values.shape == (500,) and np.all(np.abs(values) <= 1.0)
    assert np.array_equal(values, NoiseField.from_seed(7)(points))
    assert not np.allclose(values, NoiseField.from_seed(8)(points))
    pieces = random_pieces(5, 4, 0.05, 0.2)
    again = random_pieces(5, 4, 0.05, 0.2)
    assert len(pieces) == 4
    assert [p.volume() for p in pieces] == [p.volume() for p in again]
    with pytest.raises(InputError, match="max_extent"):
        random_pieces(5, 4, 0.05, 0.01)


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

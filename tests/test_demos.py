"""Demonstrations: the JSON file format, simulated views, and the opposition-axis heuristic."""

import dataclasses
import json

import numpy as np
import pytest

from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.library.demos import Demonstration, Observation, load_demonstrations
from graspmatch.poses import random_transforms
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import HeuristicConfig, heuristic_demonstrations, sensor_observation
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.objects import make_object
from graspmatch.sim.scene import make_scene

# few candidates, and the judge at one friction coefficient only: a hull per mu is the cost
FAST = HeuristicConfig(judge=JudgeConfig(mu_sweep=(0.6,)), n_spin=2, depths=(0.0,))


def _T(rng):
    return random_transforms(1, rng, 0.1)[0]


@pytest.fixture(scope="module")
def container():
    return make_object("container")


def _assert_same_demo(a, b):
    assert (a.id, a.hand, a.grasp_type, a.part) == (b.id, b.hand, b.grasp_type, b.part)
    np.testing.assert_array_equal(a.T_obj_wrist, b.T_obj_wrist)
    np.testing.assert_array_equal(a.q_grasp, b.q_grasp)
    for k in ("T_world_obj", "tactile", "kinesthetic"):
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
    oa, ob = a.observation, b.observation
    assert (oa.kind, oa.part_names, oa.object_name) == (ob.kind, ob.part_names, ob.object_name)
    for k in ("points", "faces", "normals", "labels", "viewpoint"):
        x, y = getattr(oa, k), getattr(ob, k)
        assert (x is None) == (y is None), k
        if x is not None:
            np.testing.assert_array_equal(x, y)
    assert dict(a.meta) == dict(b.meta)


@pytest.mark.parametrize("inline_limit", [10**9, 0])
def test_cloud_demonstration_round_trips_inline_and_as_npy(tmp_path, rng, inline_limit):
    pts = rng.normal(size=(200, 3)) * 0.05
    obs = Observation.from_cloud(pts, labels=rng.integers(0, 2, 200), part_names=("body", "handle"),
                                 object_name="thing", viewpoint=[0.0, 0.0, 1.0])
    demo = Demonstration("lab-007", obs, _T(rng), "franka", "pinch", [0.01, 0.01], "handle",
                         _T(rng), tactile=rng.random((3, 13, 6)), kinesthetic=rng.random(7),
                         meta={"operator": "A", "trial": 3})
    path = demo.save(tmp_path / "lab-007.json", inline_limit=inline_limit)
    npys = sorted(p.name for p in tmp_path.glob("*.npy"))
    assert (len(npys) > 0) == (inline_limit == 0)
    back = Demonstration.load(path)
    _assert_same_demo(demo, back)
    assert back.tactile.shape == (3, 13, 6) and back.kinesthetic.shape == (7,)
    d = json.loads(path.read_text())
    assert d["format"] == "graspmatch-demonstration" and d["version"] == 1


def test_mesh_demonstration_round_trips_and_catalogue_objects_are_saved_by_name(tmp_path, rng,
                                                                             container):
    import trimesh

    box = trimesh.creation.box(extents=(0.05, 0.06, 0.1))
    obs = Observation.from_mesh(box, np.zeros(len(box.faces), dtype=np.int64), ("body",), "box")
    a = Demonstration("m", obs, _T(rng), "franka", "parallel", [0.03, 0.03])
    _assert_same_demo(a, Demonstration.load(a.save(tmp_path / "m.json", inline_limit=0)))

    cat = Demonstration("c", Observation.from_sim_object(container), _T(rng), "franka", "pinch",
                        [0.0, 0.0], "rim")
    path = cat.save(tmp_path / "c.json")
    d = json.loads(path.read_text())
    assert d["observation"] == {"kind": "mesh", "object": "container", "catalogue": True}
    back = Demonstration.load(path)
    np.testing.assert_array_equal(back.observation.points, container.mesh.vertices)
    np.testing.assert_array_equal(back.observation.labels, container.face_parts)
    assert [x.id for x in load_demonstrations([tmp_path])] == ["c", "m"]


def test_millimetre_files_are_converted(tmp_path, rng):
    demo = Demonstration("u", Observation.from_cloud(rng.normal(size=(5, 3))), _T(rng), "franka",
                         "pinch", [0.0, 0.0])
    d = demo.to_json()
    d["units"] = "mm"
    p = tmp_path / "u.json"
    p.write_text(json.dumps(d))
    back = Demonstration.load(p)
    np.testing.assert_allclose(back.observation.points, demo.observation.points * 1e-3)
    np.testing.assert_allclose(back.T_obj_wrist[:3, 3], demo.T_obj_wrist[:3, 3] * 1e-3)
    np.testing.assert_array_equal(back.T_obj_wrist[:3, :3], demo.T_obj_wrist[:3, :3])


def test_bad_demonstration_files_say_what_is_wrong(tmp_path, rng):
    demo = Demonstration("b", Observation.from_cloud(rng.normal(size=(100, 3))), _T(rng),
                         "franka", "pinch", [0.0, 0.0])
    good = demo.to_json(tmp_path, inline_limit=0)
    points_file = good["observation"]["points"]
    assert (tmp_path / points_file).is_file()

    def write(d):
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(d))
        return p

    cases = [
        (dict(good, format="something"), "format"),
        (dict(good, version=7), "version"),
        ({k: v for k, v in good.items() if k != "T_obj_wrist"}, "T_obj_wrist"),
        (dict(good, T_obj_wrist=np.eye(4)[:3].tolist()), "T_obj_wrist"),
        (dict(good, observation=dict(good["observation"], points="../" + points_file)), ".."),
        (dict(good, observation=dict(good["observation"], points=str(tmp_path / points_file))),
         "absolute"),
        (dict(good, observation=dict(good["observation"], points="gone.npy")), "missing"),
    ]
    for d, words in cases:
        with pytest.raises(FileFormatError, match=words):
            Demonstration.load(write(d))
    # a pickled (object) array is refused
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match="pickle"):
        Demonstration.load(write(dict(good, q_grasp="obj.npy")))
    with pytest.raises(FileFormatError, match="not valid JSON"):
        (tmp_path / "trunc.json").write_text(json.dumps(good)[:50])
        Demonstration.load(tmp_path / "trunc.json")


def test_demonstration_checks_its_arguments(rng):
    obs = Observation.from_cloud(rng.normal(size=(10, 3)), part_names=("body",))
    with pytest.raises(InputError, match="part"):
        Demonstration("x", obs, np.eye(4), "franka", "pinch", [0.0, 0.0], part="handle")
    with pytest.raises(InputError, match="id"):
        Demonstration("../x", obs, np.eye(4), "franka", "pinch", [0.0, 0.0])
    with pytest.raises(InputError, match="T_obj_wrist"):
        Demonstration("x", obs, np.ones((4, 4)), "franka", "pinch", [0.0, 0.0])


def test_sensor_observation_lies_on_the_object_in_its_frame(container):
    import open3d as o3d

    scene = make_scene(container, seed=4)
    obs = sensor_observation(scene, 0, seed=1)
    assert obs.kind == "cloud" and obs.object_name == "container" and len(obs) > 1000
    mesh = o3d.t.geometry.RaycastingScene()
    mesh.add_triangles(o3d.core.Tensor(container.mesh.vertices.astype(np.float32)),
                       o3d.core.Tensor(container.mesh.faces.astype(np.uint32)))
    d = mesh.compute_distance(o3d.core.Tensor(obs.points.astype(np.float32))).numpy()
    assert np.median(d) < 0.003 and np.quantile(d, 0.99) < 0.01  # sensor noise only
    assert set(np.unique(obs.labels)) <= {0, 1}
    assert obs.viewpoint[2] > container.extents[2]  # the camera looks down at it
    surface, labels = obs.surface()
    assert len(surface) == len(labels) and len(surface) > 0.95 * len(obs)


@pytest.fixture(scope="module")
def rim_pinches(container):
    return heuristic_demonstrations(container, "franka", grasp_types=["pinch"], parts=["rim"],
                                    seed=3, config=FAST)


def test_heuristic_keeps_only_judged_grasps_from_above_or_the_side(container, rim_pinches):
    r = rim_pinches
    assert r.n_accepted > 0
    assert r.n_candidates == r.n_from_below + r.n_judged and r.n_from_below > 0
    assert sum(r.reasons.values()) == r.n_judged and r.reasons["ok"] == r.n_accepted
    scene = make_scene(container, seed=3)
    judge = GraspJudge(scene, "franka", config=FAST.judge)
    for d in r.demonstrations[:4]:
        np.testing.assert_allclose(d.T_world_obj, scene.T_world_target)
        T_world_wrist = d.T_world_obj @ d.T_obj_wrist
        assert T_world_wrist[2, 2] <= 0.1  # approach from above or the side
        v = judge.judge(T_world_wrist, d.grasp_type)
        assert v.success, v.reason
        np.testing.assert_allclose(d.q_grasp, v.q_final)
        assert d.part == "rim" and d.meta["epsilon"] > 0
        # the pads straddle the rim: their midpoint lies within a pad's reach of the part
        pads = load_hand("franka").contact_points(load_hand("franka").preshape("pinch"), "pinch")
        mid_obj = d.T_obj_wrist[:3, :3] @ pads.mean(0) + d.T_obj_wrist[:3, 3]
        assert abs(mid_obj[2] - container.extents[2]) < 0.03
    assert len({d.id for d in r.demonstrations}) == r.n_accepted


def test_heuristic_is_deterministic_for_a_seed(container, rim_pinches):
    config = FAST
    again = heuristic_demonstrations(container, "franka", grasp_types=["pinch"], parts=["rim"],
                                     seed=3, config=config)
    assert [d.id for d in again.demonstrations] == [d.id for d in rim_pinches.demonstrations]
    for a, b in zip(again.demonstrations, rim_pinches.demonstrations):
        np.testing.assert_array_equal(a.T_obj_wrist, b.T_obj_wrist)
    other = heuristic_demonstrations(container, "franka", grasp_types=["pinch"], parts=["rim"],
                                     seed=4, config=dataclasses.replace(FAST, through_part=False))
    assert other.n_candidates < rim_pinches.n_candidates

"""Templates and the template library: ROI crop, poses, the checked on-disk format, safe swaps."""

import hashlib
import json
import os
import shutil
import warnings

import numpy as np
import pytest

from graspmatch.cli import main
from graspmatch.exceptions import InputError, TemplateLibraryError
from graspmatch.library.demos import Demonstration, Observation
from graspmatch.library.templates import (DEFAULT_CLUSTERS, SparseTemplateWarning, Template,
                                          TemplateLibrary, build_library, make_template,
                                          select_demonstrations)
from graspmatch.obb import OrientedBox
from graspmatch.poses import rotation_angle
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import sensor_observation
from graspmatch.sim.judge import GraspJudge, JudgeConfig
from graspmatch.sim.objects import make_object, part_mesh
from graspmatch.sim.scene import make_scene

TCP = 0.1034  # Franka hand: pads' midpoint along the wrist's +z


def top_down(x_axis, tcp):
    """T_obj_wrist approaching along -z of the object, closing along x_axis, pads at tcp."""
    z = np.array([0.0, 0.0, -1.0])
    x = np.asarray(x_axis, float) / np.linalg.norm(x_axis)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.asarray(tcp, float) - TCP * z
    return T


def side_on(approach, closing, tcp):
    z = np.asarray(approach, float)
    x = np.asarray(closing, float)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.asarray(tcp, float) - TCP * z
    return T


@pytest.fixture(scope="module")
def mug():
    return make_object("mug-tall")


@pytest.fixture(scope="module")
def scene(mug):
    return make_scene(mug, seed=2)


@pytest.fixture(scope="module")
def demos(mug, scene):
    """A rim pinch 45 degrees from the handle, and a handle pinch, on the catalogue mesh."""
    judge = GraspJudge(scene, "franka", config=JudgeConfig(mu_sweep=(0.6,)))
    r, w, h = mug.params["radius"], mug.params["wall"], mug.params["height"]
    c = np.cos(np.pi / 4)
    T_rim = top_down([c, c, 0], [c * (r - w / 2), c * (r - w / 2), h - 0.008])
    zc = mug.params["handle_center"] * h
    bar = r - w / 2 + mug.params["handle_reach"]
    T_handle = side_on([-1, 0, 0], [0, 1, 0], [bar, 0, zc])
    obs = Observation.from_sim_object(mug)
    rng = np.random.default_rng(3)
    out = []
    for name, part, T in (("rim-pinch", "rim", T_rim), ("handle-pinch", "handle", T_handle)):
        v = judge.judge(scene.T_world_target @ T, "pinch")
        assert v.success, (name, v.reason)
        extra = dict(tactile=rng.random((3, 13, 6)), kinesthetic=rng.random(7)) \
            if part == "handle" else {}
        out.append(Demonstration(name, obs, T, "franka", "pinch", v.q_final, part,
                                 scene.T_world_target, meta={"epsilon": v.epsilon}, **extra))
    return out


@pytest.fixture(scope="module")
def lib(demos):
    return build_library(demos, n_points=3000)


def test_template_is_the_cube_roi_around_the_contacts_in_the_wrist_frame(demos, mug):
    demo = demos[0]
    t = make_template(demo, roi_size=0.06, n_points=3000)
    contacts = load_hand("franka").contact_points(demo.q_grasp, "pinch")
    np.testing.assert_allclose(t.roi_centre_wrist, contacts.mean(0))
    np.testing.assert_allclose(t.contacts_wrist, contacts)
    assert np.all(np.abs(t.points_wrist - t.roi_centre_wrist) <= 0.03 + 1e-6)
    assert t.points_wrist.dtype == np.float32 and len(t) > 300
    # the points lie on the mug: back in the object frame they are on its surface
    import open3d as o3d

    p_obj = t.points_wrist.astype(float) @ demo.T_obj_wrist[:3, :3].T + demo.T_obj_wrist[:3, 3]
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(mug.mesh.vertices.astype(np.float32)),
                     o3d.core.Tensor(mug.mesh.faces.astype(np.uint32)))
    dist = rc.compute_distance(o3d.core.Tensor(p_obj.astype(np.float32))).numpy()
    assert dist.max() < 1e-4
    np.testing.assert_allclose(np.linalg.norm(t.normals_wrist, axis=1), 1.0, atol=1e-5)
    assert t.obb_wrist.contains(t.points_wrist.astype(float), tol=1e-6).all()
    assert (t.cluster_name, t.cluster_id, t.grasp_type, t.hand) == ("body", 0, "pinch", "franka")
    assert t.source.object == "mug-tall" and t.source.part == "rim" and t.source.demo == demo.id
    dist_ = t.distribution()
    np.testing.assert_array_equal(dist_.positions, t.points_wrist.astype(float))
    assert dist_.kind == "s2p" and dist_.h == t.h


def test_pregrasp_backs_off_along_the_approach_and_retreat_lifts_in_the_world(demos):
    t = make_template(demos[1], n_points=2000)
    np.testing.assert_allclose(t.T_wrist_pregrasp, np.diag([1.0, 1, 1, 1]) + np.block(
        [[np.zeros((3, 3)), np.array([[0], [0], [-0.10]])], [np.zeros((1, 4))]]))
    T_world_wrist = demos[1].T_world_obj @ demos[1].T_obj_wrist
    lifted = T_world_wrist @ t.T_wrist_retreat
    np.testing.assert_allclose(lifted[:3, 3] - T_world_wrist[:3, 3], [0, 0, 0.15], atol=1e-12)
    np.testing.assert_allclose(lifted[:3, :3], T_world_wrist[:3, :3])


def test_small_templates_warn_and_an_empty_roi_is_an_error(demos):
    with pytest.warns(SparseTemplateWarning, match="fewer than 100"):
        t = make_template(demos[0], roi_size=0.008, n_points=2000)
    assert 0 < len(t) < 100
    T_far = demos[0].T_obj_wrist.copy()
    T_far[2, 3] += 1.0  # a metre above the mug
    far = Demonstration("far", demos[0].observation, T_far, "franka", "pinch", demos[0].q_grasp,
                        "rim")
    with pytest.raises(InputError, match="holds no observed point"):
        make_template(far, n_points=2000)


@pytest.mark.filterwarnings("ignore::graspmatch.library.templates.SparseTemplateWarning")
def test_adaptive_roi_follows_the_part_size(demos, mug):
    t = make_template(demos[1], adaptive=True, adaptive_factor=0.5, roi_limits=(0.01, 0.5),
                      n_points=3000)
    handle = OrientedBox.from_points(part_mesh(mug, "handle").vertices).extents.max()
    assert t.roi_size == pytest.approx(0.5 * handle, rel=0.1)
    clamped = make_template(demos[1], adaptive=True, roi_limits=(0.02, 0.03), n_points=3000)
    assert clamped.roi_size == 0.03


def test_the_grasped_part_is_inferred_from_the_labels(demos):
    d = demos[1]
    unnamed = Demonstration("u", d.observation, d.T_obj_wrist, "franka", "pinch", d.q_grasp)
    assert make_template(unnamed, n_points=2000).source.part == "handle"
    bare = Demonstration("b", Observation.from_cloud(d.observation.points), d.T_obj_wrist,
                         "franka", "pinch", d.q_grasp)
    with pytest.raises(InputError, match="which part"):
        make_template(bare)


def test_library_groups_and_selects_templates(lib):
    assert len(lib) == 2
    assert [c.name for c in lib.clusters] == ["body", "handle"]
    assert [t.id for t in lib.select(cluster="handle")] == ["handle-pinch"]
    assert [t.id for t in lib.select(cluster=0)] == ["rim-pinch"]
    assert len(lib.select(grasp_type="pinch", hand="franka")) == 2
    assert lib.select(hand="allegro") == [] and lib.select(grasp_type="parallel") == []
    assert lib["rim-pinch"].cluster_name == "body"
    with pytest.raises(KeyError):
        lib["nope"]
    with pytest.raises(KeyError):
        lib.select(cluster="spout")
    assert lib["handle-pinch"].tactile.shape == (3, 13, 6)


def test_saved_and_loaded_library_is_identical(lib, demos, tmp_path):
    lib.save(tmp_path / "lib", demos)
    back = TemplateLibrary.load(tmp_path / "lib")
    assert back == lib
    for a, b in zip(lib, back):
        for k in ("points_wrist", "normals_wrist", "weights", "T_wrist_retreat", "q_grasp",
                  "contacts_wrist", "tactile", "kinesthetic"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        np.testing.assert_array_equal(a.obb_wrist.rotation, b.obb_wrist.rotation)
    manifest = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert manifest["format"] == "graspmatch-templates" and manifest["version"] == 1
    # the demonstrations saved with it load and rebuild the same templates
    files = back.demonstration_files(tmp_path / "lib")
    assert len(files) == 2
    again = build_library([Demonstration.load(f) for f in files], n_points=3000)
    assert again == lib


def test_rebuilding_gives_byte_identical_files(demos, tmp_path):
    for name in ("a", "b"):
        build_library(demos, n_points=2000, seed=5).save(tmp_path / name, demos)
    files_a, files_b = (sorted(p.relative_to(tmp_path / n) for p in (tmp_path / n).rglob("*")
                               if p.is_file()) for n in ("a", "b"))
    assert files_a == files_b and len(files_a) > 8
    for f in files_a:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


@pytest.fixture
def saved(lib, tmp_path):
    path = tmp_path / "lib"
    lib.save(path)
    return path


def _edit(path, change):
    m = json.loads((path / "manifest.json").read_text())
    change(m)
    (path / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("change, words", [
    (lambda m: m["templates"][1].update(grasp_type="pnch"),
     r"manifest.json: templates\[1\].grasp_type: expected one of .*got 'pnch'"),
    (lambda m: m["templates"][0].pop("T_wrist_retreat"),
     r"templates\[0\]: missing key 'T_wrist_retreat'"),
    (lambda m: m["templates"][0].update(q_grasp=[0.0]),
     r"templates\[0\].q_grasp: expected shape \(2,\)"),
    (lambda m: m["templates"][0].update(n_points=5), r"templates\[0\].points: expected an array "),
    (lambda m: m["templates"][0].update(cluster_id=9), r"templates\[0\].cluster_id"),
    (lambda m: m.update(version=2), r"version: expected 1, got 2"),
    (lambda m: m.update(format="other"), r"format: expected 'graspmatch-templates'"),
    (lambda m: m["templates"][1].update(id=m["templates"][0]["id"]),
     r"templates\[1\].id: .*repeats"),
    (lambda m: m["templates"][0]["T_wrist_pregrasp"][0].__setitem__(0, 2.0),
     r"templates\[0\].T_wrist_pregrasp: .*not a rigid transform"),
])
def test_a_corrupted_manifest_names_the_file_and_the_json_path(saved, change, words):
    _edit(saved, change)
    with pytest.raises(TemplateLibraryError, match=words):
        TemplateLibrary.load(saved)


def test_broken_json_and_missing_or_changed_array_files_are_reported(saved):
    m = json.loads((saved / "manifest.json").read_text())
    points = saved / m["templates"][0]["points"]["file"]
    data = points.read_bytes()
    points.write_bytes(data[:-8] + b"\0" * 8)
    with pytest.raises(TemplateLibraryError, match=r"templates\[0\].points.sha256: .*corrupt"):
        TemplateLibrary.load(saved)
    points.unlink()
    with pytest.raises(TemplateLibraryError, match=r"templates\[0\].points.file: array file "
                                                   r"'arrays/rim-pinch.points.npy' is missing"):
        TemplateLibrary.load(saved)
    (saved / "manifest.json").write_text((saved / "manifest.json").read_text()[:200])
    with pytest.raises(TemplateLibraryError, match=r"manifest.json: not valid JSON \(line"):
        TemplateLibrary.load(saved)
    with pytest.raises(TemplateLibraryError, match="not a template library"):
        TemplateLibrary.load(saved / "arrays")


def test_a_pickled_array_is_refused_even_with_a_matching_checksum(saved):
    bad = saved / "arrays" / "evil.npy"
    np.save(bad, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    digest = hashlib.sha256(bad.read_bytes()).hexdigest()
    _edit(saved, lambda m: m["templates"][0].update(
        weights={"file": "arrays/evil.npy", "sha256": digest}))
    with pytest.raises(TemplateLibraryError, match="without pickle"):
        TemplateLibrary.load(saved)


@pytest.mark.parametrize("kind", ["dotdot", "absolute", "symlink"])
def test_file_names_cannot_point_outside_the_library(saved, tmp_path, kind):
    m = json.loads((saved / "manifest.json").read_text())
    entry = m["templates"][0]["points"]
    outside = tmp_path / "outside.npy"
    shutil.copy(saved / entry["file"], outside)
    if kind == "dotdot":
        name, words = "../outside.npy", r"'\.\.' component"
    elif kind == "absolute":
        name, words = str(outside), "is absolute"
    else:
        os.symlink(outside, saved / "arrays" / "link.npy")
        name, words = "arrays/link.npy", "outside"
    _edit(saved, lambda m: m["templates"][0]["points"].update(file=name))
    with pytest.raises(TemplateLibraryError, match=rf"templates\[0\].points.file: .*{words}"):
        TemplateLibrary.load(saved)


def _tree(path):
    return {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()}


def test_an_interrupted_build_leaves_the_old_library_whole(lib, demos, saved, monkeypatch):
    import graspmatch.files as files
    import graspmatch.library.templates as library

    before = _tree(saved)
    bigger = build_library(demos[:1], roi_size=0.1, n_points=2000)
    real = library._write_array
    calls = []

    def dying(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed mid-build")
        return real(*args)

    monkeypatch.setattr(library, "_write_array", dying)
    with pytest.raises(KeyboardInterrupt):
        bigger.save(saved)
    assert _tree(saved) == before and TemplateLibrary.load(saved) == lib
    assert sorted(p.name for p in saved.parent.iterdir()) == ["lib"]  # no temporary left

    monkeypatch.setattr(library, "_write_array", real)
    real_rename = os.rename

    def dying_rename(src, dst):  # killed between moving the old one away and the new one in
        if ".old-" in str(dst):
            real_rename(src, dst)
            raise OSError("killed during the swap")
        return real_rename(src, dst)

    monkeypatch.setattr(files.os, "rename", dying_rename)
    with pytest.raises(OSError):
        bigger.save(saved)
    monkeypatch.setattr(files.os, "rename", real_rename)
    assert _tree(saved) == before
    assert sorted(p.name for p in saved.parent.iterdir()) == ["lib"]

    bigger.save(saved)  # a complete build replaces it
    assert TemplateLibrary.load(saved) == bigger


def test_saving_refuses_to_replace_a_folder_that_is_not_a_library(lib, tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "cat.jpg").write_bytes(b"meow")
    with pytest.raises(TemplateLibraryError, match="Refusing to replace"):
        lib.save(tmp_path / "photos")
    assert (tmp_path / "photos" / "cat.jpg").read_bytes() == b"meow"


def test_template_and_library_check_their_arguments(lib):
    t = lib["rim-pinch"]
    with pytest.raises(InputError, match="unique"):
        TemplateLibrary([t, t])
    with pytest.raises(InputError, match="normals_wrist"):
        Template(**{**{k: getattr(t, k) for k in t.__dataclass_fields__},
                    "normals_wrist": t.normals_wrist[:-1]})
    with pytest.raises(InputError, match="cluster"):
        TemplateLibrary([t], clusters=DEFAULT_CLUSTERS[1:])


def test_selection_takes_turns_between_objects_and_groups(demos):
    import dataclasses

    many = []
    for i in range(3):
        for d in demos:
            T = d.T_obj_wrist.copy()
            T[2, 3] += 0.001 * i
            many.append(dataclasses.replace(d, id=f"{d.id}-{i}", T_obj_wrist=T,
                                            meta={"epsilon": float(i)}))
    chosen = select_demonstrations(many, per_cluster=2)
    assert [d.id for d in chosen] == ["rim-pinch-2", "rim-pinch-0", "handle-pinch-2",
                                      "handle-pinch-0"]


def test_a_template_aligned_back_lands_on_the_demonstrated_pose(mug, scene, demos):
    align = pytest.importorskip("graspmatch.core.alignment", reason="graspmatch.core.alignment is not there yet")
    view = sensor_observation(scene, 0, seed=1)
    demo = Demonstration("view-rim-pinch", view, demos[0].T_obj_wrist, "franka", "pinch",
                         demos[0].q_grasp, "rim", scene.T_world_target)
    t = make_template(demo)
    assert len(t) > 500
    scene_cloud, _ = view.surface()
    found = align.align(t.distribution(), scene_cloud, n_results=1, seed=0)
    T_found = found.T_scene_template[0]  # the wrist pose in the object frame
    err_t = np.linalg.norm(T_found[:3, 3] - demo.T_obj_wrist[:3, 3])
    err_r = rotation_angle(T_found[:3, :3], demo.T_obj_wrist[:3, :3])
    assert err_t < 0.005 and np.degrees(err_r) < 5.0, (err_t, np.degrees(err_r))


def test_cli_builds_lists_and_shows_a_library(demos, tmp_path, capsys):
    for d in demos:
        d.save(tmp_path / "demos" / f"{d.id}.json")
    out = tmp_path / "lib"
    assert main(["library", "build", str(tmp_path / "demos"), "-o", str(out), "--json",
                 "--quiet", "--points", "2000"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["templates"] == 2 and summary["bytes"]["total"] > 0
    assert main(["library", "list", str(out)]) == 0
    table = capsys.readouterr().out
    assert "handle-pinch" in table and "rim-pinch" in table and "mug-tall/handle" in table
    assert main(["library", "list", str(out), "--cluster", "handle", "--json"]) == 0
    assert [r["id"] for r in json.loads(capsys.readouterr().out)] == ["handle-pinch"]
    png = tmp_path / "t.png"
    assert main(["library", "show", str(out), "handle-pinch", "--png", str(png)]) == 0
    assert "handle (id 1)" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    assert main(["library", "show", str(out), "nope"]) == 1
    assert "No template 'nope'" in capsys.readouterr().err


def test_cli_generate_is_deterministic(tmp_path, capsys):
    args = ["library", "generate", "--objects", "container", "--n-spin", "2", "--part-views", "1",
            "--per-cluster", "2", "--seed", "1", "--quiet", "--json", "--points", "1500", "--grasp-types", "pinch",
            "--parts", "rim", "handle"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SparseTemplateWarning)
        assert main(args + ["-o", str(tmp_path / "a")]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert main(args + ["-o", str(tmp_path / "b")]) == 0
    assert summary["templates"] == 2
    assert summary["heuristic"][0]["accepted"] > 0
    assert _tree(tmp_path / "a") == _tree(tmp_path / "b")
    lib = TemplateLibrary.load(tmp_path / "a")
    assert {t.cluster_name for t in lib} == {"body"}  # the container has no handle
    # the part classifier is retrained with the library, on the container's views
    from graspmatch.learn.parts import CLASSIFIER_FILE, PartClassifier
    clf = PartClassifier.load(tmp_path / "a" / CLASSIFIER_FILE, library=lib)
    assert clf.clusters == ("body",) and len(clf.X_train_) >= 1


def test_approach_classes_split_top_oblique_and_side_grasps():
    from types import SimpleNamespace

    from graspmatch.library.templates import approach_class

    def demo(angle_deg):
        a = np.radians(angle_deg)
        T = np.eye(4)
        # wrist z (the approach) tilted from straight down by angle_deg about world x
        z = np.array([0.0, np.sin(a), -np.cos(a)])
        x = np.array([1.0, 0.0, 0.0])
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        return SimpleNamespace(T_world_obj=None, T_obj_wrist=T)

    assert [approach_class(demo(a)) for a in (0, 29, 31, 64, 66, 90, 120)] == [
        "top", "top", "oblique", "oblique", "side", "side", "side"]
    # the object's pose in the world turns the approach with it
    d = demo(0)
    R = np.eye(4)
    R[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    assert approach_class(SimpleNamespace(T_world_obj=R, T_obj_wrist=d.T_obj_wrist)) == "side"


def test_the_bundled_library_covers_the_training_objects():
    from graspmatch.data import default_library
    from graspmatch.sim.objects import TRAINING_OBJECTS

    lib = TemplateLibrary.load(default_library())
    body = lib.select(cluster="body", hand="franka")
    assert len(body) >= 40
    sources = {t.source.object for t in body}
    assert len(sources) >= 12 and sources <= set(TRAINING_OBJECTS)
    assert len(lib.select(cluster="body", hand="allegro")) >= 12

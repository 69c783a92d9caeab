"""Robot-ready output: the frames agree, the quaternion order is ROS's, and every output has a schema."""

import glob
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graspmatch.cli import main
from graspmatch.data import default_library, demo_scene
from graspmatch.engine import GraspEngine
from graspmatch.robots.hands import load_hand
from graspmatch.sim.labelled import LabelledCloud

SCHEMAS = Path(__file__).resolve().parent.parent / "docs" / "schemas"
DESCRIPTIONS = Path(__file__).resolve().parent.parent / "graspmatch" / "robots" / "descriptions"


def _validator(name):
    jsonschema = pytest.importorskip("jsonschema")
    from referencing import Registry, Resource

    resources = []
    for path in SCHEMAS.glob("*.schema.json"):
        schema = json.loads(path.read_text())
        resources.append((path.name, Resource.from_contents(schema)))
    registry = Registry().with_resources(resources)
    schema = json.loads((SCHEMAS / f"{name}.schema.json").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema, registry=registry)


@pytest.fixture(scope="module")
def result():
    cloud = LabelledCloud.load(demo_scene())
    engine = GraspEngine(default_library(), "franka")
    return engine, engine.query(cloud.points, cloud.part_mask("body"), k=3, seed=0,
                                viewpoint=cloud.viewpoint)


def test_link_wrist_and_tcp_frames_agree(result):
    engine, res = result
    hand = engine.hand
    assert res.grasps
    for g in res.grasps:
        np.testing.assert_allclose(g.T_world_link @ hand.T_root_wrist, g.T_world_wrist, atol=1e-12)
        np.testing.assert_allclose(g.T_world_tcp, g.T_world_wrist @ hand.T_wrist_tcp, atol=1e-12)
        d = g.to_dict()
        assert d["link"] == "panda_hand" == hand.root_link
        np.testing.assert_allclose(d["T_world_link"], g.T_world_link)
        np.testing.assert_allclose(d["approach"], g.T_world_wrist[:3, 2])
        assert d["hand_joint_names"] == list(hand.joint_names)
        # the TCP lies 10.34 cm along the approach from the wrist
        np.testing.assert_allclose(np.array(d["T_world_tcp"])[:3, 3],
                                   g.T_world_wrist[:3, 3] + 0.1034 * g.T_world_wrist[:3, 2],
                                   atol=1e-9)


def test_pose_is_the_tcp_with_a_scalar_last_quaternion(result):
    _, res = result
    for g in res.grasps:
        d = g.to_dict()
        T = np.array(d["T_world_tcp"])
        np.testing.assert_allclose(d["pose"]["position"], T[:3, 3])
        q = np.array(d["pose"]["quat_xyzw"])
        ref = Rotation.from_matrix(T[:3, :3]).as_quat()  # scipy: scalar-last (x, y, z, w)
        assert abs(abs(q @ ref) - 1.0) < 1e-9
        assert q[3] >= 0
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), T[:3, :3], atol=1e-9)


def test_query_json_validates_and_carries_format_and_frame(tmp_path, capsys):
    assert main(["query", str(demo_scene()), "--part-label", "body", "--k", "2", "--json",
                 "--frame-id", "table"]) == 0
    d = json.loads(capsys.readouterr().out)
    _validator("grasps").validate(d)
    assert (d["format"], d["version"], d["frame_id"], d["units"]) == ("graspmatch.grasps", 1,
                                                                      "table", "m")
    g = d["grasps"][0]
    assert len(g["arm_joint_names"]) == 7 and len(g["q_arm"]) == 7
    # the segmented path validates too
    assert main(["query", str(demo_scene()), "--k", "1", "--json", "--arm", "none"]) == 0
    _validator("grasps").validate(json.loads(capsys.readouterr().out))


def test_moveit_format_validates_and_matches_the_grasp(result, capsys):
    engine, res = result
    assert main(["query", str(demo_scene()), "--part-label", "body", "--k", "2",
                 "--format", "moveit", "--frame-id", "base"]) == 0
    out = json.loads(capsys.readouterr().out)
    _validator("moveit_grasps").validate(out)
    assert out and out[0]["grasp_pose"]["header"]["frame_id"] == "base"
    m = res.to_moveit("world")[0]
    g = res.grasps[0]
    p = m["grasp_pose"]["pose"]
    np.testing.assert_allclose([p["position"][k] for k in "xyz"], g.T_world_link[:3, 3])
    q = [p["orientation"][k] for k in "xyzw"]
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), g.T_world_link[:3, :3],
                               atol=1e-9)
    approach = m["pre_grasp_approach"]
    v = np.array([approach["direction"]["vector"][k] for k in "xyz"])
    np.testing.assert_allclose(v, g.T_world_wrist[:3, 2], atol=1e-6)  # along the approach axis
    assert approach["desired_distance"] == pytest.approx(
        np.linalg.norm(g.T_world_pregrasp[:3, 3] - g.T_world_wrist[:3, 3]))
    assert m["pre_grasp_posture"]["joint_names"] == list(engine.hand.joint_names)
    assert m["grasp_posture"]["points"][0]["positions"] == pytest.approx(list(g.q_grasp))


@pytest.mark.parametrize("path", sorted(glob.glob(str(DESCRIPTIONS / "*.json"))))
def test_hand_descriptions_validate(path):
    _validator("hand").validate(json.loads(Path(path).read_text()))
    load_hand(path)  # and the loader takes them


@pytest.mark.parametrize("path", sorted(glob.glob(str(DESCRIPTIONS / "arms" / "*.json"))))
def test_arm_descriptions_validate(path):
    from graspmatch.robots.arm import load_arm

    _validator("arm").validate(json.loads(Path(path).read_text()))
    assert load_arm(path, hand="franka").joint_names


def test_query_with_another_arm_by_name_and_by_file(tmp_path, capsys):
    from graspmatch.robots.arm import read_arm_description

    base = ["query", str(demo_scene()), "--part-label", "body", "--k", "1", "--json"]
    assert main(base + ["--arm", "ur5"]) == 0
    g = json.loads(capsys.readouterr().out)["grasps"]
    assert g, "the UR5 reaches no grasp on the demo scene"
    assert g[0]["arm_joint_names"][0] == "shoulder_pan_joint" and len(g[0]["q_arm"]) == 6
    d, _ = read_arm_description("ur5")
    path = tmp_path / "my_ur5.json"
    path.write_text(json.dumps(dict(d, name="my-ur5")))
    assert main(base + ["--arm", str(path)]) == 0
    assert json.loads(capsys.readouterr().out)["grasps"] == g
    assert main(base + ["--arm", "kuka"]) == 1
    assert "arm name among" in capsys.readouterr().err


def test_demonstrations_and_boxes_validate(capsys):
    demos = sorted(glob.glob(str(default_library() / "demos" / "*.json")))
    assert demos
    v = _validator("demonstration")
    for path in demos[:: max(1, len(demos) // 20)]:
        v.validate(json.loads(Path(path).read_text()))
    assert main(["segment", str(demo_scene()), "--json"]) == 0
    seg = json.loads(capsys.readouterr().out)
    box = _validator("obb")
    for o in seg["objects"]:
        for p in o["parts"]:
            box.validate(p["obb"])


def test_a_wrong_output_fails_its_schema(result):
    jsonschema = pytest.importorskip("jsonschema")
    _, res = result
    d = res.to_dict()
    d["grasps"][0]["pose"]["quat_xyzw"] = [0.0, 0.0, 1.0]  # three numbers: not a quaternion
    with pytest.raises(jsonschema.ValidationError):
        _validator("grasps").validate(d)


# --------------------------------------------------------------------------- depth images in


@pytest.fixture(scope="module")
def depth_files(tmp_path_factory):
    import open3d as o3d

    from graspmatch.sim.labelled import simulated_view

    scene, view, cloud = simulated_view("box", seed=3)
    folder = tmp_path_factory.mktemp("depth")
    K = view.K
    h, w = view.depth.shape
    (folder / "intrinsics.json").write_text(json.dumps(
        {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": w, "height": h}))
    (folder / "o3d_intrinsics.json").write_text(json.dumps(
        {"width": w, "height": h, "intrinsic_matrix": K.T.reshape(-1).tolist()}))
    (folder / "pose.json").write_text(json.dumps(view.T_world_camera.tolist()))
    np.save(folder / "depth.npy", np.nan_to_num(view.depth, nan=0.0))
    mm = np.round(np.nan_to_num(view.depth, nan=0.0) * 1000).astype(np.uint16)
    o3d.io.write_image(str(folder / "depth.png"), o3d.geometry.Image(mm))
    body = cloud.labels == cloud.label_names.index("box/body")
    # the labelled cloud holds the valid pixels in row-major order
    pixel = np.flatnonzero(np.isfinite(view.depth).reshape(-1))
    mask = np.zeros(h * w, np.uint8)
    mask[pixel[body]] = 255
    o3d.io.write_image(str(folder / "mask.png"), o3d.geometry.Image(mask.reshape(h, w)))
    np.save(folder / "cloud.npy", cloud.points)
    return folder, view, cloud


def test_back_projection_gives_the_view_s_points(depth_files):
    from graspmatch.depthio import read_depth_view

    folder, view, cloud = depth_files
    for intr in ("intrinsics.json", "o3d_intrinsics.json"):
        d = read_depth_view(folder / "depth.npy", folder / intr, folder / "pose.json")
        valid = np.isfinite(d.points).all(axis=1)
        np.testing.assert_array_equal(valid, np.isfinite(view.depth).reshape(-1))
        np.testing.assert_allclose(d.points[valid], cloud.points, atol=1e-6)
        np.testing.assert_allclose(d.viewpoint, view.T_world_camera[:3, 3])
    png = read_depth_view(folder / "depth.png", folder / "intrinsics.json", folder / "pose.json")
    valid = np.isfinite(png.points).all(axis=1)
    # millimetre depth: each point moves by at most half a millimetre along its ray (z/cos)
    err = np.linalg.norm(png.points[valid] - cloud.points, axis=1)
    assert err.max() < 0.0008


def test_a_query_from_a_depth_image_gives_the_cloud_s_grasps(depth_files, tmp_path, capsys):
    # Open3D back-projects through float32 depth: the points match the view's to 3e-8 m
    # (test above), and the query of the depth image is the query of that cloud as a file
    from graspmatch.depthio import read_depth_view

    folder, view, cloud = depth_files
    d = read_depth_view(folder / "depth.npy", folder / "intrinsics.json", folder / "pose.json")
    np.save(tmp_path / "projected.npy", d.points)  # one row per pixel, NaN where no return
    mask = np.asarray(__import__("open3d").io.read_image(str(folder / "mask.png"))).reshape(-1)
    np.save(tmp_path / "part.npy", mask > 0)
    common = ["--k", "2", "--json", "--arm", "none", "--seed", "1"]
    vp = ",".join(map(str, view.T_world_camera[:3, 3]))
    assert main(["query", str(tmp_path / "projected.npy"), "--part-indices",
                 str(tmp_path / "part.npy"), f"--viewpoint={vp}"] + common) == 0
    from_cloud = json.loads(capsys.readouterr().out)["grasps"]
    assert main(["query", "--depth", str(folder / "depth.npy"), "--intrinsics",
                 str(folder / "intrinsics.json"), "--camera-pose", str(folder / "pose.json"),
                 "--part-mask", str(folder / "mask.png")] + common) == 0
    from_depth = json.loads(capsys.readouterr().out)["grasps"]
    assert from_cloud and len(from_cloud) == len(from_depth)
    for a, b in zip(from_cloud, from_depth):
        assert a["template_id"] == b["template_id"]
        np.testing.assert_allclose(a["T_world_wrist"], b["T_world_wrist"], atol=1e-4)
    # the PNG in millimetres segments and queries too
    assert main(["segment", "--depth", str(folder / "depth.png"), "--intrinsics",
                 str(folder / "intrinsics.json"), "--camera-pose", str(folder / "pose.json"),
                 "--json"]) == 0
    seg = json.loads(capsys.readouterr().out)
    assert seg["objects"] and seg["objects"][0]["parts"][0]["cluster"] == "body"


@pytest.mark.parametrize("change,message", [
    ({"fx": 0}, "focal"),
    ({"width": 100}, "intrinsics say 100"),
    ({"height": "480"}, "whole number"),
])
def test_bad_intrinsics_are_one_line_errors(depth_files, tmp_path, capsys, change, message):
    folder, view, _ = depth_files
    d = json.loads((folder / "intrinsics.json").read_text())
    d.update(change)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    assert main(["segment", "--depth", str(folder / "depth.npy"), "--intrinsics", str(bad)]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_bad_depth_inputs_are_one_line_errors(depth_files, tmp_path, capsys):
    import open3d as o3d

    folder, view, _ = depth_files
    h, w = view.depth.shape
    zero = tmp_path / "zero.png"
    o3d.io.write_image(str(zero), o3d.geometry.Image(np.zeros((h, w), np.uint16)))
    small = tmp_path / "small.png"
    o3d.io.write_image(str(small), o3d.geometry.Image(np.full((10, 10), 255, np.uint8)))
    intr = str(folder / "intrinsics.json")
    cases = [
        (["segment", "--depth", str(zero), "--intrinsics", intr], "no return"),
        (["query", "--depth", str(folder / "depth.npy"), "--intrinsics", intr, "--part-mask",
          str(small)], "must match"),
        (["segment", "--depth", str(folder / "depth.npy")], "needs --intrinsics"),
        (["segment"], "Expected a SCENE file"),
        (["segment", str(folder / "cloud.npy"), "--depth", str(folder / "depth.npy"),
          "--intrinsics", intr], "not both"),
        (["segment", str(folder / "cloud.npy"), "--intrinsics", intr], "goes with --depth"),
    ]
    for argv, message in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (argv, err)


def test_the_frames_picture_is_drawn(tmp_path):
    from graspmatch.viz.hands import draw_hand_frames

    path = draw_hand_frames(load_hand("franka"), tmp_path / "frames.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000

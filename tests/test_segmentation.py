"""Segmentation: objects apart, parts apart, parts named; bad input gives a reason, not a crash."""

import json

import numpy as np
import pytest

from graspmatch.cli import main
from graspmatch.core.segmentation import (DESCRIPTOR_NAMES, SegmentConfig, part_descriptors,
                                          segment_geometry)
from graspmatch.data import default_library, demo_scene
from graspmatch.engine import GraspEngine
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.learn.parts import (CLASSIFIER_FILE, UNKNOWN, PartClassifier, label_parts,
                                    segment)
from graspmatch.library.templates import Cluster, TemplateLibrary
from graspmatch.sim.labelled import DISTRACTOR_GAP, LabelledCloud, simulated_view

VIEWPOINT = np.array([0.55, -0.45, 0.6])


@pytest.fixture(scope="module")
def classifier():
    return PartClassifier.load(default_library() / CLASSIFIER_FILE)


def _iou(a, b):
    return np.intersect1d(a, b).size / np.union1d(a, b).size


def _rows(cloud, prefix):
    return np.flatnonzero(np.isin(cloud.labels, [k for k, n in enumerate(cloud.label_names)
                                                 if n.startswith(prefix)]))


def _table(rng, n=20000, half=0.3):
    xy = rng.uniform(-half, half, size=(n, 2))
    return np.column_stack([xy, rng.normal(0, 0.0005, n)])


def _box_faces(rng, lo, hi, per_m2=600_000):
    """Points on the faces of an axis-aligned box that a sensor at VIEWPOINT sees (top, +x, -y)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    out = []
    for axis, value, other in ((2, hi[2], (0, 1)), (0, hi[0], (1, 2)), (1, lo[1], (0, 2))):
        area = np.prod(hi[list(other)] - lo[list(other)])
        n = int(area * per_m2)
        p = np.empty((n, 3))
        p[:, axis] = value
        for k in other:
            p[:, k] = rng.uniform(lo[k], hi[k], n)
        out.append(p)
    return np.vstack(out) + rng.normal(0, 0.0004, size=(sum(len(p) for p in out), 3))


# --------------------------------------------------------------------------- geometry


def test_touching_boxes_come_apart_at_their_concave_edge(rng):
    # a short box stands against a tall one, set back from its front: its top and front meet
    # the tall one's side concavely (flush, coplanar fronts would give no cue: docs/segmentation.md)
    a = _box_faces(rng, [0.0, 0.0, 0.0], [0.06, 0.06, 0.10])
    b = _box_faces(rng, [0.06, 0.015, 0.0], [0.13, 0.06, 0.05])
    b = b[b[:, 0] > 0.0605]  # b's faces start at the contact
    a = a[~((a[:, 0] > 0.0595) & (a[:, 2] < 0.05) & (a[:, 1] > 0.015))]  # a's side behind b
    pts = np.vstack([_table(rng), a, b])
    geo = segment_geometry(pts, VIEWPOINT)
    n_table = len(pts) - len(a) - len(b)
    rows_a = np.arange(n_table, n_table + len(a))
    rows_b = np.arange(n_table + len(a), len(pts))
    assert len(geo.objects) == 2, [len(o.indices) for o in geo.objects]
    best_a = max(_iou(rows_a, o.indices) for o in geo.objects)
    best_b = max(_iou(rows_b, o.indices) for o in geo.objects)
    # the lowest 6 mm of every face go with the table (SegmentConfig.table_height)
    assert best_a > 0.85 and best_b > 0.8
    np.testing.assert_allclose(np.abs(geo.support_plane[:3]), [0, 0, 1], atol=0.01)


def test_objects_a_few_millimetres_apart_are_two(classifier):
    _, _, cloud = simulated_view("can", seed=0, distractors=1, gap=DISTRACTOR_GAP, beside=True)
    seg = segment(cloud.points, cloud.viewpoint, classifier)
    names = sorted({n.split("/")[0] for n in cloud.label_names})
    assert len(names) == 2
    for name in names:
        truth = _rows(cloud, name + "/")
        assert max(_iou(truth, o.indices) for o in seg.objects) > 0.9, name


@pytest.mark.parametrize("name,seed", [("mug-tall", 3), ("jug", 1), ("pot", 2)])
def test_a_handle_comes_out_as_its_own_part_named_handle(classifier, name, seed):
    _, _, cloud = simulated_view(name, seed=seed)
    seg = segment(cloud.points, cloud.viewpoint, classifier)
    handle = _rows(cloud, f"{name}/handle")
    body = np.union1d(_rows(cloud, f"{name}/body"), _rows(cloud, f"{name}/rim"))
    parts = [p for _, p in seg.parts()]
    best = max(parts, key=lambda p: _iou(handle, p.indices))
    assert _iou(handle, best.indices) > 0.8
    assert best.cluster == "handle"
    main_part = max(parts, key=lambda p: _iou(body, p.indices))
    assert _iou(body, main_part.indices) > 0.8 and main_part.cluster == "body"


def test_every_row_is_in_one_part_at_most_and_indices_count_nan_rows(classifier):
    _, _, cloud = simulated_view("mug-tall", seed=3)
    pts = np.vstack([np.full((7, 3), np.nan), cloud.points])
    seg = segment(pts, cloud.viewpoint, classifier)
    seg_plain = segment(cloud.points, cloud.viewpoint, classifier)
    rows = np.concatenate([p.indices for _, p in seg.parts()])
    assert len(rows) == len(np.unique(rows))
    assert np.isfinite(pts[rows]).all()
    for o in seg.objects:
        np.testing.assert_array_equal(np.sort(np.concatenate([p.indices for p in o.parts])),
                                      o.indices)
    # the same parts, shifted by the 7 NaN rows in front
    np.testing.assert_array_equal(seg.objects[0].indices - 7, seg_plain.objects[0].indices)


def test_empty_only_table_and_too_small_give_a_reason(rng, classifier):
    empty = segment(np.zeros((0, 3)), VIEWPOINT, classifier)
    assert empty.objects == () and "finite points" in empty.reason
    nan = segment(np.full((50, 3), np.nan), VIEWPOINT, classifier)
    assert nan.objects == () and nan.reason
    table = segment(_table(rng), VIEWPOINT, classifier)
    assert table.objects == () and "only the table" in table.reason
    crumb = np.vstack([_table(rng), rng.normal([0, 0, 0.05], 0.003, size=(300, 3))])
    small = segment(crumb, VIEWPOINT, classifier, config=SegmentConfig(min_object_points=1000))
    assert small.objects == () and small.reason
    assert small.to_dict()["reason"] == small.reason


def test_bad_arguments_are_refused(classifier):
    with pytest.raises(InputError, match="shape"):
        segment(np.zeros((5, 2)), VIEWPOINT, classifier)
    with pytest.raises(InputError, match="min_probability"):
        segment(np.zeros((5, 3)), VIEWPOINT, classifier, min_probability=1.5)
    with pytest.raises(InputError, match="support_plane"):
        segment_geometry(np.ones((50, 3)), VIEWPOINT, support_plane=[0, 0, 0, 1])
    with pytest.raises(InputError, match="voxel"):
        SegmentConfig(voxel=0)


def test_descriptors_of_a_flat_patch(rng):
    p = np.column_stack([rng.uniform(0, 0.1, 2000), rng.uniform(0, 0.05, 2000),
                         np.full(2000, 0.02)])
    n = np.tile([0.0, 0.0, 1.0], (2000, 1))
    d = part_descriptors(p, n, np.zeros(2000), np.full((2000, 33), 1 / 33), p,
                         np.array([0.0, 0.0, 1.0, 0.0]))
    assert d.shape == (len(DESCRIPTOR_NAMES),)
    names = dict(zip(DESCRIPTOR_NAMES, d))
    assert names["extent_0"] == pytest.approx(0.1, abs=0.003)
    assert names["extent_1"] == pytest.approx(0.05, abs=0.003)
    assert names["extent_2"] == pytest.approx(0.0, abs=1e-9)
    assert names["normal_up_mean"] == pytest.approx(1.0)
    assert names["share_of_object"] == 1.0
    assert names["height_above_table"] == pytest.approx(0.02)


# --------------------------------------------------------------------------- the classifier


def test_classifier_round_trip_and_refusals(classifier, tmp_path):
    _, _, cloud = simulated_view("jug", seed=1)
    X, y = label_parts(cloud.points, cloud.labels, cloud.label_names, cloud.viewpoint,
                       (Cluster(0, "body", ("body", "rim")), Cluster(1, "handle", ("handle",))))
    assert set(y.tolist()) == {0, 1}
    path = classifier.save(tmp_path / "c.json")
    again = PartClassifier.load(path)
    np.testing.assert_array_equal(again.predict_proba(X), classifier.predict_proba(X))
    d = json.loads(path.read_text())
    with pytest.raises(FileFormatError, match="version"):
        PartClassifier.from_dict({**d, "version": 99})
    with pytest.raises(FileFormatError, match="descriptors"):
        PartClassifier.from_dict({**d, "descriptors": d["descriptors"][:-1]})
    with pytest.raises(FileFormatError, match="part-classifier"):
        PartClassifier.from_dict({**d, "format": "something else"})
    other = TemplateLibrary([], clusters=(Cluster(0, "lid", ("lid",)),))
    with pytest.raises(FileFormatError, match="not in the library"):
        PartClassifier.load(path, library=other)
    with pytest.raises(InputError, match="not fitted"):
        PartClassifier(["body"]).predict_proba(X)
    # a file that is not a classifier is not replaced
    (tmp_path / "notes.json").write_text("{}")
    with pytest.raises(InputError):
        classifier.save(tmp_path / "notes.json")


def test_below_the_threshold_a_part_is_unknown(classifier):
    _, _, cloud = simulated_view("mug-tall", seed=3)
    seg = segment(cloud.points, cloud.viewpoint, classifier, min_probability=1.0)
    assert any(p.cluster == UNKNOWN for _, p in seg.parts())
    plain = segment(cloud.points, cloud.viewpoint, False)
    assert all(p.cluster == UNKNOWN and p.probability == 0.0 for _, p in plain.parts())
    # the package's face: the bundled library's classifier by default
    import graspmatch
    top = graspmatch.segment(cloud.points, viewpoint=cloud.viewpoint)
    assert [p.cluster for _, p in top.parts()] == [p.cluster for _, p in
                                                   segment(cloud.points, cloud.viewpoint,
                                                           classifier).parts()]


# --------------------------------------------------------------------------- queries and the CLI


def test_query_without_a_part_names_object_part_and_cluster(classifier):
    cloud = LabelledCloud.load(demo_scene())
    engine = GraspEngine(default_library(), "franka")
    result = engine.query(cloud.points, None, k=3, seed=0, viewpoint=cloud.viewpoint)
    assert result.segmentation is not None and result.grasps
    for g in result.grasps:
        part = result.segmentation.object(g.object).parts[g.part]
        assert part.cluster == g.cluster
    d = result.to_dict()
    assert d["grasps"][0]["object"] == result.grasps[0].object
    part0 = d["segmentation"]["objects"][0]["parts"][0]
    assert part0["cluster"] in ("body", "handle", UNKNOWN)
    assert part0["points"] == len(result.segmentation.objects[0].parts[0].indices)
    assert "indices" not in part0  # the query's JSON keeps counts, not the row lists
    with pytest.raises(InputError, match=r"No object 9.*objects: \[0"):
        engine.query(cloud.points, None, k=1, seed=0, viewpoint=cloud.viewpoint, object_id=9)
    with pytest.raises(InputError, match="part=None"):
        engine.query(cloud.points, cloud.part_mask("body"), object_id=0)


def test_engine_without_a_classifier_refuses_a_query_without_a_part():
    lib = TemplateLibrary.load(default_library())
    engine = GraspEngine(lib, "franka")  # a library object has no folder: no classifier
    with pytest.raises(InputError, match="part classifier"):
        engine.query(np.zeros((100, 3)), None)


def test_cli_segment_json_npz_and_png(tmp_path, capsys):
    scene = tmp_path / "jug.npz"
    simulated_view("jug", seed=1)[2].save(scene)
    out, png = tmp_path / "parts.npz", tmp_path / "parts.png"
    assert main(["segment", str(scene), "--json", "-o", str(out), "--png", str(png)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert len(d["support_plane"]) == 4
    assert d["objects"] and set(d["objects"][0]) == {"id", "indices", "parts"}
    part = d["objects"][0]["parts"][0]
    assert set(part) == {"id", "cluster", "probability", "indices", "obb"}
    assert {"centre", "rotation", "extents"} <= set(part["obb"])
    assert png.stat().st_size > 1000
    labelled = LabelledCloud.load(out)
    clusters = sorted(p["cluster"] for o in d["objects"] for p in o["parts"])
    assert "handle" in clusters
    assert labelled.part_mask("object-0/handle").sum() > 0
    # the labelled cloud is what query --part-label reads
    assert main(["query", str(out), "--part-label", "object-0/body", "--k", "1", "--arm", "none",
                 "--json"]) == 0
    q = json.loads(capsys.readouterr().out)
    assert q["part_obb"] is not None and q["part_nonfinite"] == 0  # the part was found
    assert q["report"] and all(r["cluster"] for r in q["report"])  # and its templates tried
    # millimetres: the plane's offset and the boxes are in the units asked for
    assert main(["segment", str(scene), "--json", "--units", "mm"]) == 0
    mm = json.loads(capsys.readouterr().out)
    assert mm["objects"][0]["parts"][0]["obb"]["units"] == "mm"


def test_cli_query_without_a_part_and_bad_object(tmp_path, capsys):
    assert main(["query", str(demo_scene()), "--k", "2", "--json", "--arm", "none"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["grasps"] and all({"object", "part", "cluster"} <= set(g) for g in d["grasps"])
    assert main(["query", str(demo_scene()), "--object", "7", "--arm", "none"]) == 1
    err = capsys.readouterr().err
    assert "No object 7" in err and "objects: [0" in err
    with pytest.raises(SystemExit) as exc:  # argparse: --object and a part flag exclude each other
        main(["query", str(demo_scene()), "--object", "0", "--part-label", "body"])
    assert exc.value.code == 2


def test_cli_segment_empty_scene_and_missing_classifier(tmp_path, capsys):
    table = tmp_path / "table.npy"
    np.save(table, _table(np.random.default_rng(0)))
    assert main(["segment", str(table), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["objects"] == [] and "only the table" in d["reason"]
    lib = tmp_path / "lib"
    TemplateLibrary.load(default_library()).save(lib)
    assert main(["segment", str(table), "--library", str(lib)]) == 1
    assert "no part classifier" in capsys.readouterr().err

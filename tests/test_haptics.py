"""Tactile features, simulated readings, the GP success classifier, datasets and the CLI."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from graspmatch.exceptions import FileFormatError, InputError, RobotModelError
from graspmatch.learn.haptics import (
    ACTIVE_THRESHOLD,
    FEATURE_SETS,
    HapticsDataset,
    SuccessPredictor,
    TactileReading,
    classification_metrics,
    feature_matrix,
    feature_names,
    haptic_features,
    leave_one_out,
    load_dataset,
    pad_features,
    predict_success,
    reading_features,
    save_dataset,
    tactile_layout,
)
from graspmatch.robots.hands import load_hand
from graspmatch.sim.judge import Verdict
from graspmatch.sim.tactile import simulate_reading

SMALL = Path(__file__).resolve().parent / "data" / "haptics_small"
TCP = 0.1034  # Franka hand: TCP along the wrist's +z


# --------------------------------------------------------------------------- features


def test_centroid_and_pressure_match_hand_computed_moments():
    image = np.array([[50.0, 0.0, 0.0, 0.0],  # 50 is below the threshold: not active
                      [0.0, 200.0, 600.0, 0.0],
                      [0.0, 0.0, 200.0, 0.0]])
    # active: (y=1, x=1) 200, (y=1, x=2) 600, (y=2, x=2) 200
    # M00 = 1000, M10 = 1*200 + 2*600 + 2*200 = 1800, M01 = 1*200 + 1*600 + 2*200 = 1200, N = 3
    x, y, p = pad_features(image, active_threshold=100.0)
    assert x == pytest.approx(1.8) and y == pytest.approx(1.2) and p == pytest.approx(1000.0 / 3)


def test_single_taxel_centroid_is_its_index():
    image = np.zeros((13, 6))
    image[9, 4] = 3000.0
    np.testing.assert_allclose(pad_features(image), [4.0, 9.0, 3000.0])


def test_empty_pad_gets_the_centre_and_zero_pressure():
    for image in (np.zeros((13, 6)), np.full((13, 6), ACTIVE_THRESHOLD)):  # nothing above it
        f = pad_features(image)
        assert np.all(np.isfinite(f))
        np.testing.assert_allclose(f, [2.5, 6.0, 0.0])


def test_batch_features_with_pads_of_two_shapes_and_the_joint_feature():
    t = np.zeros((2, 2, 4, 5))
    t[0, 0, 3, 4] = 900.0   # pad 0 is (4, 5)
    t[0, 1, 0, 2] = 800.0   # pad 1 is (2, 3): (0, 2) is inside it
    t[1, 1, 3, 4] = 900.0   # outside pad 1's (2, 3): ignored, the pad is empty
    qm = np.array([[0.01, 0.02], [0.0, 0.0]])
    qd = np.array([[0.02, 0.00], [0.03, 0.03]])
    F = haptic_features(t, qm, qd, pad_shapes=[(4, 5), (2, 3)])
    assert F.shape == (2, 3 * 2 + 1)
    np.testing.assert_allclose(F[0], [4, 3, 900, 2, 0, 800, 0.03])
    np.testing.assert_allclose(F[1], [2, 1.5, 0, 1, 0.5, 0, 0.06])
    assert len(feature_names(["a", "b"], "haptics")) == 7
    assert feature_names(["a", "b"], "haptics+score")[-1] == "alignment_score"
    assert feature_matrix(F, [0.3, 0.4], "score").shape == (2, 1)
    with pytest.raises(InputError, match="needs alignment scores"):
        feature_matrix(F, None, "haptics+score")


# --------------------------------------------------------------------------- layout


@pytest.fixture(scope="module")
def franka():
    return load_hand("franka")


@pytest.fixture(scope="module")
def layout(franka):
    return tactile_layout(franka)


def test_layout_comes_from_the_hand_description(franka, layout):
    assert layout.pad_names == ("panda_leftfinger", "panda_rightfinger")
    assert layout.shapes == ((13, 6), (13, 6)) and layout.value_max == 5000
    for g in layout.pads:
        pad = franka.pads()[g.name]
        np.testing.assert_allclose(g.T_link_pad[:3, 2], pad.normal_link)
        np.testing.assert_allclose(g.T_link_pad[:3, 3], pad.point_link)
        pts = g.taxel_points_pad()
        assert pts.shape == (13, 6, 3)
        np.testing.assert_allclose(pts[6, 0], [0.0, -2.5 * g.pitch, 0.0])  # row 6 is the middle
    allegro = tactile_layout("allegro")
    assert len(allegro) == 4


def test_layout_rejects_a_row_axis_along_the_normal(franka):
    spec = {"pads": {"panda_leftfinger": {"rows": 3, "cols": 3, "pitch": 0.002, "row_axis": [0, 1, 0]}}}
    with pytest.raises(RobotModelError, match="row_axis"):
        tactile_layout(franka, spec)
    with pytest.raises(RobotModelError, match="among the hand's pads"):
        tactile_layout(franka, {"pads": {"panda_hand": {"rows": 3, "cols": 3, "pitch": 0.002,
                                                        "row_axis": [0, 0, 1]}}})


# --------------------------------------------------------------------------- simulation


def _pad_frames_world(franka, layout, T_world_wrist, q):
    T = franka.link_poses(q)
    return {g.name: T_world_wrist @ T[g.name] @ g.T_link_pad for g in layout.pads}


def _synthetic_verdict(franka, layout, q, patch_pad, tilt_deg=0.0):
    """A verdict with contacts at ``patch_pad`` (k, 2) on both pads, wrist at the origin.

    The outward target normals face each pad, turned by ``tilt_deg`` about the pad's y.
    """
    frames = _pad_frames_world(franka, layout, np.eye(4), q)
    pts, nrm, links = [], [], []
    a = math.radians(tilt_deg)
    for g in layout.pads:
        T = frames[g.name]
        n_pad = np.array([math.sin(a), 0.0, -math.cos(a)])  # outward target normal, pad frame
        for u, v in patch_pad:
            pts.append(T[:3, :3] @ [u, v, 0.0005] + T[:3, 3])
            nrm.append(T[:3, :3] @ n_pad)
            links.append(g.name)
    return Verdict(True, "ok", 0.1, contact_points=np.array(pts), contact_normals=np.array(nrm),
                   contact_links=tuple(links), q_final=np.asarray(q, float))


def test_oblique_contacts_leave_the_pad_silent(franka, layout, rng):
    q = np.array([0.02, 0.02])
    centre = [(0.0, 0.0), (0.003, 0.0), (0.0, 0.003)]
    for tilt, silent in ((70.0, True), (30.0, False)):
        v = _synthetic_verdict(franka, layout, q, centre, tilt)
        r = simulate_reading(v, franka, np.eye(4), "parallel", q, rng)
        active = [int((im > ACTIVE_THRESHOLD).sum()) for im in r.images]
        if silent:
            assert active == [0, 0], f"tilt {tilt}: {active} active taxels"
            np.testing.assert_allclose(reading_features(r)[[0, 1, 2]], [2.5, 6.0, 0.0])
        else:
            assert min(active) > 5, f"tilt {tilt}: {active} active taxels"


def test_thin_rim_gives_a_strong_central_reading(franka, layout, rng):
    q = np.array([0.002, 0.002])
    line = [(0.0, -0.008), (0.0, 0.008)]  # a rim edge across the middle of the pad
    face = [(-0.009, -0.008), (-0.009, 0.008), (0.009, -0.008), (0.009, 0.008)]  # a whole face
    rim = reading_features(simulate_reading(_synthetic_verdict(franka, layout, q, line), franka,
                                            np.eye(4), "pinch", q, rng))
    flat = reading_features(simulate_reading(_synthetic_verdict(franka, layout, q, face), franka,
                                             np.eye(4), "pinch", q, rng))
    for p in range(2):
        x, y, pressure = rim[3 * p: 3 * p + 3]
        assert abs(x - 2.5) < 0.3 and abs(y - 6.0) < 0.3  # central
        assert pressure > 2.0 * flat[3 * p + 2] > 0  # stronger than a face pressed by the same force
        # and, like a good face contact, centred: the readings share where they press
        assert abs(flat[3 * p] - 2.5) < 0.3 and abs(flat[3 * p + 1] - 6.0) < 0.3


def test_readings_saturate_and_stay_non_negative(franka, layout, rng):
    from graspmatch.sim.tactile import TactileSimConfig

    q = np.array([0.02, 0.02])
    v = _synthetic_verdict(franka, layout, q, [(0.0, 0.0)])
    r = simulate_reading(v, franka, np.eye(4), "parallel", q, rng, config=TactileSimConfig(grip_force=500.0))
    for im in r.images:
        assert im.max() == 5000.0 and im.min() >= 0.0
    assert np.abs(r.q_measured - q).max() < 0.002  # encoder noise only


@pytest.fixture(scope="module")
def box_scene():
    from graspmatch.sim.objects import make_object
    from graspmatch.sim.scene import make_scene

    return make_scene(make_object("box"), seed=3)


def _top_down(scene, tcp_obj):
    T = np.eye(4)
    z = np.array([0.0, 0.0, -1.0])
    x = np.array([1.0, 0.0, 0.0])
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.asarray(tcp_obj, float) - TCP * z
    return scene.T_world_target @ T


def test_pinch_on_nothing_lights_the_pads_by_self_contact(franka, box_scene, rng):
    from graspmatch.sim.judge import GraspJudge

    T = _top_down(box_scene, [0.0, 0.0, 0.4])
    v = GraspJudge(box_scene, franka).judge(T, "pinch")
    assert v.reason.startswith("closed on nothing") and len(v.contact_points) == 0
    q_demo = np.array([0.002, 0.002])  # a rim pinch's demonstration
    r = simulate_reading(v, franka, T, "pinch", q_demo, rng)
    f = reading_features(r)
    for p in range(2):
        x, y, pressure = f[3 * p: 3 * p + 3]
        assert abs(x - 2.5) < 0.3 and abs(y - 6.0) < 0.3, "the pads light up in their middle"
        assert pressure > 500.0
    # the kinesthetic feature tells it apart: the fingers closed fully, past the demonstration
    assert f[-1] == pytest.approx(0.004, abs=0.002)
    # a parallel grasp that holds the box does not touch by self-contact
    h = box_scene.target.extents[2]
    T2 = _top_down(box_scene, [0.0, 0.0, h - 0.025])
    v2 = GraspJudge(box_scene, franka).judge(T2, "parallel")
    assert v2.success
    f2 = reading_features(simulate_reading(v2, franka, T2, "parallel", v2.q_final, rng))
    assert f2[-1] < 0.002 and max(f2[2], f2[5]) > ACTIVE_THRESHOLD


# --------------------------------------------------------------------------- classifier


def _separable(rng, n=30):
    X = rng.normal(size=(n, 3))
    y = np.where(X[:, 0] + 0.2 * rng.normal(size=n) > 0, 1, -1)
    return X, y


def test_predictor_learns_and_round_trips_through_json(tmp_path, rng):
    X, y = _separable(rng)
    model = SuccessPredictor("haptics").fit(X, y)
    Xt = np.array([[2.0, 0, 0], [-2.0, 0, 0]])
    p = model.predict_proba(Xt)
    assert p[0] > 0.6 > 0.4 > p[1]  # the Laplace predictive probability is tempered towards 0.5
    assert model.length_scale_.shape == (3,)
    assert model.length_scale_[0] < model.length_scale_[1]  # the first feature matters most
    path = model.save(tmp_path / "model.json")
    d = json.loads(path.read_text())
    assert d["kernel"]["length_scale"] == model.length_scale_.tolist()
    back = SuccessPredictor.load(path)
    Xq = rng.normal(size=(20, 3))
    np.testing.assert_array_equal(back.predict_proba(Xq), model.predict_proba(Xq))
    assert back.feature_set == "haptics"


def test_one_class_training_predicts_that_class(rng):
    X = rng.normal(size=(5, 2))
    assert np.all(SuccessPredictor().fit(X, np.ones(5, int)).predict_proba(X) == 1.0)
    assert np.all(SuccessPredictor().fit(X, -np.ones(5, int)).predict(X) == -1)
    with pytest.raises(InputError, match="1 \\(success\\) or -1"):
        SuccessPredictor().fit(X, np.array([0, 1, 1, 0, 1]))


def _strip_reading(column, rng):
    """A one-pad reading (1 x 9 taxels) pressed at ``column``."""
    img = np.zeros((1, 9))
    img[0, column] = rng.uniform(800, 1200)
    return TactileReading(["pad"], [img], [0.0], [0.0])


def test_predict_success_says_when_to_regrasp(rng):
    cols = np.tile(np.arange(9), 3)
    X = np.stack([reading_features(_strip_reading(c, rng)) for c in cols])
    y = np.where(cols >= 5, 1, -1)  # grasps pressed towards the end of the pad hold
    model = SuccessPredictor("haptics", pad_names=["pad"]).fit(X, y)
    good = predict_success(model, _strip_reading(8, rng))
    bad = predict_success(model, _strip_reading(0, rng))
    assert good.probability > 0.6 > 0.4 > bad.probability
    assert not good.regrasp and bad.regrasp
    assert predict_success(model, _strip_reading(8, rng), threshold=0.99).regrasp  # a stricter user
    with pytest.raises(InputError, match="pads"):
        predict_success(model, TactileReading(["other"], [np.zeros((1, 9))], [0.0], [0.0]))
    score = np.where(y > 0, 0.8, 0.2) + rng.normal(0, 0.05, len(y))  # agrees with the pads
    with_score = SuccessPredictor("haptics+score").fit(np.column_stack([X, score]), y)
    with pytest.raises(InputError, match="needs alignment scores"):
        predict_success(with_score, _strip_reading(8, rng))
    reading = _strip_reading(4, rng)  # pressed mid-pad: the score tips it
    assert (predict_success(with_score, reading, score=0.8).probability
            > predict_success(with_score, reading, score=0.2).probability)


def test_metrics_and_leave_one_out_counts(rng):
    m = classification_metrics([1, 1, 1, -1, -1], [1, 1, -1, 1, -1])
    assert (m.tp, m.tn, m.fp, m.fn) == (2, 1, 1, 1)
    assert m.accuracy == pytest.approx(0.6) and m.precision == pytest.approx(2 / 3)
    assert m.recall == pytest.approx(2 / 3) and m.f1 == pytest.approx(2 / 3)
    none = classification_metrics([1, -1], [-1, -1])
    assert none.precision == 0.0 and none.f1 == 0.0
    X, y = _separable(rng, 16)
    cv = leave_one_out(X, y, "haptics")
    assert len(cv) == 16 and len(cv.metrics) == 16
    assert cv.metrics.tp + cv.metrics.fn == int(np.sum(y == 1))
    assert cv.metrics.accuracy > 0.7


# --------------------------------------------------------------------------- datasets


def _tiny_dataset(rng, G=6):
    readings = [TactileReading(["l", "r"], [rng.uniform(0, 3000, (4, 3)), rng.uniform(0, 3000, (4, 3))],
                               rng.normal(size=2), rng.normal(size=2)) for _ in range(G)]
    y = np.array([1, -1] * (G // 2))
    return HapticsDataset.from_readings(readings, y, rng.uniform(size=G), hand="test",
                                        joint_names=("j1", "j2"), score_kind="made up")


def test_dataset_round_trip(tmp_path, rng):
    ds = _tiny_dataset(rng)
    save_dataset(tmp_path / "d", ds)
    m = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert m["format"] == "graspmatch-haptics" and m["version"] == 1 and m["count"] == 6
    back = load_dataset(tmp_path / "d")
    assert back.pad_names == ("l", "r") and back.pad_shapes == ((4, 3), (4, 3)) and len(back) == 6
    np.testing.assert_allclose(back.tactile, ds.tactile, rtol=1e-6)  # stored as float32
    np.testing.assert_array_equal(back.q_demo, ds.q_demo)
    np.testing.assert_array_equal(back.outcome, ds.outcome)
    np.testing.assert_allclose(back.haptic_features(), ds.haptic_features(), rtol=1e-5)


def test_dataset_errors_name_the_file_and_the_shape(tmp_path, rng):
    folder = save_dataset(tmp_path / "d", _tiny_dataset(rng))
    np.save(folder / "q_demo.npy", np.zeros((6, 3)))
    with pytest.raises(FileFormatError, match=r"q_demo.npy with shape \(6, 2\).*got \(6, 3\)"):
        load_dataset(folder)
    np.save(folder / "q_demo.npy", np.zeros((6, 2)))
    np.save(folder / "outcome.npy", np.array([1, 0, 1, 1, -1, 1]))
    with pytest.raises(FileFormatError, match="outcome.npy"):
        load_dataset(folder)
    np.save(folder / "outcome.npy", np.array(["a"] * 6, dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match="outcome.npy"):
        load_dataset(folder)
    with pytest.raises(FileFormatError, match="manifest.json"):
        load_dataset(tmp_path / "nowhere")


def test_the_small_example_dataset_is_in_the_documented_format():
    ds = load_dataset(SMALL)
    assert len(ds) == 20 and 0 < ds.positives < 20
    assert ds.tactile.shape == (20, 2, 13, 6) and ds.q_measured.shape == (20, 2)
    assert ds.score is not None and "proxy" in ds.score_kind
    assert ds.hand == "franka" and ds.pad_names == tactile_layout("franka").pad_names


# --------------------------------------------------------------------------- CLI


def test_cli_evaluate_prints_the_table_and_json(capsys):
    from graspmatch.cli import main

    assert main(["haptics", "evaluate", str(SMALL), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["grasps"] == 20
    assert [r["feature_set"] for r in out["results"]] == list(FEATURE_SETS)
    for r in out["results"]:
        assert r["tp"] + r["tn"] + r["fp"] + r["fn"] == 20
        assert r["tp"] + r["fn"] == out["successes"]
    assert main(["haptics", "evaluate", str(SMALL), "--feature-sets", "score"]) == 0
    text = capsys.readouterr().out
    for col in ("accuracy", "precision", "recall", "F1", "TP", "TN", "FP", "FN", "score"):
        assert col in text


def test_cli_train_writes_a_model_and_errors_exit_1(tmp_path, capsys):
    from graspmatch.cli import main

    model = tmp_path / "m.json"
    assert main(["haptics", "train", str(SMALL), "--out", str(model)]) == 0
    loaded = SuccessPredictor.load(model)
    ds = load_dataset(SMALL)
    p = np.array([predict_success(loaded, ds.reading(i)).probability
                  for i in range(len(ds.outcome))])
    # the trained model tells its own successes from its failures (0.82 against 0.22)
    assert p[ds.outcome == 1].mean() > p[ds.outcome != 1].mean() + 0.3
    assert main(["haptics", "evaluate", str(tmp_path / "missing")]) == 1
    assert "manifest.json" in capsys.readouterr().err
    assert main(["haptics"]) == 2


def test_cli_copies_of_the_constants_agree():
    from graspmatch.cli import haptics as cmd_haptics

    assert cmd_haptics.FEATURE_SETS == FEATURE_SETS
    assert cmd_haptics.ACTIVE_THRESHOLD == ACTIVE_THRESHOLD

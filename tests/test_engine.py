"""The grasp engine: equivariance, fallback past a blocked grasp, unreachable parts, reuse."""

from pathlib import Path

import numpy as np
import pytest

from graspmatch.data import default_library
from graspmatch.engine import GraspEngine, rank_key
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.poses import random_transforms
from graspmatch.robots.arm import load_arm
from graspmatch.sim.labelled import simulated_view

TEMPLATES = default_library()


@pytest.fixture(scope="module")
def library():
    lib = TemplateLibrary.load(TEMPLATES)
    body = lib.select(cluster="body", hand="franka")
    return TemplateLibrary(body, clusters=lib.clusters)


@pytest.fixture(scope="module")
def box_view():
    scene, view, cloud = simulated_view("container", seed=11)
    return scene, cloud


def _engine(library, T_world_base):
    return GraspEngine(library, "franka", arm=load_arm("panda", "franka", T_world_base=T_world_base))


def _query(engine, cloud, points=None, viewpoint=None, seed=3):
    points = cloud.points if points is None else points
    vp = cloud.viewpoint if viewpoint is None else viewpoint
    return engine.query(points, cloud.part_mask("body"), k=3, seed=seed, viewpoint=vp)


@pytest.fixture(scope="module")
def box_result(library, box_view):
    scene, cloud = box_view
    engine = _engine(library, cloud.T_world_base)
    return engine, _query(engine, cloud)


def test_finds_grasps_and_reports(box_result):
    engine, result = box_result
    assert len(result) >= 1
    counts = result.rejection_counts()
    assert counts["templates"] == len(engine.library.select(cluster="body", hand="franka"))
    assert len(result) == min(3, counts["feasible_templates"])
    # ranked by the combined key: grasps that hold first, then the margin-weighted score
    keys = [rank_key(g, "combined", engine.config.mu) for g in result]
    assert keys == sorted(keys, reverse=True)
    for g in result:
        assert set(g.quality) == {"epsilon", "contacts", "friction_margin_deg"}
        assert g.quality["contacts"] >= 2 and g.completion["method"] in ("symmetry", "extrude")
        assert g.q_arm is not None and g.q_arm.shape == (7,)
        # the arm's forward kinematics reaches the returned wrist pose
        np.testing.assert_allclose(engine.arm.fk(g.q_arm), g.T_world_wrist, atol=2e-3)
        # pre-grasp backs off along the approach (+z of the wrist)
        back = g.T_world_wrist[:3, 3] - g.T_world_pregrasp[:3, 3]
        assert back @ g.T_world_wrist[:3, 2] > 0.05
        assert g.T_world_retreat[2, 3] > g.T_world_wrist[2, 3] + 0.1


def test_moving_scene_and_base_moves_every_grasp(library, box_view, box_result):
    scene, cloud = box_view
    _, result = box_result
    T = random_transforms(1, np.random.default_rng(4), 0.3)[0]
    moved_pts = cloud.points @ T[:3, :3].T + T[:3, 3]
    engine = _engine(library, T @ cloud.T_world_base)
    moved = _query(engine, cloud, moved_pts, T[:3, :3] @ cloud.viewpoint + T[:3, 3])
    assert [g.template_id for g in moved] == [g.template_id for g in result]
    for a, b in zip(result, moved):
        want = T @ a.T_world_wrist
        assert np.linalg.norm(want[:3, 3] - b.T_world_wrist[:3, 3]) < 0.005
        R = want[:3, :3].T @ b.T_world_wrist[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 5.0


def test_an_obstacle_on_the_best_grasp_gives_the_next_feasible_one(library, box_view, box_result):
    scene, cloud = box_view
    engine, result = box_result
    best = result.best
    assert len(result) >= 2
    # a slab of clutter where the back of the best grasp's hand would be, clear of the object
    rng = np.random.default_rng(0)
    slab_wrist = np.column_stack([rng.uniform(-0.03, 0.03, 2000), rng.uniform(-0.02, 0.02, 2000),
                                  rng.uniform(-0.02, 0.0, 2000)])
    slab = slab_wrist @ best.T_world_wrist[:3, :3].T + best.T_world_wrist[:3, 3]
    points = np.vstack([cloud.points, slab])
    part = np.concatenate([cloud.part_mask("body"), np.zeros(len(slab), bool)])
    blocked = engine.query(points, part, k=3, seed=3, viewpoint=cloud.viewpoint)
    # the best grasp's pose now collides with the clutter ...
    from graspmatch.robots.collision import check_hand

    prepared = engine.prepare_scene(points, cloud.viewpoint)
    T_canon_best = np.linalg.inv(prepared.T_world_canon) @ best.T_world_wrist
    hit = check_hand(prepared.environment, engine.hand, T_canon_best, best.q_preshape)
    assert hit and hit.obstacle == "points"
    # ... so the engine returns other feasible grasps, none at the blocked pose
    assert len(blocked) >= 1
    for g in blocked:
        same = np.linalg.norm(g.T_world_wrist[:3, 3] - best.T_world_wrist[:3, 3]) < 0.01
        assert not (same and g.template_id == best.template_id)


def test_part_out_of_reach_gives_an_empty_result_that_says_ik(library, box_view):
    scene, cloud = box_view
    far = np.eye(4)
    far[:3, 3] = cloud.T_world_base[:3, 3] + [-1.5, 0, 0]
    result = _query(_engine(library, far), cloud)
    assert len(result) == 0 and result.best is None
    counts = result.rejection_counts()
    assert counts["ik"] >= 1 and counts["feasible_templates"] == 0
    reasons = {f["reason"] for r in result.report for f in r.ik_failures}
    assert "out_of_workspace" in reasons


def test_scene_is_prepared_once(box_result, box_view):
    engine, _ = box_result
    _, cloud = box_view
    a = engine.prepare_scene(cloud.points, cloud.viewpoint)
    b = engine.prepare_scene(cloud.points.copy(), cloud.viewpoint)
    assert a is b


def test_free_space_only_with_a_known_sensor(box_result, box_view):
    """The camera's position, mapped into the working frame, becomes the scene
    distribution's viewpoint; without one nothing is assumed."""
    engine, _ = box_result
    _, cloud = box_view
    seen = engine.prepare_scene(cloud.points, cloud.viewpoint)
    T = seen.T_world_canon
    np.testing.assert_allclose(T[:3, :3] @ seen.distribution.viewpoint + T[:3, 3],
                               cloud.viewpoint, atol=1e-5)
    blind = engine.prepare_scene(cloud.points[::2])
    assert blind.distribution.viewpoint is None


def test_bad_input(library, box_view):
    _, cloud = box_view
    engine = GraspEngine(library, "franka")
    with pytest.raises(InputError, match="mask"):
        engine.query(cloud.points, np.ones(5, bool))
    with pytest.raises(InputError, match="hand 'allegro'"):
        GraspEngine(library, "allegro")
    with pytest.raises(InputError, match="cluster"):
        engine.query(cloud.points, cloud.part_mask("body"), cluster="handle")


def test_predict_success_says_when_to_regrasp(box_result):
    from graspmatch.learn.haptics import SuccessPredictor, load_dataset, reading_features

    _, result = box_result
    data = load_dataset(Path(__file__).resolve().parent / "data" / "haptics_small")
    readings = [data.reading(i) for i in range(len(data.outcome))]
    predictor = SuccessPredictor("haptics", pad_names=data.pad_names)
    predictor.fit(np.array([reading_features(r, feature_set="haptics") for r in readings]),
                  data.outcome)
    never, nxt = result.predict_success(0, readings[0], predictor, threshold=0.0)
    assert not never.regrasp and nxt is None
    always, nxt = result.predict_success(0, readings[0], predictor, threshold=1.0)
    assert always.regrasp and always.probability == never.probability  # the same grasp
    assert nxt is (result.grasps[1] if len(result) > 1 else None)


def test_the_search_keeps_the_hand_above_the_table(library, box_view):
    """With the support plane in the search, no candidate puts the preshape hand more
    than the largest back-off into the table; without it many do."""
    from graspmatch.core.alignment import align

    _, cloud = box_view
    engine = GraspEngine(library, "franka")
    prepared = engine.prepare_scene(cloud.points, cloud.viewpoint)
    obb, _ = engine.locate_part(prepared, cloud.part_mask("body"))
    n, d = prepared.environment.support_plane
    slack = max(engine.config.backoff)
    sunk = {True: 0, False: 0}
    total = {True: 0, False: 0}
    for t in library.select(hand="franka"):
        hull = engine._hand_hull(t.q_preshape)
        for on in (True, False):
            keep = engine._keep_above(prepared, t.q_preshape) if on else None
            al = align(engine.template_distribution(t), prepared.distribution, part=obb,
                       n_results=12, seed=5, config=engine.config.align_config(),
                       keep_above=keep)
            depth = [((hull @ T[:3, :3].T + T[:3, 3]) @ n + d).min() for T in al.T_scene_template]
            sunk[on] += int(np.sum(np.array(depth) < -slack - 1e-9))
            total[on] += len(al)
    assert sunk[True] == 0 and total[True] >= 20
    assert sunk[False] >= 10


def test_query_cli_viewpoint_is_parsed_in_scene_units():
    from graspmatch.cli.query import parse_viewpoint

    np.testing.assert_array_equal(parse_viewpoint("350,-250,400"), [350.0, -250.0, 400.0])
    for bad in ("1,2", "a,b,c", "1,2,nan"):
        with pytest.raises(InputError, match="--viewpoint expects x,y,z"):
            parse_viewpoint(bad)

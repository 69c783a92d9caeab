"""Closing check, refinement and ranking of the engine against the world's judge."""

import numpy as np
import pytest

from graspmatch.core.alignment import align, score_poses
from graspmatch.data import default_library
from graspmatch.engine import EngineConfig, GraspEngine, rank_key
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.sim.judge import GraspJudge
from graspmatch.sim.labelled import simulated_view


def _view(engine, name, seed):
    scene, _, cloud = simulated_view(name, seed=seed)
    prepared = engine.prepare_scene(cloud.points, cloud.viewpoint)
    mask = cloud.part_mask("body") | cloud.part_mask("rim")
    obb, part_points, _ = engine._locate(prepared, mask)
    return scene, prepared, obb, part_points, engine._part_context(prepared, part_points)


@pytest.fixture(scope="module")
def views(world):
    engine = world[0]
    return [_view(engine, name, seed) for name, seed in (("can", 4), ("container", 2),
                                                          ("bottle", 1))]


@pytest.fixture(scope="module")
def world():
    lib = TemplateLibrary.load(default_library())
    engine = GraspEngine(lib, "franka")
    scene, _, cloud = simulated_view("can", seed=4)
    prepared = engine.prepare_scene(cloud.points, cloud.viewpoint)
    mask = cloud.part_mask("body") | cloud.part_mask("rim")
    obb, part_points, _ = engine._locate(prepared, mask)
    ctx = engine._part_context(prepared, part_points)
    return engine, scene, cloud, prepared, obb, part_points, ctx, mask


def _candidates(engine, prepared, obb, n_templates=6, per_template=8):
    out = []
    for t in engine.library.select(cluster="body", hand="franka")[:n_templates]:
        al = align(engine.template_distribution(t), prepared.distribution, part=obb,
                   n_results=per_template, seed=0, config=engine.config.align_config(),
                   keep_above=engine._keep_above(prepared, t.q_preshape))
        out += [(t, T, float(s)) for T, s in zip(al.T_scene_template, al.scores)]
    return out


def test_the_closing_check_agrees_with_the_judge_on_the_same_poses(world, views):
    engine = world[0]
    agree = n = 0
    table = {}
    for scene, prepared, obb, part_points, ctx in views:
        judge = GraspJudge(scene, engine.hand)
        for t, T, _ in _candidates(engine, prepared, obb):
            T, _, col = engine._clear(prepared, T, t, part_points, ctx)
            if col:
                continue
            c = engine._close(T, t, ctx, epsilon=True)
            v = judge.judge(prepared.T_world_canon @ T, t.grasp_type)
            n += 1
            agree += bool(c.holds) == bool(v.success)
            table[(bool(c.holds), bool(v.success))] = table.get((bool(c.holds), bool(v.success)), 0) + 1
    assert n >= 30
    rate = agree / n
    print(f"closing check and judge agree on {agree} of {n} poses ({100 * rate:.0f}%); "
          f"(holds, judge ok): {table}")
    # a grasp the check says holds is one the judge accepts: what the ranking relies on
    holds = table.get((True, True), 0) + table.get((True, False), 0)
    assert holds >= 5 and table.get((True, True), 0) / holds >= 0.8
    assert rate >= 0.7


def test_refinement_never_returns_a_colliding_pose_or_leaves_the_fit(world, views):
    engine = world[0]
    tried = found = 0
    for scene, prepared, obb, part_points, ctx in views:
        for t, T, score in _candidates(engine, prepared, obb, n_templates=6, per_template=4):
            tried += 1
            better = engine._refine(T, score, t, prepared, obb, part_points, ctx)
            if better is None:
                continue
            found += 1
            Tr, sr, _, closing = better
            assert engine._collides(prepared, Tr, t, part_points, ctx) is None
            assert closing.ok
            assert sr >= engine.config.refine_keep * score - 1e-9
            again = score_poses(engine.template_distribution(t), prepared.distribution, Tr[None],
                                part=obb, config=engine.config.align_config())[0]
            assert again == pytest.approx(sr, rel=1e-9)
    print(f"refinement found a better pose for {found} of {tried} candidates")
    assert tried >= 30 and found >= 1


def test_score_poses_matches_the_alignment_scores(world):
    engine, _, _, prepared, obb, _, _, _ = world
    t = engine.library.select(cluster="body", hand="franka")[0]
    al = align(engine.template_distribution(t), prepared.distribution, part=obb, n_results=4,
               seed=0, config=engine.config.align_config())
    s = score_poses(engine.template_distribution(t), prepared.distribution, al.T_scene_template,
                    part=obb, config=engine.config.align_config())
    np.testing.assert_allclose(s, al.scores, rtol=1e-9, atol=1e-12)


def test_every_grasp_reports_quality_and_completion_and_the_ranking_holds(world):
    engine, scene, cloud, prepared, obb, part_points, ctx, mask = world
    for rank in ("score", "quality", "combined"):
        e = GraspEngine(engine.library, "franka", config=EngineConfig(rank=rank))
        res = e.query(cloud.points, mask, cluster="body", k=5, seed=1, viewpoint=cloud.viewpoint)
        assert len(res) >= 1
        keys = [rank_key(g, rank, e.config.mu) for g in res]
        assert keys == sorted(keys, reverse=True)
        assert res.completion["method"] in ("symmetry", "extrude")
        d = res.to_dict()
        for g in d["grasps"]:
            assert set(g["quality"]) == {"epsilon", "contacts", "friction_margin_deg"}
            assert g["completion"]["method"] == res.completion["method"]
        counts = res.rejection_counts()
        assert counts["templates"] == len(res.report)
        assert counts["screened_out"] == sum(r.screened_out for r in res.report)


def test_without_closing_check_or_completion_the_grasps_carry_none():
    scene, _, cloud = simulated_view("can", seed=4)
    lib = TemplateLibrary.load(default_library())
    e = GraspEngine(lib, "franka", config=EngineConfig(closing_check=False, completion=None,
                                                       prescreen=4, prescreen_limit=4))
    res = e.query(cloud.points, cloud.part_mask("body"), cluster="body", k=3, seed=0,
                  viewpoint=cloud.viewpoint)
    assert res.completion["method"] is None and res.completion["points"] == 0
    assert all(g.quality is None for g in res)
    aligned = [r for r in res.report if not r.screened_out]
    assert len(aligned) == 4 and all(r.closing == 0 for r in aligned)


@pytest.mark.parametrize("change", [dict(rank="best"), dict(completion="mirror"),
                                    dict(prescreen=-1), dict(prescreen=True), dict(mu=0.0)])
def test_bad_engine_choices_are_refused(world, change):
    engine, scene, cloud, prepared, obb, part_points, ctx, mask = world
    e = GraspEngine(engine.library, "franka", config=EngineConfig(**change))
    with pytest.raises(InputError):
        e.query(cloud.points, mask, cluster="body", k=1, seed=0, viewpoint=cloud.viewpoint)

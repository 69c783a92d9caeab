"""The heuristic's posture draws and judges, the judges' agreement, the sampler benchmark's folds."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from graspmatch.bench.judges import disagreement_class, run_judge_agreement
from graspmatch.bench.sampler import run_sampler_benchmark
from graspmatch.exceptions import InputError
from graspmatch.sim.heuristic import (HeuristicConfig, heuristic_candidates,
                                      heuristic_demonstrations)
from graspmatch.robots.grip import squeeze
from graspmatch.sim.judge import MIN_SQUEEZE


def test_heuristic_draws_postures_and_counts_per_type():
    config = HeuristicConfig(n_spin=2, postures=3, max_candidates=12)
    r = heuristic_demonstrations("can-slim", "allegro", grasp_types=["palmar_pinch", "tip_pinch"],
                                 parts=["body"], seed=0, config=config)
    assert set(r.by_type) == {"palmar_pinch", "tip_pinch"}
    assert all(c["candidates"] == 12 for c in r.by_type.values())  # capped per part and type
    assert sum(c["judged"] for c in r.by_type.values()) == r.n_judged == sum(r.reasons.values())
    assert sum(c["accepted"] for c in r.by_type.values()) == r.n_accepted
    scene, cands = heuristic_candidates("can-slim", "allegro", ["palmar_pinch"], ["body"], seed=0,
                                        config=config)
    postures = {f["posture"] for _, _, _, f, _ in cands}
    assert len(postures) > 1  # the candidates take the drawn postures in turn
    pre = np.array([q for _, _, _, _, (q, _) in cands])
    assert len({tuple(np.round(q, 9)) for q in pre}) == len(postures)
    with pytest.raises(InputError):
        heuristic_demonstrations("can-slim", "allegro", grasp_types=["tip_pinch"],
                                 config=HeuristicConfig(judge_kind="oracle", max_candidates=2))


def test_accepted_grasps_record_the_drawn_preshape_they_closed_from():
    from graspmatch.learn.sampler import GraspDataset

    config = HeuristicConfig(n_spin=2, postures=3, max_candidates=8, in_hand=True)
    types = ["palmar_pinch", "tripod"]
    r = heuristic_demonstrations("shape-2", "allegro", grasp_types=types, seed=0, config=config)
    assert len(r.demonstrations) >= 4
    _, cands = heuristic_candidates("shape-2", "allegro", types, None, seed=0, config=config)
    drawn = {tuple(np.round(q, 9)) for _, _, _, _, (q, _) in cands}
    # a dataset's posture row is that preshape, not where the fingers stopped on the object
    from graspmatch.sim.grasp_data import object_properties

    ds = GraspDataset.from_demonstrations(r.demonstrations,
                                          objects={"shape-2": object_properties("shape-2")})
    for d, row in zip(r.demonstrations, ds.q):
        assert tuple(np.round(d.meta["q_preshape"], 9)) in drawn
        np.testing.assert_array_equal(row, d.meta["q_preshape"])
        assert not np.allclose(row, d.q_grasp)


def _verdict(success, reason="ok", epsilon=0.2, links=("a", "b")):
    return SimpleNamespace(success=success, reason=reason, epsilon=epsilon, contact_links=links)


def test_disagreements_are_classified():
    ok, drop = _verdict(True), _verdict(False, "dropped: object moved 3 cm")
    assert disagreement_class(ok, ok, 0.2) == "agree"
    assert disagreement_class(ok, drop, 0.5).startswith("heavy")
    assert disagreement_class(ok, drop, 0.05).startswith("light")
    assert disagreement_class(_verdict(True, epsilon=0.01), drop, 0.2).startswith("weak closure")
    assert disagreement_class(_verdict(True, links=("a",)), drop, 0.2) == "one side only"
    assert disagreement_class(ok, drop, 0.2) == "slips in simulation"
    pushed = _verdict(False, "closed on nothing: no contact")
    assert disagreement_class(ok, pushed, 0.05) == "pushed away while closing"
    nfc = _verdict(False, "no force closure with 6 contact(s) at mu=0.6")
    assert disagreement_class(nfc, ok, 0.2) == "held without closure"
    assert disagreement_class(_verdict(False, "closed on nothing: x"), ok, 0.2).startswith("no contact")


def test_judge_agreement_compares_the_same_grasps():
    r = run_judge_agreement(["franka"], ["can-slim"], per_object=4, seed=0, n_spin=2,
                            progress=False)
    rows = r["rows"]
    assert 0 < len(rows) <= 4
    s = r["overall"]
    assert s["n"] == len(rows) == s["both_hold"] + s["both_fail"] + s["static_only"] + s["shake_only"]
    assert s["agree"] == sum(row["static"] == row["shake"] for row in rows)
    assert sum(s["classes"].values()) == len(rows) - s["agree"]
    assert all(row["hand"] == "franka" and row["object"] == "can-slim" for row in rows)


def test_sampler_benchmark_holds_out_folds_of_objects(tmp_path):
    objects = ["can-slim", "shape-12", "shape-18"]
    r = run_sampler_benchmark(objects, "franka", 2, 0, grasp_types=["pinch"], progress=False,
                              cache_dir=tmp_path, folds=3, variants=["factorised"],
                              config=None)
    assert sorted(o for g in r["folds"] for o in g) == sorted(objects)
    assert all(len(g) == 1 for g in r["folds"])
    held = r["held_out"]["factorised"]["by_object"]
    assert set(held) == set(objects)
    assert r["seen"]["factorised"]["overall"]["n"] == 2 * len(objects)
    assert r["config"]["condition"] == "auto"
    assert set(r["heuristic"]) == set(objects)  # tried, judged and accepted, kept by the cache
    for o in objects:
        assert r["heuristic"][o]["pinch"]["accepted"] == r["train_grasps"][o]["pinch"]
        assert r["heuristic"][o]["pinch"]["candidates"] >= r["heuristic"][o]["pinch"]["judged"]
    assert r["timing"]["factorised"]["samples"] == 4 * len(objects)
    assert r["timing"]["factorised"]["ms_per_sample"] > 0
    with pytest.raises(InputError):
        run_sampler_benchmark(objects, "franka", 2, 0, grasp_types=["pinch"], progress=False,
                              cache_dir=tmp_path, judge="oracle")


def test_in_hand_judges_ignore_the_table():
    from graspmatch.sim.judge import GraspJudge, JudgeConfig
    from graspmatch.sim.scene import make_scene
    from graspmatch.sim.shake import make_judge

    scene = make_scene("can-slim", seed=0)
    T = np.eye(4)  # approach straight up, the palm 8 cm under the table top, beside the can
    T[:3, 3] = scene.T_world_target[:3, 3] + [0.15, 0.0, -0.08]
    with_table = GraspJudge(scene, "franka").judge(T, "pinch")
    assert with_table.reason.startswith("preshape collides") and "table" in with_table.reason
    without = GraspJudge(scene, "franka", config=JudgeConfig(table=False)).judge(T, "pinch")
    assert "table" not in without.reason
    assert "table" not in make_judge("shake", scene, "franka", table=False).judge(T, "pinch").reason


@pytest.fixture(scope="module")
def tripods():
    """(scene, in-hand judge, heuristic tripod candidates on a small shape: the object's
    centre midway between the drawn pads, wrist poses (k, 4, 4), preshapes (k, 16))."""
    from graspmatch.sim.judge import GraspJudge, JudgeConfig

    config = HeuristicConfig(n_spin=2, postures=3, max_candidates=8, in_hand=True)
    scene, cands = heuristic_candidates("shape-2", "allegro", ["tripod"], None, seed=0,
                                        config=config)
    judge = GraspJudge(scene, "allegro", config=JudgeConfig(table=False))
    return (scene, judge, cands, np.array([c[2] for c in cands]),
            np.array([c[4][0] for c in cands]))


def test_the_proposal_check_rejects_grasps_that_would_close_on_nothing(tripods):
    scene, judge, cands, T, q = tripods
    rejects = judge.proposal_check("tripod", drawn_posture=True)
    collides = judge.collision_check("tripod", drawn_posture=True)
    ok = np.array([judge.judge(scene.T_world_target @ Tk, "tripod", q_preshape=qk,
                               q_closed=c[4][1]).success for Tk, qk, c in zip(T, q, cands)])
    assert ok.any()
    r = rejects(T, q)
    assert not r[ok].any()  # what holds passes
    np.testing.assert_array_equal(r[collides(T, q)], True)  # what collides is rejected
    # the same grasps 20 cm off along the approach, in free space: nothing to close on
    away = T.copy()
    away[:, :3, 3] -= 0.2 * T[:, :3, 2]
    assert not collides(away, q).any()
    assert rejects(away, q).all()
    assert rejects(T[:0], q[:0]).shape == collides(T[:0], q[:0]).shape == (0,)
    with pytest.raises(InputError, match="min_points"):
        judge.proposal_check("tripod", min_points=0)


def test_centring_slides_a_grasp_back_between_the_pads(tripods):
    _, judge, _, T, q = tripods  # the object's centre midway between the pads
    adjust = judge.centring("tripod", drawn_posture=True)
    x = np.array([judge.hand.closing_region("tripod", qk).rotation[:, 0] for qk in q])
    off = T.copy()
    off[:, :3, 3] += np.einsum("kij,kj->ki", T[:, :3, :3], 0.008 * x)  # 8 mm along the axis
    back = adjust(off, q)
    np.testing.assert_allclose(back[:, :3, :3], T[:, :3, :3])  # slid, never turned
    assert np.all(np.linalg.norm(back[:, :3, 3] - T[:, :3, 3], axis=1) < 0.0025)
    # a grasp far from the object has nothing to centre on and stays where it is
    away = T.copy()
    away[:, :3, 3] -= 0.2 * T[:, :3, 2]
    np.testing.assert_array_equal(adjust(away, q), away)


def test_close_is_where_the_judge_s_closing_stops(tripods):
    scene, judge, cands, T, q = tripods
    for Tk, c in zip(T[:3], cands[:3]):
        T_world = scene.T_world_target @ Tk
        v = judge.judge(T_world, "tripod", q_preshape=c[4][0], q_closed=c[4][1])
        np.testing.assert_array_equal(judge.close(T_world, *c[4]), v.q_final)
    # in free space nothing stops the fingers: they reach the closed posture
    away = scene.T_world_target @ T[0]
    away[:3, 3] -= 0.2 * away[:3, 2]
    np.testing.assert_allclose(judge.close(away, *cands[0][4]), cands[0][4][1])


def test_the_grip_check_keeps_what_holds_with_antipodal_opposition(tripods):
    scene, judge, cands, T, q = tripods
    # the candidates, and the same slid 1 and 2 cm across the closing axis: the pads
    # then meet the object's sides off its centre
    x = np.array([judge.hand.closing_region("tripod", qk).rotation[:, 1] for qk in q])
    T = np.concatenate([T] + [T.copy() for _ in range(2)])
    for k, d in enumerate((0.01, 0.02)):
        part = T[(k + 1) * len(q):(k + 2) * len(q)]
        part[:, :3, 3] += np.einsum("kij,kj->ki", part[:, :3, :3], d * x)
    q = np.concatenate([q] * 3)
    cands = list(cands) * 3
    verdicts = [judge.judge(scene.T_world_target @ Tk, "tripod", q_preshape=c[4][0],
                            q_closed=c[4][1]) for Tk, c in zip(T, cands)]
    margin = [v.friction_margin_deg for v in verdicts]
    expected = np.array([not v.success or (m is not None and m < 0.0)
                         for v, m in zip(verdicts, margin)])
    assert (~expected).any() and expected.any()  # both kinds among these candidates
    rejects = judge.grip_check("tripod", drawn_posture=True, min_squeeze=0.0)
    np.testing.assert_array_equal(rejects(T, q), expected)
    # a margin no grasp reaches rejects every grasp whose opposition links both touch
    strict = judge.grip_check("tripod", drawn_posture=True, min_margin_deg=90.0, min_squeeze=0.0)
    tight = strict(T, q)
    np.testing.assert_array_equal(tight, expected | np.array([m is not None for m in margin]))
    assert tight.sum() > expected.sum()
    # what the proposal check turns away, this check does too
    away = T.copy()
    away[:, :3, 3] -= 0.2 * T[:, :3, 2]
    assert rejects(away, q).all()
    assert rejects(T[:0], q[:0]).shape == (0,)
    with pytest.raises(InputError, match="min_margin_deg"):
        judge.grip_check("tripod", min_margin_deg=float("nan"))


def test_the_grip_check_asks_the_opposition_links_to_press(tripods):
    scene, judge, cands, T, q = tripods
    hand = judge.hand
    q_pre, q_closed = hand.executed_postures("tripod", q[0])
    # a link stopped at once has all its travel left, one that ran it all none
    np.testing.assert_allclose(squeeze(hand, "tripod", q_pre, q_closed, q_pre), [1.0, 1.0])
    np.testing.assert_allclose(squeeze(hand, "tripod", q_pre, q_closed, q_closed), [0.0, 0.0])
    np.testing.assert_allclose(
        squeeze(hand, "tripod", q_pre, q_closed, 0.75 * q_pre + 0.25 * q_closed), [0.75, 0.75])
    # on the candidates, the check with a squeeze rejects exactly the grasps it kept
    # whose opposition links stopped with less than that share of their travel left
    # (where both opposition links touch: the others are judged by neither test)
    plain = judge.grip_check("tripod", drawn_posture=True, min_squeeze=0.0)(T, q)
    share, both = [], []
    for Tk, qk in zip(T, q):
        qp, qc = hand.executed_postures("tripod", qk)
        v = judge.judge(scene.T_world_target @ Tk, "tripod", q_preshape=qp, q_closed=qc)
        share.append(squeeze(hand, "tripod", qp, qc, v.q_final).min())
        both.append(v.friction_margin_deg is not None)
    share, both = np.array(share), np.array(both)
    kept = share[~plain & both]
    assert len(kept) >= 2 and kept.min() < kept.max()
    cut = float(np.median(kept))
    pressing = judge.grip_check("tripod", drawn_posture=True, min_squeeze=cut)(T, q)
    np.testing.assert_array_equal(pressing, plain | (both & (share < cut)))
    assert pressing.sum() > plain.sum()
    # by default the check asks for MIN_SQUEEZE
    np.testing.assert_array_equal(judge.grip_check("tripod", drawn_posture=True)(T, q),
                                  plain | (both & (share < MIN_SQUEEZE)))
    with pytest.raises(InputError, match="min_squeeze"):
        judge.grip_check("tripod", min_squeeze=1.5)


def test_the_shake_judge_checks_and_centres_proposals_as_the_static_one(tripods):
    from graspmatch.sim.shake import make_judge

    scene, judge, _, T, q = tripods
    shake = make_judge("shake", scene, "allegro", table=False)
    np.testing.assert_array_equal(shake.proposal_check("tripod", drawn_posture=True)(T, q),
                                  judge.proposal_check("tripod", drawn_posture=True)(T, q))
    np.testing.assert_array_equal(shake.centring("tripod", drawn_posture=True)(T, q),
                                  judge.centring("tripod", drawn_posture=True)(T, q))
    np.testing.assert_array_equal(shake.grip_check("tripod", drawn_posture=True)(T, q),
                                  judge.grip_check("tripod", drawn_posture=True)(T, q))
    np.testing.assert_array_equal(
        shake.grip_check("tripod", drawn_posture=True, min_squeeze=0.2)(T, q),
        judge.grip_check("tripod", drawn_posture=True, min_squeeze=0.2)(T, q))

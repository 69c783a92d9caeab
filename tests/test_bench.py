"""The benchmark harness: executors agree, tallies add up, truths are true, bad input is named."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from graspmatch.bench.accuracy import demonstrated_poses, pose_error, run_align
from graspmatch.bench.executors import ProcessExecutor, RayExecutor, SerialExecutor, make_executor
from graspmatch.bench.inputs import (DISTRACTOR_GAP, derive_seed, object_set, scene_distractors,
                                     select_objects)
from graspmatch.bench.report import (count_with_ci, json_ready, plot_result, wilson_interval,
                                     write_json)
from graspmatch.bench.speed import replicate_templates, resize_cloud
from graspmatch.bench.transfer import (SceneTrial, TemplateTrial, format_transfer_table,
                                       judge_reason_class, run_transfer, summarise_transfer)
from graspmatch.cli import main
from graspmatch.data import default_library
from graspmatch.exceptions import InputError, MissingDependencyError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.poses import random_transforms
from graspmatch.sim.objects import OBJECT_SETS

TEMPLATES = default_library()


@pytest.fixture(scope="module")
def full_library():
    return TemplateLibrary.load(TEMPLATES)


@pytest.fixture(scope="module")
def tiny_library(full_library):
    body = full_library.select(cluster="body", hand="franka")
    return TemplateLibrary(body[1:2], clusters=full_library.clusters)


@pytest.fixture(scope="module")
def serial_run(tiny_library):
    # three scenes: the third (index 2) has a distractor beside the target
    return run_transfer(tiny_library, "franka", ["box"], "body", scenes=3, seed=7,
                        executor=SerialExecutor())


def _rounded(value):
    """Floats to 12 significant digits: a worker process runs numba with fewer threads,
    and a parallel sum's order moves the last bit of a score."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(v) for v in value]
    return value


def _outcomes(result):
    return [_rounded(s.outcome()) for s in result.trials]


# ------------------------------------------------------------------ executors


def test_process_executor_gives_the_serial_results(tiny_library, serial_run):
    par = run_transfer(tiny_library, "franka", ["box"], "body", scenes=3, seed=7,
                       executor=ProcessExecutor(workers=2))
    assert _outcomes(par) == _outcomes(serial_run)
    assert _rounded(par.summary) == _rounded(serial_run.summary)
    assert par.settings["executor"]["executor"] == "process"


def test_ray_local_mode_gives_the_serial_results(tiny_library, serial_run):
    pytest.importorskip("ray")
    import ray

    try:  # one scene: scene 0 must not depend on how many scenes the run has either
        res = run_transfer(tiny_library, "franka", ["box"], "body", scenes=1, seed=7,
                           executor=RayExecutor(workers=1))
    finally:
        ray.shutdown()
    assert _outcomes(res) == _outcomes(serial_run)[:1]


def test_ray_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(MissingDependencyError, match=r"graspmatch\[distributed\]"):
        make_executor("ray")
    with pytest.raises(InputError, match="serial"):
        make_executor("threads")


def test_seeds_depend_on_seed_object_index_and_stream_only():
    a = derive_seed(3, "box", 1, "scene")
    assert a == derive_seed(3, "box", 1, "scene")
    others = {derive_seed(4, "box", 1, "scene"), derive_seed(3, "plate", 1, "scene"),
              derive_seed(3, "box", 2, "scene"), derive_seed(3, "box", 1, "query")}
    assert a not in others and len(others) == 4
    assert 0 <= a < 2**31
    with pytest.raises(InputError, match=">= 0"):
        derive_seed(-1, "box", 0, "scene")


# ------------------------------------------------------------------ transfer tallies


def test_transfer_trials_and_tallies_agree(serial_run, tiny_library):
    tid = tiny_library.templates[0].id
    trials = serial_run.trials
    assert [(s.object, s.index) for s in trials] == [("box", 0), ("box", 1), ("box", 2)]
    assert trials[0].scene_seed != trials[1].scene_seed
    assert [s.distractors for s in trials] == [0, 0, 1]
    for s in trials:
        assert s.set == "novel" and s.parts == ("body", "rim") and s.part_points > 0
        assert [t.template_id for t in s.templates] == [tid]
        t = s.templates[0]
        assert t.executed == (t.planning_failure == "")
        assert t.executed == (s.best_template == tid)  # one template: it is the best if feasible
        assert s.best_success == (t.executed and t.success)
        assert s.best_antipodal == (t.executed and t.antipodal)
        assert s.best_success_by_mu == (t.success_by_mu if t.executed else {})
        if t.executed:
            assert t.judge_reason and (t.judge_reason == "ok") == t.success
            assert set(t.success_by_mu) == {0.2, 0.4, 0.6, 0.8, 1.0, 1.2}
            assert t.mean_success_over_mu == np.mean(list(t.success_by_mu.values()))
        else:
            assert t.candidates == t.collision + t.ik + t.below_score + t.closing
            assert t.quality is None and t.completion is None and not t.antipodal
        assert t.closing == sum(t.closing_reasons.values())
    summ = serial_run.summary
    row = summ["objects"][0]
    executed = sum(t.executed for s in trials for t in s.templates)
    successful = sum(t.success for s in trials for t in s.templates)
    assert (row["planned"], row["executed"], row["successful"]) == (3, executed, successful)
    assert row["distractor_scenes"] == 1
    assert summ["totals"]["novel"] == summ["totals"]["all"] and "training" not in summ["totals"]
    assert sum(summ["reasons"]["judge"].values()) == executed - successful
    assert sum(summ["reasons"]["planning"].values()) == 3 - executed
    assert sum(summ["reasons"]["closing"].values()) == sum(t.closing for s in trials
                                                           for t in s.templates)
    assert row["best_successful"] == sum(s.best_success for s in trials)
    assert row["executed_rate_ci"] == list(wilson_interval(executed, 3))
    assert f"| box | novel | 3 | 3 | {count_with_ci(executed, 3)} |" in serial_run.table
    assert f"best grasp per scene: {row['best_successful']}/3 at mu 0.6" in serial_run.table
    settings = serial_run.settings
    assert settings["distractors"]["gap_m"] == DISTRACTOR_GAP
    assert settings["ablation"] == {k: settings["engine_config"][k] for k in
                                    ("rank", "completion", "refine", "closing_check", "prescreen")}


def _trial(name, set_, ok=True, executed=True, reason=None, by_mu=None, antipodal=False,
           closing_reasons=None, distractors=0):
    by_mu = {0.4: ok, 0.6: ok} if by_mu is None else by_mu
    reason = ("ok" if ok else "no force closure with 2 contact(s) at mu=0.6") if reason is None \
        else reason
    closing_reasons = closing_reasons or {}
    t = TemplateTrial("t", "parallel", "mug-tall", 1 + sum(closing_reasons.values()), 0, 0, 0,
                      {}, {}, executed, "" if executed else "closing check rejects", 0.5, 0,
                      executed and ok, reason if executed else "", 0.1,
                      by_mu if executed else {},
                      float(np.mean(list(by_mu.values()))) if executed else 0.0,
                      closing=sum(closing_reasons.values()), closing_reasons=closing_reasons,
                      antipodal=executed and antipodal)
    return SceneTrial(name, set_, 0, 1, 2, 100, 10, ("body",), (t,), "t" if executed else None,
                      executed and ok, t.mean_success_over_mu, "", {}, distractors=distractors,
                      best_success_by_mu=t.success_by_mu, best_antipodal=t.antipodal)


def test_totals_split_by_set():
    summ = summarise_transfer([_trial("pot", "training", True), _trial("box", "novel", False),
                               _trial("plate", "novel", True), _trial("x", "novel-wide", True)],
                              mu_sweep=(0.4, 0.6))
    tot = summ["totals"]
    assert list(tot) == ["training", "novel", "novel-wide", "all"]
    assert tot["training"]["successful"] == 1 and tot["novel-wide"]["successful"] == 1
    assert tot["novel"]["executed"] == 2 and tot["novel"]["successful"] == 1
    assert tot["all"]["success_rate"] == pytest.approx(3 / 4)
    assert tot["all"]["success_rate_ci"] == list(wilson_interval(3, 4))
    assert summ["reasons"]["judge"] == {"no force closure": 1}
    table = format_transfer_table(summ)
    assert "| **novel-wide** |" in table
    assert "Novel-wide objects, best grasp per scene: 1/1" in table


def test_best_grasp_rates_targets_and_closing_rejections():
    trials = [
        _trial("box", "novel", True, by_mu={0.4: True, 0.6: True}, antipodal=True),
        _trial("box", "novel", True, by_mu={0.4: False, 0.6: True}, distractors=1),
        _trial("box", "novel", executed=False,
               closing_reasons={"no contact": 2, "wider than the hand opens": 1}),
        _trial("box", "novel", False, reason="preshape collides: panda_hand with target",
               by_mu={0.4: False, 0.6: False}),
    ]
    summ = summarise_transfer(trials, mu_sweep=(0.4, 0.6))
    a = summ["totals"]["all"]
    assert (a["best_successful"], a["best_successful_by_mu"]) == (2, {0.4: 1, 0.6: 2})
    assert a["best_success_rate"] == 0.5
    assert a["best_success_rate_ci"] == list(wilson_interval(2, 4))
    assert a["best_success_rate_by_mu"][0.4] == 0.25
    assert (a["best_antipodal"], a["best_antipodal_rate"]) == (1, 0.25)
    assert (a["no_feasible_grasp"], a["no_feasible_grasp_rate"]) == (1, 0.25)
    assert (a["preshape_collisions"], a["preshape_collision_rate"]) == (1, pytest.approx(1 / 3))
    assert a["preshape_collision_rate_ci"] == list(wilson_interval(1, 3))
    assert a["closing_rejected"] == 3 and a["distractor_scenes"] == 1
    assert summ["reasons"]["closing"] == {"no contact": 2, "wider than the hand opens": 1}
    table = format_transfer_table(summ)
    assert ("best grasp per scene: 2/4 at mu 0.6, 1/4 at mu 0.4, 1/4 strict antipodal at mu 0.5"
            in table)
    assert f"scenes with no feasible grasp {count_with_ci(1, 4)}" in table
    assert f"the preshape collides {count_with_ci(1, 3)}" in table
    assert "| Candidates dropped by the closing check | candidates |" in table
    assert "| no contact | 2 |" in table
    # the table of the summary as written to JSON (keys as strings) is the same
    assert format_transfer_table(json.loads(json.dumps(json_ready(summ)))) == table


def test_judge_reasons_are_counted_by_kind():
    c = judge_reason_class
    assert c("no force closure with 6 contact(s) at mu=0.6") == "no force closure"
    assert c("cannot hold the object's weight (0.35 kg)") == "cannot hold the weight"
    assert c("closed on nothing: no link touches the object") == "closed on nothing"
    assert (c("preshape collides: panda_hand with object:plate")
            == "preshape collides: panda_hand with another object")


def test_json_and_plot_are_written(serial_run, tmp_path):
    path = write_json(tmp_path / "t.json", serial_run.to_dict())
    d = json.loads(path.read_text())
    assert d["settings"]["seed"] == 7 and d["settings"]["scenes"] == 3
    assert d["trials"][2]["distractors"] == 1
    assert d["summary"]["totals"]["all"]["best_success_rate_ci"] is not None
    assert "best_success_by_mu" in d["trials"][0] and "quality" in d["trials"][0]["templates"][0]
    assert {"python", "numpy", "numba", "cpus", "platform"} <= set(d["machine"])
    first = serial_run.trials[0].templates[0]
    assert d["trials"][0]["templates"][0]["template_id"] == first.template_id
    png = plot_result(serial_run, tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ bad input


def test_bad_input_names_what_is_available(tiny_library):
    with pytest.raises(InputError, match=r"Unknown object\(s\) \['teapot'\].*mug-tall"):
        run_transfer(tiny_library, objects=["box", "teapot"], executor=SerialExecutor())
    with pytest.raises(InputError, match=r"no franka templates in cluster 'handle'.*'body': 1"):
        run_transfer(tiny_library, cluster="handle", executor=SerialExecutor())
    with pytest.raises(InputError, match=r"No cluster 'spout'.*\['body', 'handle'\]"):
        run_transfer(tiny_library, cluster="spout", executor=SerialExecutor())
    with pytest.raises(InputError, match=r"no templates for hand 'allegro'.*\['franka'\]"):
        run_transfer(tiny_library, hand="allegro", executor=SerialExecutor())
    with pytest.raises(InputError, match="scenes"):
        run_transfer(tiny_library, scenes=0, executor=SerialExecutor())


def test_cli_bad_input_is_one_line_and_exit_1(capsys):
    assert main(["bench", "transfer", "--objects", "teapot", "--executor", "serial"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "teapot" in err[0] and "watering-can" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["bench"])
    assert e.value.code == 2


# ------------------------------------------------------------------ alignment accuracy


def test_pose_error_is_zero_for_the_truth_and_modulo_symmetry(rng):
    T_obj, T_true = random_transforms(2, rng, 0.5)
    assert pose_error(T_true, T_true) == pytest.approx((0, 0, 0), abs=1e-7)
    # a known error: 0.2 rad about the wrist's x axis and 3 cm along world y
    R = np.eye(4)
    R[1:3, 1:3] = [[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]]
    T_est = T_true @ R
    T_est[1, 3] += 0.03
    rot, trans, _ = pose_error(T_est, T_true)
    assert rot == pytest.approx(0.2, abs=1e-9) and trans == pytest.approx(0.03, abs=1e-9)
    # the same grasp turned about the object's z axis: wrong for an asymmetric object only
    Rz = np.eye(4)
    Rz[:2, :2] = [[np.cos(1.0), -np.sin(1.0)], [np.sin(1.0), np.cos(1.0)]]
    T_turned = T_obj @ Rz @ np.linalg.inv(T_obj) @ T_true
    rot, trans, pt = pose_error(T_turned, T_true, T_obj, "none", point_wrist=[0, 0, 0.1])
    assert rot == pytest.approx(1.0, abs=1e-6) and trans > 0 and pt > 0
    rot, trans, pt = pose_error(T_turned, T_true, T_obj, "z", point_wrist=[0, 0, 0.1])
    assert rot < 1e-4 and trans < 1e-4 and pt < 1e-4
    with pytest.raises(InputError, match="T_world_obj"):
        pose_error(T_turned, T_true, None, "z")
    # a quarter turn is a symmetry of a square (z4), not of a rectangle (z2)
    Rq = np.eye(4)
    Rq[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    T_quarter = T_obj @ Rq @ np.linalg.inv(T_obj) @ T_true
    assert pose_error(T_quarter, T_true, T_obj, "z4")[:2] == pytest.approx((0, 0), abs=1e-7)
    assert pose_error(T_quarter, T_true, T_obj, "z2")[0] == pytest.approx(np.pi / 2)
    # a half turn about the approach axis: the same grasp only when flips are allowed
    Rf = np.diag([-1.0, -1.0, 1.0, 1.0])
    assert pose_error(T_true @ Rf, T_true)[0] == pytest.approx(np.pi)
    assert pose_error(T_true @ Rf, T_true, flip=True) == pytest.approx((0, 0, 0), abs=1e-7)
    with pytest.raises(InputError, match="zN"):
        pose_error(T_true, T_true, T_obj, "y")


def _distance_to_mesh(mesh, points):
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                     o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return rc.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_the_true_pose_puts_the_template_on_the_object(full_library):
    """The truth of the align benchmark: the demonstrated wrist moved by the object's pose."""
    from graspmatch.sim.labelled import simulated_view

    t = next(t for t in full_library.select(hand="franka", cluster="body")
             if (t.source.object, t.source.part) == ("container", "body"))
    truth = demonstrated_poses(full_library, TEMPLATES, [t])[t.id]
    scene, _, _ = simulated_view("container", seed=5)
    mesh = scene.object_mesh_world(scene.target_index)
    pts = t.points_wrist.astype(np.float64)
    T_world_wrist = scene.T_world_target @ truth
    dist = _distance_to_mesh(mesh, pts @ T_world_wrist[:3, :3].T + T_world_wrist[:3, 3])
    assert np.median(dist) < 0.002  # the sensor's noise, not a wrong frame
    # the same template 2 cm off along the approach is off the surface: the check can fail
    T_off = T_world_wrist.copy()
    T_off[:3, 3] += 0.02 * T_world_wrist[:3, 2]
    dist_off = _distance_to_mesh(mesh, pts @ T_off[:3, :3].T + T_off[:3, 3])
    assert np.median(dist_off) > 0.005


def test_align_benchmark_on_a_training_object():
    res = run_align(TEMPLATES, "franka", ["container"], "body", scenes=1, seed=2,
                    executor=SerialExecutor())
    ids = {t.template_id for t in res.trials}
    # the bundled library's franka body templates demonstrated on the container
    want = {t.id for t in TemplateLibrary.load(TEMPLATES).select(cluster="body", hand="franka")
            if t.source.object == "container"}
    assert ids == want and len(want) >= 1
    for t in res.trials:
        assert t.candidates >= 1 and t.symmetry == "z4"  # the square container's quarter turns
        # the demonstrated grasp moved with the object still holds it: the truth is a grasp
        assert t.truth_success
        combined = t.translation_error + 0.05 * t.rotation_error
        assert t.translation_error_best_of_k + 0.05 * t.rotation_error_best_of_k <= combined
        # allowing the flip never makes the error larger
        assert t.translation_error_flip + 0.05 * t.rotation_error_flip <= combined + 1e-12
    a = res.summary["all"]
    assert a["trials"] == len(want) and a["within"] == sum(t.within for t in res.trials)
    assert "**all**" in res.table
    with pytest.raises(InputError, match="demonstrated on"):
        run_align(TEMPLATES, "franka", ["box"], executor=SerialExecutor())


# ------------------------------------------------------------------ speed


def test_resize_cloud_keeps_the_part_and_the_surface(rng):
    pts = rng.uniform(-0.1, 0.1, (1000, 3))
    mask = pts[:, 0] > 0
    small, m = resize_cloud(pts, mask, 300, rng)
    assert small.shape == (300, 3) and m.shape == (300,)
    assert np.array_equal(m, small[:, 0] > 0)  # the rows kept their labels
    same, m = resize_cloud(pts, mask, 1000, rng)  # reordered: new to the engine's cache
    assert not np.array_equal(same, pts)
    assert np.array_equal(np.sort(same, axis=0), np.sort(pts, axis=0))
    big, m = resize_cloud(pts, mask, 2500, rng)
    assert big.shape == (2500, 3)
    assert np.array_equal(big[:1000], pts)
    assert np.array_equal(m, np.tile(mask, 3)[:2500])
    d = big[1000:2000] - pts
    assert 0.0005 < d.std() < 0.002  # 1 mm jitter


def test_replicated_templates_have_new_ids(tiny_library, full_library):
    base = full_library.select(cluster="body", hand="franka")[:2]
    reps = replicate_templates(base, 5)
    assert [t.id for t in reps[:2]] == [t.id for t in base]
    assert len({t.id for t in reps}) == 5 and reps[4].id == f"{base[0].id}.r2"
    assert np.array_equal(reps[2].points_wrist, base[0].points_wrist)
    TemplateLibrary(reps, clusters=full_library.clusters)  # ids unique and valid


def test_cli_speed_writes_table_json_and_plot(tiny_library, tmp_path, capsys):
    lib = tiny_library.save(tmp_path / "lib")
    out = tmp_path / "speed.json"
    rc = main(["bench", "speed", "--library", str(lib), "--object", "box", "--sizes", "12000",
               "--library-sizes", "1", "2", "--repeats", "1", "--arm", "none", "--no-progress",
               "--json-out", str(out), "--plots", str(tmp_path)])
    assert rc == 0
    table = capsys.readouterr().out
    assert "Against scene size" in table and "| 12000 | 1 |" in table
    d = json.loads(out.read_text())
    # every timed stage has its column, so the columns add up to the total
    stages = [k for k in d["summary"]["scene_size"][0]["seconds"] if k != "total"]
    assert {"prescreen", "closing"} <= set(stages)
    header = next(line for line in table.splitlines() if line.startswith("| points"))
    assert all(f"| {'IK' if k == 'ik' else k} |" in header for k in stages)
    rows = d["summary"]["library_size"]
    assert [r["templates"] for r in rows] == [1, 2]
    assert rows[0]["points"] == d["summary"]["view_points"]
    for r in d["trials"]:
        assert r["error"] == ""
        assert r["queries_per_second"] == pytest.approx(1 / r["seconds"]["total"])
    assert (tmp_path / "bench_speed.png").is_file()


def test_engine_options_of_the_bench_commands():
    import argparse

    from graspmatch.cli.bench import add_arguments, engine_config_from_args
    from graspmatch.engine import EngineConfig

    p = argparse.ArgumentParser()
    add_arguments(p)
    default = engine_config_from_args(p.parse_args(["transfer"]))
    assert default.plane_in_search and default.align_config().free_space > 0
    base = EngineConfig()
    assert (default.rank, default.completion, default.refine, default.closing_check,
            default.prescreen) == ("combined", base.completion, base.refine, True, base.prescreen)
    assert engine_config_from_args(p.parse_args(["transfer", "--refine"])).refine
    with pytest.raises(SystemExit):
        p.parse_args(["transfer", "--refine", "--no-refine"])
    off = engine_config_from_args(p.parse_args(["align", "--no-free-space", "--no-plane-in-search"]))
    assert not off.plane_in_search and off.align_config().free_space == 0.0
    assert off.align_config().n_proposals == default.align_config().n_proposals  # for_parts both
    args = p.parse_args(["transfer", "--rank", "score", "--no-completion", "--no-refine",
                         "--no-closing-check", "--prescreen", "0", "--set", "novel", "training"])
    ablated = engine_config_from_args(args)
    assert (ablated.rank, ablated.completion, ablated.refine, ablated.closing_check,
            ablated.prescreen) == ("score", None, False, False, 0)
    assert ablated.plane_in_search  # the other options keep their defaults
    assert args.sets == ["novel", "training"]
    assert engine_config_from_args(p.parse_args(["transfer", "--rank", "quality",
                                                 "--prescreen", "3"])).prescreen == 3
    for bad in (["--rank", "best"], ["--prescreen", "-1"], ["--set", "kitchen"]):
        with pytest.raises(SystemExit) as e:
            p.parse_args(["transfer", *bad])
        assert e.value.code == 2


def test_cli_transfer_flags_reach_the_engine(tiny_library, tmp_path, capsys):
    lib = tiny_library.save(tmp_path / "lib")
    out = tmp_path / "transfer.json"
    rc = main(["bench", "transfer", "--library", str(lib), "--objects", "box", "--scenes", "1",
               "--executor", "serial", "--arm", "none", "--rank", "score", "--no-refine",
               "--prescreen", "0", "--no-progress", "--json-out", str(out), "--plots", "none"])
    assert rc == 0
    table = capsys.readouterr().out
    assert "best grasp per scene: " in table and "Targets (5% or less each)" in table
    d = json.loads(out.read_text())
    config = d["settings"]["engine_config"]
    assert (config["rank"], config["refine"], config["prescreen"]) == ("score", False, 0)
    assert d["settings"]["ablation"]["rank"] == "score" and d["settings"]["arm"] is None
    assert d["settings"]["objects"] == ["box"] and d["settings"]["sets"] is None


# ------------------------------------------------------------------ rates, sets, distractors


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=5e-4) and hi == pytest.approx(0.9433, abs=5e-4)
    lo, hi = wilson_interval(0, 20)  # not empty at zero successes, unlike p +- z * se
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=5e-4)
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.1611, abs=5e-4)
    lo99, hi99 = wilson_interval(8, 10, z=2.576)
    assert lo99 < 0.4902 and hi99 > 0.9433  # 99% is wider
    lo, hi = wilson_interval(80, 100)
    assert 0.49 < lo < 0.8 < hi < 0.943  # more trials, narrower
    assert wilson_interval(0, 0) is None
    assert count_with_ci(12, 20) == "12/20 (60%, 95% CI 39-78%)"
    assert count_with_ci(0, 0) == "0/0"
    with pytest.raises(InputError, match="successes"):
        wilson_interval(11, 10)


def test_object_sets_are_selected_in_set_order():
    training, novel = tuple(OBJECT_SETS["training"]), tuple(OBJECT_SETS["novel"])
    assert select_objects() == training + novel
    assert select_objects(sets=["novel"]) == novel
    assert select_objects(sets=["novel", "training"]) == training + novel
    # with --objects: the union, a named training object before the novel set
    assert select_objects([training[0], novel[0]], ["novel"]) == (training[0],) + novel
    assert select_objects([novel[1], training[0]]) == (novel[1], training[0])  # as given
    for which, names in OBJECT_SETS.items():
        assert all(object_set(n) == which for n in names)
    if "novel-wide" in OBJECT_SETS:
        wide = tuple(OBJECT_SETS["novel-wide"])
        assert select_objects(sets=["novel-wide"]) == wide and wide
        assert not set(wide) & set(training + novel)
    with pytest.raises(InputError, match=r"Unknown object set 'kitchen'.*'training'"):
        select_objects(sets=["kitchen"])
    with pytest.raises(InputError, match="teapot"):
        select_objects(["teapot"], ["novel"])


def test_every_third_scene_has_a_distractor_beside_the_target():
    from trimesh.collision import CollisionManager

    from graspmatch.sim.labelled import simulated_view

    assert [scene_distractors(i) for i in range(6)] == [0, 0, 1, 0, 0, 1]
    far, _, _ = simulated_view("box", seed=11, distractors=1, gap=DISTRACTOR_GAP)
    near, _, cloud = simulated_view("box", seed=11, distractors=1, gap=DISTRACTOR_GAP,
                                    beside=True)

    def clearance(scene):
        cm = CollisionManager()
        cm.add_object("target", scene.target.mesh, scene.T_world_obj[0])
        return cm.min_distance_single(scene.objects[1].mesh, transform=scene.T_world_obj[1])

    assert clearance(far) > 0.05  # make_scene's gap is a least distance only
    assert DISTRACTOR_GAP <= clearance(near) <= DISTRACTOR_GAP + 0.001
    np.testing.assert_array_equal(near.T_world_obj[0], far.T_world_obj[0])  # the target stays
    np.testing.assert_array_equal(near.T_world_obj[1][:3, :3], far.T_world_obj[1][:3, :3])
    v = near.object_mesh_world(1).vertices
    assert np.all(np.abs(v[:, :2]) <= np.array(near.table_size) / 2)  # still on the table
    assert any(n.startswith(near.objects[1].name + "/") for n in cloud.label_names)

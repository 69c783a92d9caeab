"""The benchmark harness: executors agree, tallies add up, truths are true, bad input is named."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from graspmatch.bench.accuracy import demonstrated_poses, pose_error, run_align
from graspmatch.bench.executors import ProcessExecutor, RayExecutor, SerialExecutor, make_executor
from graspmatch.bench.inputs import derive_seed
from graspmatch.bench.report import plot_result, write_json
from graspmatch.bench.speed import replicate_templates, resize_cloud
from graspmatch.bench.transfer import (SceneTrial, TemplateTrial, judge_reason_class, run_transfer,
                                       summarise_transfer)
from graspmatch.cli import main
from graspmatch.data import default_library
from graspmatch.exceptions import InputError, MissingDependencyError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.poses import random_transforms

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
    return run_transfer(tiny_library, "franka", ["box"], "body", scenes=2, seed=7,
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
    par = run_transfer(tiny_library, "franka", ["box"], "body", scenes=2, seed=7,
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
    assert [(s.object, s.index) for s in serial_run.trials] == [("box", 0), ("box", 1)]
    assert serial_run.trials[0].scene_seed != serial_run.trials[1].scene_seed
    for s in serial_run.trials:
        assert s.set == "novel" and s.parts == ("body", "rim") and s.part_points > 0
        assert [t.template_id for t in s.templates] == [tid]
        t = s.templates[0]
        assert t.executed == (t.planning_failure == "")
        assert t.executed == (s.best_template == tid)  # one template: it is the best if feasible
        assert s.best_success == (t.executed and t.success)
        if t.executed:
            assert t.judge_reason and (t.judge_reason == "ok") == t.success
            assert set(t.success_by_mu) == {0.2, 0.4, 0.6, 0.8, 1.0, 1.2}
            assert t.mean_success_over_mu == np.mean(list(t.success_by_mu.values()))
        else:
            assert t.candidates == t.collision + t.ik + t.below_score
    summ = serial_run.summary
    row = summ["objects"][0]
    executed = sum(t.executed for s in serial_run.trials for t in s.templates)
    successful = sum(t.success for s in serial_run.trials for t in s.templates)
    assert (row["planned"], row["executed"], row["successful"]) == (2, executed, successful)
    assert summ["totals"]["novel"] == summ["totals"]["all"] and "training" not in summ["totals"]
    assert sum(summ["reasons"]["judge"].values()) == executed - successful
    assert sum(summ["reasons"]["planning"].values()) == 2 - executed
    assert row["best_successful"] == sum(s.best_success for s in serial_run.trials)
    assert f"| box | novel | 2 | 2 | {executed} | {successful} |" in serial_run.table


def test_totals_split_training_and_novel():
    def trial(name, set_, ok):
        t = TemplateTrial("t", "parallel", "mug-tall", 1, 0, 0, 0, {}, {}, True, "", 0.5, 0,
                          ok, "ok" if ok else "no force closure with 2 contact(s) at mu=0.6",
                          0.1, {0.6: ok}, float(ok))
        return SceneTrial(name, set_, 0, 1, 2, 100, 10, ("body",), (t,), "t", ok, float(ok),
                          "", {})

    summ = summarise_transfer([trial("pot", "training", True), trial("box", "novel", False),
                               trial("plate", "novel", True)], mu_sweep=(0.6,))
    assert summ["totals"]["training"]["successful"] == 1
    assert summ["totals"]["novel"]["executed"] == 2 and summ["totals"]["novel"]["successful"] == 1
    assert summ["totals"]["all"]["success_rate"] == pytest.approx(2 / 3)
    assert summ["reasons"]["judge"] == {"no force closure": 1}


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
    assert d["settings"]["seed"] == 7 and d["settings"]["scenes"] == 2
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
    assert ids == {"container-body-franka-parallel-006", "container-rim-franka-parallel-026"}
    for t in res.trials:
        assert t.candidates >= 1 and t.symmetry == "z4"  # the square container's quarter turns
        # the demonstrated grasp moved with the object still holds it: the truth is a grasp
        assert t.truth_success
        combined = t.translation_error + 0.05 * t.rotation_error
        assert t.translation_error_best_of_k + 0.05 * t.rotation_error_best_of_k <= combined
        # allowing the flip never makes the error larger
        assert t.translation_error_flip + 0.05 * t.rotation_error_flip <= combined + 1e-12
    a = res.summary["all"]
    assert a["trials"] == 2 and a["within"] == sum(t.within for t in res.trials)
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

    p = argparse.ArgumentParser()
    add_arguments(p)
    default = engine_config_from_args(p.parse_args(["transfer"]))
    assert default.plane_in_search and default.align_config().free_space > 0
    off = engine_config_from_args(p.parse_args(["align", "--no-free-space", "--no-plane-in-search"]))
    assert not off.plane_in_search and off.align_config().free_space == 0.0
    assert off.align_config().n_proposals == default.align_config().n_proposals  # for_parts both

"""Output folders and files, confinement of manifest-named files, hand descriptions.

Each test reproduces a case of the reliability issue: a writer that replaced a
folder or file graspmatch did not write, a manifest that named a file outside
its folder, a count flag that wrote an empty result, weights that did not sum
to 1, a hand file or manifest whose error named neither the file nor the
field, a temporary folder a killed build left behind, a symbolic link where a
regular file belongs.
"""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from graspmatch.bench.report import (BenchResult, check_outputs, is_report_json, is_report_png,
                                     plot_result, write_json)
from graspmatch.cli import main
from graspmatch.data import default_library
from graspmatch.exceptions import FileFormatError, InputError, RobotModelError, TemplateLibraryError
from graspmatch.files import (check_output_file, check_output_folder, read_manifest,
                              remove_stale_temporaries, replace_folder, resolve_inside)
from graspmatch.learn.haptics import load_dataset, save_dataset
from graspmatch.learn.sampler import GraspDataset
from graspmatch.library.demos import Demonstration, Observation
from graspmatch.library.templates import TemplateLibrary, is_library_folder
from graspmatch.robots.hands import load_hand

SMALL = Path(__file__).resolve().parent / "data" / "haptics_small"
FRANKA = Path(__file__).resolve().parents[1] / "graspmatch" / "robots" / "descriptions" / \
    "franka.json"
DEEP = "[" * 100_000 + "]" * 100_000  # RecursionError in json.loads before


def _tree(path):
    return {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    """Two franka demonstrations of the bundled library, saved as files."""
    root = default_library()
    names = TemplateLibrary.load(root).demonstration_files(root)
    demos = [Demonstration.load(p) for p in names]
    demos = [d for d in demos if d.hand == "franka"][:2]
    out = tmp_path_factory.mktemp("demos")
    for d in demos:
        d.save(out / f"{d.id}.json")
    return out


@pytest.fixture(scope="module")
def small_lib(tmp_path_factory):
    """A saved copy of two templates of the bundled library."""
    lib = TemplateLibrary.load(default_library())
    small = TemplateLibrary(lib.templates[:2], lib.clusters, lib.meta)
    return small.save(tmp_path_factory.mktemp("lib") / "lib")


@pytest.fixture
def lib_copy(small_lib, tmp_path):
    dst = tmp_path / "lib"
    shutil.copytree(small_lib, dst)
    return dst


def _build(demo_dir, out, *extra):
    return main(["library", "build", str(demo_dir), "-o", str(out), "--quiet", "--points", "1500",
                 *extra])


# =========================================================================== 1. data loss


def test_build_refuses_a_folder_whose_manifest_is_not_a_library(demo_dir, tmp_path, capsys):
    web = tmp_path / "web"
    (web / "src").mkdir(parents=True)
    (web / "manifest.json").write_text(json.dumps({"x": 1}))
    (web / "NOTES.txt").write_text("mine")
    (web / "src" / "app.js").write_text("code")
    before = _tree(web)
    assert _build(demo_dir, web) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"Refusing to replace {web}" in err
    assert "not a graspmatch template library" in err and "pass --force" in err
    assert _tree(web) == before

    assert _build(demo_dir, web, "--force") == 0  # --force replaces the contents
    assert not (web / "NOTES.txt").exists() and not (web / "src").exists()
    assert len(TemplateLibrary.load(web)) == 2


def test_build_creates_new_and_empty_folders_and_replaces_its_own_library(demo_dir, tmp_path,
                                                                        capsys):
    (tmp_path / "empty").mkdir()
    assert _build(demo_dir, tmp_path / "empty") == 0
    assert _build(demo_dir, tmp_path / "new" / "lib") == 0
    first = _tree(tmp_path / "empty")
    assert _build(demo_dir, tmp_path / "empty") == 0  # a library graspmatch wrote
    assert _tree(tmp_path / "empty") == first
    assert is_library_folder(tmp_path / "empty")


def test_a_library_holding_other_files_is_not_replaced_without_force(lib_copy, tmp_path):
    lib = TemplateLibrary.load(lib_copy)
    (lib_copy / "NOTES.txt").write_text("mine")
    assert not is_library_folder(lib_copy)
    with pytest.raises(TemplateLibraryError, match=r"Refusing to replace .*pass force=True"):
        lib.save(lib_copy)
    assert (lib_copy / "NOTES.txt").read_text() == "mine"
    lib.save(lib_copy, force=True)
    assert not (lib_copy / "NOTES.txt").exists() and TemplateLibrary.load(lib_copy) == lib


def test_output_folder_rules(tmp_path):
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match="exists and is not a folder"):
        check_output_folder(tmp_path / "a.txt", lambda p: True, force=True)
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "link")
    with pytest.raises(InputError, match="symbolic link"):
        check_output_folder(tmp_path / "link", lambda p: True, force=True)

    def broken(p):
        raise OSError("cannot read")

    (tmp_path / "real" / "f").write_text("x")
    with pytest.raises(InputError, match="Refusing to replace"):
        check_output_folder(tmp_path / "real", broken)  # a failing check means: not ours
    assert check_output_folder(tmp_path / "real", broken, force=True) == tmp_path / "real"
    with pytest.raises(InputError, match="Refusing to overwrite"):
        check_output_file(tmp_path / "a.txt", broken)
    with pytest.raises(InputError, match="not a regular file"):
        check_output_file(tmp_path / "real", lambda p: True, force=True)


def test_generate_refuses_the_folder_before_any_work(tmp_path, capsys, monkeypatch):
    import graspmatch.cli.library as cli_library

    def no_work(*args, **kwargs):
        raise AssertionError("the heuristic ran before the output folder was checked")

    monkeypatch.setattr(cli_library, "heuristic_demonstrations", no_work)
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "cat.jpg").write_bytes(b"meow")
    assert main(["library", "generate", "--objects", "container", "--quiet", "-o",
                 str(photos)]) == 1
    assert "Refusing to replace" in capsys.readouterr().err
    assert (photos / "cat.jpg").read_bytes() == b"meow"


@pytest.mark.parametrize("verb", [["library", "build"], ["library", "generate"],
                                  ["haptics", "train"]])
def test_force_is_documented_in_the_help(verb, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*verb, "--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--force" in out and ("replace" in out or "overwrite" in out)


def test_haptics_train_refuses_to_overwrite_a_file_that_is_not_a_model(tmp_path, capsys):
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    assert main(["haptics", "train", str(SMALL), "--out", str(notes)]) == 1
    err = capsys.readouterr().err
    assert f"Refusing to overwrite {notes}" in err and "pass --force" in err
    assert notes.read_text() == '{"mine": true}'

    model = tmp_path / "model.json"
    assert main(["haptics", "train", str(SMALL), "--out", str(model)]) == 0
    assert main(["haptics", "train", str(SMALL), "--out", str(model)]) == 0  # its own model
    assert main(["haptics", "train", str(SMALL), "--out", str(notes), "--force"]) == 0
    assert json.loads(notes.read_text())["format"] == "graspmatch-success-predictor"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_bench_json_replaces_only_its_own_files(tmp_path):
    own = write_json(tmp_path / "r.json", {"benchmark": "x", "value": 1})
    assert json.loads(own.read_text())["written_by"] == "graspmatch" and is_report_json(own)
    write_json(own, {"benchmark": "x", "value": 2})
    assert json.loads(own.read_text())["value"] == 2

    foreign = tmp_path / "package.json"
    foreign.write_text('{"name": "web"}')
    with pytest.raises(InputError, match=rf"Refusing to overwrite {foreign}"):
        write_json(foreign, {"value": 1})
    assert foreign.read_text() == '{"name": "web"}'
    write_json(foreign, {"value": 3}, force=True)
    assert json.loads(foreign.read_text())["value"] == 3


def test_bench_json_of_an_earlier_version_may_be_replaced(tmp_path):
    # reports written before the marker carry the machine record instead
    old = tmp_path / "bench_kernels.json"
    old.write_text(json.dumps({"settings": {}, "machine": {"graspmatch": "0.1.0", "numba": "0.68",
                                                         "python": "3.11"}}))
    assert is_report_json(old)
    write_json(old, {"value": 4})
    assert json.loads(old.read_text())["value"] == 4
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"machine": {"name": "lathe"}}))
    assert not is_report_json(other)


def _speed_result():
    row = {"points": 1000, "templates": 1,
           "seconds": {"total": 0.1, "prepare": 0.01, "align": 0.05, "collision": 0.02,
                       "ik": 0.01}}
    summary = {"scene_size": [row], "library_size": [row], "object": "box"}
    return BenchResult("speed", {}, summary, (), "", {}, 0.1)


def test_plots_go_into_any_folder_but_replace_only_graspmatch_plots(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "cat.jpg").write_bytes(b"meow")
    png = plot_result(_speed_result(), folder)  # a new file in a folder of other files
    assert png == folder / "bench_speed.png" and is_report_png(png)
    assert (folder / "cat.jpg").read_bytes() == b"meow"
    plot_result(_speed_result(), folder)  # its own plot is replaced
    assert sorted(p.name for p in folder.iterdir()) == ["bench_speed.png", "cat.jpg"]

    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)  # a PNG graspmatch did not draw
    with pytest.raises(InputError, match=r"Refusing to overwrite .*bench_speed.png"):
        plot_result(_speed_result(), folder)
    assert png.read_bytes()[8:] == b"\0" * 64
    assert is_report_png(plot_result(_speed_result(), folder, force=True))


def test_bench_cli_refuses_its_outputs_before_running(tmp_path, capsys, monkeypatch):
    import graspmatch.cli.bench as cli_bench

    def no_run(*args, **kwargs):
        raise AssertionError("the benchmark ran before its outputs were checked")

    monkeypatch.setattr(cli_bench, "run_speed", no_run)
    foreign = tmp_path / "data.json"
    foreign.write_text("[1, 2]")
    assert main(["bench", "speed", "--json-out", str(foreign), "--plots", "none"]) == 1
    assert f"Refusing to overwrite {foreign}" in capsys.readouterr().err
    (tmp_path / "bench_speed.png").write_bytes(b"holiday")
    assert main(["bench", "speed", "--json-out", str(tmp_path / "new.json"), "--plots",
                 str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "bench_speed.png" in err and "pass --force" in err
    assert foreign.read_text() == "[1, 2]" and not (tmp_path / "new.json").exists()
    with pytest.raises(InputError, match="Expected --plots to be a folder"):
        check_outputs(None, foreign, "speed")


def test_sampler_files_replace_only_their_own_kind(tmp_path):
    ds = GraspDataset("toy", ("j1", "j2"), [0.0, 0.0], [0.04, 0.04], {"pinch": np.zeros(3)},
                      ["pinch"] * 3, ["a"] * 3, np.full((3, 3), 0.1), np.full(3, 0.2),
                      np.full((3, 2), 0.01), np.tile(np.eye(4), (3, 1, 1)),
                      np.tile([[-0.05] * 3, [0.05] * 3], (3, 1, 1)))
    path = ds.save(tmp_path / "d.npz")
    ds.save(path)  # its own file
    assert len(GraspDataset.load(path)) == 3
    foreign = tmp_path / "photo.npz"
    foreign.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="Refusing to overwrite"):
        ds.save(foreign)
    assert foreign.read_bytes() == b"not a zip"
    np.savez(tmp_path / "deep.npz", meta=np.array(DEEP))
    with pytest.raises(FileFormatError, match=r"deep.npz: no readable JSON header.*levels deep"):
        GraspDataset.load(tmp_path / "deep.npz")


def test_haptics_dataset_writer_replaces_only_a_dataset(tmp_path):
    ds = load_dataset(SMALL)
    folder = save_dataset(tmp_path / "d", ds)
    save_dataset(folder, ds)  # its own dataset
    (folder / "NOTES.txt").write_text("mine")
    with pytest.raises(InputError, match="not a graspmatch haptics dataset"):
        save_dataset(folder, ds)
    assert (folder / "NOTES.txt").read_text() == "mine"
    assert len(load_dataset(folder)) == len(ds)


def test_a_demonstration_replaces_only_a_demonstration_file(tmp_path, rng):
    obs = Observation.from_cloud(rng.normal(size=(20, 3)) * 0.05, object_name="thing")
    demo = Demonstration("d-1", obs, np.eye(4), "franka", "pinch", [0.01, 0.01])
    path = demo.save(tmp_path / "d-1.json")
    demo.save(path)  # its own file
    notes = tmp_path / "notes.json"
    notes.write_text("{}")
    with pytest.raises(InputError, match=rf"Refusing to overwrite {notes}: it is not a "
                                         r"graspmatch demonstration"):
        demo.save(notes)
    assert notes.read_text() == "{}"
    assert Demonstration.load(demo.save(notes, force=True)).id == "d-1"


# =========================================================================== 2. escape


def _dataset_copy(tmp_path):
    folder = tmp_path / "data" / "ds"
    shutil.copytree(SMALL, folder)
    return folder


def _set_file(folder, key, name):
    m = json.loads((folder / "manifest.json").read_text())
    m["files"][key] = name
    (folder / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("kind, words", [
    ("dotdot", r"files.outcome: file name '\.\./outside.npy' has an empty, '\.' or '\.\.' "),
    ("absolute", r"files.outcome: file name .* is absolute"),
    ("symlink", r"files.outcome: file name 'link.npy' resolves to .*outside"),
])
def test_a_haptics_manifest_cannot_name_files_outside_its_folder(tmp_path, kind, words):
    folder = _dataset_copy(tmp_path)
    outside = tmp_path / "data" / "outside.npy"
    shutil.copy(folder / "outcome.npy", outside)
    name = {"dotdot": "../outside.npy", "absolute": str(outside), "symlink": "link.npy"}[kind]
    if kind == "symlink":
        os.symlink(outside, folder / "link.npy")
    _set_file(folder, "outcome", name)
    with pytest.raises(FileFormatError, match=words):
        load_dataset(folder)


def test_a_haptics_manifest_cannot_open_a_system_file(tmp_path):
    folder = _dataset_copy(tmp_path)
    _set_file(folder, "tactile", "../../../../../etc/passwd")
    with pytest.raises(FileFormatError, match=r"manifest.json: files.tactile: .*'\.\.'"):
        load_dataset(folder)


def test_every_manifest_reader_refuses_symlinked_files_inside_its_folder(lib_copy, tmp_path,
                                                                        rng):
    # haptics dataset: an array that is a link to another file of the folder
    folder = _dataset_copy(tmp_path)
    os.replace(folder / "q_demo.npy", folder / "real.npy")
    os.symlink(folder / "real.npy", folder / "q_demo.npy")
    with pytest.raises(FileFormatError, match=r"files.q_demo: .*q_demo.npy is a symbolic link"):
        load_dataset(folder)
    # library: an array file that is a link inside the library
    m = json.loads((lib_copy / "manifest.json").read_text())
    name = m["templates"][0]["points"]["file"]
    os.replace(lib_copy / name, lib_copy / "arrays" / "real.npy")
    os.symlink(lib_copy / "arrays" / "real.npy", lib_copy / name)
    with pytest.raises(TemplateLibraryError, match=r"points.file: .*is a symbolic link"):
        TemplateLibrary.load(lib_copy)
    # demonstration: an array named by the JSON that is a link
    obs = Observation.from_cloud(rng.normal(size=(50, 3)) * 0.05, object_name="thing")
    demo = Demonstration("d-1", obs, np.eye(4), "franka", "pinch", [0.01, 0.01])
    path = demo.save(tmp_path / "demo" / "d-1.json", inline_limit=0)
    npy = next((tmp_path / "demo").glob("*.npy"))
    os.replace(npy, tmp_path / "demo" / "real.bin")
    os.symlink(tmp_path / "demo" / "real.bin", npy)
    with pytest.raises(FileFormatError, match="is a symbolic link"):
        Demonstration.load(path)


def _hand_file(tmp_path, change, name="hand.json"):
    d = json.loads(FRANKA.read_text())
    change(d)
    path = tmp_path / name
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("urdf, words", [
    ("../gripper.urdf", r"urdf: file name '\.\./gripper.urdf' has an empty, '\.' or '\.\.'"),
    ("/etc/gripper.urdf", r"urdf: expected package://<package>/<path> or a path relative to .*"
                          r"absolute path"),
    ("~/gripper.urdf", "absolute path"),
    ("package://../../../gripper.urdf", r"urdf: file name '\.\./\.\./\.\./gripper.urdf'"),
    ("link/gripper.urdf", r"urdf: file name 'link/gripper.urdf' resolves to .*outside"),
])
def test_a_hand_description_names_its_urdf_inside_its_folder(tmp_path, urdf, words):
    (tmp_path / "gripper.urdf").write_text("<robot name='g'/>")
    (tmp_path / "hand").mkdir()
    os.symlink(tmp_path, tmp_path / "hand" / "link")
    path = _hand_file(tmp_path / "hand", lambda d: d.update(urdf=urdf))
    with pytest.raises(RobotModelError, match=words):
        load_hand(path)


def test_package_dirs_stay_inside_the_description_folder(tmp_path):
    path = _hand_file(tmp_path, lambda d: d.update(package_dirs=["../../share"]))
    with pytest.raises(RobotModelError, match=r"package_dirs\[0\]: .*'\.\.'"):
        load_hand(path)


def test_the_library_confinement_is_the_one_helper(tmp_path):
    # the helper every reader uses refuses each escape the issue names
    for name in ("../x", "/etc/passwd", "~/x", "a/../../x", "C:/x", "a\\b", ""):
        with pytest.raises(FileFormatError):
            resolve_inside(tmp_path, name, "where")


# =========================================================================== 3. counts, weights


@pytest.mark.parametrize("args, words", [
    (["library", "generate", "--per-cluster", "-1"], "--per-cluster: expected an integer >= 1"),
    (["library", "generate", "--per-cluster", "0"], "--per-cluster: expected an integer >= 1"),
    (["library", "generate", "--n-spin", "0"], "--n-spin: expected an integer >= 1"),
    (["library", "generate", "--points", "-5"], "--points: expected an integer >= 1"),
    (["library", "build", "x", "--min-points", "-1"], "--min-points: expected an integer >= 0"),
    (["library", "generate", "--seed", "-1"], "--seed: expected a seed as an integer from 0"),
    (["haptics", "train", "d", "--restarts", "-1"], "--restarts: expected an integer >= 0"),
    (["haptics", "evaluate", "d", "--restarts", "x"], "--restarts: expected an integer >= 0"),
])
def test_count_flags_are_checked_by_argparse(tmp_path, capsys, args, words):
    with pytest.raises(SystemExit) as exc:
        main([*args, "-o", str(tmp_path / "out")] if args[0] == "library" else args)
    assert exc.value.code == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_weights_that_do_not_sum_to_one_are_refused_at_load(lib_copy):
    m = json.loads((lib_copy / "manifest.json").read_text())
    entry = m["templates"][1]
    w = np.load(lib_copy / entry["weights"]["file"])
    np.save(lib_copy / entry["weights"]["file"], w * 3.0)
    entry["weights"]["sha256"] = hashlib.sha256(
        (lib_copy / entry["weights"]["file"]).read_bytes()).hexdigest()
    (lib_copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(TemplateLibraryError,
                       match=rf"templates\[1\].weights: the weights of template "
                             rf"'{entry['id']}' sum to 3, expected 1"):
        TemplateLibrary.load(lib_copy)


# =========================================================================== 4. clear errors


@pytest.mark.parametrize("change, words", [
    (lambda d: d.update(tcp_z="x"), r"hand.json: tcp_z: expected a finite number, got 'x'"),
    (lambda d: d.update(tcp_z=10 ** 400), r"hand.json: tcp_z: expected a finite number, got 1000"),
    (lambda d: d["wrist"].update(xyz=[0, 0]), r"wrist.xyz: expected a list of 3 numbers"),
    (lambda d: d["grasp_types"]["pinch"].update(preshape=[0.01]),
     r"grasp_types.pinch.preshape: expected a list of 2 joint values"),
    (lambda d: d["pads"]["panda_leftfinger"].update(normal="up"),
     r"pads.panda_leftfinger.normal: expected a list of 3 numbers, got 'up'"),
    (lambda d: d.update(joints="panda_finger_joint1"), r"joints: expected a list of strings"),
    (lambda d: d.pop("root_link"), r"hand.json: expected key 'root_link'"),
])
def test_a_bad_hand_field_names_the_file_the_field_and_the_form(tmp_path, change, words):
    path = _hand_file(tmp_path, change)
    with pytest.raises(RobotModelError, match=words) as exc:
        load_hand(path)
    assert "\n" not in str(exc.value) and len(str(exc.value)) < 300


def test_a_hand_file_that_is_a_list_or_deeply_nested_names_the_file(tmp_path):
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps([json.loads(FRANKA.read_text())]))
    with pytest.raises(RobotModelError, match=r"list.json: expected a JSON object .*got a list"):
        load_hand(listed)
    deep = tmp_path / "deep.json"
    deep.write_text(DEEP)
    with pytest.raises(RobotModelError, match=r"deep.json: the hand description nests"):
        load_hand(deep)


def test_deeply_nested_manifests_are_one_line_errors(lib_copy, tmp_path, demo_dir):
    (lib_copy / "manifest.json").write_text(DEEP)
    with pytest.raises(TemplateLibraryError, match=r"manifest.json: the template library "
                                                   r"manifest nests .* more than 64 levels"):
        TemplateLibrary.load(lib_copy)
    folder = _dataset_copy(tmp_path)
    (folder / "manifest.json").write_text('{"format": ' + DEEP + "}")
    with pytest.raises(FileFormatError, match="manifest.json: the haptics dataset manifest nests"):
        load_dataset(folder)
    demo = tmp_path / "demo.json"
    demo.write_text(DEEP)
    with pytest.raises(FileFormatError, match="demo.json: the demonstration nests"):
        Demonstration.load(demo)
    assert main(["library", "build", str(demo), "-o", str(tmp_path / "out")]) == 1


# =========================================================================== 5. minor


def test_a_killed_build_leaves_a_temporary_that_the_next_build_removes(lib_copy, tmp_path):
    lib = TemplateLibrary.load(lib_copy)
    script = ("import sys, time; from pathlib import Path; from graspmatch.files import "
              "replace_folder; replace_folder(Path(sys.argv[1]), lambda f: ((f / 'x')."
              "write_text('1'), time.sleep(120)))")
    proc = subprocess.Popen([sys.executable, "-c", script, str(lib_copy)])
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not list(tmp_path.glob(".lib.tmp-*/x")):
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    left = [p for p in tmp_path.glob(".lib.tmp-*")]
    assert len(left) == 1 and TemplateLibrary.load(lib_copy) == lib  # old library whole
    fresh = tmp_path / ".lib.tmp-abcd1234"  # an earlier version's name, just made: in use
    fresh.mkdir()
    unrelated = [tmp_path / ".lib.tmp-notes", tmp_path / ".other.tmp-abcd1234"]
    alive = tmp_path / f".lib.tmp-{os.getpid()}-abcd1234"  # a running process's
    for p in [*unrelated, alive]:
        p.mkdir()
    old = time.time() - 7200
    for p in [left[0], *unrelated, alive]:
        os.utime(p, (old, old))
    lib.save(lib_copy)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["lib", fresh.name, alive.name] + [p.name for p in unrelated])
    os.utime(fresh, (old, old))
    assert remove_stale_temporaries(lib_copy) == [fresh]


def test_a_temporary_of_a_running_build_is_kept(tmp_path):
    seen = []

    def write(folder):
        old = time.time() - 7200
        os.utime(folder, (old, old))
        seen.append(remove_stale_temporaries(tmp_path / "lib"))
        (folder / "x").write_text("1")

    replace_folder(tmp_path / "lib", write)
    assert seen == [[]] and (tmp_path / "lib" / "x").read_text() == "1"


def test_a_symlinked_manifest_is_refused(lib_copy, tmp_path):
    real = tmp_path / "real-manifest.json"
    os.replace(lib_copy / "manifest.json", real)
    os.symlink(real, lib_copy / "manifest.json")
    with pytest.raises(TemplateLibraryError, match=r"manifest.json: the template library manifest "
                                                   r"is a symbolic link"):
        TemplateLibrary.load(lib_copy)
    assert not is_library_folder(lib_copy)
    folder = _dataset_copy(tmp_path)
    os.replace(folder / "manifest.json", tmp_path / "ds-manifest.json")
    os.symlink(tmp_path / "ds-manifest.json", folder / "manifest.json")
    with pytest.raises(FileFormatError, match="haptics dataset manifest is a symbolic link"):
        load_dataset(folder)
    with pytest.raises(FileFormatError, match="symbolic link"):
        read_manifest(folder / "manifest.json")

"""Bad command-line input, parts, arm bases and box files: clear refusals, and negative values.

Each case is one a user met: a negative coordinate taken for an option, ``--k -1``
dropping a grasp, part indices silently remapped on a scene with NaN rows, a
NaN arm base dividing by zero, a Ctrl-C while the command line loads.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspmatch.cli import build_parser, join_coordinates, main
from graspmatch.data import default_library, demo_scene
from graspmatch.engine import GraspEngine, part_rows
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.obb import OrientedBox
from graspmatch.robots.arm import load_arm
from procs import child_env, python_with_sigint
from shapes import box_faces

ROOT = Path(__file__).resolve().parents[1]




def run_cli(args, cwd, timeout=300, **env):
    return subprocess.run([sys.executable, "-m", "graspmatch", *map(str, args)], cwd=cwd,
                          env=child_env(**env), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, check=False)


def _one_line_error(proc):
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("graspmatch: error:")]
    assert len(lines) == 1 and proc.stderr.rstrip("\n").splitlines()[-1] == lines[0], proc.stderr
    return lines[0]


def _parse(argv):
    return build_parser(argv).parse_args(argv)


def _usage_error(argv, capsys):
    """Run ``main(argv)`` in this process; it must be bad usage: the last stderr line."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


# ------------------------------------------------------------- scenes for the CLI

NAN_AT = [0, 0, 5, 100]  # np.insert positions: rows 0, 1, 7 and 103 of the file are NaN


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    """A part of the bundled view as .xyz, without and with NaN rows, and the body's rows."""
    from graspmatch.sim.labelled import LabelledCloud

    folder = tmp_path_factory.mktemp("scenes")
    cloud = LabelledCloud.load(demo_scene())
    rng = np.random.default_rng(7)
    keep = np.sort(rng.choice(len(cloud.points), 20000, replace=False))
    points, body = cloud.points[keep], cloud.part_mask("body")[keep]
    np.savetxt(folder / "scene.xyz", points, fmt="%.6f")
    np.savetxt(folder / "scene_nan.xyz", np.insert(points, NAN_AT, np.nan, axis=0), fmt="%.6f")
    body_nan = np.insert(body, NAN_AT, True)  # the mask names the NaN rows too
    np.savetxt(folder / "rows.txt", np.flatnonzero(body), fmt="%d")
    np.savetxt(folder / "rows_nan.txt", np.flatnonzero(body_nan), fmt="%d")
    np.save(folder / "mask_nan.npy", body_nan)
    viewpoint = ",".join(repr(float(v)) for v in cloud.viewpoint)
    return folder, viewpoint, np.flatnonzero(body)


# ------------------------------------------------------------- 1. negative values


@pytest.mark.parametrize("form", ["split", "equals"])
def test_query_takes_negative_viewpoint_and_base(form):
    def flag(name, value):
        return [f"{name}={value}"] if form == "equals" else [name, value]

    argv = ["query", "scene.xyz", "--part-label", "body", *flag("--viewpoint", "-0.3,0.2,-1e-3"),
            *flag("--base", "-0.5,-1e-1,0,-90")]
    args = _parse(argv)
    np.testing.assert_array_equal(args.viewpoint, [-0.3, 0.2, -1e-3])
    np.testing.assert_allclose(args.base[:3, 3], [-0.5, -0.1, 0.0])
    np.testing.assert_allclose(args.base[:2, :2], [[0, 1], [-1, 0]], atol=1e-12)  # -90 deg yaw


def test_demo_takes_a_negative_base():
    args = _parse(["demo", "--base", "-0.4,-0.2,0.05"])
    np.testing.assert_allclose(args.base[:3, 3], [-0.4, -0.2, 0.05])


@pytest.mark.parametrize("words", [["-0.3", "-1e-3", "0.8"], ["-0.3,-1e-3,0.8"],
                                   ["=-0.3,-1e-3,0.8"]])
def test_align_takes_a_negative_viewpoint(words):
    flag = ["--viewpoint" + words[0]] if words[0].startswith("=") else ["--viewpoint", *words]
    args = _parse(["align", "model.xyz", "scene.xyz", *flag, "--json"])
    np.testing.assert_array_equal(args.viewpoint, [-0.3, -1e-3, 0.8])
    assert (args.model, args.scene, args.json) == ("model.xyz", "scene.xyz", True)


def test_align_viewpoint_before_the_files_keeps_them():
    args = _parse(["align", "--viewpoint", "-1", "2", "-3", "model.xyz", "scene.xyz"])
    np.testing.assert_array_equal(args.viewpoint, [-1, 2, -3])
    assert (args.model, args.scene) == ("model.xyz", "scene.xyz")


def test_join_coordinates_leaves_other_words_alone():
    argv = ["query", "s.xyz", "--base", "--k", "3", "--", "--viewpoint", "-1,2,3"]
    assert join_coordinates(argv, "query") == argv
    assert join_coordinates(["bench", "transfer", "--base", "-1,2,3"], "bench") == \
        ["bench", "transfer", "--base", "-1,2,3"]


@pytest.mark.parametrize("verb_args, flag, value", [
    (["query", "s.xyz", "--part-label", "body"], "--viewpoint", "-1,2"),
    (["query", "s.xyz", "--part-label", "body"], "--viewpoint", "-1,nan,2"),
    (["demo"], "--base", "nan,nan,nan"),
    (["demo"], "--base", "0,0,0,inf"),
    (["query", "s.xyz", "--part-label", "body"], "--base", "-1,abc,0"),
])
def test_bad_coordinates_are_bad_usage_naming_the_flag(verb_args, flag, value, capsys):
    line = _usage_error([*verb_args, flag, value], capsys)
    assert line.startswith(f"graspmatch {verb_args[0]}: error: argument {flag}: expects ")
    assert "finite numbers" in line and repr(value) in line


def test_align_with_a_two_number_viewpoint_is_bad_usage(capsys):
    line = _usage_error(["align", "m.xyz", "s.xyz", "--viewpoint", "-1", "2"], capsys)
    assert "argument --viewpoint: expects X Y Z" in line


def test_align_cli_uses_a_negative_viewpoint(tmp_path, rng):
    points, normals = box_faces(rng, [0.10, 0.06, 0.03], 60)
    np.savetxt(tmp_path / "model.xyz", np.c_[points, normals], fmt="%.9g")
    np.savetxt(tmp_path / "scene.xyz", np.c_[points + [0.3, 0, 0], normals], fmt="%.9g")
    proc = run_cli(["align", "model.xyz", "scene.xyz", "--json", "--seed", "0", "--viewpoint",
                    "-0.5", "-1e-1", "0.8"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["viewpoint"] == [-0.5, -0.1, 0.8]


def test_query_cli_takes_negative_viewpoint_and_base(scene_files, tmp_path):
    folder, _, _ = scene_files
    proc = run_cli(["query", folder / "scene.xyz", "--part-indices", folder / "rows.txt",
                    "--viewpoint", "-0.3,-0.4,0.6", "--base", "-0.2,-0.1,0", "--k", "1",
                    "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(proc.stdout)["grasps"]) <= 1


def test_demo_cli_takes_a_negative_base(tmp_path):
    proc = run_cli(["demo", "--base", "-0.1,-0.05,0", "--k", "1", "--json", "--out",
                    tmp_path / "out"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(proc.stdout)["grasps"]) <= 1


# ------------------------------------------------------------- 2. counts and seeds

COUNT_FLAGS = [
    (["query", "s.xyz", "--part-label", "body"], "--k"),
    (["demo"], "--k"),
    (["align", "m.xyz", "s.xyz"], "--n-results"),
    (["bench", "transfer"], "--scenes"),
    (["bench", "transfer"], "--workers"),
    (["bench", "align"], "--scenes"),
    (["bench", "speed"], "--repeats"),
    (["bench", "speed"], "--sizes"),
    (["bench", "speed"], "--library-sizes"),
    (["bench", "sampler"], "--n"),
]


@pytest.mark.parametrize("verb_args, flag", COUNT_FLAGS)
@pytest.mark.parametrize("value", ["-1", "0", "1.5", "x", "9" * 5000])
def test_counts_must_be_at_least_one(verb_args, flag, value, capsys):
    line = _usage_error([*verb_args, flag, value], capsys)
    assert f"argument {flag}: expected an integer >= 1, got " in line
    assert len(line) < 200  # a long value is cut, not echoed whole


@pytest.mark.parametrize("verb_args, flag", COUNT_FLAGS)
def test_a_count_of_one_is_accepted(verb_args, flag):
    args = _parse([*verb_args, flag, "1"])
    assert getattr(args, flag.lstrip("-").replace("-", "_")) in (1, [1])


SEED_VERBS = [["query", "s.xyz", "--part-label", "body"], ["demo"], ["align", "m.xyz", "s.xyz"],
              ["bench", "transfer"], ["bench", "speed"], ["bench", "sampler"]]


@pytest.mark.parametrize("verb_args", SEED_VERBS)
@pytest.mark.parametrize("value", ["-1", str(2**32), "1.5", "abc"])
def test_seeds_are_checked_by_argparse(verb_args, value, capsys):
    line = _usage_error([*verb_args, "--seed", value], capsys)
    assert f"argument --seed: expected a seed as an integer from 0 to {2**32 - 1}, got " \
           f"{value!r}" in line


@pytest.mark.parametrize("verb_args", SEED_VERBS)
def test_seed_range_ends_are_accepted(verb_args):
    assert _parse([*verb_args, "--seed", "0"]).seed == 0
    assert _parse([*verb_args, "--seed", str(2**32 - 1)]).seed == 2**32 - 1


@pytest.fixture(scope="module")
def engine():
    return GraspEngine(default_library(), "franka")


@pytest.mark.parametrize("k", [0, -1, 1.5, True])
def test_engine_query_refuses_k_below_one(engine, k):
    with pytest.raises(InputError, match="Expected k as an integer >= 1"):
        engine.query(np.zeros((20, 3)), np.arange(5), k=k)


def test_engine_query_refuses_a_negative_seed(engine):
    with pytest.raises(InputError, match="Expected seed as None or an integer >= 0, got -1"):
        engine.query(np.zeros((20, 3)), np.arange(5), seed=-1)


# ------------------------------------------------------------- 3. part rows


def _finite_rows(n, nan_rows=()):
    finite = np.ones(n, dtype=bool)
    finite[list(nan_rows)] = False
    return finite


def test_part_rows_count_every_row_of_the_file():
    finite = _finite_rows(10, [1, 4])
    rows = part_rows(np.array([0, 2, 3, 9]), finite)
    # finite rows 0 2 3 5 6 7 8 9 -> indices 0..7
    np.testing.assert_array_equal(rows.indices, [0, 1, 2, 7])
    assert rows.nonfinite == 0
    assert rows.indices.dtype == np.int64


def test_part_rows_drop_and_count_nan_rows():
    rows = part_rows(np.array([1, 2, 4, 5]), _finite_rows(10, [1, 4]))
    np.testing.assert_array_equal(rows.indices, [1, 3])
    assert rows.nonfinite == 2


@pytest.mark.parametrize("bad", [[-1], [3, -2], [10], [0, 12]])
def test_part_rows_refuse_out_of_range_the_same_with_or_without_nan_rows(bad):
    messages = []
    for finite in (_finite_rows(10), _finite_rows(10, [0, 1, 2])):
        with pytest.raises(InputError, match=r"Part indices must be row numbers in \[0, 10\)") \
                as info:
            part_rows(np.array(bad), finite)
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    assert "negative numbers are not counted from the end" in messages[0]


def test_part_rows_read_a_bool_mask_as_a_mask():
    mask = np.zeros(6, dtype=bool)
    mask[[0, 1, 3]] = True
    rows = part_rows(mask, _finite_rows(6, [1]))
    np.testing.assert_array_equal(rows.indices, [0, 2])
    assert rows.nonfinite == 1
    with pytest.raises(InputError, match=r"part mask of shape \(6,\).*got shape \(5,\)"):
        part_rows(mask[:5], _finite_rows(6))


def test_part_rows_take_whole_floats_and_refuse_others():
    np.testing.assert_array_equal(part_rows(np.array([0.0, 2.0]), _finite_rows(4)).indices,
                                  [0, 2])
    for bad in ([0.0, 2.5], [np.nan], [np.inf]):
        with pytest.raises(InputError, match="Part indices must be whole row numbers"):
            part_rows(np.array(bad), _finite_rows(4))
    with pytest.raises(InputError, match="dtype complex"):
        part_rows(np.array([1 + 0j]), _finite_rows(4))
    with pytest.raises(InputError, match="1-D"):
        part_rows(np.array([[0, 1]]), _finite_rows(4))


def test_engine_part_mask_counts_rows_of_the_scene_as_given(engine, rng):
    """A mask over the rows as given (NaN rows included) selects the same part."""
    from graspmatch.sim.labelled import LabelledCloud

    cloud = LabelledCloud.load(demo_scene())
    keep = np.sort(rng.choice(len(cloud.points), 8000, replace=False))
    points, body = cloud.points[keep], cloud.part_mask("body")[keep]
    nan_points = np.insert(points, NAN_AT, np.nan, axis=0)
    nan_body = np.insert(body, NAN_AT, True)
    obb, inside = engine.locate_part(engine.prepare_scene(points, cloud.viewpoint), body)
    obb2, inside2 = engine.locate_part(engine.prepare_scene(nan_points, cloud.viewpoint),
                                       nan_body)
    np.testing.assert_array_equal(inside, inside2)
    np.testing.assert_array_equal(obb.centre, obb2.centre)
    with pytest.raises(InputError, match="part mask"):  # a mask over the finite rows alone
        engine.locate_part(engine.prepare_scene(nan_points, cloud.viewpoint), body)


def test_read_part_indices_text_with_a_float_names_the_file(tmp_path):
    from graspmatch.cli.query import read_part_indices

    path = tmp_path / "rows.txt"
    path.write_text("0\n1 2, 3\n# a comment\n4.5\n")
    with pytest.raises(FileFormatError) as info:
        read_part_indices(path)
    msg = str(info.value)
    assert str(path) in msg and "line 4 holds '4.5'" in msg and "\n" not in msg
    path.write_text("0\n1 2, 3  # three rows\n")
    np.testing.assert_array_equal(read_part_indices(path), [0, 1, 2, 3])


def test_read_part_indices_npy_mask_stays_a_mask(tmp_path):
    from graspmatch.cli.query import read_part_indices

    np.save(tmp_path / "mask.npy", np.array([True, False, True]))
    got = read_part_indices(tmp_path / "mask.npy")
    assert got.dtype == bool
    np.testing.assert_array_equal(got, [True, False, True])


@pytest.mark.parametrize("scene", ["scene.xyz", "scene_nan.xyz"])
@pytest.mark.parametrize("rows", ["negative", "beyond"])
def test_cli_refuses_bad_rows_with_or_without_nan_rows(scene_files, tmp_path, scene, rows):
    folder, _, body_rows = scene_files
    n = 20000 + (len(NAN_AT) if scene == "scene_nan.xyz" else 0)
    bad = -1 if rows == "negative" else n
    np.savetxt(tmp_path / "rows.txt", np.r_[body_rows, bad], fmt="%d")
    line = _one_line_error(run_cli(["query", folder / scene, "--part-indices",
                                    tmp_path / "rows.txt", "--arm", "none"], tmp_path))
    assert f"--part-indices {tmp_path / 'rows.txt'}: Part indices must be row numbers in " \
           f"[0, {n}) of the scene" in line
    assert f"got {bad} (InputError" in line


@pytest.mark.parametrize("what", ["short mask", "halves", "text float"])
def test_cli_refuses_bad_part_files_naming_them(scene_files, tmp_path, what):
    folder, _, body_rows = scene_files
    if what == "short mask":
        path = tmp_path / "mask.npy"
        np.save(path, np.ones(19999, dtype=bool))
        expect = "Expected a part mask of shape (20004,)"
    elif what == "halves":
        path = tmp_path / "rows.npy"
        np.save(path, body_rows + 0.5)
        expect = "Part indices must be whole row numbers"
    else:
        path = tmp_path / "rows.txt"
        path.write_text("\n".join(map(str, body_rows)) + "\n3.5\n")
        expect = "holds '3.5'; expected whole row numbers"
    line = _one_line_error(run_cli(["query", folder / "scene_nan.xyz", "--part-indices", path,
                                    "--arm", "none"], tmp_path))
    assert f"--part-indices {path}" in line and expect in line


def test_cli_rows_are_those_of_the_file_with_or_without_nan_rows(scene_files, tmp_path):
    """The same part as rows of the file (text indices, or a mask .npy): the same grasps
    with or without NaN rows, and the NaN rows the part names are counted."""
    folder, viewpoint, _ = scene_files
    common = ["--viewpoint", viewpoint, "--arm", "none", "--k", "2", "--seed", "1", "--json"]
    runs = {}
    for name, scene, part in (("plain", "scene.xyz", "rows.txt"),
                              ("nan", "scene_nan.xyz", "rows_nan.txt"),
                              ("mask", "scene_nan.xyz", "mask_nan.npy")):
        proc = run_cli(["query", folder / scene, "--part-indices", folder / part, *common],
                       tmp_path)
        assert proc.returncode == 0, proc.stderr
        runs[name] = json.loads(proc.stdout)
    assert runs["plain"]["part_nonfinite"] == 0
    assert runs["nan"]["part_nonfinite"] == runs["mask"]["part_nonfinite"] == len(NAN_AT)
    assert runs["plain"]["grasps"], "the body of the bundled view has a grasp"
    for name in ("nan", "mask"):
        assert [g["T_world_wrist"] for g in runs[name]["grasps"]] == \
            [g["T_world_wrist"] for g in runs["plain"]["grasps"]]
        assert runs[name]["part_obb"] == runs["plain"]["part_obb"]


# ------------------------------------------------------------- 4. arm base


def _T(rotation=np.eye(3), t=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("T_world_base, expect", [
    (_T(t=(np.nan,) * 3), "T_world_base holds NaN or inf"),
    (_T(t=(0, 0, np.inf)), "T_world_base holds NaN or inf"),
    (2 * np.eye(4), "T_world_base's last row to be [0, 0, 0, 1] (a rigid transform), "
                    "got [0.0, 0.0, 0.0, 2.0]"),
    (_T(2 * np.eye(3)), "T_world_base is not a rigid transform: its rotation block is off "
                        "orthonormal by 3"),
    (_T(np.diag([1.0, 1.0, -1.0])), "got a reflection (determinant -1)"),
    (np.eye(3), "T_world_base with shape (4, 4), got (3, 3)"),
    ([["a"] * 4] * 4, "as a (4, 4) rigid transform of numbers"),
])
def test_load_arm_says_what_is_wrong_with_t_world_base(T_world_base, expect):
    with pytest.raises(InputError) as info:
        load_arm("panda", "franka", T_world_base=T_world_base)
    msg = str(info.value)
    assert "T_world_base" in msg and expect in msg and "\n" not in msg


def test_load_arm_keeps_a_rigid_base():
    c, s = np.cos(0.3), np.sin(0.3)
    T = _T([[c, -s, 0], [s, c, 0], [0, 0, 1]], (-0.4, 0.2, 0.0))
    arm = load_arm("panda", "franka", T_world_base=T)
    np.testing.assert_array_equal(arm.T_world_base, T)


def test_cli_nan_base_is_bad_usage_not_a_division_by_zero(tmp_path):
    proc = run_cli(["demo", "--base", "nan,nan,nan", "--out", tmp_path / "out"], tmp_path)
    assert proc.returncode == 2
    assert "argument --base: expects x,y,z[,yaw_deg]" in proc.stderr
    assert "ZeroDivisionError" not in proc.stderr and "Traceback" not in proc.stderr


# ------------------------------------------------------------- 5. Ctrl-C while loading

#: On PYTHONPATH, this makes the process send itself SIGINT when it starts to import
#: the module named in GM_INTERRUPT_AT, as a user's Ctrl-C at that moment would. With
#: GM_INTERRUPT_AS=ImportError the import turns the interrupt into an ImportError, as
#: some extension modules do.
SITECUSTOMIZE = '''
import os, signal, sys, threading, time

class _InterruptAt:
    def find_spec(self, name, path=None, target=None):
        if name == os.environ.get("GM_INTERRUPT_AT"):
            sys.meta_path.remove(self)
            try:
                # to the main thread itself (another thread of the process may take a
                # process-wide signal), then wait for its handler, which runs between
                # bytecodes: a loaded machine may take a while
                signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline:
                    pass
            except KeyboardInterrupt:
                if os.environ.get("GM_INTERRUPT_AS") == "ImportError":
                    raise ImportError(f"could not import module {name!r}") from None
                raise
        return None

sys.meta_path.insert(0, _InterruptAt())
'''

CONSOLE_SCRIPT = "import sys\nfrom graspmatch.cli import main\nsys.exit(main())\n"


@pytest.mark.parametrize("entry", ["python -m graspmatch", "python -m graspmatch.cli",
                                   "console script"])
@pytest.mark.parametrize("module, raised", [("graspmatch.cli.query", "KeyboardInterrupt"),
                                            ("graspmatch.engine", "KeyboardInterrupt"),
                                            ("numba", "KeyboardInterrupt"),
                                            ("graspmatch.engine", "ImportError"),
                                            ("scipy.spatial", "ImportError")])
def test_ctrl_c_while_importing_exits_130_with_one_line(tmp_path, entry, module, raised):
    stub = tmp_path / "stub"
    stub.mkdir()
    (stub / "sitecustomize.py").write_text(SITECUSTOMIZE)
    if entry == "console script":  # what the installed ``graspmatch`` script runs
        cmd = python_with_sigint("-c", CONSOLE_SCRIPT)
    else:
        cmd = python_with_sigint("-m", entry.split()[-1])
    proc = subprocess.run([*cmd, "query", "scene.xyz", "--part-label", "body"], cwd=tmp_path,
                          env=child_env(PYTHONPATH=str(stub), GM_INTERRUPT_AT=module,
                                   GM_INTERRUPT_AS=raised),
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == "graspmatch: interrupted\n"
    assert proc.stdout == ""


@pytest.mark.parametrize("module", ["graspmatch.cli", "argparse"])
def test_ctrl_c_while_the_command_line_itself_loads(tmp_path, module):
    """``python -m graspmatch``: a Ctrl-C while ``graspmatch.cli`` is imported."""
    stub = tmp_path / "stub"
    stub.mkdir()
    (stub / "sitecustomize.py").write_text(SITECUSTOMIZE)
    proc = subprocess.run(python_with_sigint("-m", "graspmatch", "--help"), cwd=tmp_path,
                          env=child_env(PYTHONPATH=str(stub), GM_INTERRUPT_AT=module),
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == "graspmatch: interrupted\n"


# ------------------------------------------------------------- 6. box files

_I = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]


@pytest.mark.parametrize("text, field, expect", [
    ('{"centre": [NaN, 0, 0], "rotation": %s, "extents": [1, 1, 1]}' % _I, "centre",
     "holds NaN or inf"),
    ('{"centre": [0, 0, 0], "rotation": %s, "extents": [1e400, 1, 1]}' % _I, "extents",
     "holds NaN or inf"),
    ('{"centre": [0, 0, 0], "rotation": [[Infinity, 0, 0], [0, 1, 0], [0, 0, 1]], '
     '"extents": [1, 1, 1]}', "rotation", "holds NaN or inf"),
    ('{"centre": [0, 0], "rotation": %s, "extents": [1, 1, 1]}' % _I, "centre",
     "got shape (2,)"),
    ('{"centre": [0, 0, 0], "rotation": [[1, 0], [0, 1]], "extents": [1, 1, 1]}', "rotation",
     "got shape (2, 2)"),
    ('{"centre": [0, 0, 0], "rotation": [[1, 0, 0], [0, 1], [0, 0, 1]], "extents": [1, 1, 1]}',
     "rotation", "of numbers, got [[1, 0, 0], [0, 1], [0, 0, 1]]"),
    ('{"centre": [0, "x", 0], "rotation": %s, "extents": [1, 1, 1]}' % _I, "centre",
     "of numbers, got [0, 'x', 0]"),
    ('{"centre": [true, 0, 0], "rotation": %s, "extents": [1, 1, 1]}' % _I, "centre",
     "of numbers"),
    ('{"centre": [0, 0, 0], "rotation": %s, "extents": [1%s, 1, 1]}' % (_I, "0" * 400),
     "extents", "of numbers, got [1000"),
    ('{"centre": [0, 0, 0], "rotation": %s, "extents": [1, 1, 1], "units": ["m"]}' % _I,
     "units", "must be a name such as"),
])
def test_box_file_errors_name_the_file_and_the_field(tmp_path, text, field, expect):
    path = tmp_path / "box.json"
    path.write_text(text)
    with pytest.raises(FileFormatError) as info:
        OrientedBox.load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: Oriented box field {field!r} ")
    assert expect in msg and "\n" not in msg and len(msg) < 300


def test_box_file_cli_error_is_one_line(tmp_path, rng):
    (tmp_path / "box.json").write_text('{"centre": [0, NaN, 0], "rotation": %s, '
                                       '"extents": [1, 1, 1]}' % _I)
    points, normals = box_faces(rng, [0.10, 0.06, 0.03], 20)
    np.savetxt(tmp_path / "model.xyz", np.c_[points, normals], fmt="%.9g")
    line = _one_line_error(run_cli(["align", "model.xyz", "model.xyz", "--part-obb",
                                    "box.json"], tmp_path))
    assert "box.json: Oriented box field 'centre' holds NaN or inf" in line


def test_good_box_files_still_load(tmp_path):
    box = OrientedBox([0.1, -0.2, 0.3], np.eye(3), [0.05, 0.04, 0.03])
    box.save(tmp_path / "box.json", units="mm")
    back = OrientedBox.load(tmp_path / "box.json")
    np.testing.assert_allclose(back.centre, box.centre)
    np.testing.assert_allclose(back.extents, box.extents)
    d = box.to_dict()
    d["centre"] = np.asarray(d["centre"])  # arrays and tuples in a dict built in Python
    d["extents"] = tuple(d["extents"])
    np.testing.assert_allclose(OrientedBox.from_dict(d).centre, box.centre)

"""The ``graspmatch`` command line as a user meets it: exit codes and streams.

Every case runs ``python -m graspmatch`` in a subprocess (in a tmp_path folder,
with a timeout): 0 on success, 2 on bad usage, 1 on an error with one line on
stderr; with ``--json`` stdout holds exactly one JSON document and logs go to
stderr.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspmatch import __version__
from graspmatch.cli import VERBS
from procs import child_env
from shapes import box_faces

ROOT = Path(__file__).resolve().parents[1]
VERB_NAMES = [v[0] for v in VERBS]
#: sub-actions each grouped verb has at least (more are found from the parser)
SUB_ACTIONS = {
    "library": {"build", "generate", "list", "show"},
    "haptics": {"evaluate", "train"},
    "bench": {"transfer", "align", "speed", "sampler"},
}

_LIST_SUB_ACTIONS = """
import argparse, json, sys
from graspmatch.cli import build_parser
verb = sys.argv[1]
parser = build_parser([verb])
sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
verb_parser = sub.choices[verb]
names = [n for a in verb_parser._actions if isinstance(a, argparse._SubParsersAction)
         for n in a.choices]
print(json.dumps(names))
"""


def run_cli(args, cwd, timeout=120):
    """``python -m graspmatch ARGS`` -> CompletedProcess with text stdout and stderr."""
    return subprocess.run([sys.executable, "-m", "graspmatch", *map(str, args)], cwd=cwd,
                          env=child_env(), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, check=False)


def _assert_one_line_error(proc):
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("graspmatch: error:")]
    assert len(lines) == 1, proc.stderr
    assert proc.stderr.rstrip("\n").splitlines()[-1] == lines[0]
    return lines[0]


def _assert_usage(proc, prog):
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: {prog}"), proc.stdout[:200]
    assert "Traceback" not in proc.stderr


# --------------------------------------------------------------------- help and usage


def test_verbs_are_the_documented_ones():
    assert {"align", "library", "haptics", "query", "demo", "prepare", "bench"} <= \
        set(VERB_NAMES)
    assert len(VERB_NAMES) == len(set(VERB_NAMES))


def test_top_level_help_lists_every_verb(tmp_path):
    proc = run_cli(["--help"], tmp_path)
    _assert_usage(proc, "graspmatch")
    for name in VERB_NAMES:
        assert name in proc.stdout


@pytest.mark.parametrize("verb", VERB_NAMES)
def test_verb_help(tmp_path, verb):
    _assert_usage(run_cli([verb, "--help"], tmp_path), f"graspmatch {verb}")


@pytest.mark.parametrize("verb", sorted(SUB_ACTIONS))
def test_sub_action_help(tmp_path, verb):
    found = subprocess.run([sys.executable, "-c", _LIST_SUB_ACTIONS, verb], cwd=tmp_path,
                           env=child_env(), capture_output=True, text=True, timeout=120,
                           check=False)
    assert found.returncode == 0, found.stderr
    actions = json.loads(found.stdout)
    assert SUB_ACTIONS[verb] <= set(actions), actions
    for action in actions:
        _assert_usage(run_cli([verb, action, "--help"], tmp_path), f"graspmatch {verb} {action}")


def test_version(tmp_path):
    proc = run_cli(["--version"], tmp_path)
    assert proc.returncode == 0
    assert proc.stdout == f"graspmatch {__version__}\n"
    assert proc.stderr == ""


def test_no_verb_is_bad_usage(tmp_path):
    proc = run_cli([], tmp_path)
    assert proc.returncode == 2
    assert "usage: graspmatch" in proc.stdout + proc.stderr


def test_unknown_verb_is_bad_usage(tmp_path):
    proc = run_cli(["frobnicate"], tmp_path)
    assert proc.returncode == 2
    assert "frobnicate" in proc.stderr and "usage: graspmatch" in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize("args", [["--no-such-option"], ["align", "--no-such-option"],
                                  ["library", "list", "--no-such-option"],
                                  ["align", "model.xyz", "scene.xyz", "--units", "inch"],
                                  ["align", "model.xyz", "scene.xyz", "--seed", "abc"],
                                  ["align", "model.xyz"]])
def test_bad_option_is_bad_usage(tmp_path, args):
    proc = run_cli(args, tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "usage: graspmatch" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize("args", [["--rank", "best"], ["--prescreen", "-1"],
                                  ["--prescreen", "two"], ["--set", "kitchen"], ["--set"]])
def test_bench_transfer_bad_flag_is_bad_usage(tmp_path, args):
    proc = run_cli(["bench", "transfer", *args], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "usage: graspmatch bench transfer" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_bench_transfer_help_lists_the_ablation_flags(tmp_path):
    proc = run_cli(["bench", "transfer", "--help"], tmp_path)
    _assert_usage(proc, "graspmatch bench transfer")
    for flag in ("--rank", "--no-completion", "--no-refine", "--no-closing-check",
                 "--prescreen", "--set"):
        assert flag in proc.stdout
    assert "{score,quality,combined}" in proc.stdout and "training" in proc.stdout


# --------------------------------------------------------------------- errors


def test_align_missing_file(tmp_path):
    proc = run_cli(["align", "absent_model.xyz", "absent_scene.xyz"], tmp_path)
    line = _assert_one_line_error(proc)
    assert "absent_model.xyz" in line
    assert proc.stdout == ""


def test_library_list_missing_folder(tmp_path):
    proc = run_cli(["library", "list", tmp_path / "no_library_here"], tmp_path)
    line = _assert_one_line_error(proc)
    assert "no_library_here" in line
    assert proc.stdout == ""


def test_library_list_missing_folder_json(tmp_path):
    proc = run_cli(["library", "list", tmp_path / "no_library_here", "--json"], tmp_path)
    _assert_one_line_error(proc)
    assert proc.stdout == ""


def test_debug_shows_the_traceback(tmp_path):
    proc = run_cli(["--debug", "align", "absent_model.xyz", "absent_scene.xyz"], tmp_path)
    assert proc.returncode == 1
    assert "Traceback" in proc.stderr and "absent_model.xyz" in proc.stderr


# --------------------------------------------------------------------- --json


def test_library_list_json(tmp_path):
    proc = run_cli(["library", "list", "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    templates = json.loads(proc.stdout)  # exactly one document: extra text fails here
    assert isinstance(templates, list) and templates
    for t in templates:
        assert {"id", "cluster", "hand", "grasp_type", "points"} <= set(t)
        assert isinstance(t["points"], int) and t["points"] > 0
    assert len({t["id"] for t in templates}) == len(templates)
    assert "Traceback" not in proc.stderr


def test_align_json(tmp_path, rng):
    from scipy.spatial.transform import Rotation

    points, normals = box_faces(rng, [0.10, 0.06, 0.03], 80)
    R = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    t = np.array([0.3, -0.1, 0.05])
    np.savetxt(tmp_path / "model.xyz", np.c_[points, normals], fmt="%.9g")
    np.savetxt(tmp_path / "scene.xyz", np.c_[points @ R.T + t, normals @ R.T], fmt="%.9g")
    proc = run_cli(["align", "model.xyz", "scene.xyz", "--json", "--seed", "0"], tmp_path,
                   timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # exactly one document
    assert isinstance(doc, dict)
    T = np.asarray(doc["T_scene_model"])
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    assert isinstance(doc["score"], float)
    assert doc["units"] == "m"
    assert len(doc["results"]) == 1
    # a box centred on its origin: every symmetric answer has the same translation
    np.testing.assert_allclose(T[:3, 3], t, atol=0.02)
    assert "Traceback" not in proc.stderr


def test_align_json_in_millimetres(tmp_path, rng):
    points, normals = box_faces(rng, [100.0, 60.0, 30.0], 80)
    np.savetxt(tmp_path / "model.xyz", np.c_[points, normals], fmt="%.9g")
    np.savetxt(tmp_path / "scene.xyz", np.c_[points + [250.0, 0, 0], normals], fmt="%.9g")
    proc = run_cli(["align", "model.xyz", "scene.xyz", "--json", "--seed", "0", "--units", "mm",
                    "--n-results", "2"], tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["units"] == "mm"
    assert 1 <= len(doc["results"]) <= 2
    # the translation is reported in the files' unit, not metres
    T = np.asarray(doc["T_scene_model"])
    np.testing.assert_allclose(T[:3, 3], [250.0, 0.0, 0.0], atol=20.0)


def test_a_verb_module_that_fails_to_import_is_a_one_line_error(monkeypatch, capsys):
    import graspmatch.cli as cli

    broken = [v if v[0] != "align" else (*v[:2], "graspmatch.no_such_module", v[3])
              for v in cli.VERBS]
    monkeypatch.setattr(cli, "VERBS", tuple(broken))
    assert cli.main(["align", "a.xyz", "b.xyz"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("graspmatch: error:") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1

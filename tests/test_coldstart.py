"""The cold start of ``graspmatch align``: what it imports, the stage times it reports,
and that neither the lazy imports nor the timing change its answer."""

import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from graspmatch.cli import main
from graspmatch.cli.align import STAGES, StageClock
from graspmatch.core.alignment import align
from graspmatch.core.surface import SurfaceDistribution
from shapes import box_faces

ROOT = Path(__file__).resolve().parents[1]
#: third-party packages the align verb does not need at import (and Open3D's plotting
#: front end, which it never needs)
HEAVY = ("open3d", "matplotlib", "sklearn", "trimesh", "fcl", "pinocchio", "mujoco", "ray",
         "dash", "plotly", "scipy.spatial")
#: fields of the align JSON that are times, and so differ from run to run
TIME_FIELDS = ("seconds", "seconds_load", "phases")


def _python(code, cwd, *args, **env):
    full = dict(os.environ)
    cache = full.get("NUMBA_CACHE_DIR")
    full["NUMBA_CACHE_DIR"] = str((Path.cwd() / cache) if cache else ROOT / ".cache" / "numba")
    full.setdefault("NUMBA_THREADING_LAYER", "omp")
    full.pop("GRASPMATCH_TIMINGS", None)
    full.update(env)
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, env=full,
                          capture_output=True, text=True, timeout=300, check=False)


def _timing_lines(err):
    return [line.split() for line in err.splitlines() if line.startswith("graspmatch: timing: ")]


def _box_files(folder, rng):
    """A box's faces with normals as the model, moved as the scene (no normals to estimate)."""
    points, normals = box_faces(rng, [0.10, 0.06, 0.03], 60)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.savetxt(folder / "model.xyz", np.c_[points, normals], fmt="%.9g")
    np.savetxt(folder / "scene.xyz", np.c_[points @ R.T + [0.2, 0.0, 0.1], normals @ R.T],
               fmt="%.9g")
    return folder / "model.xyz", folder / "scene.xyz"


def test_importing_the_align_verb_imports_nothing_heavy(tmp_path):
    proc = _python("import json, sys\nimport graspmatch.cli.align\n"
                   "print(json.dumps(sorted(sys.modules)))", tmp_path)
    assert proc.returncode == 0, proc.stderr
    modules = set(json.loads(proc.stdout))
    assert "graspmatch.core.alignment" in modules
    heavy = sorted(m for m in modules for h in HEAVY if m == h or m.startswith(h + "."))
    assert heavy == []


def test_timings_print_every_stage_and_change_nothing_else(tmp_path, rng, monkeypatch, capsys):
    model, scene = _box_files(tmp_path, rng)
    argv = ["align", str(model), str(scene), "--json", "--seed", "3"]
    docs = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("GRASPMATCH_TIMINGS", flag)
        assert main(argv) == 0
        out, err = capsys.readouterr()
        docs[flag] = json.loads(out)
        lines = _timing_lines(err)
        if flag == "0":
            assert lines == []
            continue
        assert [w[2] for w in lines] == [*STAGES, "total"]
        assert all(w[4] == "s" for w in lines)
        values = [float(w[3]) for w in lines]
        assert min(values) >= 0.0
        assert values[-1] == pytest.approx(sum(values[:-1]), abs=1e-5)
    for doc in docs.values():
        for key in TIME_FIELDS:
            doc.pop(key)
    assert docs["1"] == docs["0"]


def test_stage_clock_counts_numba_compiling_as_kernels():
    import numba

    clock = StageClock(True, start=time.perf_counter())
    increment = numba.njit(lambda x: x + 1)  # new: compiled at its first call
    t = time.perf_counter()
    clock.mark("before")
    with clock.kernel_stage("kernels", "work"):
        assert increment(1) == 2
    block = time.perf_counter() - t
    assert clock.seconds["kernels"] > 0.0
    assert clock.seconds["work"] >= 0.0
    assert clock.seconds["kernels"] + clock.seconds["work"] <= block
    quiet = StageClock(False)
    with quiet.kernel_stage("kernels", "work"):
        increment(2)
    stream = io.StringIO()
    quiet.report(stream=stream)
    assert "work" in quiet.seconds and "kernels" not in quiet.seconds
    assert stream.getvalue() == ""


_NORMALS = """
import json, sys
import numpy as np
from graspmatch.pointio import open3d_without_plotting
if sys.argv[1] == "deferred":
    with open3d_without_plotting():
        import open3d as o3d
else:
    import open3d as o3d
plotting = sorted(m for m in sys.modules if m.split(".")[0] in ("dash", "plotly"))
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
    np.random.default_rng(0).normal(size=(300, 3))))
cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
draws = callable(o3d.visualization.draw_geometries)
print(json.dumps({"plotting": plotting, "draws": draws,
                  "loaded": type(sys.modules["open3d.visualization"]).__name__,
                  "normals": np.asarray(cloud.normals).tolist()}))
"""


def test_open3d_without_plotting_defers_only_the_plotting(tmp_path):
    runs = {}
    for how in ("deferred", "plain"):
        proc = _python(_NORMALS, tmp_path, how)
        assert proc.returncode == 0, proc.stderr
        runs[how] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert runs["deferred"]["plotting"] == []
    assert runs["deferred"]["draws"] and runs["deferred"]["loaded"] == "module"
    assert runs["deferred"]["normals"] == runs["plain"]["normals"]


_ALIGN = """
import json, sys
from graspmatch.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "open3d": "open3d" in sys.modules,
                  "plotting": sorted(m for m in sys.modules
                                     if m.split(".")[0] in ("dash", "plotly"))}),
      file=sys.stderr)
"""


@pytest.mark.parametrize("model, scene", [("bottle.xyz", "tabletop.xyz"),
                                          ("spray.ply", "spray_view.pcd")])
def test_align_command_answers_as_align_does(nuklei_dir, tmp_path, model, scene):
    proc = _python(_ALIGN, tmp_path, "align", nuklei_dir / model, nuklei_dir / scene,
                   "--units", "mm", "--seed", "0", "--json", GRASPMATCH_TIMINGS="1")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stderr.strip().splitlines()[-1])
    assert info["rc"] == 0
    assert not info["open3d"] and info["plotting"] == []  # neither read nor normals need it
    doc = json.loads(proc.stdout)
    res = align(SurfaceDistribution.from_file(nuklei_dir / model, units="mm"),
                SurfaceDistribution.from_file(nuklei_dir / scene, units="mm"), seed=0)
    T = res.best.copy()
    T[:3, 3] /= 1e-3
    assert doc["T_scene_model"] == T.tolist()
    assert doc["score"] == float(res.scores[0])


_CONSOLE = """
import atexit, sys
atexit.register(lambda: print("teardown ran", file=sys.stderr))
from graspmatch.cli import console_main
sys.argv = ["graspmatch", *sys.argv[1:]]
console_main()
"""


def test_the_console_script_ends_align_without_the_teardown(tmp_path, rng):
    model, scene = _box_files(tmp_path, rng)
    quick = _python(_CONSOLE, tmp_path, "align", model, scene, "--seed", "0", "--json")
    assert quick.returncode == 0, quick.stderr
    assert "teardown ran" not in quick.stderr  # the process ended at once
    doc = json.loads(quick.stdout)  # and its output was flushed first, whole
    assert doc["T_scene_model"] is not None
    # the same call through main() answers alike
    buf = io.StringIO()
    sys_stdout, sys.stdout = sys.stdout, buf
    try:
        assert main(["align", str(model), str(scene), "--seed", "0", "--json"]) == 0
    finally:
        sys.stdout = sys_stdout
    assert json.loads(buf.getvalue())["T_scene_model"] == doc["T_scene_model"]
    # a failed align ends at once too, with its exit code; other verbs exit as usual
    (tmp_path / "empty.xyz").write_text("")
    failed = _python(_CONSOLE, tmp_path, "align", tmp_path / "empty.xyz", scene)
    assert failed.returncode == 1 and "teardown ran" not in failed.stderr
    other = _python(_CONSOLE, tmp_path, "library", "--help")
    assert other.returncode == 0 and "teardown ran" in other.stderr

"""The installable package: a wheel that carries its data, a default library found
through importlib.resources, the lock, and a first run that says when it compiles."""

import json
import os
import re
import subprocess
import sys
import types
import zipfile
from pathlib import Path

import pytest

from graspmatch.data import default_library, demo_scene

ROOT = Path(__file__).resolve().parents[1]


def _local_setuptools_builds() -> bool:
    """Whether this environment's setuptools reads pyproject.toml (SPDX license: >= 77)."""
    from importlib import metadata

    try:
        major = int(metadata.version("setuptools").split(".")[0])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    return major >= 77


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    # build with the environment's setuptools when it can (quick, offline); otherwise let
    # pip make the isolated build environment that pyproject.toml asks for
    isolation = ["--no-build-isolation"] if _local_setuptools_builds() else []
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation,
                          "--quiet", "-w", str(out), str(ROOT)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    found = sorted(out.glob("graspmatch-*.whl"))
    assert len(found) == 1, found
    with zipfile.ZipFile(found[0]) as zf:
        return {"names": set(zf.namelist()),
                "metadata": next(zf.read(n).decode() for n in zf.namelist()
                                 if n.endswith(".dist-info/METADATA"))}


def test_wheel_carries_the_bundled_library(wheel):
    lib = default_library()
    manifest = json.loads((lib / "manifest.json").read_text())
    assert manifest["templates"], "the bundled library is empty"
    assert "graspmatch/data/templates/manifest.json" in wheel["names"]
    arrays = [v["file"] for entry in manifest["templates"] for v in entry.values()
              if isinstance(v, dict) and "file" in v]
    assert len(arrays) >= 2 * len(manifest["templates"])
    for array in arrays:
        name = f"graspmatch/data/templates/{array}"
        assert name in wheel["names"], f"{name} is not in the wheel"
    for f in lib.rglob("*"):
        if f.is_file():
            assert f"graspmatch/data/templates/{f.relative_to(lib).as_posix()}" in wheel["names"]


def test_wheel_carries_hands_demo_scene_and_every_package(wheel):
    names = wheel["names"]
    hands = sorted((ROOT / "graspmatch" / "robots" / "descriptions").glob("*.json"))
    assert hands
    for hand in hands:
        assert f"graspmatch/robots/descriptions/{hand.name}" in names
    assert "graspmatch/data/demo_scene.npz" in names
    packages = [p for p in (ROOT / "graspmatch").rglob("__init__.py")]
    assert packages
    for init in packages:
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"package {init.parent.name} is missing from the wheel"
    for kernel in (ROOT / "native").glob("*.py"):
        assert f"graspmatch/native/{kernel.name}" in names
    assert any(re.search(r"\.dist-info/licenses/LICENSE$", n) for n in names)


def test_wheel_metadata_names_the_dependencies_the_code_imports(wheel):
    meta = wheel["metadata"]
    requires = {re.split(r"[<>=!; \[]", line.split(":", 1)[1].strip())[0].lower()
                for line in meta.splitlines() if line.startswith("Requires-Dist:")
                and "extra ==" not in line}
    # the sampler (graspmatch.learn.sampler) and the haptics predictor both need scikit-learn
    for dist in ("numpy", "scipy", "numba", "open3d", "trimesh", "manifold3d", "python-fcl",
                 "pin", "example-robot-data", "scikit-learn"):
        assert dist in requires, f"{dist} is not a dependency of the wheel"
    assert "License-Expression: BSD-3-Clause" in meta


def test_bundled_data_is_found_through_the_package():
    assert (default_library() / "manifest.json").is_file()
    assert demo_scene().is_file()
    assert default_library().is_relative_to(Path(sys.modules["graspmatch"].__file__).parent)


def test_lock_pins_every_dependency_exactly():
    lock = (ROOT / "requirements.lock").read_text()
    pins = {}
    for line in lock.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        assert "==" in line, f"requirements.lock: {line!r} is not an exact pin"
        name = re.split(r"[=; ]", line)[0].lower().replace("_", "-")
        pins[name] = line
    for dist in ("numpy", "scipy", "numba", "open3d", "trimesh", "manifold3d", "python-fcl",
                 "pin", "example-robot-data", "scikit-learn", "pytest", "ray", "llvmlite"):
        assert dist in pins, f"requirements.lock does not pin {dist}"


def test_library_list_and_query_default_to_the_bundled_library(capsys):
    from graspmatch.cli import main

    assert main(["library", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == len(json.loads(
        (default_library() / "manifest.json").read_text())["templates"])
    from graspmatch.cli import build_parser

    argv = ["query", "scene.npz", "--part-label", "body"]
    args = build_parser(argv).parse_args(argv)
    assert args.library == str(default_library())


# --------------------------------------------------------------------------
# The compile notice


def _event(module):
    fn = types.FunctionType((lambda: None).__code__, {})
    fn.__module__ = module
    return types.SimpleNamespace(data={"dispatcher": types.SimpleNamespace(py_func=fn)})


def test_compile_notice_speaks_once_and_only_for_graspmatch_kernels():
    import io

    from graspmatch.native._compile_notice import MESSAGE, CompileNotice

    stream = io.StringIO()
    notice = CompileNotice(stream)
    notice.on_start(_event("somebody_else.kernels"))
    assert stream.getvalue() == ""
    notice.on_start(_event("graspmatch.native.density"))
    notice.on_start(_event("graspmatch.native.search"))
    assert stream.getvalue() == MESSAGE + "\n"


def test_first_process_says_it_compiles_and_the_second_is_silent(tmp_path):
    code = ("import numpy as np\n"
            "from graspmatch.native.obb import boxes_intersect\n"
            "R = np.eye(3); h = np.ones(3)\n"
            "print(boxes_intersect(np.zeros(3), R, h, np.ones(3), R, h))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=env, timeout=300) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == "True"
    assert "compiling graspmatch kernels" in runs[0].stderr
    assert "compiling graspmatch kernels" not in runs[1].stderr

import os
import stat
import subprocess
import re
import sys

from graspmatch._runtime import choose_cache_dir


def test_cache_dir_kept_when_package_is_writable(tmp_path):
    assert choose_cache_dir(tmp_path, environ={}) is None


def test_cache_dir_respects_user_choice(tmp_path):
    assert choose_cache_dir(tmp_path, environ={"NUMBA_CACHE_DIR": "/somewhere"}) is None


def test_cache_dir_falls_back_when_package_is_read_only(tmp_path):
    pkg = tmp_path / "native"
    pkg.mkdir()
    pkg.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        if os.access(pkg, os.W_OK):  # root ignores permission bits: simulate with a file
            pkg.chmod(stat.S_IRWXU)
            (pkg / "__pycache__").write_text("not a folder")
        chosen = choose_cache_dir(pkg, environ={"XDG_CACHE_HOME": str(tmp_path / "cache")})
    finally:
        pkg.chmod(stat.S_IRWXU)
    assert chosen is not None
    assert chosen.startswith(str(tmp_path / "cache"))
    assert os.access(chosen, os.W_OK)


def _run(code, **env):
    full = dict(os.environ)
    full.pop("NUMBA_THREADING_LAYER", None)
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full, timeout=300)


def test_open3d_beside_numba_prints_no_threading_warning():
    code = (
        "import graspmatch, open3d, numpy as np\n"
        "from graspmatch.core.surface import SurfaceDistribution\n"
        "d = SurfaceDistribution(np.random.rand(500, 3), np.random.rand(500, 3), h=0.1)\n"
        "d.evaluate(np.random.rand(50, 3), np.random.rand(50, 3))\n"
        "import numba; print(numba.threading_layer())\n"
    )
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "omp"
    assert "threading layer" not in res.stderr.lower()
    assert "warning" not in res.stderr.lower()


def test_cli_version_and_help_import_nothing_heavy():
    res = subprocess.run([sys.executable, "-m", "graspmatch.cli", "--version"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.startswith("graspmatch ")
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "graspmatch.cli", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "usage: graspmatch" in res.stdout
    imported = set(re.findall(r"\|\s+([\w.]+)\s*$", res.stderr, flags=re.M))
    assert "graspmatch.cli" in imported  # the import log was read
    heavy = imported & {"numpy", "numba", "open3d", "pinocchio", "trimesh", "fcl", "scipy"}
    assert not heavy, f"--help imported heavy modules: {sorted(heavy)}"


def test_cli_bad_usage_exits_2():
    res = subprocess.run([sys.executable, "-m", "graspmatch.cli", "no-such-verb"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2

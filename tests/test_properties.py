"""Property-based tests of every reader of user files and of the command line's arguments.

Each generated input (a point file, an .npz, a manifest, a hand or box
description, an argv list) must give a result or a graspmatch error
(:class:`graspmatch.exceptions.GraspmatchError`; for argument parsing also
argparse's exit with code 2), never another exception; a result must be
well formed, and equal to the data where the file is valid. Every call runs in
a worker process with a time limit (:data:`LIMIT_S`), so a reader that hangs
or allocates for a count it was told is a failure, not a stuck suite; the
worker records, through an audit hook, every file the call opens or changes.
Each example gets a fresh folder with ``in/`` (its input), ``out/`` (the only
place it may write, and the worker's current folder) and ``outside/`` (a copy
of the input that no reader may open: a manifest that escapes its folder finds
valid files there). The listing of the test's whole folder, and the names in
the folder above it, must be the same after the call except for ``out/``.

Examples are derandomised and bounded (:data:`SETTINGS`), so CI runs the same
inputs every time.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import itertools
import json
import math
import os
import pickle
import select
import shutil
import signal
import subprocess
import sys
import time
import traceback
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from hypothesis.control import currently_in_test_context

sys.path.insert(0, str(Path(__file__).resolve().parent))
import strategies as S  # noqa: E402

#: seconds one call may take, in the worker
LIMIT_S = 5.0

SETTINGS = settings(
    derandomize=True,
    database=None,
    deadline=timedelta(seconds=LIMIT_S + 1.5),  # the call's limit plus the harness around it
    max_examples=20,
    print_blob=False,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                           HealthCheck.data_too_large, HealthCheck.filter_too_much],
)



def bounded(n):
    """SETTINGS with ``n`` examples."""
    return settings(SETTINGS, max_examples=n)


ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "graspmatch" / "data"
OUTSIDE = "{OUTSIDE}"  # in generated text: the absolute path of the example's outside/ folder
IN = "{IN}"  # in generated argv: the absolute path of the example's in/ folder
NUMBA_CACHE = os.path.abspath(os.environ.get("NUMBA_CACHE_DIR", ROOT / ".cache" / "numba"))


# =========================================================================== the worker
#
# Runs one probe per request: a length-prefixed pickle on stdin, the answer on a
# duplicate of stdout (the process's own stdout and stderr go to /dev/null, where
# Open3D's and argparse's messages land).

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
_CHANGING = {"os.mkdir", "os.remove", "os.rmdir", "os.rename", "os.symlink", "os.link",
             "os.truncate", "os.chmod", "os.utime", "os.chown", "shutil.rmtree",
             "shutil.copyfile", "shutil.copytree", "shutil.move", "shutil.make_archive"}
_LOG: list | None = None


def _path_text(p):
    if isinstance(p, int) or p is None:
        return None
    try:
        return os.path.abspath(os.fsdecode(os.fspath(p)))
    except (TypeError, ValueError):
        return None


def _audit(event, args):
    if _LOG is None:
        return
    if event == "open":
        path, mode, flags = (tuple(args) + (None, None))[:3]
        p = _path_text(path)
        if p is not None:
            write = bool((flags or 0) & _WRITE_FLAGS) or (
                isinstance(mode, str) and any(c in mode for c in "wax+"))
            _LOG.append(("write" if write else "read", p))
    elif event in _CHANGING:
        for a in args[:2] if event in ("os.rename", "os.link", "os.symlink", "shutil.copyfile",
                                       "shutil.copytree", "shutil.move") else args[:1]:
            p = _path_text(a)
            if p is not None:
                _LOG.append(("write", p))


def _where(tb) -> str:
    """The innermost frame of graspmatch's own code in a traceback: ``file:line in function``."""
    frames = [f for f in traceback.extract_tb(tb)
              if "/graspmatch/" in f.filename or "/native/" in f.filename]
    if not frames:
        return "(not in graspmatch)"
    f = frames[-1]
    name = f.filename[f.filename.rfind("/graspmatch/") + 1:] if "/graspmatch/" in f.filename \
        else f.filename[f.filename.rfind("/native/") + 1:]
    return f"{name}:{f.lineno} in {f.name}"


def _serve():
    global _LOG
    reply = os.fdopen(os.dup(1), "wb")
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    sys.addaudithook(_audit)
    _warm_up()
    _send(reply, {"ready": True})
    from graspmatch.exceptions import GraspmatchError

    stdin = sys.stdin.buffer
    while True:
        head = stdin.read(8)
        if len(head) < 8:
            return
        job = pickle.loads(stdin.read(int.from_bytes(head, "little")))
        os.chdir(job["cwd"])
        _LOG = []
        t0 = time.perf_counter()
        try:
            value = PROBES[job["probe"]](*job["args"])
            answer = {"kind": "result", "value": value}
        except BaseException as exc:  # noqa: BLE001 - every type is reported to the test
            answer = {"kind": "raised", "type": f"{type(exc).__module__}.{type(exc).__qualname__}",
                      "graspmatch": isinstance(exc, GraspmatchError),
                      "exit_code": exc.code if isinstance(exc, SystemExit) else None,
                      "message": str(exc)[:600], "where": _where(exc.__traceback__),
                      "traceback": "".join(traceback.format_exception(exc))[-2500:]}
        answer["seconds"] = time.perf_counter() - t0
        answer["files"], _LOG = _LOG, None
        try:
            _send(reply, answer)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            _send(reply, {"kind": "unpicklable", "message": repr(exc), "files": answer["files"],
                          "seconds": answer["seconds"]})
        sys.stdout.flush()


def _send(stream, obj):
    data = pickle.dumps(obj)
    stream.write(len(data).to_bytes(8, "little") + data)
    stream.flush()


def _warm_up():
    """Import the heavy libraries and load the compiled kernels once, before the timed calls.

    One small align and one small query (in the worker's own folder) load every
    kernel from numba's cache, so the time limit measures the input, not the
    process's first use of a kernel.
    """
    import open3d  # noqa: F401
    import pinocchio  # noqa: F401

    import graspmatch.cli
    import graspmatch.learn.haptics  # noqa: F401
    import graspmatch.library  # noqa: F401

    rng = np.random.default_rng(0)
    blob = rng.normal(size=(120, 3)) * 0.02 + [0.0, 0.0, 0.04]
    table = np.c_[rng.uniform(-0.15, 0.15, (240, 2)), np.zeros(240)]
    Path("warm-model.xyz").write_bytes(S.text_table(blob - blob.mean(0)))
    Path("warm-scene.xyz").write_bytes(S.text_table(np.vstack([blob, table])))
    np.save("warm-part.npy", np.arange(120))
    with contextlib.suppress(Exception):
        graspmatch.cli.main(["align", "warm-model.xyz", "warm-scene.xyz", "--json"])
    with contextlib.suppress(Exception):
        graspmatch.cli.main(["query", "warm-scene.xyz", "--part-indices", "warm-part.npy",
                             "--k", "1", "--json"])


class Worker:
    """A worker process that runs probes with a time limit; restarted after a hang or a crash."""

    def __init__(self, cwd: Path):
        self.cwd = cwd
        self.proc = None
        self.start()

    def start(self):
        env = dict(os.environ)
        env["NUMBA_CACHE_DIR"] = NUMBA_CACHE  # absolute: the worker runs in other folders
        env.setdefault("NUMBA_THREADING_LAYER", "omp")
        env.setdefault("MPLBACKEND", "Agg")
        env["PYTHONHASHSEED"] = "0"
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, cwd=self.cwd, env=env)
        self.ready = False

    def _wait_ready(self):
        if not self.ready:
            msg = self._read(120.0)
            assert msg and msg.get("ready"), f"the test worker did not start: {msg}"
            self.ready = True

    def _read(self, timeout):
        fd = self.proc.stdout.fileno()
        end = time.monotonic() + timeout
        buf = b""
        need = 8
        length = None
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([fd], [], [], left)
            if not r:
                return None
            chunk = os.read(fd, max(need - len(buf), 1 << 16) if length else need - len(buf))
            if not chunk:
                return {"kind": "crash", "code": self.proc.wait()}
            buf += chunk
            if length is None and len(buf) >= 8:
                length = int.from_bytes(buf[:8], "little")
                buf = buf[8:]
                need = length
            if length is not None and len(buf) >= length:
                return pickle.loads(buf[:length])

    def run(self, probe, args, cwd):
        """The answer of ``PROBES[probe](*args)`` run in ``cwd``, or a timeout or crash."""
        self._wait_ready()
        data = pickle.dumps({"probe": probe, "args": list(args), "cwd": str(cwd)})
        t0 = time.monotonic()
        try:
            self.proc.stdin.write(len(data).to_bytes(8, "little") + data)
            self.proc.stdin.flush()
        except BrokenPipeError:
            answer = {"kind": "crash", "code": self.proc.wait()}
        else:
            answer = self._read(LIMIT_S)
        if answer is None:
            answer = {"kind": "timeout", "seconds": time.monotonic() - t0}
        if answer["kind"] in ("timeout", "crash"):  # a fresh worker, ready before the next call
            self.stop()
            self.start()
            self._wait_ready()
        return answer

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait()
            for f in (self.proc.stdin, self.proc.stdout):
                with contextlib.suppress(OSError):
                    f.close()


# =========================================================================== probes (in the worker)
# Each returns plain data (arrays, numbers, strings) describing its result.

def _arr(a):
    a = None if a is None else np.asarray(a)
    return a if a is None or a.size <= 100_000 else ("array", a.shape, str(a.dtype))


def probe_read_points(path):
    from graspmatch.pointio import read_points

    pf = read_points(path)
    return {"positions": _arr(pf.positions), "normals": _arr(pf.normals),
            "quaternions": _arr(pf.quaternions), "viewpoint": _arr(pf.viewpoint)}


def probe_surface(path):
    from graspmatch.core.surface import SurfaceDistribution

    s = SurfaceDistribution.from_file(path)
    return {"positions": _arr(s.positions), "orientations": _arr(s.orientations),
            "nonfinite": s.cleaning.nonfinite}


def probe_read_npz(path):
    from graspmatch.pointio import read_npz

    return {k: _arr(v) for k, v in read_npz(path).items()}


def probe_labelled(path):
    from graspmatch.sim.labelled import LabelledCloud

    c = LabelledCloud.load(path)
    return {"points": _arr(c.points), "labels": _arr(c.labels), "label_names": c.label_names,
            "viewpoint": _arr(c.viewpoint), "T_world_base": _arr(c.T_world_base),
            "target": c.target}


def probe_library(path):
    from graspmatch.library import TemplateLibrary

    lib = TemplateLibrary.load(path)
    return {"ids": list(lib.ids),
            "weight_sums": [float(np.sum(t.weights)) for t in lib],
            "n_points": [len(t) for t in lib]}


def probe_haptics(path):
    from graspmatch.learn.haptics import load_dataset

    d = load_dataset(path)
    return {"G": len(d), "tactile": d.tactile.shape, "q_measured": d.q_measured.shape,
            "q_demo": d.q_demo.shape, "outcome": _arr(d.outcome),
            "score": None if d.score is None else d.score.shape, "pads": d.pad_shapes,
            "joints": d.joint_names, "value_max": d.value_max}


def probe_demo(path):
    from graspmatch.library.demos import Demonstration

    d = Demonstration.load(path)
    return {"id": d.id, "T_obj_wrist": _arr(d.T_obj_wrist), "q_grasp": _arr(d.q_grasp),
            "points": _arr(d.observation.points)}


def probe_hand(path):
    from graspmatch.robots.hands import load_hand

    h = load_hand(path)
    return {"name": h.name, "joints": h.joint_names, "urdf": str(h.urdf_path)}


def probe_obb(path, units):
    from graspmatch.obb import OrientedBox

    b = OrientedBox.load(path, units=units)
    return {"centre": _arr(b.centre), "rotation": _arr(b.rotation), "extents": _arr(b.extents)}


def probe_parse(argv):
    """Parse ``argv``; then its coordinates through the CLI's own parsers, where it has them."""
    import graspmatch.cli

    args = graspmatch.cli.build_parser(argv).parse_args(argv)
    out = {k: v for k, v in vars(args).items() if k != "handler" and not callable(v)}
    out = {k: (np.asarray(v) if isinstance(v, np.ndarray) else v) for k, v in out.items()}
    if getattr(args, "verb", None) == "query":
        from graspmatch.cli import query

        for name, fn in (("viewpoint", "parse_viewpoint"), ("base", "parse_base")):
            v = getattr(args, name, None)
            if isinstance(v, str) and hasattr(query, fn):
                out[f"{name}_parsed"] = np.asarray(getattr(query, fn)(v))
    return out


def probe_main(argv):
    """``graspmatch --debug ARGV``: its exit code (errors propagate, as --debug makes them)."""
    import graspmatch.cli

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return graspmatch.cli.main(["--debug", *argv])


PROBES = {name[len("probe_"):]: fn for name, fn in dict(globals()).items()
          if name.startswith("probe_")}


# ========================================================================== the harness (pytest)

_FAILURES: dict = {}


def _failure(kind, detail=""):
    """An AssertionError subclass per kind of fault, so hypothesis shrinks each one apart."""
    key = (kind, detail)
    if key not in _FAILURES:
        name = "".join(c if c.isalnum() else "_" for c in f"{kind}_{detail}")[:80]
        _FAILURES[key] = type(name, (AssertionError,), {})
    return _FAILURES[key]


def _tree(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st_ = p.lstat()
            out[str(p.relative_to(root))] = (st_.st_mode, st_.st_size, st_.st_mtime_ns)
    return out


def _inside(path: str, folder: Path) -> bool:
    p = os.path.realpath(path) if os.path.exists(path) else os.path.abspath(path)
    f = os.path.realpath(folder)
    return p == f or p.startswith(f + os.sep)


class Box:
    """One example's folders: ``in/``, ``out/``, ``outside/``, under the test's tmp_path."""

    _count = itertools.count()

    def __init__(self, tmp_path: Path):
        self.tmp_path = tmp_path
        self.root = tmp_path / f"case{next(self._count):04d}"
        self.inp = self.root / "in"
        self.out = self.root / "out"
        self.outside = self.root / "outside"
        for d in (self.inp, self.out, self.outside):
            d.mkdir(parents=True)

    def write(self, name, data: bytes) -> Path:
        """``in/name`` (and the same file in ``outside/``) with ``data``."""
        for base in (self.inp, self.outside):
            p = base / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        return self.inp / name

    def copy_in(self, folder: Path, name: str) -> Path:
        """``folder`` copied to ``in/name`` and to ``outside/name``."""
        shutil.copytree(folder, self.outside / name)
        return Path(shutil.copytree(folder, self.inp / name))

    def text(self, data: bytes) -> bytes:
        return data.replace(OUTSIDE.encode(), str(self.outside).encode())

    def run(self, worker, probe, *args, exit2_ok=False):
        """Run a probe; return its answer, having checked time, exception type and files."""
        before = _tree(self.tmp_path)
        above = sorted(os.listdir(self.tmp_path.parent))
        a = worker.run(probe, args, self.out)
        after = _tree(self.tmp_path)
        if currently_in_test_context():  # for --hypothesis-show-statistics
            event(f"{probe}: {a['kind']} {a.get('type', '')}")
        if a["kind"] == "timeout":
            raise _failure("timeout")(f"{probe}{tuple(args)} did not finish within {LIMIT_S} s")
        if a["kind"] == "crash":
            raise _failure("crash")(f"{probe}{tuple(args)} killed the process "
                                    f"(exit status {a['code']})")
        if a["kind"] == "unpicklable":
            raise _failure("unpicklable")(f"{probe}: the result could not be sent back "
                                          f"({a['message']})")
        self._check_files(probe, args, a, before, after, above)
        if a["kind"] == "raised":
            clean = a["graspmatch"] or (exit2_ok and a["exit_code"] == 2)
            if not clean:
                raise _failure(a["type"], a["where"])(
                    f"{probe}{tuple(args)} raised {a['type']} at {a['where']}, not a "
                    f"GraspmatchError: {a['message']}\n--- worker traceback ---\n{a['traceback']}")
        assert a["seconds"] <= LIMIT_S, f"{probe} took {a['seconds']:.1f} s"
        return a

    def _check_files(self, probe, args, a, before, after, above):
        out_rel = str(self.out.relative_to(self.tmp_path))
        changed = sorted(k for k in set(before) | set(after)
                         if before.get(k) != after.get(k)
                         and not (k == out_rel or k.startswith(out_rel + os.sep)))
        if changed:
            raise _failure("wrote_outside")(f"{probe}{tuple(args)} changed {changed[:5]} outside "
                                            f"{self.out}")
        if sorted(os.listdir(self.tmp_path.parent)) != above:
            raise _failure("wrote_outside")(f"{probe} changed the folder above the test's")
        numba_cache = NUMBA_CACHE
        for kind, p in a["files"]:
            if kind == "write" and not (_inside(p, self.out) or _inside(p, Path(numba_cache))
                                        or p == os.devnull):
                raise _failure("wrote_outside")(f"{probe}{tuple(args)} opened {p} for writing, "
                                                f"outside {self.out}")
            if kind == "read" and (_inside(p, self.outside) or p == "/etc/passwd"):
                real = os.path.realpath(p)
                raise _failure("read_outside")(
                    f"{probe}{tuple(args)} read {p}{f' (that is, {real})' if real != p else ''}, "
                    f"outside its input folder {self.inp}")

    def close(self):
        shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture(scope="module", autouse=True)
def hypothesis_home(tmp_path_factory):
    """Hypothesis's own caches go to a tmp folder, not the checkout (its database is off)."""
    set_hypothesis_home_dir(tmp_path_factory.mktemp("hypothesis"))
    yield
    set_hypothesis_home_dir(None)


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    w = Worker(tmp_path_factory.mktemp("worker-cwd"))
    w._wait_ready()
    yield w
    w.stop()


@contextlib.contextmanager
def box(tmp_path):
    b = Box(tmp_path)
    try:
        yield b
    finally:
        b.close()


def result(answer):
    """The probe's value, or None when it raised a graspmatch error."""
    return answer["value"] if answer["kind"] == "result" else None


def refused(answer) -> bool:
    return answer["kind"] == "raised"


def assert_refused(answer, why):
    if not refused(answer):
        raise _failure("accepted")(f"expected an error ({why}), got the result "
                                        f"{_short(answer['value'])}")


def _short(value):
    text = repr(value)
    return text if len(text) < 400 else text[:400] + "..."


def assert_rigid(T, what):
    T = np.asarray(T, dtype=np.float64)
    assert T.shape == (4, 4) and np.all(np.isfinite(T)), f"{what}: expected finite (4, 4), got {T}"
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0, \
        f"{what}: expected a rotation, got {R}"
    assert np.array_equal(T[3], [0, 0, 0, 1]), f"{what}: expected a last row 0 0 0 1, got {T[3]}"


def assert_point_file(value):
    """A PointFile as read_points promises it: (N, 3) positions and (N, .) companions."""
    pos = value["positions"]
    assert isinstance(pos, np.ndarray) and pos.ndim == 2 and pos.shape[1] == 3, pos
    assert pos.dtype == np.float64
    for key, cols in (("normals", 3), ("quaternions", 4)):
        a = value[key]
        assert a is None or (isinstance(a, np.ndarray) and a.shape == (len(pos), cols)), (key, a)
    vp = value["viewpoint"]
    assert vp is None or (isinstance(vp, np.ndarray) and vp.shape == (3,)
                          and np.all(np.isfinite(vp))), f"viewpoint {vp!r}"


def assert_same(got, want, rtol=0.0):
    assert got is not None, "missing"
    got = np.asarray(got)
    assert got.shape == want.shape, f"shape {got.shape}, data {want.shape}"
    np.testing.assert_allclose(got, want, rtol=rtol, atol=0, equal_nan=True)


# =========================================================================== text and .npy tables


def _expect_table(value, table, rtol=0.0):
    assert_point_file(value)
    c = table.shape[1]
    assert_same(value["positions"], table[:, :3], rtol)
    if c == 6:
        assert_same(value["normals"], table[:, 3:6], rtol)
    if c == 7:
        assert_same(value["quaternions"], table[:, 3:7], rtol)


@SETTINGS
@given(table=st.one_of(S.tables(), S.tables().flatmap(S.with_nonfinite)),
       layout=S.text_layouts, ext=st.sampled_from([".xyz", ".txt"]))
def test_text_table_reads_back_as_written(tmp_path, worker, table, layout, ext):
    """A valid table (NaN and inf included) reads back value for value, or is refused."""
    with box(tmp_path) as b:
        path = b.write("points" + ext, S.text_table(table, **layout))
        a = b.run(worker, "read_points", str(path))
        if result(a) is not None:
            _expect_table(result(a), table)
        else:
            assert np.any(~np.isfinite(table)), f"a valid finite table was refused: {a['message']}"


@SETTINGS
@given(n_cols=st.sampled_from([1, 2, 5, 8, 9, 12]), n_rows=st.integers(1, 8),
       ragged=st.booleans(), ext=st.sampled_from([".xyz", ".txt", ".npy"]))
def test_wrong_column_counts_are_refused(tmp_path, worker, n_cols, n_rows, ragged, ext):
    """1, 2, 5, 8 ... columns, or rows of different lengths, are an error."""
    table = np.arange(n_rows * n_cols, dtype=np.float64).reshape(n_rows, n_cols) / 7
    with box(tmp_path) as b:
        if ext == ".npy":
            data = S.npy_bytes(table)
        else:
            data = S.text_table(table)
            if ragged:
                data += b"1.0 2.0 3.0 4.0\n" if n_cols != 4 else b"1.0 2.0 3.0\n"
        a = b.run(worker, "read_points", str(b.write("points" + ext, data)))
        assert_refused(a, f"{n_cols} columns{' and a ragged row' if ragged else ''}")


@SETTINGS
@given(base=S.tables().map(S.text_table).flatmap(S.damaged) | st.binary(max_size=200),
       ext=st.sampled_from([".xyz", ".txt"]))
def test_damaged_text_gives_a_point_file_or_an_error(tmp_path, worker, base, ext):
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("points" + ext, base)))
        if result(a) is not None:
            assert_point_file(result(a))


@SETTINGS
@given(table=S.tables(), dtype=S.npy_dtypes, one_row=st.booleans())
def test_npy_reads_back_as_written(tmp_path, worker, table, dtype, one_row):
    arr = table.astype(dtype)
    if one_row and table.shape[1] != 4:  # a 1-D (3,), (6,) or (7,) array is one row
        arr = arr[0]
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("points.npy", S.npy_bytes(arr))))
        assert result(a) is not None, f"a valid {dtype} array was refused: {a.get('message')}"
        _expect_table(result(a), np.atleast_2d(arr).astype(np.float64))


@SETTINGS
@given(dtype=S.npy_bad_dtypes, n_rows=st.integers(1, 6), n_cols=st.sampled_from([3, 6]))
def test_npy_of_a_non_real_dtype_is_refused(tmp_path, worker, dtype, n_rows, n_cols):
    """Complex, bool, text, object, structured and datetime arrays are not points."""
    with box(tmp_path) as b:
        arr = S.odd_array(dtype, (n_rows, n_cols) if dtype != "structured" else (n_rows,))
        a = b.run(worker, "read_points", str(b.write("points.npy", S.npy_bytes(arr))))
        assert_refused(a, f"a {dtype} .npy")


@SETTINGS
@given(table=S.tables(), data=st.data())
def test_npy_whose_header_lies_is_refused(tmp_path, worker, table, data):
    claimed = data.draw(S.lying_counts(len(table)), label="claimed rows")
    with box(tmp_path) as b:
        raw = S.npy_bytes(table, (claimed, table.shape[1]))
        a = b.run(worker, "read_points", str(b.write("points.npy", raw)))
        assert_refused(a, f"header says {claimed} rows, the data holds {len(table)}")


@SETTINGS
@given(raw=S.tables().map(S.npy_bytes).flatmap(S.damaged))
def test_damaged_npy_gives_a_point_file_or_an_error(tmp_path, worker, raw):
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("points.npy", raw)))
        if result(a) is not None:
            assert_point_file(result(a))


# =========================================================================== PLY and PCD

ply_tables = S.tables(n_cols=st.sampled_from([3, 6]), elements=S.finite32)


@SETTINGS
@given(table=st.one_of(ply_tables, ply_tables.flatmap(S.with_nonfinite)), fmt=S.ply_formats)
def test_ply_reads_back_as_written(tmp_path, worker, table, fmt):
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("cloud.ply", S.ply_bytes(table, **fmt))))
        if np.all(np.isfinite(table)):
            assert result(a) is not None, f"a valid PLY was refused: {a.get('message')}"
        if result(a) is not None:
            _expect_table(result(a), table, rtol=1e-6)


@SETTINGS
@given(table=ply_tables, fmt=S.ply_formats, data=st.data())
def test_ply_whose_vertex_count_lies_is_refused(tmp_path, worker, table, fmt, data):
    """``element vertex K`` with K other than the rows there: an error, fast, for any K."""
    claimed = data.draw(S.lying_counts(len(table)), label="element vertex")
    with box(tmp_path) as b:
        raw = S.ply_bytes(table, claimed=claimed, **fmt)
        a = b.run(worker, "read_points", str(b.write("cloud.ply", raw)))
        assert_refused(a, f"element vertex {claimed} with {len(table)} vertices in the file")


@SETTINGS
@given(table=ply_tables, fmt=S.ply_formats, data=st.data())
def test_truncated_ply_is_refused(tmp_path, worker, table, fmt, data):
    raw = S.ply_bytes(table, **fmt)
    body = raw.index(b"end_header\n") + len(b"end_header\n")
    cut = data.draw(st.integers(body, len(raw) - 2), label="bytes kept")
    if fmt["encoding"] == "ascii":  # a whole line gone: one vertex short
        cut = raw.rfind(b"\n", body, len(raw) - 1) + 1 if cut >= body else cut
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("cloud.ply", raw[:cut])))
        assert_refused(a, f"PLY of {len(table)} vertices cut to {cut} of {len(raw)} bytes")


@SETTINGS
@given(raw=st.tuples(ply_tables, S.ply_formats).map(lambda t: S.ply_bytes(t[0], **t[1]))
       .flatmap(S.damaged))
def test_damaged_ply_gives_a_point_file_or_an_error(tmp_path, worker, raw):
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("cloud.ply", raw)))
        if result(a) is not None:
            assert_point_file(result(a))


@SETTINGS
@given(table=st.one_of(ply_tables, ply_tables.flatmap(S.with_nonfinite)), fmt=S.pcd_formats,
       viewpoint=S.pcd_viewpoints)
def test_pcd_reads_back_as_written(tmp_path, worker, table, fmt, viewpoint):
    """Points and normals as written; the VIEWPOINT's translation, or none when it is not one."""
    with box(tmp_path) as b:
        raw = S.pcd_bytes(table, viewpoint=viewpoint, **fmt)
        a = b.run(worker, "read_points", str(b.write("cloud.pcd", raw)))
        words = viewpoint.split()
        try:
            want = np.array([float(w) for w in words], dtype=np.float64)
        except ValueError:
            want = None
        well_formed = want is not None and want.shape == (7,) and np.all(np.isfinite(want))
        if well_formed and np.all(np.isfinite(table)):
            assert result(a) is not None, f"a valid PCD was refused: {a.get('message')}"
        if result(a) is None:
            return
        _expect_table(result(a), table, rtol=1e-6)
        if well_formed:
            assert_same(result(a)["viewpoint"], want[:3], rtol=1e-6)


@SETTINGS
@given(table=ply_tables, fmt=S.pcd_formats, data=st.data())
def test_pcd_whose_counts_lie_is_refused(tmp_path, worker, table, fmt, data):
    """POINTS, WIDTH x HEIGHT and the data disagree: an error, fast, for any count."""
    n = len(table)
    which = data.draw(st.sampled_from(["points", "width", "both"]), label="lying field")
    claimed = data.draw(S.lying_counts(n), label="claimed")
    kw = {"points": dict(claimed=claimed, width=n), "width": dict(width=claimed),
          "both": dict(claimed=claimed)}[which]
    with box(tmp_path) as b:
        raw = S.pcd_bytes(table, **kw, **fmt)
        a = b.run(worker, "read_points", str(b.write("cloud.pcd", raw)))
        assert_refused(a, f"PCD header {kw} with {n} points of data")


@SETTINGS
@given(table=ply_tables, fmt=S.pcd_formats, data=st.data())
def test_truncated_pcd_is_refused(tmp_path, worker, table, fmt, data):
    raw = S.pcd_bytes(table, **fmt)
    body = raw.index(b"DATA ") + raw[raw.index(b"DATA "):].index(b"\n") + 1
    cut = data.draw(st.integers(body, len(raw) - 2), label="bytes kept")
    if fmt["encoding"] == "ascii":
        cut = raw.rfind(b"\n", body, len(raw) - 1) + 1
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("cloud.pcd", raw[:cut])))
        assert_refused(a, f"PCD of {len(table)} points cut to {cut} of {len(raw)} bytes")


@SETTINGS
@given(raw=st.tuples(ply_tables, S.pcd_formats, S.pcd_viewpoints)
       .map(lambda t: S.pcd_bytes(t[0], viewpoint=t[2], **t[1])).flatmap(S.damaged))
def test_damaged_pcd_gives_a_point_file_or_an_error(tmp_path, worker, raw):
    with box(tmp_path) as b:
        a = b.run(worker, "read_points", str(b.write("cloud.pcd", raw)))
        if result(a) is not None:
            assert_point_file(result(a))


# ========================================================================== the cleaning of a cloud


@st.composite
def _normals_table(draw):
    """(N, 6): finite positions and unit normals, then a few rows given a NaN or inf."""
    n = draw(st.integers(4, 12))
    pos = draw(S.rows(n, 3, st.floats(-1, 1, allow_nan=False)))
    pos[:, 0] += np.arange(n)  # distinct points, so a bandwidth can be suggested
    nrm = draw(S.rows(n, 3, st.floats(-1, 1, allow_nan=False)))
    nrm[np.linalg.norm(nrm, axis=1) < 0.1] = [0.0, 0.0, 1.0]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    table = np.hstack([pos, nrm])
    bad = draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=n // 2, unique=True))
    for i in bad:
        table[i, draw(st.integers(0, 5))] = draw(S.nonfinite)
    return table


@SETTINGS
@given(table=_normals_table(), ext=st.sampled_from([".xyz", ".npy"]))
def test_nonfinite_rows_are_dropped_and_counted_and_the_files_normals_kept(tmp_path, worker,
                                                                            table, ext):
    """SurfaceDistribution.from_file on a 6-column file with NaN/inf rows."""
    good = np.all(np.isfinite(table), axis=1)
    with box(tmp_path) as b:
        data = S.text_table(table) if ext == ".xyz" else S.npy_bytes(table)
        a = b.run(worker, "surface", str(b.write("cloud" + ext, data)))
        assert result(a) is not None, f"{good.sum()} good rows of {len(table)} were refused: " \
                                      f"{a.get('message')}"
        v = result(a)
        assert v["nonfinite"] == int((~good).sum()), \
            f"cleaning.nonfinite is {v['nonfinite']}, the file has {(~good).sum()} such rows"
        assert_same(v["positions"], table[good, :3])
        got = np.asarray(v["orientations"])
        dots = np.abs(np.sum(got * table[good, 3:6], axis=1))
        assert np.all(dots > 1 - 1e-6), f"the file's normals were replaced: |n.n'| = {dots}"


# ========================================================================= .npz and labelled clouds

_CLOUD = {
    "points": (np.arange(30, dtype=np.float32).reshape(10, 3) / 10),
    "labels": np.array([-1, -1, 0, 0, 0, 1, 1, 1, 0, -1], dtype=np.int16),
    "label_names": np.array(["box/body", "box/lid"]),
    "viewpoint": np.array([0.5, -0.25, 1.0]),
    "T_world_base": np.array([[0.0, -1, 0, 0.3], [1, 0, 0, -0.2], [0, 0, 1, 0.05], [0, 0, 0, 1]]),
    "target": np.array("box"),
}


@SETTINGS
@given(arrays=S.mutated_arrays(_CLOUD), compressed=st.booleans(),
       damage=st.sampled_from([False, False, False, True]), data=st.data())
def test_npz_gives_its_arrays_or_an_error(tmp_path, worker, arrays, compressed, damage, data):
    raw = S.npz_bytes(arrays, compressed)
    if damage:
        raw = data.draw(S.damaged(raw), label="damaged bytes")
    with box(tmp_path) as b:
        a = b.run(worker, "read_npz", str(b.write("scene.npz", raw)))
        v = result(a)
        if v is not None:
            for k, arr in v.items():
                assert isinstance(arr, np.ndarray) and arr.dtype != object, (k, arr)
            if not damage and all(x.dtype != object for x in arrays.values()):
                assert sorted(v) == sorted(arrays)


@SETTINGS
@given(claimed=st.sampled_from([11, 10 ** 6, 10 ** 9, 2 ** 40]), compressed=st.booleans())
def test_npz_member_whose_header_lies_is_refused(tmp_path, worker, claimed, compressed):
    """An .npz member whose .npy header claims more rows than it holds: an error, fast."""
    import zipfile

    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", method) as z:
        z.writestr("points.npy", S.npy_bytes(_CLOUD["points"].astype(np.float64), (claimed, 3)))
    with box(tmp_path) as b:
        a = b.run(worker, "read_npz", str(b.write("scene.npz", buf.getvalue())))
        assert_refused(a, f"a member whose header claims {claimed} rows")


@SETTINGS
@given(arrays=S.mutated_arrays(_CLOUD, keys=list(_CLOUD)), compressed=st.booleans())
def test_labelled_cloud_loads_well_formed_or_refuses(tmp_path, worker, arrays, compressed):
    """LabelledCloud.load: a cloud whose every field has its documented shape, or an error."""
    with box(tmp_path) as b:
        a = b.run(worker, "labelled", str(b.write("scene.npz", S.npz_bytes(arrays, compressed))))
        v = result(a)
        if v is None:
            return
        pts, labels = v["points"], v["labels"]
        assert pts.ndim == 2 and pts.shape[1] == 3 and labels.shape == (len(pts),)
        assert all(isinstance(n, str) for n in v["label_names"]) and isinstance(v["target"], str)
        assert len(labels) == 0 or (labels.min() >= -1 and labels.max() < len(v["label_names"]))
        vp = v["viewpoint"]
        assert vp.shape == (3,) and np.all(np.isfinite(vp)), f"viewpoint {vp!r}"
        if v["T_world_base"] is not None:
            assert_rigid(v["T_world_base"], "T_world_base")


# =========================================================================== template libraries


def _small_library_doc():
    """The bundled manifest cut to its two smallest templates."""
    m = json.loads((DATA / "templates" / "manifest.json").read_text())
    keep = sorted(m["templates"], key=lambda t: t["n_points"])[:2]
    ids = {t["id"] for t in keep}
    m["templates"] = keep
    m["demonstrations"] = [d for d in m["demonstrations"] if Path(d).stem in ids]
    m["meta"] = {"generator": "heuristic"}
    return m


LIBRARY_DOC = _small_library_doc()
_LIB_FILES = sorted({e[k]["file"] for e in LIBRARY_DOC["templates"]
                     for k in ("points", "normals", "weights")})
LIBRARY_ESCAPES = [s for f in _LIB_FILES for s in (
    f"../../outside/lib/{f}", f"arrays/../../../outside/lib/{f}", f"{OUTSIDE}/lib/{f}",
    "../../../../../../../../../etc/passwd")]
LIBRARY_KEYS = ["format", "version", "units", "clusters", "templates", "demonstrations", "meta",
                "tactile", "kinesthetic", "h", "n_points"]


@pytest.fixture(scope="module")
def library_folder(tmp_path_factory):
    src = DATA / "templates"
    dst = tmp_path_factory.mktemp("library") / "lib"
    (dst / "arrays").mkdir(parents=True)
    (dst / "demos").mkdir()
    for f in _LIB_FILES:
        shutil.copy(src / f, dst / f)
    for d in LIBRARY_DOC["demonstrations"]:
        shutil.copy(src / d, dst / d)
    (dst / "manifest.json").write_text(json.dumps(LIBRARY_DOC, indent=1))
    return dst


def test_the_small_library_loads(tmp_path, worker, library_folder):
    with box(tmp_path) as b:
        a = b.run(worker, "library", str(b.copy_in(library_folder, "lib")))
        assert result(a) is not None and len(result(a)["ids"]) == 2, a.get("message")


@SETTINGS
@given(text=S.json_files(LIBRARY_DOC, LIBRARY_ESCAPES, LIBRARY_KEYS))
def test_library_manifest_mutations_load_or_refuse(tmp_path, worker, library_folder, text):
    """A mutated manifest: a library, or TemplateLibraryError; never a file outside the folder."""
    with box(tmp_path) as b:
        lib = b.copy_in(library_folder, "lib")
        (lib / "manifest.json").write_bytes(b.text(text))
        a = b.run(worker, "library", str(lib))
        if result(a) is not None:
            for s in result(a)["weight_sums"]:
                assert abs(s - 1) <= 1e-6, f"template weights sum to {s}"


@SETTINGS
@given(factor=st.sampled_from([2.0, 0.5, 1.001, 10.0]), which=st.integers(0, 1))
def test_library_whose_weights_do_not_sum_to_one_is_refused(tmp_path, worker, library_folder,
                                                            factor, which):
    with box(tmp_path) as b:
        lib = b.copy_in(library_folder, "lib")
        doc = json.loads((lib / "manifest.json").read_text())
        entry = doc["templates"][which]["weights"]
        w = np.load(lib / entry["file"]) * factor
        buf = io.BytesIO()
        np.save(buf, w)
        (lib / entry["file"]).write_bytes(buf.getvalue())
        entry["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
        (lib / "manifest.json").write_text(json.dumps(doc))
        a = b.run(worker, "library", str(lib))
        assert_refused(a, f"weights of template {which} summing to {factor}")


def test_library_whose_manifest_is_a_symlink_is_refused(tmp_path, worker, library_folder):
    with box(tmp_path) as b:
        lib = b.copy_in(library_folder, "lib")
        (lib / "manifest.json").unlink()
        (lib / "manifest.json").symlink_to(b.outside / "lib" / "manifest.json")
        a = b.run(worker, "library", str(lib))
        assert_refused(a, "manifest.json is a symlink to a file outside the library")


# =========================================================================== haptics datasets

HAPTICS_DOC = {
    "format": "graspmatch-haptics", "version": 1, "count": 4, "hand": "test",
    "pads": [{"name": "l", "rows": 3, "cols": 2}, {"name": "r", "rows": 3, "cols": 2}],
    "joint_names": ["j1", "j2"], "value_max": 5000.0, "score_kind": "made up",
    "outcome": {"success": 1, "failure": -1},
    "files": {"tactile": "tactile.npy", "q_measured": "q_measured.npy", "q_demo": "q_demo.npy",
              "outcome": "outcome.npy", "score": "score.npy"},
    "metadata": {"source": "test"},
}
_HAPTICS_ARRAYS = {
    "tactile.npy": np.arange(4 * 2 * 3 * 2, dtype=np.float32).reshape(4, 2, 3, 2),
    "q_measured.npy": np.linspace(0, 1, 8).reshape(4, 2),
    "q_demo.npy": np.linspace(0, 2, 8).reshape(4, 2),
    "outcome.npy": np.array([1, -1, 1, -1], dtype=np.int8),
    "score.npy": np.array([0.1, 0.2, 0.3, 0.4]),
}
HAPTICS_ESCAPES = [s for f in _HAPTICS_ARRAYS for s in (
    f"../../outside/ds/{f}", f"sub/../../../outside/ds/{f}", f"{OUTSIDE}/ds/{f}")] + ["/etc/passwd"]
HAPTICS_KEYS = list(HAPTICS_DOC) + ["rows", "cols", "name"]


@pytest.fixture(scope="module")
def haptics_folder(tmp_path_factory):
    dst = tmp_path_factory.mktemp("haptics") / "ds"
    dst.mkdir()
    for name, arr in _HAPTICS_ARRAYS.items():
        np.save(dst / name, arr)
    (dst / "manifest.json").write_text(json.dumps(HAPTICS_DOC))
    return dst


def test_the_small_dataset_loads(tmp_path, worker, haptics_folder):
    with box(tmp_path) as b:
        a = b.run(worker, "haptics", str(b.copy_in(haptics_folder, "ds")))
        assert result(a) is not None and result(a)["G"] == 4, a.get("message")


@SETTINGS
@given(text=S.json_files(HAPTICS_DOC, HAPTICS_ESCAPES, HAPTICS_KEYS))
def test_haptics_manifest_mutations_load_or_refuse(tmp_path, worker, haptics_folder, text):
    with box(tmp_path) as b:
        ds = b.copy_in(haptics_folder, "ds")
        (ds / "manifest.json").write_bytes(b.text(text))
        a = b.run(worker, "haptics", str(ds))
        v = result(a)
        if v is not None:
            G, P = v["G"], len(v["pads"])
            R = max(r for r, _ in v["pads"])
            C = max(c for _, c in v["pads"])
            assert v["tactile"] == (G, P, R, C)
            assert v["q_measured"] == v["q_demo"] == (G, len(v["joints"]))
            assert set(np.unique(v["outcome"]).tolist()) <= {1, -1}
            assert math.isfinite(v["value_max"]) and v["value_max"] > 0, v["value_max"]


# =========================================================================== demonstrations

_DEMO_SRC = DATA / "templates" / "demos" / "pot-handle-franka-pinch-000.json"
DEMO_DOC = json.loads(_DEMO_SRC.read_text())
_DEMO_FILES = sorted(v for v in DEMO_DOC["observation"].values()
                     if isinstance(v, str) and v.endswith(".npy"))
DEMO_ESCAPES = [s for f in _DEMO_FILES for s in (
    f"../../outside/demo/{f}", f"sub/../../../outside/demo/{f}", f"{OUTSIDE}/demo/{f}")]
DEMO_KEYS = list(DEMO_DOC) + ["file", "faces", "normals", "labels", "catalogue"]


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    dst = tmp_path_factory.mktemp("demo") / "demo"
    dst.mkdir()
    shutil.copy(_DEMO_SRC, dst / "demo.json")
    for f in _DEMO_FILES:
        shutil.copy(DATA / "templates" / "demos" / f, dst / f)
    return dst


def test_the_demonstration_loads(tmp_path, worker, demo_folder):
    with box(tmp_path) as b:
        a = b.run(worker, "demo", str(b.copy_in(demo_folder, "demo") / "demo.json"))
        assert result(a) is not None, a.get("message")


@SETTINGS
@given(text=S.json_files(DEMO_DOC, DEMO_ESCAPES, DEMO_KEYS))
def test_demonstration_mutations_load_or_refuse(tmp_path, worker, demo_folder, text):
    with box(tmp_path) as b:
        folder = b.copy_in(demo_folder, "demo")
        (folder / "demo.json").write_bytes(b.text(text))
        a = b.run(worker, "demo", str(folder / "demo.json"))
        v = result(a)
        if v is not None:
            assert_rigid(v["T_obj_wrist"], "T_obj_wrist")
            assert np.all(np.isfinite(v["q_grasp"])) and v["q_grasp"].ndim == 1


# =========================================================================== hand descriptions

HAND_DOC = json.loads((ROOT / "graspmatch" / "robots" / "descriptions" / "franka.json").read_text())
HAND_ESCAPES = ["../../outside/hand/panda.urdf", "sub/../../../outside/hand/panda.urdf",
                "package://hand/panda.urdf", "panda.urdf"]
HAND_KEYS = list(HAND_DOC) + ["package_dirs", "collision_links", "rpy", "x_axis", "z_axis", "xyz"]


def _panda_urdf() -> Path:
    from graspmatch.robots.hands import example_robot_data_dir

    return example_robot_data_dir() / "panda_description" / "urdf" / "panda.urdf"


@pytest.fixture(scope="module")
def hand_folder(tmp_path_factory):
    dst = tmp_path_factory.mktemp("hand") / "hand"
    dst.mkdir()
    (dst / "hand.json").write_text(json.dumps(HAND_DOC))
    shutil.copy(_panda_urdf(), dst / "panda.urdf")
    return dst


def test_the_hand_copy_loads(tmp_path, worker, hand_folder):
    with box(tmp_path) as b:
        a = b.run(worker, "hand", str(b.copy_in(hand_folder, "hand") / "hand.json"))
        assert result(a) is not None and result(a)["name"] == "franka", a.get("message")


@SETTINGS
@given(text=S.json_files(HAND_DOC, HAND_ESCAPES, HAND_KEYS),
       package_dirs=st.sampled_from([None, None, ["../../outside"], ["sub/../../../outside"]]))
def test_hand_description_mutations_load_or_refuse(tmp_path, worker, hand_folder, text,
                                                   package_dirs):
    """load_hand on a mutated franka.json; a URDF named through ``..`` must not leave its folder."""
    with box(tmp_path) as b:
        folder = b.copy_in(hand_folder, "hand")
        raw = text
        if package_dirs is not None:
            try:
                doc = json.loads(text)
            except (ValueError, RecursionError):
                doc = None
            if isinstance(doc, dict):
                doc["package_dirs"] = package_dirs
                raw = S.json_text(doc).encode()
        (folder / "hand.json").write_bytes(b.text(raw))
        a = b.run(worker, "hand", str(folder / "hand.json"))
        v = result(a)
        if v is not None:
            assert not _inside(v["urdf"], b.outside), \
                f"the hand's URDF {v['urdf']} lies outside its description's folder {folder}"


# =========================================================================== oriented boxes


@st.composite
def _boxes(draw):
    q = np.array(draw(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 0.1:
        q = np.array([1.0, 0, 0, 0])
    w, x, y, z = q / np.linalg.norm(q)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    centre = draw(st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3))
    extents = draw(st.lists(st.floats(1e-3, 10), min_size=3, max_size=3))
    units = draw(st.sampled_from([None, "m", "cm", "mm"]))
    d = {"centre": centre, "rotation": R.tolist(), "extents": extents}
    if units:
        d["units"] = units
    return d


BOX_DOC = {"centre": [0.1, -0.2, 0.3], "rotation": np.eye(3).tolist(),
           "extents": [0.05, 0.04, 0.03], "units": "m"}


@SETTINGS
@given(doc=_boxes(), default_units=st.sampled_from(["m", "cm", "mm"]))
def test_box_reads_back_as_written(tmp_path, worker, doc, default_units):
    from graspmatch.pointio import UNITS

    scale = UNITS[doc.get("units", default_units)]
    with box(tmp_path) as b:
        a = b.run(worker, "obb", str(b.write("box.json", json.dumps(doc).encode())), default_units)
        v = result(a)
        assert v is not None, a.get("message")
        assert_same(v["centre"], np.array(doc["centre"]) * scale, rtol=1e-12)
        assert_same(v["extents"], np.array(doc["extents"]) * scale, rtol=1e-12)
        np.testing.assert_allclose(v["rotation"], doc["rotation"], atol=1e-6)


@SETTINGS
@given(text=S.json_files(BOX_DOC, keys=["centre", "rotation", "extents", "units"]),
       default_units=st.sampled_from(["m", "cm", "mm"]))
def test_box_mutations_load_or_refuse(tmp_path, worker, text, default_units):
    with box(tmp_path) as b:
        a = b.run(worker, "obb", str(b.write("box.json", text)), default_units)
        v = result(a)
        if v is not None:
            assert v["centre"].shape == (3,) and np.all(np.isfinite(v["centre"]))
            assert v["extents"].shape == (3,) and np.all(np.isfinite(v["extents"]))
            assert np.all(v["extents"] >= 0), v["extents"]
            R = v["rotation"]
            assert R.shape == (3, 3) and np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
                and np.linalg.det(R) > 0, R


# =========================================================================== command lines: parsing

_VALUES = st.one_of(S.number_text, st.text(max_size=6))
_FILES = st.sampled_from([f"{IN}/scene.xyz", f"{IN}/missing.xyz", f"{IN}", "", "-",
                          f"{IN}/box.json", f"{IN}/idx.npy"])
_finite_text = st.floats(-2, 2, allow_nan=False).map(repr)
_good_coords = st.lists(_finite_text, min_size=3, max_size=3).map(",".join)
_good_base = st.lists(_finite_text, min_size=3, max_size=4).map(",".join)
#: the odd values users have been seen to pass, then any others
_ODD_COORDS = st.sampled_from(["nan,nan,nan", "0,0,0,inf", "1e308,1e308,1e308", "0,0", "abc",
                               "-0.3,0.2,0.8", "0 0 0", "1,2,3,4,5", ""])
_ODD_COUNTS = st.sampled_from(["-1", "0", "1.5", "9" * 400, "nan", ""])
_ODD_SEEDS = st.sampled_from(["-1", str(2 ** 32), str(2 ** 64), "9" * 400, "1.5", "nan", ""])
QUERY_OPTIONS = {  # flag: (valid values, odd values)
    "--library": (st.just(f"{IN}/lib"),
                  st.sampled_from([f"{IN}/nope", f"{IN}/scene.xyz", "", f"{IN}"])),
    "--units": (st.just("m"), st.sampled_from(["cm", "mm", "km", ""])),
    "--viewpoint": (_good_coords, st.one_of(_ODD_COORDS, S.coordinate_text())),
    "--hand": (st.sampled_from(["franka", "allegro"]),
               st.sampled_from(["nope", "", f"{IN}/box.json", f"{IN}/missing.json"])),
    "--cluster": (st.sampled_from(["body", "handle", "0", "1"]),
                  st.one_of(st.sampled_from(["7", "-1", ""]), st.text(max_size=4))),
    "--arm": (st.sampled_from(["none", "panda"]), st.sampled_from(["ur5", ""])),
    "--base": (_good_base, st.one_of(_ODD_COORDS, S.coordinate_text())),
    "--k": (st.integers(1, 5).map(str), st.one_of(_ODD_COUNTS, S.number_text)),
    "--seed": (st.integers(0, 2 ** 32 - 1).map(str), st.one_of(_ODD_SEEDS, S.number_text)),
    "--json": None,
}
QUERY_OUTPUTS = {
    "--html": (st.sampled_from(["view.html", "sub/v.html"]), st.sampled_from(["", "/", "."])),
    "--png": (st.just("shot.png"), st.sampled_from(["", "."])),
}
_GOOD_PARTS = st.one_of(
    st.tuples(st.just("--part-indices"),
              st.sampled_from([f"{IN}/idx.npy", f"{IN}/idx.txt", f"{IN}/mask.npy"])),
    st.tuples(st.just("--part-obb"), st.just(f"{IN}/box.json")),
    st.tuples(st.just("--part-label"), st.just("body")))
_ODD_PARTS = st.one_of(
    st.tuples(st.just("--part-indices"),
              st.sampled_from([f"{IN}/neg.npy", f"{IN}/float.npy", f"{IN}/float.txt",
                               f"{IN}/big.npy", f"{IN}/missing.npy", f"{IN}/empty.npy"])),
    st.tuples(st.just("--part-obb"), st.just(f"{IN}/badbox.json")),
    st.tuples(st.just("--part-label"), st.sampled_from(["box/body", "nope", ""])))
_GOOD_SCENES = st.sampled_from([f"{IN}/scene.xyz", f"{IN}/scene_nan.xyz", f"{IN}/scene.npz"])
_ODD_SCENES = st.sampled_from([f"{IN}/missing.xyz", f"{IN}/garbage.ply", f"{IN}"])
ALIGN_OPTIONS = {
    "--units": (st.just("m"), st.sampled_from(["cm", "mm", "km"])),
    "--seed": (st.integers(0, 2 ** 32 - 1).map(str), st.one_of(_ODD_SEEDS, S.number_text)),
    "--part-obb": (st.just(f"{IN}/box.json"),
                   st.sampled_from([f"{IN}/badbox.json", f"{IN}/missing.json"])),
    "--n-results": (st.integers(1, 3).map(str), st.one_of(_ODD_COUNTS, S.number_text)),
    "--viewpoint": (st.lists(_finite_text, min_size=3, max_size=3),
                    st.lists(S.number_text, min_size=2, max_size=4)),
    "--no-free-space": None,
    "--json": None,
}
_GOOD_MODELS = st.sampled_from([f"{IN}/model.xyz", f"{IN}/scene.xyz", f"{IN}/scene.ply"])
_ODD_MODELS = st.sampled_from([f"{IN}/garbage.xyz", f"{IN}/missing.xyz", f"{IN}", ""])


def _with_in(argv, b):
    return [a.replace(IN, str(b.inp)) for a in argv]


@st.composite
def query_argv(draw, outputs=True, max_odd=1, extra_tokens=False):
    """``query SCENE PART [options]``: the scene, the part or at most ``max_odd`` options odd."""
    options = dict(QUERY_OPTIONS, **(QUERY_OUTPUTS if outputs else {}))
    odd_head = draw(st.integers(0, 5)) if max_odd else 0  # 1: the scene, 2: the part odd
    scene = draw(_ODD_SCENES if odd_head == 1 else _GOOD_SCENES)
    part = draw(_ODD_PARTS if odd_head == 2 else _GOOD_PARTS)
    return draw(S.argv_from(["query", scene, *part], options,
                            max_odd=0 if odd_head else max_odd, extra_tokens=extra_tokens))


@st.composite
def align_argv(draw, max_odd=1, extra_tokens=False):
    """``align MODEL SCENE [options]``: a file or at most ``max_odd`` options odd."""
    odd_head = draw(st.integers(0, 5)) if max_odd else 0  # 1: the model, 2: the scene odd
    model = draw(_ODD_MODELS if odd_head == 1 else _GOOD_MODELS)
    scene = draw(_ODD_MODELS if odd_head == 2 else _GOOD_MODELS)
    return draw(S.argv_from(["align", model, scene], ALIGN_OPTIONS,
                            max_odd=0 if odd_head else max_odd, extra_tokens=extra_tokens))


def _check_parsed(v):
    """What a parsed query promises: k >= 1; coordinates, once parsed, finite and of their shape.

    (align's ``--viewpoint`` is three argparse floats; what align does with NaN there is
    test_align_runs_or_refuses's business.)
    """
    if v.get("verb") != "query":
        return
    assert isinstance(v["k"], int) and v["k"] >= 1, f"--k {v['k']!r} was accepted"
    vp = v.get("viewpoint_parsed", v.get("viewpoint"))
    if isinstance(vp, np.ndarray):
        assert vp.shape == (3,) and np.all(np.isfinite(vp)), f"viewpoint {vp!r} was accepted"
    T = v.get("base_parsed", v.get("base"))
    if isinstance(T, np.ndarray):
        assert_rigid(T, "--base")


@bounded(120)
@given(argv=st.one_of(query_argv(max_odd=3, extra_tokens=True),
                       align_argv(max_odd=3, extra_tokens=True)))
def test_command_line_parses_or_refuses(tmp_path, worker, argv):
    """Any argv from the real flags: parsed values that keep their promises, or exit 2."""
    with box(tmp_path) as b:
        a = b.run(worker, "parse", _with_in(argv, b), exit2_ok=True)
        if result(a) is not None:
            _check_parsed(result(a))


_coord = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@bounded(60)
@given(xyz=st.lists(_coord, min_size=3, max_size=3), yaw=st.one_of(st.none(), _coord),
       fmt=st.sampled_from([repr, "{:.3f}".format, "{:g}".format, "{:e}".format]))
def test_negative_coordinates_are_accepted(tmp_path, worker, xyz, yaw, fmt):
    """``--viewpoint X,Y,Z`` and ``--base X,Y,Z[,YAW]`` take any finite numbers, minus signs too."""
    text = ",".join(fmt(v) for v in xyz)
    base = text + ("" if yaw is None else "," + fmt(yaw))
    want = np.array([float(fmt(v)) for v in xyz])
    with box(tmp_path) as b:
        q = b.run(worker, "parse", ["query", "scene.xyz", "--part-label", "body",
                                    "--viewpoint", text, "--base", base], exit2_ok=True)
        assert result(q) is not None, f"query --viewpoint {text} --base {base} was refused"
        v = result(q)
        if "viewpoint_parsed" in v or not isinstance(v["viewpoint"], str):
            assert_same(v.get("viewpoint_parsed", v["viewpoint"]), want)
        T = v.get("base_parsed", None if isinstance(v["base"], str) else v["base"])
        if T is not None:
            T = np.asarray(T, dtype=np.float64)
            assert_same(T[:3, 3] if T.shape == (4, 4) else T[:3], want)
        al = b.run(worker, "parse", ["align", "m.xyz", "s.xyz", "--viewpoint",
                                     *[fmt(x) for x in xyz]], exit2_ok=True)
        assert result(al) is not None, f"align --viewpoint {' '.join(fmt(x) for x in xyz)} " \
                                       "was refused"
        assert_same(np.asarray(result(al)["viewpoint"], dtype=np.float64), want)


@bounded(30)
@given(k=st.one_of(st.integers(-5, 5), st.sampled_from([-(10 ** 20), 10 ** 6])))
def test_k_is_at_least_one(tmp_path, worker, k):
    with box(tmp_path) as b:
        a = b.run(worker, "parse", ["query", "s.xyz", "--part-label", "body", "--k", str(k)],
                  exit2_ok=True)
        if k >= 1:
            assert result(a) is not None and result(a)["k"] == k, a.get("message")
        else:
            assert refused(a) and a["exit_code"] == 2, f"--k {k} was not refused by argparse"


# =========================================================================== command lines: running


@pytest.fixture(scope="module")
def cli_inputs(tmp_path_factory, library_folder):
    """A tiny scene (a blob on a table) in every form the commands read, and part files."""
    d = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(7)
    blob = rng.normal(size=(120, 3)) * 0.02 + [0.0, 0.0, 0.04]
    table = np.c_[rng.uniform(-0.15, 0.15, (240, 2)), np.zeros(240)]
    scene = np.vstack([blob, table])
    (d / "scene.xyz").write_bytes(S.text_table(scene))
    nan_scene = scene.copy()
    nan_scene[[3, 200]] = np.nan
    (d / "scene_nan.xyz").write_bytes(S.text_table(nan_scene))
    (d / "scene.ply").write_bytes(S.ply_bytes(scene, "binary_little_endian", "float"))
    (d / "model.xyz").write_bytes(S.text_table(blob[:80] - blob.mean(0)))
    (d / "garbage.xyz").write_bytes(b"1 2 3\nx y\n\x00\xff")
    (d / "garbage.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2")
    labels = np.r_[np.zeros(120, np.int16), -np.ones(240, np.int16)]
    (d / "scene.npz").write_bytes(S.npz_bytes({
        "points": scene.astype(np.float32), "labels": labels,
        "label_names": np.array(["box/body"]), "viewpoint": np.array([0.3, 0.0, 0.5]),
        "target": np.array("box")}))
    np.save(d / "idx.npy", np.arange(120))
    np.save(d / "neg.npy", -np.arange(1, 121))
    np.save(d / "mask.npy", np.r_[np.ones(120, bool), np.zeros(240, bool)])
    np.save(d / "float.npy", np.arange(120) + 0.5)
    np.save(d / "big.npy", np.array([10 ** 12]))
    np.save(d / "empty.npy", np.zeros(0, np.int64))
    (d / "idx.txt").write_text("\n".join(map(str, range(120))) + "\n")
    (d / "float.txt").write_text("0.5\n1.5\n")
    (d / "box.json").write_text(json.dumps({"centre": [0, 0, 0.04], "rotation": np.eye(3).tolist(),
                                            "extents": [0.1, 0.1, 0.1]}))
    (d / "badbox.json").write_text('{"centre": [0, 0], "rotation": "x", "extents": [1e999, 0, 0]}')
    shutil.copytree(library_folder, d / "lib")
    return d


def _fill(b, cli_inputs):
    for p in cli_inputs.iterdir():
        (shutil.copytree if p.is_dir() else shutil.copy)(p, b.inp / p.name)
        (shutil.copytree if p.is_dir() else shutil.copy)(p, b.outside / p.name)


@bounded(60)
@given(argv=align_argv())
def test_align_runs_or_refuses(tmp_path, worker, cli_inputs, argv):
    """``graspmatch --debug align ...`` on tiny inputs: an exit code, or a graspmatch error."""
    with box(tmp_path) as b:
        _fill(b, cli_inputs)
        b.run(worker, "main", _with_in(argv, b), exit2_ok=True)


@bounded(40)
@given(argv=query_argv(outputs=False))
def test_query_runs_or_refuses(tmp_path, worker, cli_inputs, argv):
    """``graspmatch --debug query ...`` on a tiny scene: an exit code, or a graspmatch error."""
    with box(tmp_path) as b:
        _fill(b, cli_inputs)
        argv = _with_in(argv, b)
        if "--library" not in " ".join(argv):
            argv += ["--library", str(b.inp / "lib")]
        b.run(worker, "main", argv, exit2_ok=True)


if __name__ == "__main__" and sys.argv[1:] == ["--serve"]:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _serve()

"""File safety: names that stay inside their folder, pickle-free arrays, durable swaps.

Every file graspmatch reads names its companions (a library manifest its
``.npy`` arrays, a demonstration its observation's arrays, a hand description
its URDF); :func:`resolve_inside` keeps those names inside the folder of the
file that names them, and :func:`load_npy` reads arrays with
``allow_pickle=False``. Writers fsync what they write (:func:`write_durable`)
and replace a folder only once its successor is complete
(:func:`replace_folder`, :func:`write_file_atomic`). Before a writer replaces
anything it asks :func:`check_output_folder` or :func:`check_output_file`: a
path may be created, or replace what graspmatch wrote there, and anything else
only with ``force``. :func:`read_manifest` reads the JSON files that name
companions (regular files only, no symbolic links, bounded nesting), and
:func:`regular_file` refuses symlinked companions. :func:`read_only` gives the
immutable arrays the frozen dataclasses hold.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError, InputError, brief

__all__ = [
    "MAX_JSON_DEPTH",
    "STALE_TEMPORARY_S",
    "check_id",
    "check_output_file",
    "check_output_folder",
    "fsync_dir",
    "json_depth",
    "load_npy",
    "narrow",
    "npy_bytes",
    "read_manifest",
    "read_only",
    "regular_file",
    "remove_stale_temporaries",
    "replace_folder",
    "resolve_inside",
    "save_npy_shared",
    "write_durable",
    "write_file_atomic",
]

#: Deepest nesting of lists and objects accepted in a manifest or description
#: file. graspmatch's own files nest five levels; 64 leaves room for free-form
#: ``meta`` blocks and stays far below Python's recursion limit.
MAX_JSON_DEPTH = 64

#: A temporary folder of :func:`replace_folder` untouched for this long (seconds),
#: whose writing process is gone, is a leftover of a killed build.
STALE_TEMPORARY_S = 600.0

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


# --------------------------------------------------------------------------- arrays


def read_only(a, dtype=np.float64):
    """An own, C-contiguous, read-only copy of ``a``; None stays None.

    Parameters
    ----------
    a : array-like or None
    dtype : dtype
        The copy's dtype (default float64).

    Returns
    -------
    ndarray or None
        With ``flags.writeable`` False.
    """
    if a is None:
        return None
    a = np.array(a, dtype=dtype, order="C")
    a.setflags(write=False)
    return a


def narrow(arr: np.ndarray) -> np.ndarray:
    """The array in the smallest dtype that holds it exactly (float32, int8/16/32), else as is."""
    arr = np.asarray(arr)
    if arr.dtype == np.float64 and arr.size:
        small = arr.astype(np.float32)
        if np.array_equal(small.astype(np.float64), arr):
            return small
    elif np.issubdtype(arr.dtype, np.signedinteger) and arr.size:
        lo, hi = int(arr.min()), int(arr.max())
        for t in (np.int8, np.int16, np.int32):
            if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max:
                return arr.astype(t)
    return arr


def npy_bytes(arr) -> bytes:
    """The ``.npy`` file of ``arr`` (C order, no pickle), as bytes."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def load_npy(path: Path, where: str, error=FileFormatError, data: bytes | None = None
             ) -> np.ndarray:
    """Load a numeric ``.npy`` file without pickle.

    Parameters
    ----------
    path : Path
    where : str
        Where the file was named (file and JSON path), for the message.
    error : type
        The exception class to raise.
    data : bytes, optional
        The file's bytes, already read (and checked) by the caller: parsed instead of
        reading the file again.

    Raises
    ------
    error
        When the file is missing, unreadable without pickle, or not numeric.
    """
    if data is None and not path.is_file():
        raise error(f"{where}: array file {path} is missing")
    try:
        arr = np.load(path if data is None else io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise error(f"{where}: {path.name} is not a readable .npy file without pickle ({exc})") \
            from None
    if not isinstance(arr, np.ndarray) or np.iscomplexobj(arr) \
            or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise error(f"{where}: {path.name} holds dtype {getattr(arr, 'dtype', type(arr))}, "
                    "expected numbers")
    return arr


def save_npy_shared(folder: Path, stem: str, arr: np.ndarray) -> str:
    """Save ``arr`` as ``folder/<stem>.<hash>.npy`` unless that file exists; returns the name.

    The array is stored in the smallest dtype that holds it exactly
    (:func:`narrow`; readers convert back). The name holds the first 12 hex
    digits of the file's SHA-256, so equal arrays share one file and
    different arrays never overwrite each other.
    """
    data = npy_bytes(narrow(arr))
    name = f"{stem}.{hashlib.sha256(data).hexdigest()[:12]}.npy"
    path = folder / name
    if not (path.is_file() and path.read_bytes() == data):
        path.write_bytes(data)
    return name


# --------------------------------------------------------------------------- names


def check_id(value, where: str, error=FileFormatError) -> str:
    """Check an identifier usable as a file name: letters, digits, ``_.-``, at most 128.

    Parameters
    ----------
    value : object
    where : str
        What the identifier is, for the message.
    error : type
        The exception class to raise.

    Returns
    -------
    str
        ``value``, unchanged.
    """
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise error(f"{where}: expected an id of letters, digits, '_', '.', '-' (at most 128, "
                    f"not starting with a dot or dash), got {value!r}")
    return value


def resolve_inside(root: Path, name, where: str, error=FileFormatError) -> Path:
    """Resolve a file name from a manifest, refusing anything that leaves ``root``.

    Parameters
    ----------
    root : Path
        The folder the name is relative to.
    name : str
        A relative POSIX path such as ``"arrays/t0.points.npy"``.
    where : str
        Where the name was read (file and JSON path), for the message.
    error : type
        The exception class to raise.

    Returns
    -------
    Path
        ``root`` joined with the name's components (not resolved).

    Raises
    ------
    error
        On a non-string, an absolute path, a ``..`` component, a backslash, or
        a path that (through symlinks) resolves outside ``root``.
    """
    if not isinstance(name, str) or not name:
        raise error(f"{where}: expected a relative file name, got {name!r}")
    if name.startswith(("/", "~")) or "\\" in name or re.match(r"^[A-Za-z]:", name):
        raise error(f"{where}: file name {name!r} is absolute; names must be relative to {root}")
    parts = name.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise error(f"{where}: file name {name!r} has an empty, '.' or '..' component; "
                    f"names must stay inside {root}")
    path = root.joinpath(*parts)
    try:
        real = path.resolve(strict=False)
        real_root = root.resolve(strict=False)
    except (OSError, RuntimeError) as exc:  # symlink loops
        raise error(f"{where}: cannot resolve {name!r} ({exc})") from None
    if real != real_root and real_root not in real.parents:
        raise error(f"{where}: file name {name!r} resolves to {real}, outside {real_root} "
                    "(a symlink escaping the folder); copy the file inside instead")
    return path


def regular_file(path: Path, where: str, error=FileFormatError) -> Path:
    """Check that ``path`` is a regular file, not a symbolic link; returns it.

    Parameters
    ----------
    path : Path
    where : str
        Where the file was named (file and JSON path), for the message.
    error : type
        The exception class to raise.

    Raises
    ------
    error
        When ``path`` is a symbolic link, missing, or not a regular file.
    """
    path = Path(path)
    if path.is_symlink():
        raise error(f"{where}: {path} is a symbolic link; graspmatch reads only regular files "
                    "here, so copy the file in place of the link")
    if not path.exists():
        raise error(f"{where}: {path} is missing")
    if not path.is_file():
        raise error(f"{where}: {path} is not a regular file")
    return path


def json_depth(value) -> int:
    """How deeply lists and objects nest in a parsed JSON value (a scalar is 0); no recursion."""
    depth, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            v = list(v.values())
        elif not isinstance(v, list):
            continue
        depth = max(depth, d)
        stack.extend((x, d + 1) for x in v if isinstance(x, (dict, list)))
    return depth


def read_manifest(path, error=FileFormatError, what="manifest", allow_symlink=False):
    """Parse a JSON file that graspmatch reads as a manifest or description.

    Parameters
    ----------
    path : str or Path
    error : type
        The exception class to raise.
    what : str
        What the file is, for the messages ("manifest", "hand description").
    allow_symlink : bool
        Accept a symbolic link (for a file the user names directly, not one
        found inside a folder).

    Returns
    -------
    object
        The parsed JSON value (the caller checks its type).

    Raises
    ------
    error
        Naming the file: a symbolic link (unless allowed), a missing or unreadable file, text
        that is not UTF-8 JSON, or nesting deeper than :data:`MAX_JSON_DEPTH`.
    """
    path = Path(path)
    if path.is_symlink() and not allow_symlink:
        raise error(f"{path}: the {what} is a symbolic link; graspmatch reads a {what} only "
                    "as a regular file, so copy the file in place of the link")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read the {what} ({brief(str(exc), 120)})") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: "
                    f"{exc.msg}); expected a {what} as graspmatch writes it") from None
    except RecursionError:
        value = None
        deep = True
    else:
        deep = json_depth(value) > MAX_JSON_DEPTH
    if deep:
        raise error(f"{path}: the {what} nests lists and objects more than {MAX_JSON_DEPTH} "
                    "levels deep; expected the flat layout graspmatch writes")
    return value


# --------------------------------------------------------------------------- durable writes


def fsync_dir(path: Path) -> None:
    """Flush a folder's entries to disk (renames in it survive a crash); best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_durable(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it before returning."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_file_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it: never half-written.

    The temporary file is fsynced and renamed over ``path``; an error or a
    kill leaves ``path`` as it was.

    Returns
    -------
    Path
    """
    path = Path(path)
    parent = path.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(parent)
    return path


def _ours(is_ours, path: Path) -> bool:
    try:
        return bool(is_ours(path))
    except Exception:  # a check that cannot read the thing means it is not ours
        return False


def check_output_folder(path, is_ours, force=False, *, what="a folder graspmatch wrote",
                        fix="pass --force", error=InputError) -> Path:
    """Decide whether a writer may put a folder at ``path`` (replacing what is there).

    A new path, an empty folder, and a folder ``is_ours`` recognises may be
    replaced; any other folder only with ``force``. A path that is a symbolic
    link or not a folder is always refused.

    Parameters
    ----------
    path : str or Path
    is_ours : callable
        ``is_ours(path) -> bool`` for an existing, non-empty folder; an
        exception counts as False.
    force : bool
        Replace a folder that is not ours too.
    what : str
        What ``is_ours`` recognises, for the message ("a graspmatch template library").
    fix : str
        How to force it, for the message ("pass --force", "pass force=True").
    error : type
        The exception class to raise.

    Returns
    -------
    Path
        ``path``.
    """
    return _check_output(Path(path), True, is_ours, force, what, fix, error)


def check_output_file(path, is_ours, force=False, *, what="a file graspmatch wrote",
                      fix="pass --force", error=InputError) -> Path:
    """Decide whether a writer may write the file ``path`` (replacing what is there).

    A new path and a file ``is_ours`` recognises may be replaced; any other
    file only with ``force``. A symbolic link or a folder is always refused.

    Parameters
    ----------
    path : str or Path
    is_ours : callable
        ``is_ours(path) -> bool`` for an existing regular file; an exception
        counts as False.
    force : bool
    what, fix, error
        As for :func:`check_output_folder`.

    Returns
    -------
    Path
        ``path``.
    """
    return _check_output(Path(path), False, is_ours, force, what, fix, error)


def _check_output(path: Path, folder: bool, is_ours, force, what, fix, error) -> Path:
    """The rule of :func:`check_output_folder` (``folder``) and :func:`check_output_file`."""
    verb, thing = ("replace", "folder") if folder else ("overwrite", "file")
    if path.is_symlink():
        raise error(f"Refusing to {verb} {path}: it is a symbolic link; give the path of the "
                    f"{thing} itself, or pick another one")
    if not path.exists():
        return path
    if path.is_dir() != folder or not (folder or path.is_file()):
        kind = "a folder" if folder else "a regular file"
        raise error(f"Refusing to {verb} {path}: it exists and is not {kind}; pick another path")
    if force or (folder and not any(path.iterdir())) or _ours(is_ours, path):
        return path
    if folder:
        raise error(f"Refusing to replace {path}: the folder is not empty and is not {what}; "
                    f"pick another folder, or {fix} to replace its contents")
    raise error(f"Refusing to overwrite {path}: it is not {what}; pick another file, or {fix} "
                "to replace it")


def _temporary_pattern(name: str):
    # what replace_folder makes: .<name>.tmp-<pid>-<8 chars> and .<name>.old-<pid>-<8 chars>;
    # names without the pid are those of earlier graspmatch versions
    return re.compile(rf"^\.{re.escape(name)}\.(?:tmp|old)-(?:(\d+)-)?[a-z0-9_]{{8}}$")


def _process_running(pid: int) -> bool:
    if pid == os.getpid() or os.name != "posix":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: it exists; anything else: assume it does
        return True
    return True


def remove_stale_temporaries(target, max_age=STALE_TEMPORARY_S) -> list:
    """Remove leftovers of killed :func:`replace_folder` runs beside ``target``.

    A leftover is a folder (not a link) beside ``target`` named as
    :func:`replace_folder` names its temporaries (``.<name>.tmp-<pid>-<8
    chars>`` or ``.<name>.old-...``), unchanged for ``max_age`` seconds, whose
    writing process (the pid in its name, when there is one) is not running.
    Nothing else is touched.

    Returns
    -------
    list of Path
        The folders removed.
    """
    target = Path(target)
    parent = target.absolute().parent
    pattern = _temporary_pattern(target.name)
    removed = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    now = time.time()
    for p in entries:
        m = pattern.match(p.name)
        if m is None or p.is_symlink() or not p.is_dir():
            continue
        try:
            if now - p.stat().st_mtime < max_age:
                continue
        except OSError:
            continue
        if m.group(1) is not None and _process_running(int(m.group(1))):
            continue
        shutil.rmtree(p, ignore_errors=True)
        if not p.exists():
            removed.append(p)
    return removed


def replace_folder(target: Path, write) -> Path:
    """Fill a new folder with ``write`` and put it in place of ``target`` once complete.

    ``write(folder)`` fills a temporary folder beside ``target`` (mode 0755);
    that folder then takes ``target``'s place. An existing ``target`` is moved
    aside first and removed only once the new one is in place, so an error or
    a kill at any point leaves the old folder whole, and no temporary folder
    is left behind. Temporaries that killed runs left beside ``target`` are
    removed first (:func:`remove_stale_temporaries`).

    Parameters
    ----------
    target : Path
        A folder (it need not exist yet). What it holds is replaced: check
        that it may be (:func:`check_output_folder`) before calling.
    write : callable
        Called with the temporary folder's Path.

    Returns
    -------
    Path
        ``target``.
    """
    target = Path(target)
    parent = target.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    pid = os.getpid()
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{pid}-", dir=parent))
    try:
        os.chmod(tmp, 0o755)
        write(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    try:
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{pid}-", dir=parent))
            os.rmdir(old)
            os.rename(target, old)
        os.rename(tmp, target)
    except BaseException:
        if old is not None and old.exists() and not target.exists():
            os.rename(old, target)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return target

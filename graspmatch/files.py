"""File safety: names that stay inside their folder, pickle-free arrays, durable swaps.

Every file graspmatch reads names its companions (a library manifest its
``.npy`` arrays, a demonstration its observation's arrays, a hand description
its URDF); :func:`resolve_inside` keeps those names inside the folder of the
file that names them, and :func:`load_npy` reads arrays with
``allow_pickle=False``. Writers fsync what they write (:func:`write_durable`)
and replace a folder only once its successor is complete
(:func:`replace_folder`). :func:`read_only` gives the immutable arrays the
frozen dataclasses hold.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError

__all__ = [
    "check_id",
    "fsync_dir",
    "load_npy",
    "narrow",
    "npy_bytes",
    "read_only",
    "replace_folder",
    "resolve_inside",
    "save_npy_shared",
    "write_durable",
]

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


def load_npy(path: Path, where: str, error=FileFormatError) -> np.ndarray:
    """Load a numeric ``.npy`` file without pickle.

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
        When the file is missing, unreadable without pickle, or not numeric.
    """
    if not path.is_file():
        raise error(f"{where}: array file {path} is missing")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise error(f"{where}: {path.name} is not a readable .npy file without pickle ({exc})") \
            from None
    if not isinstance(arr, np.ndarray) or not (np.issubdtype(arr.dtype, np.number)
                                               or arr.dtype == np.bool_):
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


def replace_folder(target: Path, write) -> Path:
    """Fill a new folder with ``write`` and put it in place of ``target`` once complete.

    ``write(folder)`` fills a temporary folder beside ``target`` (mode 0755);
    that folder then takes ``target``'s place. An existing ``target`` is moved
    aside first and removed only once the new one is in place, so an error or
    a kill at any point leaves the old folder whole, and no temporary folder
    is left behind.

    Parameters
    ----------
    target : Path
        A folder (it need not exist yet). What it holds is replaced: check
        that it may be before calling.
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
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=parent))
    try:
        os.chmod(tmp, 0o755)
        write(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    try:
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=parent))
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

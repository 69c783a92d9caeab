"""Reading point files: .xyz/.txt, .ply, .pcd, .npy.

Columns of text and .npy files: 3 (x y z), 6 (x y z nx ny nz) or 7
(x y z qw qx qy qz, Nuklei's SE(3) points). .ply and .pcd are read with
Open3D (positions, and normals where the file has them); mesh .ply/.stl/.obj
files are read by :meth:`SurfaceDistribution.from_mesh`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError

POINT_FORMATS = (".xyz", ".txt", ".ply", ".pcd", ".npy")

#: metres per unit, for the ``units=`` options
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def unit_scale(units: str) -> float:
    """Metres per unit of a units name ("m", "cm", "mm")."""
    try:
        return UNITS[units]
    except KeyError:
        raise FileFormatError(f"Unknown units {units!r}; use one of {sorted(UNITS)}") from None


@dataclass(frozen=True)
class PointFile:
    """The raw contents of a point file, in the file's own units."""

    positions: np.ndarray  # (N, 3)
    normals: np.ndarray | None  # (N, 3) or None
    quaternions: np.ndarray | None  # (N, 4) wxyz or None
    viewpoint: np.ndarray | None  # (3,) sensor origin, where the file records one


def _from_columns(arr: np.ndarray, path: Path) -> PointFile:
    if arr.ndim == 1 and arr.size in (3, 6, 7):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] not in (3, 4, 6, 7):
        raise FileFormatError(f"{path}: expected 3 (x y z), 6 (x y z nx ny nz) or 7 "
                              f"(x y z qw qx qy qz) columns, got shape {arr.shape}")
    if arr.shape[1] == 4:  # x y z + one scalar (intensity, rgb): positions only
        arr = arr[:, :3]
    pos = arr[:, :3]
    normals = arr[:, 3:6] if arr.shape[1] == 6 else None
    quats = arr[:, 3:7] if arr.shape[1] == 7 else None
    return PointFile(np.ascontiguousarray(pos), normals, quats, None)


def _pcd_viewpoint(path: Path):
    try:
        with open(path, "rb") as f:
            for _ in range(20):
                line = f.readline().decode("ascii", "replace")
                if line.upper().startswith("VIEWPOINT"):
                    return np.array([float(v) for v in line.split()[1:4]])
                if line.upper().startswith("DATA"):
                    break
    except OSError:
        return None
    return None


def read_npz(path) -> dict:
    """Every array of an .npz file (no pickles), or FileFormatError saying why not."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise FileFormatError(f"{path}: not a readable .npz without pickle ({exc})") from None


def write_npz(path, arrays: dict, compressed: bool = False) -> Path:
    """Write arrays to an .npz file through a temporary file: never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    (np.savez_compressed if compressed else np.savez)(tmp, **arrays)
    tmp.replace(path)
    return path


def read_json(path):
    """Parse a JSON file; FileFormatError names the file when it cannot be read or parsed."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{path}: not valid JSON ({exc})") from None


def read_points(path) -> PointFile:
    """Read a point file. Raises FileFormatError on an unknown or unreadable file."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    ext = path.suffix.lower()
    if ext in (".xyz", ".txt"):
        try:
            arr = np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2)
        except (ValueError, OSError) as exc:
            raise FileFormatError(f"{path}: not a whitespace-separated table of numbers ({exc})") from None
        return _from_columns(arr, path)
    if ext == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise FileFormatError(f"{path}: unreadable .npy file ({exc})") from None
        if not np.issubdtype(arr.dtype, np.number):
            raise FileFormatError(f"{path}: expected a numeric array, got dtype {arr.dtype}")
        return _from_columns(np.asarray(arr, dtype=np.float64), path)
    if ext in (".ply", ".pcd"):
        import open3d as o3d

        pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False,
                                      remove_infinite_points=False)
        pos = np.asarray(pcd.points, dtype=np.float64)
        if pos.shape[0] == 0:
            raise FileFormatError(f"{path}: Open3D read no points (unreadable or empty file)")
        normals = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        vp = _pcd_viewpoint(path) if ext == ".pcd" else None
        return PointFile(pos.copy(), None if normals is None else normals.copy(), None, vp)
    raise FileFormatError(f"{path}: unknown point format {ext!r}; use one of {', '.join(POINT_FORMATS)}")

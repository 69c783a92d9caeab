"""Grasp demonstrations: what a template is made from, and how to get some without a robot.

A :class:`Demonstration` is one demonstrated grasp: an observation of the
object (a triangle mesh or a point cloud, with part labels), the wrist pose
``T_obj_wrist`` in the observation's frame, the hand, the grasp type, the
finger joints at the grasp and, optionally, tactile and kinesthetic readings.
Demonstrations are stored as JSON files (arrays inline, or as ``.npy`` files
beside the JSON; never pickle), documented in ``docs/library.md``, so a lab can
record its own.

:func:`heuristic_demonstrations` makes demonstrations without a robot, with
the geometric heuristic of Dimou et al. (2022): put the part's reference point
(the object's centre of mass for a body, the part's own centroid otherwise)
midway between the preshape's two opposition pads, align one of the part's
canonical axes (its oriented box's axes) with the opposition axis, sample the
spin about that axis, and keep what the simulated judge
(:class:`graspmatch.sim.judge.GraspJudge`) accepts.

Frames: ``obj`` is the observation's frame (for a catalogue object, its object
frame: z up, origin at the centre of the bottom face); ``wrist`` is the hand's
wrist frame (+z approach, +x closing). Lengths in metres, angles in radians.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from graspmatch.exceptions import FileFormatError, InputError

__all__ = [
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "Demonstration",
    "HeuristicConfig",
    "HeuristicResult",
    "Observation",
    "heuristic_demonstrations",
    "load_demonstrations",
    "object_view_pose",
    "sensor_observation",
]

DEMO_FORMAT = "graspmatch-demonstration"
DEMO_VERSION = 1
OBSERVATION_KINDS = ("mesh", "cloud")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")
_INLINE_LIMIT = 64  # arrays with more elements go to a .npy file beside the JSON


# --------------------------------------------------------------------------- file helpers


def check_id(value, where: str, error=FileFormatError) -> str:
    """Check an identifier usable as a file name: letters, digits, ``_.-``, at most 128."""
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


def load_npy(path: Path, where: str, error=FileFormatError) -> np.ndarray:
    """Load a numeric ``.npy`` file without pickle."""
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


def save_npy_shared(folder: Path, stem: str, arr: np.ndarray) -> str:
    """Save ``arr`` as ``folder/<stem>.<hash>.npy`` unless that file exists; returns the name.

    The array is stored in the smallest dtype that holds it exactly
    (:func:`narrow`; readers convert back). The name holds the first 12 hex
    digits of the file's SHA-256, so equal arrays share one file and
    different arrays never overwrite each other.
    """
    import hashlib
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(narrow(arr)), allow_pickle=False)
    data = buf.getvalue()
    name = f"{stem}.{hashlib.sha256(data).hexdigest()[:12]}.npy"
    path = folder / name
    if not (path.is_file() and path.read_bytes() == data):
        path.write_bytes(data)
    return name


def _array(value, root: Path | None, where: str, dtype=np.float64, allow_none=True):
    """An array given inline (nested lists) or as the name of a .npy file beside the JSON."""
    if value is None:
        if allow_none:
            return None
        raise FileFormatError(f"{where}: expected an array, got null")
    if isinstance(value, str):
        if root is None:
            raise FileFormatError(f"{where}: a file name needs the JSON's folder")
        arr = load_npy(resolve_inside(root, value, where), where)
    else:
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"{where}: not an array ({exc})") from None
        if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.size == 0):
            raise FileFormatError(f"{where}: expected a (nested) list of numbers, "
                                  f"got {value!r:.80}")
    try:
        return np.asarray(arr, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{where}: cannot convert to {np.dtype(dtype).name} "
                              f"({exc})") from None


def _transform(value, where: str) -> np.ndarray:
    from graspmatch.poses import as_transform

    T = _array(value, None, where, allow_none=False)
    try:
        return as_transform(T, where)
    except InputError as exc:
        raise FileFormatError(str(exc)) from None


def _jsonable(a: np.ndarray):
    return np.asarray(a).tolist()


# --------------------------------------------------------------------------- observation


def _readonly(a, dtype):
    if a is None:
        return None
    a = np.array(a, dtype=dtype, order="C")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Observation:
    """What was seen of the object during a demonstration, in its own frame ``obj``.

    Build one with :meth:`from_mesh`, :meth:`from_cloud` or :meth:`from_catalogue`.

    Attributes
    ----------
    kind : {"mesh", "cloud"}
    points : ndarray, shape (N, 3)
        Mesh vertices or cloud points, metres, frame ``obj``.
    faces : ndarray of int64, shape (F, 3) or None
        Triangles of a mesh.
    normals : ndarray, shape (N, 3) or None
        Cloud normals, if measured (estimated otherwise).
    labels : ndarray of int64, shape (F,) or (N,), or None
        Part index per face (mesh) or per point (cloud) into ``part_names``;
        -1 for unlabelled.
    part_names : tuple of str
    object_name : str
    viewpoint : ndarray, shape (3,) or None
        Sensor origin in frame ``obj`` (orients estimated cloud normals).
    catalogue : bool
        True when the mesh is the simulated catalogue object ``object_name``
        (:func:`graspmatch.sim.objects.make_object`); saved by name only.
    """

    kind: str
    points: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    labels: np.ndarray | None = None
    part_names: tuple = ()
    object_name: str = ""
    viewpoint: np.ndarray | None = None
    catalogue: bool = False

    def __post_init__(self):
        if self.kind not in OBSERVATION_KINDS:
            raise InputError(f"Expected an observation kind among {OBSERVATION_KINDS}, "
                             f"got {self.kind!r}")
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise InputError(f"Expected observation points with shape (N, 3), N > 0, got {p.shape}")
        object.__setattr__(self, "points", _readonly(p, np.float64))
        n_items = len(p)
        if self.kind == "mesh":
            if self.faces is None:
                raise InputError("A mesh observation needs faces (F, 3)")
            f = np.asarray(self.faces)
            if (f.ndim != 2 or f.shape[1] != 3 or len(f) == 0
                    or not np.issubdtype(f.dtype, np.integer)):
                raise InputError(f"Expected integer faces with shape (F, 3), "
                                 f"got {f.shape} {f.dtype}")
            if f.min() < 0 or f.max() >= len(p):
                raise InputError(f"Face indices must lie in [0, {len(p)}), "
                                 f"got [{f.min()}, {f.max()}]")
            object.__setattr__(self, "faces", _readonly(f, np.int64))
            n_items = len(f)
            if self.normals is not None:
                raise InputError("A mesh observation takes its normals from its faces; "
                                 "pass normals=None")
        else:
            if self.faces is not None:
                raise InputError("A cloud observation has no faces; use kind='mesh'")
            if self.normals is not None:
                nrm = np.asarray(self.normals, dtype=np.float64)
                if nrm.shape != p.shape:
                    raise InputError(f"Expected cloud normals with shape {p.shape}, "
                                     f"got {nrm.shape}")
                object.__setattr__(self, "normals", _readonly(nrm, np.float64))
        names = tuple(str(n) for n in self.part_names)
        object.__setattr__(self, "part_names", names)
        if self.labels is not None:
            lab = np.asarray(self.labels)
            if lab.shape != (n_items,) or not np.issubdtype(lab.dtype, np.integer):
                what = "face" if self.kind == "mesh" else "point"
                raise InputError(f"Expected one integer part label per {what}, shape ({n_items},), "
                                 f"got {lab.shape} {lab.dtype}")
            if len(lab) and (lab.min() < -1 or lab.max() >= len(names)):
                raise InputError(f"Part labels must lie in [-1, {len(names)}) (indices into "
                                 f"part_names {names}), got [{lab.min()}, {lab.max()}]")
            object.__setattr__(self, "labels", _readonly(lab, np.int64))
        if self.viewpoint is not None:
            v = np.asarray(self.viewpoint, dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"Expected a viewpoint (3,) in metres, got {v.shape}")
            object.__setattr__(self, "viewpoint", _readonly(v, np.float64))

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_mesh(cls, mesh, face_parts=None, part_names=(), object_name="") -> "Observation":
        """From a ``trimesh.Trimesh`` (metres) with optional part labels per face."""
        return cls("mesh", np.asarray(mesh.vertices), np.asarray(mesh.faces), None, face_parts,
                   tuple(part_names), object_name)

    @classmethod
    def from_cloud(cls, points, normals=None, labels=None, part_names=(), object_name="",
                   viewpoint=None) -> "Observation":
        """From a point cloud (N, 3), metres; rows with NaN or inf are dropped."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"Expected cloud points with shape (N, 3), got {p.shape}")
        keep = np.isfinite(p).all(1)
        if normals is not None:
            normals = np.asarray(normals, dtype=np.float64)
            if normals.shape != p.shape:
                raise InputError(f"Expected cloud normals with shape {p.shape}, "
                                 f"got {normals.shape}")
            keep &= np.isfinite(normals).all(1)
            normals = normals[keep]
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != (len(p),):
                raise InputError(f"Expected one part label per point, shape ({len(p)},), "
                                 f"got {labels.shape}")
            labels = labels[keep]
        return cls("cloud", p[keep], None, normals, labels, tuple(part_names), object_name,
                   viewpoint)

    @classmethod
    def from_sim_object(cls, obj, catalogue=True) -> "Observation":
        """The mesh of a simulated object (:class:`graspmatch.sim.objects.SimObject`)."""
        return cls("mesh", np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces), None,
                   np.asarray(obj.face_parts), tuple(obj.part_names), obj.name,
                   catalogue=catalogue)

    @classmethod
    def from_catalogue(cls, name: str) -> "Observation":
        """The mesh of the catalogue object ``name`` (see ``sim.objects.list_objects``)."""
        from graspmatch.sim.objects import make_object

        return cls.from_sim_object(make_object(name), catalogue=True)

    # ------------------------------------------------------------------ queries
    def __len__(self):
        return len(self.points)

    def part_index(self, part: str) -> int:
        """Index of a part name in :attr:`part_names`."""
        if part not in self.part_names:
            raise InputError(f"Expected a part of the observation, one of {self.part_names}, "
                             f"got {part!r}")
        return self.part_names.index(part)

    def trimesh(self):
        """The mesh as a ``trimesh.Trimesh`` (mesh observations only)."""
        import trimesh

        if self.kind != "mesh":
            raise InputError("A cloud observation has no mesh")
        return trimesh.Trimesh(self.points.copy(), self.faces.copy(), process=False)

    def surface(self, n_points=4000, seed=0, kind="s2p", normal_neighbours=20):
        """The observation as a surface distribution, with a part label per point.

        A mesh is sampled evenly (``n_points``, seeded; face normals); a cloud
        is used as it is, its normals estimated (Open3D, oriented towards the
        viewpoint) where it has none.

        Returns
        -------
        surface : SurfaceDistribution
            Frame ``obj``, metres.
        point_labels : ndarray of int64, shape (len(surface),)
            Part index per point, -1 where unknown.
        """
        import trimesh

        from graspmatch.core.surface import SurfaceDistribution, estimate_normals

        if self.kind == "mesh":
            mesh = self.trimesh()
            pts, face = trimesh.sample.sample_surface_even(mesh, int(n_points), seed=seed)
            if len(pts) < int(n_points) // 2:  # even sampling rejects near points; top up
                extra, f2 = trimesh.sample.sample_surface(mesh, int(n_points) - len(pts), seed=seed)
                pts = np.vstack([pts, extra])
                face = np.concatenate([face, f2])
            normals = mesh.face_normals[face]
            labels = (self.labels[face] if self.labels is not None
                      else np.full(len(pts), -1, dtype=np.int64))
        else:
            pts = self.points
            labels = (self.labels if self.labels is not None
                      else np.full(len(pts), -1, dtype=np.int64))
            normals = self.normals
            if normals is None:
                vp = self.viewpoint if self.viewpoint is not None else pts.mean(0) + [0, 0, 1.0]
                _, normals = estimate_normals(pts, vp, normal_neighbours)
            good = np.isfinite(normals).all(1) & (np.linalg.norm(normals, axis=1) > 1e-12)
            pts, normals, labels = pts[good], normals[good], labels[good]
        return SurfaceDistribution(pts, normals, kind=kind), np.asarray(labels, dtype=np.int64)

    # ---------------------------------------------------------------------- I/O
    def to_json(self, folder: Path | None, stem: str | None = None,
                inline_limit=_INLINE_LIMIT) -> dict:
        """A JSON-ready dict; large arrays are written to ``folder`` as .npy files.

        The files are named ``<stem>.<array>.<hash>.npy`` (``stem`` defaults
        to ``obs-<object>``), the hash of their contents, so demonstrations
        of one observation saved in one folder share its files.
        """
        stem = stem or f"obs-{self.object_name or self.kind}"
        d = {"kind": self.kind, "object": self.object_name}
        if self.catalogue:
            d["catalogue"] = True
            return d

        def put(name, arr, dtype):
            if arr is None:
                return None
            arr = np.asarray(arr, dtype=dtype)
            if folder is None or arr.size <= inline_limit:
                return _jsonable(arr)
            return save_npy_shared(folder, f"{stem}.{name}", arr)

        d["part_names"] = list(self.part_names)
        d["points"] = put("points", self.points, np.float64)
        if self.faces is not None:
            d["faces"] = put("faces", self.faces, np.int64)
        if self.normals is not None:
            d["normals"] = put("normals", self.normals, np.float64)
        if self.labels is not None:
            d["labels"] = put("labels", self.labels, np.int64)
        if self.viewpoint is not None:
            d["viewpoint"] = _jsonable(self.viewpoint)
        return d

    @classmethod
    def from_json(cls, d, root: Path | None, where: str, scale=1.0) -> "Observation":
        """Read the dict written by :meth:`to_json` (see docs/library.md)."""
        if not isinstance(d, dict):
            raise FileFormatError(f"{where}: expected an object, got {type(d).__name__}")
        kind = d.get("kind")
        if kind not in OBSERVATION_KINDS:
            raise FileFormatError(f"{where}.kind: expected one of {OBSERVATION_KINDS}, "
                                  f"got {kind!r}")
        name = d.get("object", "")
        if not isinstance(name, str):
            raise FileFormatError(f"{where}.object: expected a string, got {name!r}")
        if d.get("catalogue"):
            if kind != "mesh":
                raise FileFormatError(f"{where}: catalogue objects are meshes; use kind 'mesh'")
            try:
                return cls.from_catalogue(name)
            except InputError as exc:
                raise FileFormatError(f"{where}.object: {exc}") from None
        names = d.get("part_names", [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise FileFormatError(f"{where}.part_names: expected a list of strings, got {names!r}")
        if kind == "mesh" and isinstance(d.get("file"), str):
            import trimesh

            path = resolve_inside(root, d["file"], f"{where}.file")
            if not path.is_file():
                raise FileFormatError(f"{where}.file: {path} is missing")
            try:
                mesh = trimesh.load(path, force="mesh")
            except Exception as exc:  # trimesh raises many kinds
                raise FileFormatError(f"{where}.file: cannot read {path.name} ({exc})") from None
            points, faces = np.asarray(mesh.vertices) * scale, np.asarray(mesh.faces)
        else:
            points = _array(d.get("points"), root, f"{where}.points", allow_none=False) * scale
            faces = _array(d.get("faces"), root, f"{where}.faces", np.int64)
        normals = _array(d.get("normals"), root, f"{where}.normals")
        labels = _array(d.get("labels"), root, f"{where}.labels", np.int64)
        vp = _array(d.get("viewpoint"), root, f"{where}.viewpoint")
        try:
            return cls(kind, points, faces, normals, labels, tuple(names), name,
                       None if vp is None else vp * scale)
        except InputError as exc:
            raise FileFormatError(f"{where}: {exc}") from None


# --------------------------------------------------------------------------- demonstration


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstrated grasp.

    Attributes
    ----------
    id : str
        Letters, digits, ``_.-`` (it names files).
    observation : Observation
        The object as seen, frame ``obj``.
    T_obj_wrist : ndarray, shape (4, 4)
        Wrist pose at the grasp, in the observation's frame, metres.
    hand : str
        A hand name (``"franka"``, ``"allegro"``) or description path, see
        :func:`graspmatch.robots.hands.load_hand`.
    grasp_type : str
        One of the hand's grasp types.
    q_grasp : ndarray, shape (n,)
        Finger joints at the grasp, in the hand's ``joint_names`` order.
    part : str or None
        The grasped part (a name in ``observation.part_names``); None to infer
        it from the labels nearest the contacts.
    T_world_obj : ndarray, shape (4, 4) or None
        Pose of the observation frame in the world, if known: the retreat
        lifts along world +z (object +z without it).
    tactile : ndarray or None
        Tactile readings, any shape (the source's: 3 pads x 13 x 6 taxels).
    kinesthetic : ndarray or None
        Kinesthetic readings, any shape (the source's: 7 joint values).
    meta : Mapping
        Free JSON-able facts (judge verdict, heuristic settings, ...).
    """

    id: str
    observation: Observation
    T_obj_wrist: np.ndarray
    hand: str
    grasp_type: str
    q_grasp: np.ndarray
    part: str | None = None
    T_world_obj: np.ndarray | None = None
    tactile: np.ndarray | None = None
    kinesthetic: np.ndarray | None = None
    meta: Mapping = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        from graspmatch.poses import as_transform

        check_id(self.id, "Demonstration.id", InputError)
        if not isinstance(self.observation, Observation):
            raise InputError(f"Expected an Observation, got {type(self.observation).__name__}")
        object.__setattr__(self, "T_obj_wrist",
                           _readonly(as_transform(self.T_obj_wrist, "T_obj_wrist"), np.float64))
        if self.T_world_obj is not None:
            object.__setattr__(self, "T_world_obj",
                               _readonly(as_transform(self.T_world_obj, "T_world_obj"), np.float64))
        q = np.asarray(self.q_grasp, dtype=np.float64)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise InputError(f"Expected q_grasp as a finite vector (n,), got shape {q.shape}")
        object.__setattr__(self, "q_grasp", _readonly(q, np.float64))
        if not isinstance(self.hand, str) or not self.hand:
            raise InputError(f"Expected a hand name, got {self.hand!r}")
        if not isinstance(self.grasp_type, str) or not self.grasp_type:
            raise InputError(f"Expected a grasp type name, got {self.grasp_type!r}")
        if self.part is not None:
            self.observation.part_index(self.part)
        for name in ("tactile", "kinesthetic"):
            v = getattr(self, name)
            if v is not None:
                a = np.asarray(v, dtype=np.float64)
                if not np.all(np.isfinite(a)):
                    raise InputError(f"{name} readings hold NaN or inf")
                object.__setattr__(self, name, _readonly(a, np.float64))
        object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))

    def __repr__(self):
        what = self.observation.object_name or self.observation.kind
        return (f"Demonstration({self.id!r}, {what}"
                f", part={self.part!r}, hand={self.hand!r}, grasp_type={self.grasp_type!r})")

    # ---------------------------------------------------------------------- I/O
    def to_json(self, folder: Path | None = None, inline_limit=_INLINE_LIMIT) -> dict:
        """The JSON dict of the file format (docs/library.md); big arrays go to ``folder``."""
        def put(name, arr):
            if arr is None:
                return None
            if folder is None or arr.size <= inline_limit:
                return _jsonable(arr)
            return save_npy_shared(folder, f"{self.id}.{name}", arr)

        d = {
            "format": DEMO_FORMAT,
            "version": DEMO_VERSION,
            "units": "m",
            "id": self.id,
            "hand": self.hand,
            "grasp_type": self.grasp_type,
            "part": self.part,
            "T_obj_wrist": _jsonable(self.T_obj_wrist),
            "q_grasp": _jsonable(self.q_grasp),
            "T_world_obj": None if self.T_world_obj is None else _jsonable(self.T_world_obj),
            "tactile": put("tactile", self.tactile),
            "kinesthetic": put("kinesthetic", self.kinesthetic),
            "observation": self.observation.to_json(folder, None, inline_limit),
            "meta": dict(self.meta),
        }
        return d

    def save(self, path, inline_limit=_INLINE_LIMIT) -> Path:
        """Write ``path`` (JSON), and ``<id>.<array>.npy`` beside it for big arrays."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.to_json(path.parent, inline_limit)
        path.write_text(json.dumps(d, indent=1) + "\n")
        return path

    @classmethod
    def from_json(cls, d, root: Path | None = None, where="demonstration") -> "Demonstration":
        """Read a dict of the file format; ``root`` is where named .npy files lie."""
        if not isinstance(d, dict):
            raise FileFormatError(f"{where}: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != DEMO_FORMAT:
            raise FileFormatError(f"{where}.format: expected {DEMO_FORMAT!r}, "
                                  f"got {d.get('format')!r}")
        if d.get("version") != DEMO_VERSION:
            raise FileFormatError(f"{where}.version: expected {DEMO_VERSION}, got "
                                  f"{d.get('version')!r}; this graspmatch reads version "
                                  f"{DEMO_VERSION}")
        from graspmatch.pointio import unit_scale

        units = d.get("units", "m")
        try:
            scale = unit_scale(units)
        except FileFormatError as exc:
            raise FileFormatError(f"{where}.units: {exc}") from None
        for key in ("id", "hand", "grasp_type", "T_obj_wrist", "q_grasp", "observation"):
            if key not in d:
                raise FileFormatError(f"{where}: missing key {key!r}")
        for key in ("id", "hand", "grasp_type"):
            if not isinstance(d[key], str):
                raise FileFormatError(f"{where}.{key}: expected a string, got {d[key]!r}")
        check_id(d["id"], f"{where}.id")
        T = _transform(d["T_obj_wrist"], f"{where}.T_obj_wrist").copy()
        T[:3, 3] *= scale
        T_wo = d.get("T_world_obj")
        if T_wo is not None:
            T_wo = _transform(T_wo, f"{where}.T_world_obj").copy()
            T_wo[:3, 3] *= scale
        q = _array(d["q_grasp"], root, f"{where}.q_grasp", allow_none=False)
        obs = Observation.from_json(d["observation"], root, f"{where}.observation", scale)
        part = d.get("part")
        if part is not None and (not isinstance(part, str) or part not in obs.part_names):
            raise FileFormatError(f"{where}.part: expected null or one of {obs.part_names}, "
                                  f"got {part!r}")
        meta = d.get("meta", {})
        if not isinstance(meta, dict):
            raise FileFormatError(f"{where}.meta: expected an object, got {type(meta).__name__}")
        try:
            return cls(d["id"], obs, T, d["hand"], d["grasp_type"], q, part, T_wo,
                       _array(d.get("tactile"), root, f"{where}.tactile"),
                       _array(d.get("kinesthetic"), root, f"{where}.kinesthetic"), meta)
        except InputError as exc:
            raise FileFormatError(f"{where}: {exc}") from None

    @classmethod
    def load(cls, path) -> "Demonstration":
        """Read a demonstration JSON file (docs/library.md)."""
        from graspmatch.pointio import read_json

        path = Path(path)
        return cls.from_json(read_json(path), path.parent, path.name)


def load_demonstrations(paths) -> list:
    """Demonstrations from JSON files and folders of them (``*.json``, sorted by name)."""
    files = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files.extend(sorted(q for q in p.glob("*.json") if q.is_file()))
        elif p.is_file():
            files.append(p)
        else:
            raise FileFormatError(f"{p}: no such demonstration file or folder")
    if not files:
        raise FileFormatError(f"No demonstration files (*.json) in {[str(p) for p in paths]}")
    return [Demonstration.load(f) for f in files]


# --------------------------------------------------------------------------- simulated views


def object_view_pose(scene, object_index=0, azimuth_deg=45.0, elevation_deg=40.0, distance=0.7):
    """A camera pose looking at an object from a direction fixed in the object's frame.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    object_index : int
    azimuth_deg : float
        Direction of the camera from the object about the object's z axis,
        degrees from its +x axis (45: the catalogue's handles, on +x, are seen
        from the side, with the front of the object).
    elevation_deg : float
        Angle of the line of sight below the horizontal, degrees.
    distance : float
        From the camera to the centre of the object's bounding box, metres.

    Returns
    -------
    T_world_camera : ndarray, shape (4, 4)
        OpenCV camera frame (:func:`graspmatch.sim.sensor.look_at`).
    """
    from graspmatch.sim.sensor import look_at

    T_world_obj = np.asarray(scene.T_world_obj[object_index], dtype=np.float64)
    centre = scene.object_mesh_world(object_index).bounds.mean(axis=0)
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    d_obj = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return look_at(centre + distance * (T_world_obj[:3, :3] @ d_obj), centre)


def sensor_observation(scene, object_index=0, T_world_camera=None, seed=0, camera=None):
    """What a simulated depth camera sees of one object, as a cloud observation in its frame.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    object_index : int
    T_world_camera : array-like, shape (4, 4), optional
        Default :func:`object_view_pose`.
    seed : int
        Seed of the sensor noise.
    camera : graspmatch.sim.sensor.DepthCamera, optional
        Default a 640 x 480 Kinect-like camera.

    Returns
    -------
    Observation
        The object's returns (no table, no other object) in the object frame,
        metres, with ground-truth part labels and the camera centre as viewpoint.
    """
    from graspmatch.poses import invert, transform_points
    from graspmatch.sim.sensor import DepthCamera

    camera = camera if camera is not None else DepthCamera()
    if T_world_camera is None:
        T_world_camera = object_view_pose(scene, object_index)
    view = camera.capture(scene, T_world_camera, seed=seed)
    points, objects, parts = view.cloud()
    mine = objects == int(object_index)
    if not np.any(mine):
        raise InputError(f"The camera sees no point of object {object_index}; move the camera")
    T_obj_world = invert(scene.T_world_obj[object_index])
    obj = scene.objects[object_index]
    # float32 precision (0.1 micrometre here): far below the sensor's noise, and saved exactly
    points_obj = transform_points(T_obj_world, points[mine]).astype(np.float32).astype(np.float64)
    eye_obj = transform_points(T_obj_world, np.asarray(T_world_camera)[None, :3, 3])[0]
    return Observation.from_cloud(points_obj, None, parts[mine], obj.part_names, obj.name, eye_obj)


# --------------------------------------------------------------------------- the heuristic


@dataclass(frozen=True)
class HeuristicConfig:
    """Settings of :func:`heuristic_demonstrations`.

    Attributes
    ----------
    judge : graspmatch.sim.judge.JudgeConfig, optional
        Settings of the judge. Default ``JudgeConfig()`` with its sweep cut to
        its own ``mu``: the heuristic needs only the verdict at ``mu``, and
        every mu of a sweep costs one 6-D hull, most of a judged success's time.
    n_spin : int
        Spins sampled about the opposition axis per centre, axis and sign (8:
        every 45 degrees). Spin 0 approaches as straight down as the axis
        allows, so the grid holds the top-down and the side approaches.
    spin_jitter : float
        Each part's spin grid is turned by a seeded uniform angle in
        [-spin_jitter, spin_jitter] radians (0.1).
    box_method : {"tight", "pca"}
        How the part's oriented box, whose axes are the canonical axes, is
        fitted (:meth:`graspmatch.obb.OrientedBox.from_points`; "tight", the
        minimum-volume box, finds a cylinder's axis exactly).
    through_part : bool
        Besides the reference point itself, also try the middle of the part's
        material met by rays from the reference point along each canonical
        axis, with that axis as the opposition axis (True). The centroid of a
        hollow or curved part (a rim, a loop handle) lies in air, where the
        source's rule alone finds nothing to hold.
    opening_margin : float
        The material between the pads along the opposition axis must be
        thinner than the preshape opening minus twice this (metres; 5 mm).
    max_approach_up : float
        Largest upward (world +z) component of the approach direction: the
        hand comes from above or from the side, never from under the table
        (0.1, about 6 degrees above horizontal).
    surface_points : int
        Points sampled on the part to fit its oriented box (3000).
    depths : tuple of float
        The centre is also tried this much beyond the pads' midpoint along the
        approach (metres; 0 and 10 mm): the Franka hand's pads sit 37 mm in
        front of its palm, about the radius of a mug, so a mug centred between
        them touches the palm.
    """

    judge: object = None
    n_spin: int = 8
    spin_jitter: float = 0.1
    box_method: str = "tight"
    through_part: bool = True
    opening_margin: float = 0.005
    max_approach_up: float = 0.1
    surface_points: int = 3000
    depths: tuple = (0.0, 0.01)


@dataclass(frozen=True)
class HeuristicResult:
    """Judge-accepted demonstrations and what happened to every candidate.

    Attributes
    ----------
    demonstrations : tuple of Demonstration
        Accepted grasps, in candidate order.
    n_candidates : int
        Candidate wrist poses generated.
    n_from_below : int
        Dropped before judging: the approach came from below.
    n_judged : int
    reasons : dict
        Judge verdicts by reason (the text before any colon), e.g.
        ``{"ok": 12, "preshape collides": 80}``.
    """

    demonstrations: tuple
    n_candidates: int = 0
    n_from_below: int = 0
    n_judged: int = 0
    reasons: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.demonstrations)

    @property
    def n_accepted(self) -> int:
        return len(self.demonstrations)


def _spin(axis, angle) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _downward_spin(approach, axis) -> float:
    """Spin (radians) about ``axis`` turning ``approach`` closest to straight down (-z)."""
    down = np.array([0.0, 0.0, -1.0])
    d = down - (down @ axis) * axis
    if np.linalg.norm(d) < 1e-6:  # a vertical axis: start from an approach along -x
        d = np.array([-1.0, 0.0, 0.0]) - axis[0] * axis
    d /= np.linalg.norm(d)
    return float(math.atan2(np.cross(approach, d) @ axis, approach @ d))


def _ray_hits(mesh, origin, direction):
    """(distances, face ids) of all hits of a ray with a mesh, sorted by distance.

    Moller-Trumbore on every face at once (the objects have a few thousand).
    """
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    pv = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ direction) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    idx = np.flatnonzero(hit)
    order = np.argsort(t[idx], kind="stable")
    return t[idx][order], idx[order]


def _centres(obj, part, axes, reference, opening, config):
    """Candidate (centre (3,), opposition axis index, how) of one part, object frame."""
    out = [(reference, k, "reference") for k in range(3)]
    if not config.through_part:
        return out
    mesh = obj.mesh
    normals = mesh.face_normals
    part_id = obj.part_index(part)
    for k in range(3):
        for s in (1.0, -1.0):
            d = s * axes[:, k]
            dist, tri = _ray_hits(mesh, reference, d)
            keep = dist > 1e-6
            dist, tri = dist[keep], tri[keep]
            if len(dist) < 2 or normals[tri[0]] @ d >= 0:  # starts inside, or no entry and exit
                continue
            if obj.face_parts[tri[0]] != part_id:
                continue
            exits = np.flatnonzero(normals[tri] @ d > 0)
            if len(exits) == 0:
                continue
            t_in, t_out = dist[0], dist[exits[0]]
            if t_out - t_in > opening - 2 * config.opening_margin:
                continue
            how = f"through {'+-'[s < 0]}{'xyz'[k]}"
            out.append((reference + d * 0.5 * (t_in + t_out), k, how))
    return out


def heuristic_demonstrations(obj, hand, grasp_types=None, parts=None, seed=0,
                             config=HeuristicConfig(), progress=False,
                             observation="mesh") -> HeuristicResult:
    """Grasps of a simulated object by the opposition-axis heuristic, kept if the judge accepts.

    For each part and grasp type: the preshape's two opposition pads give
    their midpoint ``m`` and the opposition axis ``u`` (wrist frame). Each
    candidate puts a centre of the part (its reference point: the object's
    centre of mass for ``"body"``, else the part's surface centroid; and, see
    :class:`HeuristicConfig`, mid-material points along its axes) at ``m``,
    turns ``u`` onto one of the part's canonical axes (the axes of its
    oriented box), with both signs, and spins the hand about that axis in
    ``n_spin`` steps. Candidates approaching from below are dropped; the rest
    are judged in a scene with the object on a table
    (:func:`graspmatch.sim.scene.make_scene` with ``seed``), the hand pose
    expressed in the world.

    Parameters
    ----------
    obj : str or SimObject
        A catalogue name or a simulated object.
    hand : str or Hand
    grasp_types : sequence of str, optional
        Default: all of the hand's.
    parts : sequence of str, optional
        Default: all of the object's parts.
    seed : int
        Seeds the scene's placement and the spin phase; the same seed gives
        the same demonstrations.
    config : HeuristicConfig
    progress : bool
        Show a progress bar on stderr.
    observation : {"mesh", "view"}
        What the demonstrations record of the object: its catalogue mesh, or
        what a simulated depth camera sees of it in the scene
        (:func:`sensor_observation` from :func:`object_view_pose`, noise
        seeded by ``seed``), one view shared by all the object's grasps.

    Returns
    -------
    HeuristicResult
        Demonstrations with ``T_obj_wrist`` in the object frame, ``q_grasp``
        where the judge's closing stopped, and the scene's ``T_world_obj``.
    """
    import trimesh

    from graspmatch.robots.hands import load_hand
    from graspmatch.obb import OrientedBox
    from graspmatch.poses import rotation_to_align
    from graspmatch.sim.judge import GraspJudge, JudgeConfig
    from graspmatch.sim.objects import SimObject, make_object, part_mesh
    from graspmatch.sim.scene import make_scene

    if not isinstance(obj, SimObject):
        obj = make_object(str(obj))
    hand = load_hand(hand)
    grasp_types = tuple(hand.grasp_types if grasp_types is None else grasp_types)
    for gt in grasp_types:
        hand.opposition_links(gt)  # raises on an unknown type
    parts = tuple(obj.part_names if parts is None else parts)
    for p in parts:
        obj.part_index(p)
    rng = np.random.default_rng(seed)
    scene = make_scene(obj, seed=seed)
    T_world_obj = scene.T_world_target
    judge_config = config.judge or JudgeConfig(mu_sweep=(JudgeConfig().mu,))
    judge = GraspJudge(scene, hand, config=judge_config)
    if observation == "mesh":
        observation = Observation.from_sim_object(obj)
    elif observation == "view":
        observation = sensor_observation(scene, 0, seed=seed)
    else:
        raise InputError(f"Expected observation 'mesh' or 'view', got {observation!r}")
    jitter = {(p, gt): rng.uniform(-config.spin_jitter, config.spin_jitter)
              for p in parts for gt in grasp_types}

    # candidates: (part, grasp type, T_obj_wrist, facts)
    candidates = []
    for p in parts:
        pm = part_mesh(obj, p)
        pts, _ = trimesh.sample.sample_surface(pm, config.surface_points, seed=seed)
        axes = np.asarray(OrientedBox.from_points(pts, config.box_method).rotation)
        if p == "body":
            reference = obj.com_obj
        else:  # the part's surface centroid
            area = pm.area_faces
            reference = (area @ pm.triangles_center) / area.sum()
        for gt in grasp_types:
            pads, _ = hand.contact_pads(hand.preshape(gt), gt, links=hand.opposition_links(gt))
            m = 0.5 * (pads[0] + pads[1])
            u = pads[1] - pads[0]
            opening = float(np.linalg.norm(u))
            u /= opening
            for centre, k, how in _centres(obj, p, axes, reference, opening, config):
                for sign in (1.0, -1.0):
                    a = sign * axes[:, k]
                    R0 = rotation_to_align(u, a)
                    start = _downward_spin(R0[:, 2], a) + jitter[(p, gt)]
                    for i in range(config.n_spin):
                        angle = start + 2 * np.pi * i / config.n_spin
                        R = _spin(a, angle) @ R0
                        for depth in config.depths:
                            T = np.eye(4)
                            T[:3, :3] = R
                            T[:3, 3] = centre - R @ (m + [0.0, 0.0, depth])
                            candidates.append((p, gt, T, dict(
                                centre=how, axis=int(k), sign=int(sign), spin=float(angle),
                                depth=float(depth))))

    demos, reasons = [], Counter()
    n_below = 0
    iterator = candidates
    if progress:
        from tqdm import tqdm

        iterator = tqdm(candidates, desc=f"judging {obj.name} / {hand.name}", unit="grasp",
                        disable=None,
                        leave=False)
    counters = Counter()
    for p, gt, T_obj_wrist, facts in iterator:
        T_world_wrist = T_world_obj @ T_obj_wrist
        if T_world_wrist[2, 2] > config.max_approach_up:
            n_below += 1
            continue
        v = judge.judge(T_world_wrist, gt)
        reasons[v.reason.split(":")[0]] += 1
        if not v.success:
            continue
        k = counters[(p, gt)]
        counters[(p, gt)] += 1
        demo_id = f"{obj.name}-{p}-{hand.name}-{gt}-{k:03d}"
        meta = dict(facts, source="heuristic", seed=int(seed), epsilon=float(v.epsilon),
                    contact_parts=sorted(set(v.contact_parts)))
        demos.append(Demonstration(demo_id, observation, T_obj_wrist, hand.name, gt,
                                   np.asarray(v.q_final, dtype=np.float64), p, T_world_obj,
                                   meta=meta))
    return HeuristicResult(tuple(demos), len(candidates), n_below,
                           len(candidates) - n_below, dict(sorted(reasons.items())))

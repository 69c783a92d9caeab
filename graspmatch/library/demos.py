"""Grasp demonstrations: what a template is made from, and their file format.

A :class:`Demonstration` is one demonstrated grasp: an observation of the
object (a triangle mesh or a point cloud, with part labels), the wrist pose
``T_obj_wrist`` in the observation's frame, the hand, the grasp type, the
finger joints at the grasp and, optionally, tactile and kinesthetic readings.
Demonstrations are stored as JSON files (arrays inline, or as ``.npy`` files
beside the JSON; never pickle), documented in ``docs/library.md``, so a lab can
record its own. Demonstrations made without a robot (the geometric heuristic,
simulated views) come from :mod:`graspmatch.sim.heuristic`.

Frames: ``obj`` is the observation's frame (for a catalogue object, its object
frame: z up, origin at the centre of the bottom face); ``wrist`` is the hand's
wrist frame (+z approach, +x closing). Lengths in metres, angles in radians.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

from graspmatch.core.surface import SurfaceDistribution, estimate_normals
from graspmatch.exceptions import FileFormatError, InputError
from graspmatch.files import (check_id, check_output_file, load_npy, read_manifest, read_only,
                              regular_file, resolve_inside, save_npy_shared, write_file_atomic)
from graspmatch.pointio import unit_scale
from graspmatch.poses import as_transform

__all__ = [
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "OBSERVATION_KINDS",
    "Demonstration",
    "Observation",
    "is_demonstration_file",
    "load_demonstrations",
    "register_catalogue",
]

DEMO_FORMAT = "graspmatch-demonstration"
DEMO_VERSION = 1
OBSERVATION_KINDS = ("mesh", "cloud")
_INLINE_LIMIT = 64  # arrays with more elements go to a .npy file beside the JSON


# --------------------------------------------------------------------------- catalogue objects

_CATALOGUE: list[Callable[[str], "Observation"]] = []


def register_catalogue(resolve: Callable[[str], "Observation"]) -> None:
    """Set how an observation saved by name only (``"catalogue": true``) is rebuilt.

    A demonstration of a simulated catalogue object stores the object's name,
    not its mesh; reading it back needs the simulator, which this module does
    not import. :mod:`graspmatch.sim.heuristic` registers its
    :func:`~graspmatch.sim.heuristic.catalogue_observation` when imported.

    Parameters
    ----------
    resolve : callable
        ``resolve(name) -> Observation``; raises InputError for an unknown name.
        It replaces any resolver set before.
    """
    _CATALOGUE[:] = [resolve]


def _catalogue_observation(name: str, where: str, resolve) -> "Observation":
    resolve = resolve or (_CATALOGUE[0] if _CATALOGUE else None)
    if resolve is None:
        raise FileFormatError(f"{where}: the catalogue object {name!r} is saved by name only and "
                              "rebuilding it needs the simulator; import graspmatch.sim.heuristic "
                              "first (or pass catalogue=graspmatch.sim.heuristic."
                              "catalogue_observation)")
    try:
        return resolve(name)
    except InputError as exc:
        raise FileFormatError(f"{where}.object: {exc}") from None


# --------------------------------------------------------------------------- JSON values


def _array(value, root: Path | None, where: str, dtype=np.float64, allow_none=True):
    """An array given inline (nested lists) or as the name of a .npy file beside the JSON."""
    if value is None:
        if allow_none:
            return None
        raise FileFormatError(f"{where}: expected an array, got null")
    if isinstance(value, str):
        if root is None:
            raise FileFormatError(f"{where}: a file name needs the JSON's folder")
        path = resolve_inside(root, value, where)
        if path.exists() or path.is_symlink():
            regular_file(path, where)
        arr = load_npy(path, where)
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
    T = _array(value, None, where, allow_none=False)
    try:
        return as_transform(T, where)
    except InputError as exc:
        raise FileFormatError(str(exc)) from None


def _jsonable(a: np.ndarray):
    return np.asarray(a).tolist()


# --------------------------------------------------------------------------- observation


@dataclass(frozen=True, eq=False)
class Observation:
    """What was seen of the object during a demonstration, in its own frame ``obj``.

    Build one with :meth:`from_mesh`, :meth:`from_cloud`, :meth:`from_sim_object` or
    :func:`graspmatch.sim.heuristic.catalogue_observation`.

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
        (:func:`graspmatch.sim.objects.make_object`); saved by name only, and
        rebuilt on reading by the resolver of :func:`register_catalogue`.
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
        object.__setattr__(self, "points", read_only(p, np.float64))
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
            object.__setattr__(self, "faces", read_only(f, np.int64))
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
                object.__setattr__(self, "normals", read_only(nrm, np.float64))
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
            object.__setattr__(self, "labels", read_only(lab, np.int64))
        if self.viewpoint is not None:
            v = np.asarray(self.viewpoint, dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"Expected a viewpoint (3,) in metres, got {v.shape}")
            object.__setattr__(self, "viewpoint", read_only(v, np.float64))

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
    def from_json(cls, d, root: Path | None, where: str, scale=1.0,
                  catalogue=None) -> "Observation":
        """Read the dict written by :meth:`to_json` (see docs/library.md).

        ``catalogue`` (``name -> Observation``) rebuilds an observation saved
        by name only; default the one set with :func:`register_catalogue`.
        """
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
            return _catalogue_observation(name, where, catalogue)
        names = d.get("part_names", [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise FileFormatError(f"{where}.part_names: expected a list of strings, got {names!r}")
        if kind == "mesh" and isinstance(d.get("file"), str):
            import trimesh

            path = regular_file(resolve_inside(root, d["file"], f"{where}.file"), f"{where}.file")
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
        check_id(self.id, "Demonstration.id", InputError)
        if not isinstance(self.observation, Observation):
            raise InputError(f"Expected an Observation, got {type(self.observation).__name__}")
        object.__setattr__(self, "T_obj_wrist",
                           read_only(as_transform(self.T_obj_wrist, "T_obj_wrist"), np.float64))
        if self.T_world_obj is not None:
            object.__setattr__(self, "T_world_obj",
                               read_only(as_transform(self.T_world_obj, "T_world_obj"), np.float64))
        q = np.asarray(self.q_grasp, dtype=np.float64)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise InputError(f"Expected q_grasp as a finite vector (n,), got shape {q.shape}")
        object.__setattr__(self, "q_grasp", read_only(q, np.float64))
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
                object.__setattr__(self, name, read_only(a, np.float64))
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

    def save(self, path, inline_limit=_INLINE_LIMIT, force=False) -> Path:
        """Write ``path`` (JSON), and ``<id>.<array>.npy`` beside it for big arrays.

        ``path`` may be a new file or a demonstration graspmatch wrote
        (:func:`is_demonstration_file`); any other file is replaced only with
        ``force`` (InputError otherwise). The JSON is written atomically.
        """
        path = check_output_file(path, is_demonstration_file, force,
                                 what="a graspmatch demonstration", fix="pass force=True")
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.to_json(path.parent, inline_limit)
        return write_file_atomic(path, (json.dumps(d, indent=1) + "\n").encode("utf-8"))

    @classmethod
    def from_json(cls, d, root: Path | None = None, where="demonstration",
                  catalogue=None) -> "Demonstration":
        """Read a dict of the file format; ``root`` is where named .npy files lie.

        ``catalogue``: see :meth:`Observation.from_json`.
        """
        if not isinstance(d, dict):
            raise FileFormatError(f"{where}: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != DEMO_FORMAT:
            raise FileFormatError(f"{where}.format: expected {DEMO_FORMAT!r}, "
                                  f"got {d.get('format')!r}")
        if d.get("version") != DEMO_VERSION:
            raise FileFormatError(f"{where}.version: expected {DEMO_VERSION}, got "
                                  f"{d.get('version')!r}; this graspmatch reads version "
                                  f"{DEMO_VERSION}")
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
        obs = Observation.from_json(d["observation"], root, f"{where}.observation", scale,
                                    catalogue)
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
    def load(cls, path, catalogue=None) -> "Demonstration":
        """Read a demonstration JSON file (docs/library.md).

        ``catalogue``: see :meth:`Observation.from_json`.
        """
        path = Path(path)
        d = read_manifest(path, FileFormatError, "demonstration", allow_symlink=True)
        return cls.from_json(d, path.parent, path.name, catalogue)


def is_demonstration_file(path) -> bool:
    """Whether ``path`` is a demonstration JSON file graspmatch wrote (its format and version)."""
    try:
        d = read_manifest(path, FileFormatError, "demonstration")
    except FileFormatError:
        return False
    return isinstance(d, dict) and d.get("format") == DEMO_FORMAT \
        and isinstance(d.get("version"), int) and not isinstance(d.get("version"), bool)


def load_demonstrations(paths, catalogue=None) -> list:
    """Demonstrations from JSON files and folders of them (``*.json``, sorted by name).

    ``catalogue``: see :meth:`Observation.from_json`.
    """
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
    return [Demonstration.load(f, catalogue) for f in files]

"""Robot hands: kinematics, grasp-type presets and collision geometry, read from URDF.

A :class:`Hand` is built from a URDF (parsed by Pinocchio) and a small JSON
description file that names the finger joints, the wrist frame, the tool centre
point, the finger pads and one preset per grasp type (a fixed preshape and
closed posture, and optionally a distribution to draw postures from,
:meth:`Hand.sample_postures`); :meth:`Hand.self_collisions` tests a posture
against the hand's own collision pieces. Two descriptions ship in
``graspmatch/robots/descriptions/``: ``franka.json`` (the Franka hand of example-robot-data's
Panda) and ``allegro.json`` (the right Allegro hand). Any other hand needs only
its URDF and such a file; the format is documented in ``docs/hands.md``.

Wrist-frame convention (every hand)
-----------------------------------
- +z is the approach direction, from the palm towards the object;
- +x is the closing (opposition) direction: it points from the first
  opposition link towards the second one of the hand's first grasp type
  (the jaw axis of a parallel jaw, the thumb-index axis of a pinch);
- y = z x x;
- ``T_wrist_tcp`` is a pure translation along +z to the point between the
  fingertips.

Frames follow the project's rule: ``T_a_b`` is the (4, 4) pose of frame b in
frame a, so ``p_a = T_a_b @ p_b``. Lengths are in metres, angles in radians.

Why the URDFs are read directly: example-robot-data 6 ships the robot models
only (URDF, SRDF, meshes); its Python loaders live in a separate package that
graspmatch does not depend on, so :func:`example_robot_data_dir` finds the
files and Pinocchio parses them.
"""

from __future__ import annotations

import functools
import glob
import importlib.metadata
import math
import site
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.exceptions import InputError, RobotModelError, brief
from graspmatch.files import read_manifest, resolve_inside
from graspmatch.obb import OrientedBox
from graspmatch.poses import invert

__all__ = [
    "GRASP_TYPES",
    "PRECISION_GRASP_TYPES",
    "Hand",
    "OrientedBox",
    "Pad",
    "available_hands",
    "check_description",
    "convex_hull",
    "example_robot_data_dir",
    "geometry_mesh",
    "joint_vector",
    "link_geometry",
    "load_hand",
]

#: The precision grasp types of Dimou et al. (after Feix et al.'s GRASP taxonomy): tripod
#: (thumb against index and middle), palmar pinch (thumb pad against index pad), parallel
#: extension (thumb against the pads of straight fingers), writing tripod (thumb and index
#: with the middle finger's side, a pen hold), lateral tripod (thumb pad against the side
#: of the index, the middle beside) and tip pinch (thumb tip against index tip).
PRECISION_GRASP_TYPES = ("tripod", "palmar_pinch", "parallel_extension", "writing_tripod",
                         "lateral_tripod", "tip_pinch")
#: Every grasp type a hand description may offer, in the order :attr:`Hand.grasp_types` lists them.
GRASP_TYPES = ("pinch", "spherical", "parallel") + PRECISION_GRASP_TYPES

_HANDS_DIR = Path(__file__).resolve().parent / "descriptions"
_ERD_TAIL = ("cmeel.prefix", "share", "example-robot-data", "robots")


# --------------------------------------------------------------------------- files


@functools.lru_cache(maxsize=1)
def example_robot_data_dir() -> Path:
    """Return the ``robots`` folder of the installed example-robot-data package.

    Looks in the package's installed file list (``importlib.metadata``), then in
    ``<prefix>/lib/python*/site-packages`` and the interpreter's site folders.

    Returns
    -------
    Path
        ``.../site-packages/cmeel.prefix/share/example-robot-data/robots``.

    Raises
    ------
    RobotModelError
        When the folder cannot be found; the message names the package to install.
    """
    candidates: list[Path] = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        for f in dist.files or ():
            parts = Path(str(f)).parts
            if "example-robot-data" in parts and "robots" in parts:
                full = Path(dist.locate_file(f))
                cut = len(full.parts) - (len(parts) - parts.index("robots")) + 1
                candidates.append(Path(*full.parts[:cut]))
                break
    roots = [sys.prefix, sys.base_prefix]
    for root in roots:
        for sp in glob.glob(str(Path(root) / "lib" / "python*" / "site-packages")):
            candidates.append(Path(sp).joinpath(*_ERD_TAIL))
        candidates.append(Path(root).joinpath("Lib", "site-packages", *_ERD_TAIL))
    try:
        for sp in site.getsitepackages() + [site.getusersitepackages()]:
            candidates.append(Path(sp).joinpath(*_ERD_TAIL))
    except AttributeError:  # some embedded interpreters lack site.getsitepackages
        pass
    for c in candidates:
        if (c / "panda_description").is_dir():
            return c
    raise RobotModelError(
        "Expected the example-robot-data models under "
        "<site-packages>/cmeel.prefix/share/example-robot-data/robots, found none; "
        "install them with `pip install example-robot-data` (version 4.1 or newer)"
    )


def available_hands() -> tuple[str, ...]:
    """Names of the hand descriptions shipped in ``graspmatch/robots/descriptions/``."""
    return tuple(sorted(p.stem for p in _HANDS_DIR.glob("*.json")))


def package_dirs(base: Path, extra, where="hand description") -> list[str]:
    """The folders ``package://`` URLs are looked up in: ``extra`` (inside ``base``) and
    example-robot-data's share folder."""
    dirs = [str(base.resolve() if p == "." else resolve_inside(
        base, p, f"{where}: package_dirs[{i}]", RobotModelError).resolve())
        for i, p in enumerate(extra)]
    try:
        dirs.append(str(example_robot_data_dir().parent.parent))  # .../share
    except RobotModelError:
        pass
    return dirs


def resolve_urdf(path: str, base: Path, package_dirs: list[str], where="hand description") -> Path:
    """Resolve ``package://pkg/rest`` in the package folders, or a path relative to ``base``.

    Neither may leave its folder: an absolute path, a ``..`` component or a
    symbolic link that escapes is refused.
    """
    if path.startswith("package://"):
        rest = path[len("package://"):]
        for d in package_dirs:
            cand = resolve_inside(Path(d), rest, f"{where}: urdf", RobotModelError)
            if cand.is_file():
                return cand
        raise RobotModelError(
            f"Expected {path!r} under one of the package folders {package_dirs}, found it in none; "
            "add the folder that holds the package to the description's \"package_dirs\""
        )
    if Path(path).is_absolute() or path.startswith("~"):
        raise RobotModelError(
            f"{where}: urdf: expected package://<package>/<path> or a path relative to the "
            f"description's folder {base}, got the absolute path {brief(path)}; copy the URDF "
            "beside the description or name it by package://"
        )
    p = resolve_inside(base, path, f"{where}: urdf", RobotModelError)
    if not p.is_file():
        raise RobotModelError(
            f"Expected a URDF file at {p}, found none; fix the description's \"urdf\""
        )
    return p


class _Checker:
    """Checks a hand description's values; errors name the file, the key and the form."""

    def __init__(self, where):
        self.where = where

    def fail(self, key, expected, got):
        raise RobotModelError(f"{self.where}: {key}: expected {expected}, got {brief(got)}; "
                              "see docs/hands.md")

    def number(self, v, key):
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        try:
            ok = ok and math.isfinite(float(v))
        except OverflowError:
            ok = False
        if not ok:
            self.fail(key, "a finite number", v)

    def vector(self, v, key, n, what="numbers"):
        if not isinstance(v, list) or len(v) != n:
            self.fail(key, f"a list of {n} {what}", v)
        for i, x in enumerate(v):
            self.number(x, f"{key}[{i}]")

    def string(self, v, key):
        if not isinstance(v, str) or not v:
            self.fail(key, "a non-empty string", v)

    def strings(self, v, key, n=None):
        form = "a list of strings" if n is None else f"a list of {n} strings"
        if not isinstance(v, list) or (n is not None and len(v) != n) \
                or not all(isinstance(x, str) and x for x in v):
            self.fail(key, form, v)

    def mapping(self, v, key):
        if not isinstance(v, dict):
            self.fail(key, "a JSON object", v)

    def pose(self, v, key, link=False):
        self.mapping(v, key)
        if link and "link" in v:
            self.string(v["link"], f"{key}.link")
        for k in ("xyz", "rpy", "x_axis", "z_axis"):
            if k in v:
                self.vector(v[k], f"{key}.{k}", 3)
        if ("x_axis" in v) != ("z_axis" in v):
            self.fail(key, "both x_axis and z_axis, or neither", sorted(v))


def check_description(d, where="hand description") -> None:
    """Check the form of a hand description (docs/hands.md) before it is used.

    Parameters
    ----------
    d : object
        The parsed JSON.
    where : str or Path
        The file, for the messages.

    Raises
    ------
    RobotModelError
        Naming the file, the key and the expected form, at the first key that
        does not fit: a description that is not a JSON object, a missing key,
        a string where a number belongs (``"tcp_z": "x"``), a vector of the
        wrong length, a joint configuration of the wrong length.
    """
    c = _Checker(where)
    if not isinstance(d, dict):
        raise RobotModelError(f"{where}: expected a JSON object (a hand description with "
                              f"\"name\", \"urdf\", \"root_link\", \"joints\", "
                              f"\"grasp_types\"), got a {type(d).__name__}; see docs/hands.md")
    for k in ("name", "urdf", "root_link", "joints", "grasp_types"):
        if k not in d:
            raise RobotModelError(f"{where}: expected key {k!r} in the hand description, found "
                                  "none; see docs/hands.md for the format")
    for k in ("name", "urdf", "root_link"):
        c.string(d[k], k)
    c.strings(d["joints"], "joints")
    n = len(d["joints"])
    if "package_dirs" in d:
        c.strings(d["package_dirs"], "package_dirs")
    if d.get("collision_links") is not None:
        c.strings(d["collision_links"], "collision_links")
    if "tcp_z" in d:
        c.number(d["tcp_z"], "tcp_z")
    if "wrist" in d:
        c.pose(d["wrist"], "wrist", link=True)
    if d.get("mount") is not None:
        c.pose(d["mount"], "mount")
    pads = d.get("pads", {})
    c.mapping(pads, "pads")
    for link, spec in pads.items():
        c.mapping(spec, f"pads.{link}")
        for k in ("point", "normal"):
            if k not in spec:
                c.fail(f"pads.{link}", "keys 'point' and 'normal'", sorted(spec))
            c.vector(spec[k], f"pads.{link}.{k}", 3)
        if not any(x != 0 for x in spec["normal"]):
            c.fail(f"pads.{link}.normal", "a non-zero vector", spec["normal"])
    c.mapping(d["grasp_types"], "grasp_types")
    for gt, spec in d["grasp_types"].items():
        key = f"grasp_types.{gt}"
        c.mapping(spec, key)
        for k in ("preshape", "closed", "opposition"):
            if k not in spec:
                c.fail(key, "keys 'preshape', 'closed' and 'opposition'", sorted(spec))
        c.vector(spec["preshape"], f"{key}.preshape", n, "joint values (one per joint)")
        c.vector(spec["closed"], f"{key}.closed", n, "joint values (one per joint)")
        c.strings(spec["opposition"], f"{key}.opposition", 2)
        if "contact_links" in spec:
            c.strings(spec["contact_links"], f"{key}.contact_links")
        if "region_margin" in spec:
            m = spec["region_margin"]
            if isinstance(m, list):
                c.vector(m, f"{key}.region_margin", 2)
            else:
                c.number(m, f"{key}.region_margin")
        if "posture" in spec:
            _check_posture(c, spec["posture"], f"{key}.posture", n)


def _check_posture(c: _Checker, v, key: str, n: int) -> None:
    """``posture``: {"spread": n half-ranges >= 0 (radians or metres), "min_opening": >= 0}."""
    form = ('{"spread": [one half-range >= 0 per joint], "min_opening": metres >= 0 '
            '(optional)}')
    if not isinstance(v, dict):
        c.fail(key, form, v)
    extra = sorted(set(v) - {"spread", "min_opening"})
    if "spread" not in v or extra:
        c.fail(key, form, sorted(v))
    c.vector(v["spread"], f"{key}.spread", n, "half-ranges (one per joint)")
    for i, x in enumerate(v["spread"]):
        if x < 0:
            c.fail(f"{key}.spread[{i}]", "a half-range >= 0", x)
    if "min_opening" in v:
        c.number(v["min_opening"], f"{key}.min_opening")
        if v["min_opening"] < 0:
            c.fail(f"{key}.min_opening", "a distance >= 0 (metres)", v["min_opening"])


# --------------------------------------------------------------------------- small types


@dataclass(frozen=True)
class Pad:
    """A finger pad: a contact point and its outward normal in its link's frame.

    Attributes
    ----------
    link : str
        The link the pad belongs to.
    point_link : ndarray, shape (3,)
        Pad centre in the link frame (metres).
    normal_link : ndarray, shape (3,)
        Unit outward normal of the pad in the link frame (points at the object).
    """

    link: str
    point_link: np.ndarray
    normal_link: np.ndarray


@dataclass(frozen=True)
class _Preset:
    preshape: np.ndarray
    closed: np.ndarray
    opposition: tuple[str, str]
    contact_links: tuple[str, ...]
    region_margin: np.ndarray  # (2,) half sizes added across the closing axis (y, z)
    spread: np.ndarray | None = None  # (n,) half-ranges of the sampled preshape, or none
    min_opening: float = 0.0  # least opposition-pad distance of a sampled preshape (m)


# --------------------------------------------------------------------------- helpers


def _rotation_from_spec(spec: dict, what: str) -> np.ndarray:
    if "rpy" in spec:
        r, p, y = (float(v) for v in spec["rpy"])
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        return Rz @ Ry @ Rx
    if "x_axis" in spec and "z_axis" in spec:
        x = np.asarray(spec["x_axis"], dtype=np.float64)
        z = np.asarray(spec["z_axis"], dtype=np.float64)
        unit = abs(np.linalg.norm(x) - 1) <= 1e-6 and abs(np.linalg.norm(z) - 1) <= 1e-6
        if not unit or abs(x @ z) > 1e-6:
            raise RobotModelError(
                f"Expected {what} x_axis and z_axis to be orthonormal, got x={x.tolist()}, "
                f"z={z.tolist()}; give two perpendicular unit vectors"
            )
        return np.column_stack([x, np.cross(z, x), z])
    return np.eye(3)


def transform_from_spec(spec: dict | None, what: str) -> np.ndarray:
    """A 4x4 transform from ``{"xyz", "rpy"}`` or axes (docs/hands.md); identity for none."""
    T = np.eye(4)
    if not spec:
        return T
    T[:3, :3] = _rotation_from_spec(spec, what)
    T[:3, 3] = np.asarray(spec.get("xyz", (0.0, 0.0, 0.0)), dtype=np.float64)
    return T


def joint_vector(q, joint_names, what="q", copy=False) -> np.ndarray:
    """q as a float64 vector with one finite value per joint, or InputError naming them."""
    q = np.array(q, dtype=np.float64) if copy else np.asarray(q, dtype=np.float64)
    if q.shape != (len(joint_names),) or not math.isfinite(q.sum()):
        raise InputError(f"Expected {what} with shape ({len(joint_names)},) and finite values, "
                         f"got shape {q.shape}; joints are {list(joint_names)}")
    return q


def geometry_mesh(go):
    """A trimesh of one Pinocchio geometry object in its own (geometry) frame.

    Parameters
    ----------
    go : pinocchio.GeometryObject
        A box, sphere, cylinder or capsule (round shapes are circumscribed by
        the polytope returned), or a mesh file.

    Returns
    -------
    trimesh.Trimesh
        Metres, in the geometry object's frame.

    Raises
    ------
    RobotModelError
        For any other kind of geometry.
    """
    import coal
    import trimesh

    g = go.geometry
    if isinstance(g, coal.Box):
        return trimesh.creation.box(extents=2.0 * np.asarray(g.halfSide))
    if isinstance(g, coal.Sphere):
        # Vertices pushed out so the polytope circumscribes the sphere.
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        inner = np.min(np.abs(np.einsum("ij,ij->i", m.face_normals, m.vertices[m.faces[:, 0]])))
        m.vertices *= g.radius / inner
        return m
    if isinstance(g, coal.Cylinder):
        m = trimesh.creation.cylinder(radius=g.radius / np.cos(np.pi / 32), height=2 * g.halfLength,
                                      sections=32)
        return m
    if isinstance(g, coal.Capsule):
        return trimesh.creation.capsule(height=2 * g.halfLength, radius=g.radius)
    path = getattr(go, "meshPath", "")
    if path and Path(path).is_file():
        m = trimesh.load(path, force="mesh")
        m.apply_scale(np.asarray(go.meshScale, dtype=np.float64))
        return m
    raise RobotModelError(
        f"Expected collision geometry of {go.name!r} to be a box, sphere, cylinder, capsule or "
        f"mesh file, got {type(g).__name__} ({path!r}); simplify the URDF's collision element"
    )


def link_geometry(model, geom, links) -> dict[str, list[np.ndarray]]:
    """Vertices of the collision elements of some links, each in its link's frame.

    Parameters
    ----------
    model : pinocchio.Model
        The model ``geom`` was built for (its frames name the links).
    geom : pinocchio.GeometryModel
        Collision geometry from the URDF.
    links : collection of str
        The links to keep; the others' elements are skipped.

    Returns
    -------
    dict of str to list of ndarray, shape (V, 3)
        Per link that has collision geometry, one vertex array (metres, link
        frame) per URDF collision element, in the URDF's order.
    """
    per_link: dict[str, list[np.ndarray]] = {}
    for go in geom.geometryObjects:
        frame = model.frames[go.parentFrame]
        if frame.name not in links:
            continue
        m = geometry_mesh(go)
        T_link_geom = invert(frame.placement.homogeneous) @ go.placement.homogeneous
        v = m.vertices @ T_link_geom[:3, :3].T + T_link_geom[:3, 3]
        per_link.setdefault(frame.name, []).append(v)
    return per_link


def convex_hull(vertices) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of points (N, 3): vertices (V, 3) float64 and faces (F, 3) int64."""
    import trimesh

    hull = trimesh.Trimesh(np.asarray(vertices)).convex_hull
    return (np.asarray(hull.vertices, dtype=np.float64),
            np.asarray(hull.faces, dtype=np.int64))


# --------------------------------------------------------------------------- the hand


class Hand:
    """A robot hand: finger kinematics, grasp presets, pads and collision hulls.

    Build it with :func:`load_hand`. Poses and points are in the hand's wrist
    frame (see the module docstring for its axes).

    Attributes
    ----------
    name : str
    joint_names : tuple of str
        Finger joints, in the order of ``q``.
    lower, upper : ndarray, shape (n,)
        Joint limits (radians for revolute, metres for prismatic joints).
    grasp_types : tuple of str
        The grasp types this hand offers, a subset of :data:`GRASP_TYPES`.
    T_wrist_tcp : ndarray, shape (4, 4)
        Tool centre point in the wrist frame (a translation along +z).
    root_link : str
        The URDF link at the hand's root (``panda_hand``): the link a robot commands.
    T_root_wrist : ndarray, shape (4, 4)
        The wrist frame in the root link's frame.
    T_flange_wrist : ndarray, shape (4, 4)
        Default pose of the wrist frame in an arm's flange frame (the mount).
    link_names : tuple of str
        Links with collision geometry, in the order of :meth:`collision_link_poses`.
    description_path : Path or None
        The description file the hand came from.
    """

    def __init__(self, description: dict, base_dir: Path, description_path: Path | None = None):
        import pinocchio as pin

        self._pin = pin
        d = description
        self.description_path = description_path
        where = description_path if description_path is not None else "hand description"
        check_description(d, where)
        try:
            self.name = str(d["name"])
            urdf = str(d["urdf"])
            root_link = str(d["root_link"])
            joint_names = tuple(str(j) for j in d["joints"])
            presets = d["grasp_types"]
            wrist_spec = d.get("wrist", {})
        except KeyError as e:
            raise RobotModelError(
                f"Expected key {e.args[0]!r} in the hand description {description_path}, "
                "found none; see docs/hands.md for the format"
            ) from None
        pkg = package_dirs(base_dir, d.get("package_dirs", ()), where)
        urdf_path = resolve_urdf(urdf, base_dir, pkg, where)
        self.urdf_path = urdf_path

        full = pin.buildModelFromUrdf(str(urdf_path))
        try:
            geom = pin.buildGeomFromUrdf(full, str(urdf_path), pin.GeometryType.COLLISION,
                                         package_dirs=pkg)
        except (RuntimeError, ValueError) as e:
            raise RobotModelError(
                f"Expected the collision meshes of {urdf_path} to load, got: {e}; "
                "check the description's \"package_dirs\""
            ) from e
        if not full.existFrame(root_link):
            raise RobotModelError(
                f"Expected root_link {root_link!r} in {urdf_path.name}, found none; "
                f"links are {[f.name for f in full.frames if f.type == pin.FrameType.BODY]}"
            )
        root_fid = full.getFrameId(root_link)

        # Links below the root link (walking the frame tree towards the universe).
        def in_subtree(fid: int) -> bool:
            while True:
                if fid == root_fid:
                    return True
                parent = full.frames[fid].parentFrame
                if parent == fid or fid == 0:
                    return False
                fid = parent

        subtree = [f.name for i, f in enumerate(full.frames)
                   if f.type == pin.FrameType.BODY and in_subtree(i)]

        # Each link's parent link (the next body towards the root; none for the root).
        def parent_link(fid: int) -> str | None:
            while fid != root_fid:
                fid = full.frames[fid].parentFrame
                if full.frames[fid].type == pin.FrameType.BODY:
                    return full.frames[fid].name
            return None

        self._link_parent = {f.name: parent_link(i) for i, f in enumerate(full.frames)
                             if f.type == pin.FrameType.BODY and in_subtree(i)}

        # Finger joints: 1-dof, inside the subtree; all other joints are locked.
        for j in joint_names:
            if not full.existJointName(j):
                raise RobotModelError(
                    f"Expected finger joint {j!r} in {urdf_path.name}, found none"
                )
            jm = full.joints[full.getJointId(j)]
            if jm.nq != 1:
                raise RobotModelError(
                    f"Expected finger joint {j!r} to have one degree of freedom, got {jm.nq}"
                )
        lock = [i for i in range(1, full.njoints) if full.names[i] not in joint_names]
        q_ref = pin.neutral(full)
        model = pin.buildReducedModel(full, lock, q_ref) if lock else full
        self._model = model
        self._data = model.createData()
        self._q_index = np.array([model.joints[model.getJointId(j)].idx_q for j in joint_names])
        self.joint_names = joint_names
        self.lower = np.array([model.lowerPositionLimit[i] for i in self._q_index], np.float64)
        self.upper = np.array([model.upperPositionLimit[i] for i in self._q_index], np.float64)
        for j in joint_names:  # a finger joint outside the subtree would move links we do not track
            jid = full.getJointId(j)
            child = [f.name for f in full.frames
                     if f.parentJoint == jid and f.type == pin.FrameType.BODY]
            if not any(c in subtree for c in child):
                raise RobotModelError(
                    f"Expected finger joint {j!r} below root_link {root_link!r}, it is not"
                )

        # Wrist frame: a fixed offset from a link rigidly attached to the root.
        wrist_link = str(wrist_spec.get("link", root_link))
        if wrist_link not in subtree:
            raise RobotModelError(
                f"Expected wrist link {wrist_link!r} below root_link {root_link!r}"
            )
        self.wrist_link = wrist_link
        self.root_link = root_link
        self.T_link_wrist = transform_from_spec(wrist_spec, "wrist")
        self._frame_ids = {n: model.getFrameId(n) for n in subtree}
        self._wrist_fid = self._frame_ids[wrist_link]
        self._root_fid = self._frame_ids[root_link]

        q0 = self._full_q(np.clip(np.zeros(len(joint_names)), self.lower, self.upper))
        pin.framesForwardKinematics(model, self._data, q0)
        T_root_wrist = (invert(self._data.oMf[self._root_fid].homogeneous)
                        @ self._data.oMf[self._wrist_fid].homogeneous @ self.T_link_wrist)
        self._check_rigid(q0, T_root_wrist)
        #: the wrist in the root link's frame (the root link is what a robot commands)
        self.T_root_wrist = T_root_wrist
        self.T_flange_wrist = transform_from_spec(d.get("mount"), "mount") @ T_root_wrist

        tcp_z = float(d.get("tcp_z", 0.0))
        self.T_wrist_tcp = np.eye(4)
        self.T_wrist_tcp[2, 3] = tcp_z

        # Collision hulls, one convex hull per link, in that link's frame,
        links_wanted = d.get("collision_links")
        per_link = link_geometry(full, geom, {n for n in subtree if links_wanted is None
                                              or n in links_wanted})
        self._hulls: list[tuple[str, np.ndarray, np.ndarray]] = []
        # and one convex piece per URDF collision element (tighter: the Franka
        # fingers are four boxes each), which the collision checks use
        self._pieces: list[tuple[str, np.ndarray, np.ndarray]] = []
        for link in subtree:  # frame order: parents before children
            if link in per_link:
                self._hulls.append((link, *convex_hull(np.vstack(per_link[link]))))
                for v in per_link[link]:
                    self._pieces.append((link, *convex_hull(v)))
        if not self._hulls:
            raise RobotModelError(
                f"Expected collision geometry below {root_link!r} in {urdf_path.name}, found none"
            )
        self.link_names = tuple(h[0] for h in self._hulls)
        self._hull_fids = np.array([self._frame_ids[n] for n in self.link_names])
        self._piece_link = np.array([self.link_names.index(p[0]) for p in self._pieces])
        self._pose_cache: dict[bytes, np.ndarray] = {}
        self._piece_cache: dict[bytes, np.ndarray] = {}
        self._self_pairs = self._self_collision_pairs()
        self._fcl_pieces = None  # built on the first self-collision check

        # Pads.
        self._pads: dict[str, Pad] = {}
        for link, spec in d.get("pads", {}).items():
            if link not in self._frame_ids:
                raise RobotModelError(f"Expected pad link {link!r} below root_link {root_link!r}")
            n = np.asarray(spec["normal"], dtype=np.float64)
            point = np.asarray(spec["point"], dtype=np.float64)
            self._pads[link] = Pad(link, point, n / np.linalg.norm(n))

        # Grasp-type presets.
        self._presets: dict[str, _Preset] = {}
        for gt, spec in presets.items():
            if gt not in GRASP_TYPES:
                raise RobotModelError(
                    f"Expected grasp types among {GRASP_TYPES}, got {gt!r} in {self.name}"
                )
            pre = self._vector(spec["preshape"], f"{gt} preshape")
            clo = self._vector(spec["closed"], f"{gt} closed")
            opp = tuple(spec["opposition"])
            contacts = tuple(spec.get("contact_links", opp))
            if len(opp) != 2:
                raise RobotModelError(f"Expected two opposition links for {gt}, got {opp}")
            for link in set(opp) | set(contacts):
                if link not in self._pads:
                    raise RobotModelError(
                        f"Expected a pad for contact link {link!r} of {gt} in \"pads\", found none"
                    )
            margin = np.asarray(spec.get("region_margin", 0.01), dtype=np.float64)
            margin = np.broadcast_to(margin, (2,))
            self._presets[gt] = _Preset(pre, clo, opp, contacts, margin.copy())
            if "posture" in spec:
                self._presets[gt] = self._posture_preset(gt, self._presets[gt], spec["posture"])
        if not self._presets:
            raise RobotModelError(f"Expected at least one grasp type in {self.name}, found none")
        self.grasp_types = tuple(g for g in GRASP_TYPES if g in self._presets)
        self._regions = {gt: self._compute_region(gt) for gt in self.grasp_types}

    # ------------------------------------------------------------------ internals

    def __repr__(self) -> str:
        return (f"Hand({self.name!r}, joints={len(self.joint_names)}, "
                f"links={len(self.link_names)}, grasp_types={self.grasp_types})")

    def _vector(self, values, what: str) -> np.ndarray:
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (len(self.joint_names),):
            raise RobotModelError(
                f"Expected {what} of {self.name} with shape ({len(self.joint_names)},), "
                f"got {v.shape}"
            )
        outside = (v < self.lower - 1e-9) | (v > self.upper + 1e-9)
        if outside.any():
            bad = [self.joint_names[i] for i in np.flatnonzero(outside)]
            raise RobotModelError(
                f"Expected {what} of {self.name} inside the joint limits, {bad} are not"
            )
        return v

    def _full_q(self, q) -> np.ndarray:
        qf = self._pin.neutral(self._model)
        qf[self._q_index] = q
        return qf

    def _check_rigid(self, q0, T_root_wrist) -> None:
        q1 = self._full_q(self.lower + 0.37 * (self.upper - self.lower))
        self._pin.framesForwardKinematics(self._model, self._data, q1)
        T = (invert(self._data.oMf[self._root_fid].homogeneous)
             @ self._data.oMf[self._wrist_fid].homogeneous @ self.T_link_wrist)
        if not np.allclose(T, T_root_wrist, atol=1e-9):
            raise RobotModelError(
                f"Expected the wrist link {self.wrist_link!r} to be rigidly attached to the "
                "root link, but finger joints move it; put the wrist on the palm link"
            )

    def _posture_preset(self, gt: str, p: _Preset, posture: dict) -> _Preset:
        """The preset with its posture distribution (checked against the fixed postures)."""
        spread = np.array(posture["spread"], dtype=np.float64)
        open_pre = self.opening(p.preshape, links=p.opposition)
        open_closed = self.opening(p.closed, links=p.opposition)
        if "min_opening" in posture:
            min_opening = float(posture["min_opening"])
        else:
            min_opening = 0.5 * (open_pre + open_closed)
        if min_opening > open_pre:
            raise RobotModelError(
                f"Expected grasp_types.{gt}.posture.min_opening of {self.name} at most the "
                f"preshape's opening {open_pre:.4f} m, got {min_opening:g}; lower it"
            )
        return _Preset(p.preshape, p.closed, p.opposition, p.contact_links, p.region_margin,
                       spread, min_opening)

    def _check_q(self, q) -> np.ndarray:
        return joint_vector(q, self.joint_names, f"q of {self.name}")

    def _check_type(self, grasp_type: str) -> _Preset:
        try:
            return self._presets[grasp_type]
        except KeyError:
            raise InputError(
                f"Expected a grasp type of {self.name} among {self.grasp_types}, got {grasp_type!r}"
            ) from None

    def _fk(self, q) -> np.ndarray:
        """Run forward kinematics; return T_world_wrist of the model's own world."""
        q = self._check_q(q)
        self._pin.framesForwardKinematics(self._model, self._data, self._full_q(q))
        return self._data.oMf[self._wrist_fid].homogeneous @ self.T_link_wrist

    def _compute_region(self, gt: str, q_pre=None, q_closed=None) -> OrientedBox:
        p = self._presets[gt]
        q_pre = p.preshape if q_pre is None else q_pre
        q_closed = p.closed if q_closed is None else q_closed
        pts_pre, _ = self.contact_pads(q_pre, gt, links=p.opposition)
        axis = pts_pre[1] - pts_pre[0]
        if np.linalg.norm(axis) < 1e-6:
            raise RobotModelError(
                f"Expected the {gt} preshape of {self.name} to open its opposition pads"
            )
        x = axis / np.linalg.norm(axis)
        z = np.array([0.0, 0.0, 1.0]) - x[2] * x
        if np.linalg.norm(z) < 1e-6:  # closing along the approach axis: pick any perpendicular
            z = np.array([1.0, 0.0, 0.0]) - x[0] * x
        z /= np.linalg.norm(z)
        R = np.column_stack([x, np.cross(z, x), z])
        pts = np.vstack([self.contact_pads(q_pre, gt)[0], self.contact_pads(q_closed, gt)[0]])
        local = pts @ R
        lo, hi = local.min(axis=0), local.max(axis=0)
        # Along the closing axis the region ends at the opposition pads' preshape positions.
        lo[0], hi[0] = pts_pre[0] @ x, pts_pre[1] @ x
        lo[1:] -= p.region_margin
        hi[1:] += p.region_margin
        # Towards the palm the region reaches the base of the opposition fingers:
        # what lies between the fingers along their whole length is what they
        # close on, so a surface a few millimetres in front of the palm is not
        # an obstacle of the preshape.
        hulls = dict((n, v) for n, v, _ in self._hulls)
        T_links = dict(zip(self.link_names, self.collision_link_poses(q_pre)))
        base = [((hulls[n] @ T_links[n][:3, :3].T + T_links[n][:3, 3]) @ R)[:, 2].min()
                for n in p.opposition if n in hulls]
        if base:
            lo[2] = min(lo[2], max(base))
        return OrientedBox(R @ (0.5 * (lo + hi)), R, hi - lo)

    # ------------------------------------------------------------------ presets

    def preshape(self, grasp_type: str) -> np.ndarray:
        """Finger configuration before closing, shape (n,)."""
        return self._check_type(grasp_type).preshape.copy()

    def closed(self, grasp_type: str) -> np.ndarray:
        """Finger configuration closed on nothing, shape (n,)."""
        return self._check_type(grasp_type).closed.copy()

    def executed_postures(self, grasp_type: str, q_preshape) -> tuple[np.ndarray, np.ndarray]:
        """The preshape and closed posture the hand executes for a proposed preshape.

        The proposal (a drawn or learnt preshape, ``joint_names`` order) is cut
        to the grasp type's posture box (``preshape +- spread``, docs/hands.md;
        the fixed preshape where the type has no ``posture``) and to the joint
        limits; the closed posture moves by the same joint offsets as the
        fixed pair (``closed - preshape``), cut to the limits, as
        :meth:`sample_postures` pairs them.

        Parameters
        ----------
        grasp_type : str
            One of :attr:`grasp_types`.
        q_preshape : array-like, shape (n,) or (k, n)
            One proposal or a batch.

        Returns
        -------
        q_preshape, q_closed : ndarray, the shape of the proposal
        """
        p = self._check_type(grasp_type)
        q = np.asarray(q_preshape, dtype=np.float64)
        if q.shape[-1:] != (len(self.joint_names),) or q.ndim > 2 or not np.all(np.isfinite(q)):
            raise InputError(f"Expected a finite preshape of {len(self.joint_names)} joints "
                             f"(or a batch of them) for {self.name}, got shape {q.shape}")
        spread = np.zeros_like(p.preshape) if p.spread is None else p.spread
        lo = np.maximum(p.preshape - spread, self.lower)
        hi = np.minimum(p.preshape + spread, self.upper)
        pre = np.clip(q, lo, hi)
        return pre, np.clip(pre + (p.closed - p.preshape), self.lower, self.upper)

    def opposition_links(self, grasp_type: str) -> tuple[str, str]:
        """The two links whose pads oppose each other (for a pinch: thumb, index)."""
        return self._check_type(grasp_type).opposition

    def contact_links(self, grasp_type: str) -> tuple[str, ...]:
        """The links expected to touch the object (the opposition links first)."""
        return self._check_type(grasp_type).contact_links

    def pads(self) -> dict[str, Pad]:
        """Pads of the hand by link name, in their link frames."""
        return dict(self._pads)

    def closing_region(self, grasp_type: str, q_preshape=None) -> OrientedBox:
        """The volume the pads sweep while closing, in the wrist frame.

        The box's x axis runs from the first opposition pad to the second at the
        preshape, and the box ends at those two pads along it; across it (y, z)
        the box spans the contact pads at the preshape and at the closed
        configuration, grown by the preset's ``region_margin``, and along the
        approach it reaches back to the base of the opposition fingers (the
        space between the fingers, along their length). The opposition fingers
        themselves (at the preshape) lie outside.

        ``q_preshape`` (n,), optional: the region of that preshape as the hand
        executes it (:meth:`executed_postures`) in place of the type's fixed
        one; computed on each call (under a millisecond), the fixed one once.
        """
        self._check_type(grasp_type)
        if q_preshape is None:
            return self._regions[grasp_type]  # immutable
        q_pre, q_closed = self.executed_postures(grasp_type, q_preshape)
        if q_pre.ndim != 1:
            raise InputError(f"Expected one preshape (n,) for a closing region, got shape "
                             f"{q_pre.shape}")
        return self._compute_region(grasp_type, q_pre, q_closed)

    # ------------------------------------------------------------------ kinematics

    def link_poses(self, q) -> dict[str, np.ndarray]:
        """Poses of all hand links at ``q``.

        Parameters
        ----------
        q : array-like, shape (n,)
            Finger configuration, in :attr:`joint_names` order.

        Returns
        -------
        dict of str to ndarray, shape (4, 4)
            ``T_wrist_link`` for every link below the root link.
        """
        T_inv = invert(self._fk(q))
        return {n: T_inv @ self._data.oMf[fid].homogeneous for n, fid in self._frame_ids.items()}

    def collision_link_poses(self, q) -> np.ndarray:
        """``T_wrist_link`` of the links in :attr:`link_names`, shape (L, 4, 4).

        Results are cached per configuration (the last 64), since many wrist
        poses are usually checked at one preshape; the returned array is read-only.
        """
        q = self._check_q(q)
        key = q.tobytes()
        T = self._pose_cache.get(key)
        if T is None:
            T_inv = invert(self._fk(q))
            oMf = self._data.oMf
            T = T_inv @ np.stack([oMf[int(f)].homogeneous for f in self._hull_fids])
            T.setflags(write=False)
            if len(self._pose_cache) >= 64:
                self._pose_cache.pop(next(iter(self._pose_cache)))
            self._pose_cache[key] = T
        return T

    def collision_piece_poses(self, q) -> np.ndarray:
        """``T_wrist_link`` of each piece of :meth:`collision_pieces`, (P, 4, 4), read-only."""
        q = self._check_q(q)
        key = q.tobytes()
        T = self._piece_cache.get(key)
        if T is None:
            T = np.ascontiguousarray(self.collision_link_poses(q)[self._piece_link])
            T.setflags(write=False)
            if len(self._piece_cache) >= 64:
                self._piece_cache.pop(next(iter(self._piece_cache)))
            self._piece_cache[key] = T
        return T

    def contact_pads(self, q, grasp_type: str, links=None) -> tuple[np.ndarray, np.ndarray]:
        """Pad points and normals of the contact links at ``q``, in the wrist frame.

        Returns
        -------
        points_wrist : ndarray, shape (k, 3)
        normals_wrist : ndarray, shape (k, 3)
        """
        links = self._check_type(grasp_type).contact_links if links is None else links
        T_inv = invert(self._fk(q))
        pts, nrm = [], []
        for link in links:
            pad = self._pads[link]
            T = T_inv @ self._data.oMf[self._frame_ids[link]].homogeneous
            pts.append(T[:3, :3] @ pad.point_link + T[:3, 3])
            nrm.append(T[:3, :3] @ pad.normal_link)
        return np.array(pts), np.array(nrm)

    def contact_points(self, q, grasp_type: str) -> np.ndarray:
        """Pad centres of the contact links at ``q``, shape (k, 3), wrist frame, metres."""
        return self.contact_pads(q, grasp_type)[0]

    def opening(self, q, grasp_type: str | None = None, links=None) -> float:
        """Distance between the two opposition pads at ``q`` (metres).

        Parameters
        ----------
        q : array-like, shape (n,)
            Finger configuration.
        grasp_type : str, optional
            Whose :meth:`opposition_links` to measure.
        links : pair of str, optional
            Two pad links to measure instead.

        Returns
        -------
        float
            The distance between the two pad centres: the aperture of a grasp type.
        """
        if links is None:
            links = self._check_type(grasp_type).opposition
        if len(links) != 2 or any(link not in self._pads for link in links):
            raise InputError(f"Expected two pad links of {self.name} among {sorted(self._pads)}, "
                             f"got {list(links)}")
        T_inv = invert(self._fk(q))
        pts = []
        for link in links:
            T = T_inv @ self._data.oMf[self._frame_ids[link]].homogeneous
            pts.append(T[:3, :3] @ self._pads[link].point_link + T[:3, 3])
        return float(np.linalg.norm(pts[1] - pts[0]))

    def posture_spread(self, grasp_type: str) -> np.ndarray | None:
        """The per-joint half-ranges of the grasp type's posture distribution, shape (n,),
        or None where the description gives none (docs/hands.md, ``posture``)."""
        spread = self._check_type(grasp_type).spread
        return None if spread is None else spread.copy()

    def sample_postures(self, grasp_type: str, n: int, rng_or_seed=None,
                        max_draws: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``n`` preshapes of a grasp type and the closed postures that go with them.

        A preshape is drawn uniformly in the box ``preshape +- spread`` of the
        grasp type's ``posture`` (docs/hands.md), cut to the joint limits; its
        closed posture moves by the same joint offsets as the fixed pair
        (``closed - preshape``), cut to the limits. A draw is kept when neither
        posture touches itself (:meth:`self_collisions`), its opposition pads
        are at least ``min_opening`` apart and they close (the closed opening is
        smaller); otherwise it is drawn again. A grasp type without ``posture``
        gives its fixed preshape and closed posture ``n`` times.

        Parameters
        ----------
        grasp_type : str
            One of :attr:`grasp_types`.
        n : int
            How many pairs (>= 0).
        rng_or_seed : numpy.random.Generator or int or None
            The generator, or a seed for ``numpy.random.default_rng``; a seed
            gives the same postures every time.
        max_draws : int, optional
            Draws allowed before giving up (default ``100 * n + 100``).

        Returns
        -------
        q_preshape : ndarray, shape (n, J)
            Preshapes, inside the joint limits.
        q_closed : ndarray, shape (n, J)
            The closed posture of each preshape, inside the joint limits.

        Raises
        ------
        InputError
            For an unknown grasp type or a negative ``n``.
        RobotModelError
            When ``max_draws`` draws give fewer than ``n`` postures (the spread
            leaves too little room free of self-collision).
        """
        p = self._check_type(grasp_type)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"Expected n as an integer >= 0, got {n!r}")
        n = int(n)
        if p.spread is None:
            return np.tile(p.preshape, (n, 1)), np.tile(p.closed, (n, 1))
        rng = np.random.default_rng(rng_or_seed)
        lo = np.maximum(p.preshape - p.spread, self.lower)
        hi = np.minimum(p.preshape + p.spread, self.upper)
        delta = p.closed - p.preshape
        limit = 100 * n + 100 if max_draws is None else int(max_draws)
        pre, closed, draws = [], [], 0
        while len(pre) < n:
            if draws >= limit:
                raise RobotModelError(
                    f"Expected {n} postures of {grasp_type} on {self.name} in {limit} draws, "
                    f"got {len(pre)}; the posture spread leaves too little room free of "
                    "self-collision, narrow it"
                )
            draws += 1
            q = rng.uniform(lo, hi)
            qc = np.clip(q + delta, self.lower, self.upper)
            wide = self.opening(q, links=p.opposition)
            if wide < p.min_opening or self.opening(qc, links=p.opposition) >= wide:
                continue
            if self.self_collisions(q) or self.self_collisions(qc):
                continue
            pre.append(q)
            closed.append(qc)
        J = len(self.joint_names)
        return np.array(pre).reshape(n, J), np.array(closed).reshape(n, J)

    # ------------------------------------------------------------------ geometry

    def collision_hulls(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Per link: (name, vertices (V, 3) in the link frame, triangle faces (F, 3))."""
        return [(n, v.copy(), f.copy()) for n, v, f in self._hulls]

    def collision_pieces(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """One convex piece per URDF collision element: (link, vertices (V, 3) in the link
        frame, faces (F, 3)); a link may have several. The collision checks use these."""
        return [(n, v.copy(), f.copy()) for n, v, f in self._pieces]

    def parent_link(self, link: str) -> str | None:
        """The link a link hangs from (through one joint, fixed or moving); None for the root.

        Raises
        ------
        InputError
            For a name that is not a link of the hand.
        """
        try:
            return self._link_parent[link]
        except KeyError:
            raise InputError(f"Expected a link of {self.name} among {sorted(self._link_parent)}, "
                             f"got {link!r}") from None

    def _self_collision_pairs(self) -> np.ndarray:
        """Index pairs (i, j), i < j, of the collision pieces a self-collision check tests:
        pieces of different links that are not parent and child (those meet at their joint)."""
        names = [p[0] for p in self._pieces]
        pairs = [(i, j) for i in range(len(names)) for j in range(i + 1, len(names))
                 if names[i] != names[j] and self._link_parent.get(names[i]) != names[j]
                 and self._link_parent.get(names[j]) != names[i]]
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    def self_collisions(self, q) -> tuple[tuple[str, str], ...]:
        """The pairs of links whose collision pieces overlap at ``q``.

        Every pair of :meth:`collision_pieces` is tested with python-fcl (convex
        against convex, after a bounding-box cull), except pieces of one link and
        pieces of a link and its parent link, which meet at their joint.

        Parameters
        ----------
        q : array-like, shape (n,)
            Finger configuration, in :attr:`joint_names` order.

        Returns
        -------
        tuple of (str, str)
            The colliding link pairs, each once, in :attr:`link_names` order;
            empty when the hand is free of itself.
        """
        import fcl

        T = self.collision_piece_poses(q)
        if self._fcl_pieces is None:
            objects = []
            for _, v, f in self._pieces:
                faces = np.column_stack([np.full(len(f), 3), f]).ravel().tolist()
                objects.append(fcl.CollisionObject(fcl.Convex(v, len(f), faces)))
            self._fcl_pieces = objects
        lo = np.empty((len(self._pieces), 3))
        hi = np.empty((len(self._pieces), 3))
        for k, (_, v, _) in enumerate(self._pieces):
            w = v @ T[k, :3, :3].T + T[k, :3, 3]
            lo[k], hi[k] = w.min(axis=0), w.max(axis=0)
        i, j = self._self_pairs.T
        near = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
        request = fcl.CollisionRequest()
        found = set()
        for a, b in self._self_pairs[near]:
            la, lb = self._piece_link[a], self._piece_link[b]
            if (la, lb) in found:
                continue
            oa, ob = self._fcl_pieces[a], self._fcl_pieces[b]
            oa.setRotation(T[a, :3, :3])
            oa.setTranslation(T[a, :3, 3])
            ob.setRotation(T[b, :3, :3])
            ob.setTranslation(T[b, :3, 3])
            if fcl.collide(oa, ob, request, fcl.CollisionResult()):
                found.add((la, lb))
        return tuple((self.link_names[a], self.link_names[b]) for a, b in sorted(found))

    def collision_meshes(self, q) -> list[tuple[str, object]]:
        """Per link, its convex collision hull (``trimesh.Trimesh``) in the wrist frame at ``q``."""
        import trimesh

        T = self.collision_link_poses(q)
        out: list[tuple[str, object]] = []
        for (name, v, f), T_wrist_link in zip(self._hulls, T):
            out.append((name, trimesh.Trimesh(v @ T_wrist_link[:3, :3].T + T_wrist_link[:3, 3], f,
                                              process=False)))
        return out


# --------------------------------------------------------------------------- loading


@functools.lru_cache(maxsize=16)
def _load_cached(path: str) -> Hand:
    p = Path(path)
    description = read_manifest(p, RobotModelError, "hand description", allow_symlink=True)
    return Hand(description, p.parent, p)


def load_hand(name_or_path) -> Hand:
    """Load a hand by name (``"franka"``, ``"allegro"``) or from a description file.

    Parameters
    ----------
    name_or_path : str or Path or Hand
        A shipped hand's name, or the path to a JSON description (docs/hands.md).
        A :class:`Hand` is returned as it is.

    Returns
    -------
    Hand
        Loaded once per path and shared; treat it as read-only.
    """
    if isinstance(name_or_path, Hand):
        return name_or_path
    s = str(name_or_path)
    shipped = _HANDS_DIR / f"{s}.json"
    if shipped.is_file():
        return _load_cached(str(shipped))
    p = Path(s).expanduser()
    if p.suffix == ".json" and p.is_file():
        return _load_cached(str(p.resolve()))
    raise RobotModelError(
        f"Expected a hand name among {available_hands()} or a path to a .json description, "
        f"got {s!r}; see docs/hands.md for the file format"
    )

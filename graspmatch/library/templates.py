"""Grasp templates and the template library.

A :class:`Template` is the object's surface around the contacts of one
demonstrated grasp, cropped by a cube-shaped region of interest (ROI) centred
on the contacts and aligned with the wrist frame, and stored in the hand's
wrist frame (+z approach, +x closing) with everything needed to execute the
grasp again: the pre-grasp and retreat poses relative to the grasp, the grasp
type, the preshape and the demonstrated finger joints, the template's
oriented box, and optional tactile and kinesthetic readings. Templates are
attached to a *part cluster* (bodies, handles), the kind of part they grasp.

A :class:`TemplateLibrary` groups templates by cluster, hand and grasp type.
On disk it is a folder: a human-readable, versioned ``manifest.json`` and one
``.npy`` file per array (read with ``allow_pickle=False``; no pickle anywhere).
Loading checks everything and names the file and the JSON path of any fault.
Saving writes a temporary folder beside the target and swaps it in only when
it is complete, so an interrupted build leaves the previous library whole.
The format is documented in ``docs/library.md``.

Frames: ``wrist`` is the hand's wrist frame, ``obj`` the demonstration's
observation frame. Lengths in metres, angles in radians.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from graspmatch.core.surface import SurfaceDistribution
from graspmatch.exceptions import InputError, TemplateLibraryError, brief
from graspmatch.files import (check_id, check_output_folder, fsync_dir, load_npy, npy_bytes,
                              read_manifest, read_only, regular_file, replace_folder,
                              resolve_inside, write_durable)
from graspmatch.library.demos import Demonstration
from graspmatch.obb import OrientedBox
from graspmatch.poses import as_transform, invert, rotate_vectors, rotation_angle, transform_points
from graspmatch.robots.hands import GRASP_TYPES, load_hand

__all__ = [
    "APPROACH_CLASSES",
    "DEFAULT_CLUSTERS",
    "LIBRARY_FORMAT",
    "LIBRARY_VERSION",
    "Cluster",
    "SparseTemplateWarning",
    "Template",
    "TemplateLibrary",
    "TemplateSource",
    "build_library",
    "is_library_folder",
    "library_size",
    "make_template",
    "approach_class",
    "select_demonstrations",
]

LIBRARY_FORMAT = "graspmatch-templates"
LIBRARY_VERSION = 1
MANIFEST = "manifest.json"
ARRAY_DIR = "arrays"
DEMO_DIR = "demos"


#: The part classifier's file in a library folder (graspmatch.learn.parts writes it).
PART_CLASSIFIER = "part_classifier.json"
#: The entries of a library folder: what :meth:`TemplateLibrary.save` writes.
LIBRARY_ENTRIES = (MANIFEST, ARRAY_DIR, DEMO_DIR, PART_CLASSIFIER)
#: The entries that are files (the others are folders).
LIBRARY_FILES = (MANIFEST, PART_CLASSIFIER)
#: Weights of a template sum to 1 within this (they are normalised when made).
WEIGHT_SUM_TOLERANCE = 1e-6


def is_library_folder(path) -> bool:
    """Whether ``path`` is a folder graspmatch wrote as a template library.

    True when its ``manifest.json`` is a regular file naming the library
    format (``"format": "graspmatch-templates"`` and an integer version) and
    the folder holds nothing else than that manifest, the part classifier and
    the ``arrays`` and ``demos`` folders. Only such a folder is replaced by
    :meth:`TemplateLibrary.save` without ``force``.
    """
    root = Path(path)
    if not root.is_dir():
        return False
    for p in root.iterdir():
        if p.name not in LIBRARY_ENTRIES or p.is_symlink() \
                or p.is_dir() != (p.name not in LIBRARY_FILES):
            return False
    try:
        d = read_manifest(root / MANIFEST, TemplateLibraryError)
    except TemplateLibraryError:
        return False
    return (isinstance(d, dict) and d.get("format") == LIBRARY_FORMAT
            and isinstance(d.get("version"), int) and not isinstance(d.get("version"), bool))


class SparseTemplateWarning(UserWarning):
    """A template holds too few points to be matched stably.

    Alignment scores a pose by the scene density at the template's points; a
    template of a few dozen points fits many places equally well (the
    weakness the grasp-template work names for small ROIs and sparse sensor
    clouds). Grow ``roi_size``, sample the observation more densely, or drop
    the template.
    """


# --------------------------------------------------------------------------- small types


@dataclass(frozen=True)
class Cluster:
    """A part cluster: the kind of part a template grasps.

    Attributes
    ----------
    id : int
        Non-negative, unique in a library.
    name : str
        E.g. ``"body"``, ``"handle"``.
    parts : tuple of str
        Object part names that belong to it (``("body", "rim")``).
    """

    id: int
    name: str
    parts: tuple = ()

    def __post_init__(self):
        if not isinstance(self.id, (int, np.integer)) or isinstance(self.id, bool) or self.id < 0:
            raise InputError(f"Expected a cluster id >= 0, got {self.id!r}")
        object.__setattr__(self, "id", int(self.id))
        check_id(self.name, "Cluster.name", InputError)
        object.__setattr__(self, "parts", tuple(str(p) for p in self.parts))


#: Bodies (a rim belongs to its body: the container has no handle) and handles.
DEFAULT_CLUSTERS = (Cluster(0, "body", ("body", "rim")), Cluster(1, "handle", ("handle",)))


@dataclass(frozen=True)
class TemplateSource:
    """Where a template came from: the object, the demonstration and the part."""

    object: str = ""
    demo: str = ""
    part: str | None = None


def _translation(t) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


# --------------------------------------------------------------------------- template


@dataclass(frozen=True, eq=False)
class Template:
    """A grasp template: a surface patch in the wrist frame and how to grasp it.

    Attributes
    ----------
    id : str
        Unique in a library; letters, digits, ``_.-``.
    cluster_id : int
    cluster_name : str
    hand : str
    grasp_type : str
    points_wrist : ndarray of float32, shape (N, 3)
        Patch points, wrist frame, metres.
    normals_wrist : ndarray of float32, shape (N, 3)
        Unit normals (axial, kind "s2p"), wrist frame.
    weights : ndarray of float64, shape (N,)
        Kernel weights, summing to 1.
    h : float
        Position bandwidth of the patch's sampling, metres.
    obb_wrist : OrientedBox
        Oriented box of the points, wrist frame.
    T_wrist_pregrasp : ndarray, shape (4, 4)
        Pre-grasp wrist pose relative to the grasp (backed off along -z).
    T_wrist_retreat : ndarray, shape (4, 4)
        Retreat wrist pose relative to the grasp (lifted along world/object +z).
    q_preshape : ndarray, shape (n,)
        The hand's preshape of the grasp type.
    q_grasp : ndarray, shape (n,)
        The demonstrated finger joints.
    source : TemplateSource
    contacts_wrist : ndarray, shape (k, 3)
        The hand's contact points at ``q_grasp``, wrist frame, metres.
    roi_size : float
        Side of the cube ROI, metres.
    roi_centre_wrist : ndarray, shape (3,)
        Centre of the ROI (the contacts' centroid), wrist frame.
    tactile, kinesthetic : ndarray or None
        Readings of the demonstration, any shape.
    """

    id: str
    cluster_id: int
    cluster_name: str
    hand: str
    grasp_type: str
    points_wrist: np.ndarray
    normals_wrist: np.ndarray
    weights: np.ndarray
    h: float
    obb_wrist: OrientedBox
    T_wrist_pregrasp: np.ndarray
    T_wrist_retreat: np.ndarray
    q_preshape: np.ndarray
    q_grasp: np.ndarray
    source: TemplateSource = field(default_factory=TemplateSource)
    contacts_wrist: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    roi_size: float = 0.0
    roi_centre_wrist: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tactile: np.ndarray | None = None
    kinesthetic: np.ndarray | None = None

    def __post_init__(self):
        check_id(self.id, "Template.id", InputError)
        check_id(self.cluster_name, "Template.cluster_name", InputError)
        p = read_only(self.points_wrist, np.float32)
        n = read_only(self.normals_wrist, np.float32)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise InputError(f"Expected points_wrist with shape (N, 3), N > 0, got {p.shape}")
        if n.shape != p.shape:
            raise InputError(f"Expected normals_wrist with shape {p.shape}, got {n.shape}")
        w = read_only(self.weights, np.float64)
        if w.shape != (len(p),) or np.any(w < 0) or not w.sum() > 0:
            raise InputError(f"Expected non-negative weights with shape ({len(p)},), got {w.shape}")
        for name, v in (("points_wrist", p), ("normals_wrist", n), ("weights", w)):
            object.__setattr__(self, name, v)
        if not isinstance(self.obb_wrist, OrientedBox):
            raise InputError(f"Expected obb_wrist as an OrientedBox, "
                             f"got {type(self.obb_wrist).__name__}")
        for name in ("T_wrist_pregrasp", "T_wrist_retreat"):
            T = as_transform(getattr(self, name), name)
            object.__setattr__(self, name, read_only(T, np.float64))
        qp = read_only(self.q_preshape, np.float64)
        qg = read_only(self.q_grasp, np.float64)
        if qp.ndim != 1 or qp.shape != qg.shape:
            raise InputError(f"Expected q_preshape and q_grasp as vectors of one length, got "
                             f"{qp.shape} and {qg.shape}")
        object.__setattr__(self, "q_preshape", qp)
        object.__setattr__(self, "q_grasp", qg)
        c = read_only(self.contacts_wrist, np.float64).reshape(-1, 3)
        object.__setattr__(self, "contacts_wrist", c)
        object.__setattr__(self, "roi_centre_wrist", read_only(self.roi_centre_wrist, np.float64))
        object.__setattr__(self, "h", float(self.h))
        object.__setattr__(self, "roi_size", float(self.roi_size))
        object.__setattr__(self, "cluster_id", int(self.cluster_id))
        for name in ("tactile", "kinesthetic"):
            object.__setattr__(self, name, read_only(getattr(self, name), np.float64))

    def __len__(self):
        return len(self.points_wrist)

    def __repr__(self):
        return (f"Template({self.id!r}, cluster={self.cluster_name!r}, hand={self.hand!r}, "
                f"grasp_type={self.grasp_type!r}, {len(self)} points)")

    def __eq__(self, other):
        if not isinstance(other, Template):
            return NotImplemented
        return _template_entry(self, None) == _template_entry(other, None) and all(
            _same_array(getattr(self, k), getattr(other, k))
            for k in ("points_wrist", "normals_wrist", "weights", "tactile", "kinesthetic"))

    __hash__ = None

    def distribution(self, sigma=0.4, h=None):
        """The patch as a :class:`~graspmatch.core.surface.SurfaceDistribution` in the wrist frame.

        Parameters
        ----------
        sigma : float
            Orientation bandwidth, radians.
        h : float, optional
            Position bandwidth, metres (default the template's :attr:`h`).
        """
        return SurfaceDistribution(self.points_wrist.astype(np.float64),
                                   self.normals_wrist.astype(np.float64), self.weights,
                                   kind="s2p", h=self.h if h is None else h, sigma=sigma)

    def summary(self) -> dict:
        """A JSON-ready dict of the template's facts (no point arrays)."""
        d = _template_entry(self, None)
        d["n_points"] = len(self)
        return d


def _same_array(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)


# --------------------------------------------------------------------------- making templates


def _cluster_of(part, clusters):
    for c in clusters:
        if part in c.parts:
            return c
    return None


def _infer_part(demo, labels, points_wrist, contacts_wrist):
    """The part name most often labelled nearest the contacts, or None."""
    names = demo.observation.part_names
    known = labels >= 0
    if not names or not np.any(known):
        return None
    from scipy.spatial import cKDTree

    tree = cKDTree(points_wrist[known])
    _, idx = tree.query(contacts_wrist, k=min(5, int(known.sum())))
    votes = np.bincount(labels[known][np.asarray(idx).ravel()], minlength=len(names))
    return names[int(np.argmax(votes))]


def make_template(demo: Demonstration, roi_size=0.08, adaptive=False, *, adaptive_factor=0.75,
                  roi_limits=(0.04, 0.12), n_points=4000, pregrasp_distance=0.10,
                  retreat_height=0.15, min_points=100, clusters=DEFAULT_CLUSTERS,
                  template_id=None, seed=0, surface=None) -> Template:
    """A template from a demonstration.

    The hand's forward kinematics at the demonstrated joints gives the
    contact points (pad centres of the grasp type's contact links); the
    observation's surface (a mesh sampled evenly with ``n_points`` points and
    face normals, or a cloud with estimated normals) is moved to the wrist
    frame and cropped by a cube of side ``roi_size`` centred on the contacts'
    centroid, its axes those of the wrist frame.

    Parameters
    ----------
    demo : Demonstration
    roi_size : float
        Side of the cube ROI, metres (8 cm: a hand's span around its contacts).
    adaptive : bool
        Size the ROI from the grasped part instead: ``adaptive_factor`` times
        the largest side of the part's oriented box, clamped to ``roi_limits``.
    adaptive_factor : float
    roi_limits : (float, float)
        Smallest and largest adaptive ROI side, metres.
    n_points : int
        Points sampled on a mesh observation (the whole object).
    pregrasp_distance : float
        The pre-grasp backs off this far along the approach axis, metres.
    retreat_height : float
        The retreat lifts this far along world +z (the observation's +z when
        the demonstration has no ``T_world_obj``), metres.
    min_points : int
        Fewer points than this in the ROI give a :class:`SparseTemplateWarning`.
    clusters : sequence of Cluster
        Part name to cluster; the grasped part must belong to one.
    template_id : str, optional
        Default the demonstration's id.
    seed : int
        Seed of the mesh sampling.
    surface : (SurfaceDistribution, ndarray), optional
        ``demo.observation.surface(n_points, seed)`` computed already, to share
        it between demonstrations of one observation.

    Returns
    -------
    Template

    Raises
    ------
    InputError
        On an unknown hand or grasp type, joints of the wrong length, a part
        that cannot be told or belongs to no cluster, or an empty ROI.
    """
    if not isinstance(demo, Demonstration):
        raise InputError(f"Expected a Demonstration, got {type(demo).__name__}")
    hand = load_hand(demo.hand)
    if demo.grasp_type not in hand.grasp_types:
        raise InputError(f"Demonstration {demo.id!r}: hand {hand.name!r} offers grasp types "
                         f"{hand.grasp_types}, got {demo.grasp_type!r}")
    if demo.q_grasp.shape != (len(hand.joint_names),):
        raise InputError(f"Demonstration {demo.id!r}: expected q_grasp with "
                         f"{len(hand.joint_names)} values ({', '.join(hand.joint_names)}), "
                         f"got {demo.q_grasp.shape}")
    roi_size = float(roi_size)
    if not (math.isfinite(roi_size) and roi_size > 0):
        raise InputError(f"Expected a positive roi_size in metres, got {roi_size!r}")

    contacts_wrist = hand.contact_points(demo.q_grasp, demo.grasp_type)
    surface, labels = surface if surface is not None else demo.observation.surface(n_points, seed)
    T_wrist_obj = invert(demo.T_obj_wrist)
    points_wrist = transform_points(T_wrist_obj, surface.positions)
    normals_wrist = rotate_vectors(T_wrist_obj, surface.orientations)

    part = demo.part or _infer_part(demo, labels, points_wrist, contacts_wrist)
    if part is None:
        raise InputError(f"Demonstration {demo.id!r}: cannot tell which part was grasped (no "
                         "part name, no part labels); set Demonstration.part or label the "
                         "observation")
    cluster = _cluster_of(part, clusters)
    if cluster is None:
        raise InputError(f"Demonstration {demo.id!r}: part {part!r} belongs to no cluster of "
                         f"{[(c.name, c.parts) for c in clusters]}; add it to one")

    if adaptive:
        names = demo.observation.part_names
        sel = labels == (names.index(part) if part in names else -2)
        if np.count_nonzero(sel) < 3:
            raise InputError(f"Demonstration {demo.id!r}: adaptive ROI needs part labels for "
                             f"{part!r}; the observation has {np.count_nonzero(sel)} such points")
        extent = float(OrientedBox.from_points(surface.positions[sel]).extents.max())
        lo, hi = (float(v) for v in roi_limits)
        roi_size = float(np.clip(adaptive_factor * extent, lo, hi))

    centre = contacts_wrist.mean(axis=0)
    inside = np.all(np.abs(points_wrist - centre) <= 0.5 * roi_size, axis=1)
    n_in = int(np.count_nonzero(inside))
    if n_in == 0:
        raise InputError(f"Demonstration {demo.id!r}: the {roi_size * 100:.1f} cm ROI around the "
                         "contacts holds no observed point; check T_obj_wrist (frame and units) "
                         "or grow roi_size")
    if n_in < min_points:
        warnings.warn(f"Template {template_id or demo.id!r} holds {n_in} points, fewer than "
                      f"{min_points}: it may match unstably; grow roi_size (now "
                      f"{roi_size * 100:.1f} cm) or sample the object more densely",
                      SparseTemplateWarning, stacklevel=2)
    pts = points_wrist[inside].astype(np.float32)
    nrm = normals_wrist[inside].astype(np.float32)
    w = surface.weights[inside]
    w = w / w.sum()
    obb = OrientedBox.from_points(pts.astype(np.float64), "pca")

    if demo.T_world_obj is not None:
        up_obj = demo.T_world_obj[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    else:
        up_obj = np.array([0.0, 0.0, 1.0])
    up_wrist = T_wrist_obj[:3, :3] @ up_obj
    source = TemplateSource(demo.observation.object_name, demo.id, part)
    return Template(
        id=template_id or demo.id, cluster_id=cluster.id, cluster_name=cluster.name,
        hand=demo.hand, grasp_type=demo.grasp_type, points_wrist=pts, normals_wrist=nrm,
        weights=w, h=float(surface.h), obb_wrist=obb,
        T_wrist_pregrasp=_translation([0.0, 0.0, -float(pregrasp_distance)]),
        T_wrist_retreat=_translation(float(retreat_height) * up_wrist),
        q_preshape=hand.preshape(demo.grasp_type), q_grasp=demo.q_grasp, source=source,
        contacts_wrist=contacts_wrist, roi_size=roi_size, roi_centre_wrist=centre,
        tactile=demo.tactile, kinesthetic=demo.kinesthetic)


def _clusters_for(demos, clusters):
    """The given clusters plus one per part name they miss (sorted), in id order."""
    clusters = list(clusters)
    known = {p for c in clusters for p in c.parts}
    missing = sorted({d.part for d in demos if d.part is not None and d.part not in known})
    next_id = max((c.id for c in clusters), default=-1) + 1
    for i, part in enumerate(missing):
        clusters.append(Cluster(next_id + i, part, (part,)))
    return tuple(clusters)


def build_library(demos, roi_size=0.08, adaptive=False, clusters=DEFAULT_CLUSTERS,
                  progress=False, **kwargs) -> "TemplateLibrary":
    """A library with one template per demonstration.

    Parameters
    ----------
    demos : sequence of Demonstration
        Ids must be unique (they become the template ids).
    roi_size, adaptive
        See :func:`make_template`.
    clusters : sequence of Cluster
        Parts no cluster names get a cluster of their own.
    progress : bool
        A progress bar on stderr.
    kwargs
        Passed to :func:`make_template` (n_points, seed, min_points, ...).

    Returns
    -------
    TemplateLibrary
        Templates in the order of ``demos``; ``meta`` records the settings.
    """
    demos = list(demos)
    ids = [d.id for d in demos]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise InputError(f"Demonstration ids must be unique, these repeat: {dup}")
    clusters = _clusters_for(demos, clusters)
    iterator = demos
    if progress:
        from tqdm import tqdm

        iterator = tqdm(demos, desc="templates", unit="template", leave=False, disable=None)
    templates = [make_template(d, roi_size, adaptive, clusters=clusters, **kwargs)
                 for d in iterator]
    used = {t.cluster_id for t in templates}
    clusters = tuple(c for c in clusters if c.id in used or c in DEFAULT_CLUSTERS)
    meta = {"roi_size": float(roi_size), "adaptive": bool(adaptive)}
    meta.update({k: v for k, v in kwargs.items() if isinstance(v, (int, float, str, bool))})
    return TemplateLibrary(templates, clusters, meta)


def _pose_distance(Ta, Tb, metres_per_radian=0.05):
    return float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])
                 + metres_per_radian * rotation_angle(Ta[:3, :3], Tb[:3, :3]))


#: approach classes by the angle between the approach (wrist z, world frame) and straight
#: down: "top" under 30 degrees, "oblique" to 65, "side" beyond
APPROACH_CLASSES = ("top", "oblique", "side")


def approach_class(demo) -> str:
    """``"top"``, ``"oblique"`` or ``"side"``: where a demonstration's hand came from.

    The approach is the wrist's z axis in the world of the demonstration
    (``T_world_obj @ T_obj_wrist``); the class is its angle from straight down
    (see :data:`APPROACH_CLASSES`).
    """
    T_world_obj = np.eye(4) if demo.T_world_obj is None else np.asarray(demo.T_world_obj, float)
    z = T_world_obj[:3, :3] @ np.asarray(demo.T_obj_wrist, float)[:3, 2]
    angle = math.degrees(math.acos(float(np.clip(-z[2] / max(np.linalg.norm(z), 1e-12), -1, 1))))
    return "top" if angle < 30.0 else "oblique" if angle < 65.0 else "side"


def select_demonstrations(demos, per_cluster=5, clusters=DEFAULT_CLUSTERS) -> list:
    """Pick up to ``per_cluster`` varied demonstrations per (hand, cluster).

    Objects take turns, then each object's (part, grasp type, approach class)
    groups take turns (:func:`approach_class`: top, oblique and side approaches
    of a part are picked alike); within a group the first pick is the largest judge epsilon
    (``meta["epsilon"]``, when recorded) and each next one the wrist pose
    farthest from those already picked (translation plus 5 cm per radian).
    Deterministic: ties keep the input order.

    Returns
    -------
    list of Demonstration
        Grouped by hand, then cluster id, in pick order.
    """
    clusters = _clusters_for(demos, clusters)
    groups: dict = {}
    for d in demos:
        c = _cluster_of(d.part, clusters)
        if c is None:
            continue
        obj = d.observation.object_name
        groups.setdefault((d.hand, c.id), {}).setdefault(obj, {}).setdefault(
            (d.part, d.grasp_type, APPROACH_CLASSES.index(approach_class(d))), []).append(d)

    def ordered(group):
        eps = [float(d.meta.get("epsilon", 0.0)) for d in group]
        picked = [int(np.argmax(eps))]
        rest = [i for i in range(len(group)) if i != picked[0]]
        while rest:
            far = [min(_pose_distance(group[i].T_obj_wrist, group[j].T_obj_wrist) for j in picked)
                   for i in rest]
            picked.append(rest.pop(int(np.argmax(far))))
        return [group[i] for i in picked]

    out = []
    hands = list(dict.fromkeys(d.hand for d in demos))
    for hand in hands:
        for c in clusters:
            by_object = groups.get((hand, c.id))
            if not by_object:
                continue
            queues = {obj: [ordered(g) for _, g in sorted(sub.items(), key=lambda kv: kv[0])]
                      for obj, sub in by_object.items()}
            turn = {obj: 0 for obj in queues}
            chosen = []
            while len(chosen) < per_cluster and any(any(q) for q in queues.values()):
                for obj, qs in queues.items():
                    if len(chosen) >= per_cluster:
                        break
                    live = [q for q in qs if q]
                    if not live:
                        continue
                    q = live[turn[obj] % len(live)]
                    turn[obj] += 1
                    chosen.append(q.pop(0))
            out.extend(chosen)
    return out


# --------------------------------------------------------------------------- manifest entries


def _matrix(T) -> list:
    return np.asarray(T, dtype=np.float64).tolist()


def _template_entry(t: Template, files) -> dict:
    """The manifest entry of a template; ``files`` maps array names to {"file", "sha256"}."""
    files = files or {}
    return {
        "id": t.id,
        "cluster_id": t.cluster_id,
        "cluster_name": t.cluster_name,
        "hand": t.hand,
        "grasp_type": t.grasp_type,
        "n_points": len(t),
        "h": t.h,
        "points": files.get("points"),
        "normals": files.get("normals"),
        "weights": files.get("weights"),
        "obb_wrist": t.obb_wrist.to_dict(),
        "T_wrist_pregrasp": _matrix(t.T_wrist_pregrasp),
        "T_wrist_retreat": _matrix(t.T_wrist_retreat),
        "q_preshape": t.q_preshape.tolist(),
        "q_grasp": t.q_grasp.tolist(),
        "contacts_wrist": t.contacts_wrist.tolist(),
        "roi": {"size": t.roi_size, "centre_wrist": t.roi_centre_wrist.tolist()},
        "source": {"object": t.source.object, "demo": t.source.demo, "part": t.source.part},
        "tactile": files.get("tactile") if t.tactile is not None else None,
        "kinesthetic": files.get("kinesthetic") if t.kinesthetic is not None else None,
    }


class _Reader:
    """Checks manifest values, raising TemplateLibraryError with the file and JSON path."""

    def __init__(self, root: Path):
        self.root = root
        self.file = root / MANIFEST

    def fail(self, path, message):
        raise TemplateLibraryError(f"{self.file}: {path}: {message}")

    def key(self, d, k, path):
        if not isinstance(d, dict):
            self.fail(path, f"expected an object, got {type(d).__name__}")
        if k not in d:
            self.fail(path, f"missing key {k!r}")
        return d[k]

    def string(self, d, k, path):
        v = self.key(d, k, path)
        if not isinstance(v, str) or not v:
            self.fail(f"{path}.{k}", f"expected a non-empty string, got {brief(v)}")
        return v

    def ident(self, d, k, path):
        v = self.string(d, k, path)
        check_id(v, f"{self.file}: {path}.{k}", TemplateLibraryError)
        return v

    def number(self, d, k, path, positive=False):
        v = self.key(d, k, path)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"{path}.{k}", f"expected a finite number, got {brief(v)}")
        if positive and v <= 0:
            self.fail(f"{path}.{k}", f"expected a positive number, got {brief(v)}")
        return float(v)

    def integer(self, d, k, path):
        v = self.key(d, k, path)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            self.fail(f"{path}.{k}", f"expected an integer >= 0, got {brief(v)}")
        return v

    def array(self, d, k, path, shape):
        v = self.key(d, k, path)
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(f"{path}.{k}", f"expected numbers of shape {shape}, got {str(v)[:60]}")
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            self.fail(f"{path}.{k}", f"expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            self.fail(f"{path}.{k}", "holds NaN or inf")
        return a

    def transform(self, d, k, path):
        a = self.array(d, k, path, (4, 4))
        try:
            return as_transform(a, k)
        except InputError as exc:
            self.fail(f"{path}.{k}", str(exc))

    def file_array(self, d, k, path, optional=False):
        v = self.key(d, k, path)
        if v is None and optional:
            return None
        where = f"{self.file}: {path}.{k}"
        if not isinstance(v, dict) or not isinstance(v.get("file"), str) \
                or not isinstance(v.get("sha256"), str):
            self.fail(f"{path}.{k}",
                      f"expected {{\"file\": NAME, \"sha256\": HEX}}, got {brief(v)}")
        p = resolve_inside(self.root, v["file"], f"{where}.file", TemplateLibraryError)
        if p.is_symlink():
            self.fail(f"{path}.{k}.file", f"array file {v['file']!r} is a symbolic link; "
                      "array files must be regular files inside the library (rebuild it)")
        if not p.is_file():
            missing = "is missing" if not p.exists() else "is not a regular file"
            self.fail(f"{path}.{k}.file", f"array file {v['file']!r} {missing} in {self.root}")
        data = p.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if digest != v["sha256"]:
            self.fail(f"{path}.{k}.sha256", f"{v['file']} has checksum {digest[:12]}..., the "
                      f"manifest says {v['sha256'][:12]}...: the file changed or is corrupt; "
                      "rebuild the library")
        return load_npy(p, f"{where}.file ({v['file']})", TemplateLibraryError, data=data)


def _read_template(r: _Reader, e, path, clusters) -> Template:
    tid = r.ident(e, "id", path)
    cid = r.integer(e, "cluster_id", path)
    cname = r.string(e, "cluster_name", path)
    if cid not in clusters:
        r.fail(f"{path}.cluster_id",
               f"expected one of the clusters' ids {sorted(clusters)}, got {cid}")
    if clusters[cid].name != cname:
        r.fail(f"{path}.cluster_name",
               f"cluster {cid} is named {clusters[cid].name!r}, got {brief(cname)}")
    hand = r.string(e, "hand", path)
    gt = r.string(e, "grasp_type", path)
    if gt not in GRASP_TYPES:
        r.fail(f"{path}.grasp_type", f"expected one of {GRASP_TYPES}, got {brief(gt)}")
    n = r.integer(e, "n_points", path)
    h = r.number(e, "h", path, positive=True)
    pts = r.file_array(e, "points", path)
    nrm = r.file_array(e, "normals", path)
    w = r.file_array(e, "weights", path)
    for k, a, want in (("points", pts, (n, 3)), ("normals", nrm, (n, 3)), ("weights", w, (n,))):
        if a.shape != want:
            r.fail(f"{path}.{k}",
                   f"expected an array of shape {want} (n_points = {n}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            r.fail(f"{path}.{k}", "holds NaN or inf")
    if pts.dtype != np.float32 or nrm.dtype != np.float32 or w.dtype != np.float64:
        r.fail(f"{path}.points", f"expected float32 points and normals and float64 weights, got "
               f"{pts.dtype}, {nrm.dtype}, {w.dtype}")
    lengths = np.linalg.norm(nrm.astype(np.float64), axis=1)
    if n and np.abs(lengths - 1).max() > 1e-3:
        r.fail(f"{path}.normals", f"expected unit normals, lengths range {lengths.min():.3g} to "
               f"{lengths.max():.3g}")
    if np.any(w < 0) or not w.sum() > 0:
        r.fail(f"{path}.weights", "expected non-negative weights with a positive sum")
    total = float(w.sum())
    if abs(total - 1.0) > WEIGHT_SUM_TOLERANCE:
        r.fail(f"{path}.weights", f"the weights of template {tid!r} sum to {total:.9g}, "
               f"expected 1 (within {WEIGHT_SUM_TOLERANCE:g}); rebuild the library")
    box = r.key(e, "obb_wrist", path)
    try:
        obb = OrientedBox.from_dict(box)
    except (ValueError, TypeError) as exc:
        r.fail(f"{path}.obb_wrist", str(exc))
    qp = r.array(e, "q_preshape", path, (None,))
    qg = r.array(e, "q_grasp", path, (len(qp),))
    contacts = r.array(e, "contacts_wrist", path, (None, 3))
    roi = r.key(e, "roi", path)
    roi_size = r.number(roi, "size", f"{path}.roi", positive=True)
    roi_centre = r.array(roi, "centre_wrist", f"{path}.roi", (3,))
    src = r.key(e, "source", path)
    if not isinstance(src, dict):
        r.fail(f"{path}.source", f"expected an object, got {brief(src)}")
    for k in ("object", "demo"):
        if not isinstance(src.get(k, ""), str):
            r.fail(f"{path}.source.{k}", f"expected a string, got {brief(src.get(k))}")
    if src.get("part") is not None and not isinstance(src.get("part"), str):
        r.fail(f"{path}.source.part", f"expected a string or null, got {brief(src.get('part'))}")
    source = TemplateSource(src.get("object", ""), src.get("demo", ""), src.get("part"))
    extra = {}
    for k in ("tactile", "kinesthetic"):
        a = r.file_array(e, k, path, optional=True)
        if a is not None and not np.all(np.isfinite(a)):
            r.fail(f"{path}.{k}", "holds NaN or inf")
        extra[k] = a
    try:
        return Template(tid, cid, cname, hand, gt, pts, nrm, w, h, obb,
                        r.transform(e, "T_wrist_pregrasp", path),
                        r.transform(e, "T_wrist_retreat", path), qp, qg, source, contacts,
                        roi_size, roi_centre, extra["tactile"], extra["kinesthetic"])
    except InputError as exc:
        r.fail(path, str(exc))


# --------------------------------------------------------------------------- library


def _write_array(folder: Path, name: str, arr: np.ndarray) -> dict:
    """Write ``arr`` as ``folder/arrays/name``; returns its manifest entry."""
    data = npy_bytes(arr)
    write_durable(folder / ARRAY_DIR / name, data)
    return {"file": f"{ARRAY_DIR}/{name}", "sha256": hashlib.sha256(data).hexdigest()}


class TemplateLibrary:
    """Templates grouped by part cluster, hand and grasp type.

    Parameters
    ----------
    templates : iterable of Template
        Ids must be unique.
    clusters : sequence of Cluster, optional
        Default: :data:`DEFAULT_CLUSTERS` plus one per other cluster the
        templates name. Every template's ``cluster_id`` must be among them,
        under the same name.
    meta : Mapping, optional
        JSON-able facts about the build (settings), stored in the manifest.
    """

    def __init__(self, templates=(), clusters=None, meta=None):
        templates = tuple(templates)
        for t in templates:
            if not isinstance(t, Template):
                raise InputError(f"Expected Template objects, got {type(t).__name__}")
        ids = [t.id for t in templates]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise InputError(f"Template ids must be unique in a library, these repeat: {dup}")
        if clusters is None:
            found = {c.id: c for c in DEFAULT_CLUSTERS}
            for t in templates:
                found.setdefault(t.cluster_id, Cluster(t.cluster_id, t.cluster_name, ()))
            clusters = found.values()
        clusters = tuple(sorted(clusters, key=lambda c: c.id))
        by_id = {}
        for c in clusters:
            if not isinstance(c, Cluster):
                raise InputError(f"Expected Cluster objects, got {type(c).__name__}")
            if c.id in by_id or c.name in {x.name for x in by_id.values()}:
                raise InputError(f"Cluster ids and names must be unique, {c} repeats one")
            by_id[c.id] = c
        for t in templates:
            c = by_id.get(t.cluster_id)
            if c is None or c.name != t.cluster_name:
                raise InputError(f"Template {t.id!r} names cluster {t.cluster_id} "
                                 f"{t.cluster_name!r}, which the library's clusters "
                                 f"{[(x.id, x.name) for x in clusters]} do not hold")
        self._templates = templates
        self._by_id = {t.id: t for t in templates}
        self._clusters = clusters
        self.meta = MappingProxyType(dict(meta or {}))

    # ------------------------------------------------------------------ queries
    def __len__(self):
        return len(self._templates)

    def __iter__(self):
        return iter(self._templates)

    def __contains__(self, template_id):
        return template_id in self._by_id

    def __getitem__(self, template_id) -> Template:
        try:
            return self._by_id[template_id]
        except KeyError:
            raise KeyError(f"No template {template_id!r} in the library; ids are "
                           f"{list(self._by_id)[:10]}{' ...' if len(self) > 10 else ''}") from None

    def __eq__(self, other):
        if not isinstance(other, TemplateLibrary):
            return NotImplemented
        return (self._clusters == other._clusters and dict(self.meta) == dict(other.meta)
                and len(self) == len(other)
                and all(a == b for a, b in zip(self._templates, other._templates)))

    __hash__ = None

    def __repr__(self):
        per = ", ".join(f"{c.name}: {len(self.select(cluster=c.id))}" for c in self._clusters)
        return f"TemplateLibrary({len(self)} templates; {per})"

    @property
    def templates(self) -> tuple:
        """All templates, in library order."""
        return self._templates

    @property
    def ids(self) -> tuple:
        return tuple(self._by_id)

    @property
    def clusters(self) -> tuple:
        """The part clusters (:class:`Cluster`), by id."""
        return self._clusters

    def cluster(self, key) -> Cluster:
        """A cluster by id (int) or name (str)."""
        for c in self._clusters:
            if c.name == key if isinstance(key, str) else c.id == key:
                return c
        raise KeyError(f"No cluster {key!r}; clusters are "
                       f"{[(c.id, c.name) for c in self._clusters]}")

    def cluster_of_part(self, part: str) -> Cluster | None:
        """The cluster an object part name belongs to, or None."""
        return _cluster_of(part, self._clusters)

    def select(self, cluster=None, grasp_type=None, hand=None) -> list:
        """Templates matching every given criterion, in library order.

        Parameters
        ----------
        cluster : int or str, optional
            Cluster id or name.
        grasp_type : str, optional
        hand : str, optional

        Returns
        -------
        list of Template
            Possibly empty.
        """
        cid = None if cluster is None else self.cluster(cluster).id
        return [t for t in self._templates
                if (cid is None or t.cluster_id == cid)
                and (grasp_type is None or t.grasp_type == grasp_type)
                and (hand is None or t.hand == hand)]

    # ---------------------------------------------------------------------- I/O
    def manifest(self, files=None, demos=()) -> dict:
        """The manifest dict (``files``: per template id, its array entries)."""
        files = files or {}
        return {
            "format": LIBRARY_FORMAT,
            "version": LIBRARY_VERSION,
            "units": "m",
            "frames": "every template's points, normals, box, contacts and poses are in its "
                      "hand's wrist frame (+z approach, +x closing)",
            "clusters": [{"id": c.id, "name": c.name, "parts": list(c.parts)}
                         for c in self._clusters],
            "templates": [_template_entry(t, files.get(t.id)) for t in self._templates],
            "demonstrations": list(demos),
            "meta": dict(self.meta),
        }

    def save(self, path, demonstrations=(), force=False, extra_files=None) -> Path:
        """Write the library to the folder ``path``, replacing it only once complete.

        Everything is written to a temporary folder beside ``path``, which then
        takes its place (the old folder is kept until the new one is in place,
        then removed). An error or a kill during writing leaves the old
        library as it was.

        Parameters
        ----------
        path : str or Path
            A new folder, an empty one, or an existing template library
            (:func:`is_library_folder`).
        demonstrations : sequence of Demonstration
            Also written, to ``demos/<id>.json`` inside the library.
        force : bool
            Replace the contents of any other folder too.
        extra_files : dict of str to bytes, optional
            Files written beside the manifest in the same swap: the part
            classifier (:data:`PART_CLASSIFIER`).

        Returns
        -------
        Path

        Raises
        ------
        TemplateLibraryError
            When ``path`` is a symbolic link, not a folder, or (without
            ``force``) a non-empty folder that is not a template library.
        """
        target = check_output_folder(path, is_library_folder, force,
                                     what="a graspmatch template library",
                                     fix="pass force=True", error=TemplateLibraryError)
        extra = dict(extra_files or {})
        for name in extra:
            if not isinstance(name, str) or name not in LIBRARY_FILES or name == MANIFEST:
                raise TemplateLibraryError(f"Expected an extra library file among "
                                           f"{[f for f in LIBRARY_FILES if f != MANIFEST]}, "
                                           f"got {name!r}")
        return replace_folder(target, lambda folder: self._write(folder, demonstrations, extra))

    def _write(self, folder: Path, demonstrations, extra=None):
        (folder / ARRAY_DIR).mkdir()
        files = {}
        for t in self._templates:
            entry = {
                "points": _write_array(folder, f"{t.id}.points.npy", t.points_wrist),
                "normals": _write_array(folder, f"{t.id}.normals.npy", t.normals_wrist),
                "weights": _write_array(folder, f"{t.id}.weights.npy", t.weights),
            }
            for k in ("tactile", "kinesthetic"):
                a = getattr(t, k)
                if a is not None:
                    entry[k] = _write_array(folder, f"{t.id}.{k}.npy", a)
            files[t.id] = entry
        names = []
        if demonstrations:
            (folder / DEMO_DIR).mkdir()
            for d in demonstrations:
                d.save(folder / DEMO_DIR / f"{d.id}.json")
                names.append(f"{DEMO_DIR}/{d.id}.json")
        for name, data in (extra or {}).items():
            write_durable(folder / name, data)
        text = json.dumps(self.manifest(files, names), indent=1) + "\n"
        write_durable(folder / MANIFEST, text.encode("utf-8"))
        fsync_dir(folder)

    @classmethod
    def load(cls, path) -> "TemplateLibrary":
        """Read and check a library folder.

        Raises
        ------
        TemplateLibraryError
            Naming the file and the JSON path of the first fault found: bad
            JSON, an unknown format or version, a missing or malformed key, an
            unknown grasp type, an array file that is missing, corrupt, of the
            wrong shape or outside the folder.
        """
        root = Path(path)
        r = _Reader(root)
        if not root.is_dir():
            raise TemplateLibraryError(f"{root}: no such template library folder")
        if not r.file.is_file() and not r.file.is_symlink():
            raise TemplateLibraryError(f"{r.file}: missing; {root} is not a template library "
                                       "(build one with `graspmatch library build`)")
        d = read_manifest(r.file, TemplateLibraryError, "template library manifest")
        if not isinstance(d, dict):
            raise TemplateLibraryError(f"{r.file}: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != LIBRARY_FORMAT:
            r.fail("format", f"expected {LIBRARY_FORMAT!r}, got {brief(d.get('format'))}")
        if d.get("version") != LIBRARY_VERSION:
            r.fail("version", f"expected {LIBRARY_VERSION}, got {brief(d.get('version'))}; this "
                   f"graspmatch reads version {LIBRARY_VERSION}")
        if d.get("units", "m") != "m":
            r.fail("units", f"expected 'm', got {brief(d.get('units'))}")
        raw = r.key(d, "clusters", "$")
        if not isinstance(raw, list):
            r.fail("clusters", f"expected a list, got {type(raw).__name__}")
        clusters = {}
        for i, c in enumerate(raw):
            p = f"clusters[{i}]"
            cid = r.integer(c, "id", p)
            name = r.ident(c, "name", p)
            parts = c.get("parts", []) if isinstance(c, dict) else []
            if not isinstance(parts, list) or not all(isinstance(x, str) for x in parts):
                r.fail(f"{p}.parts", f"expected a list of part names, got {brief(parts)}")
            if cid in clusters:
                r.fail(f"{p}.id", f"cluster id {cid} repeats")
            if name in {x.name for x in clusters.values()}:
                r.fail(f"{p}.name", f"cluster name {name!r} repeats")
            clusters[cid] = Cluster(cid, name, tuple(parts))
        entries = r.key(d, "templates", "$")
        if not isinstance(entries, list):
            r.fail("templates", f"expected a list, got {type(entries).__name__}")
        templates, seen = [], {}
        for i, e in enumerate(entries):
            t = _read_template(r, e, f"templates[{i}]", clusters)
            if t.id in seen:
                r.fail(f"templates[{i}].id", f"id {t.id!r} repeats templates[{seen[t.id]}]")
            seen[t.id] = i
            templates.append(t)
        demos = d.get("demonstrations", [])
        if not isinstance(demos, list):
            r.fail("demonstrations", f"expected a list of file names, got {type(demos).__name__}")
        for i, name in enumerate(demos):
            regular_file(resolve_inside(root, name, f"{r.file}: demonstrations[{i}]",
                                        TemplateLibraryError),
                         f"{r.file}: demonstrations[{i}]", TemplateLibraryError)
        meta = d.get("meta", {})
        if not isinstance(meta, dict):
            r.fail("meta", f"expected an object, got {type(meta).__name__}")
        return cls(templates, clusters.values(), meta)

    def demonstration_files(self, path) -> list:
        """The demonstration files a saved library lists (paths inside ``path``)."""
        root = Path(path)
        d = read_manifest(root / MANIFEST, TemplateLibraryError, "template library manifest")
        names = d.get("demonstrations", []) if isinstance(d, dict) else None
        if not isinstance(names, list):
            raise TemplateLibraryError(f"{root / MANIFEST}: demonstrations: expected a list of "
                                       f"file names, got {brief(names)}")
        return [regular_file(resolve_inside(root, n, f"{root / MANIFEST}: demonstrations[{i}]",
                                            TemplateLibraryError),
                             f"{root / MANIFEST}: demonstrations[{i}]", TemplateLibraryError)
                for i, n in enumerate(names)]


def library_size(path) -> dict:
    """Bytes on disk of a library folder: ``{"total", "arrays", "demos", "manifest"}``."""
    root = Path(path)
    out = {"total": 0, "arrays": 0, "demos": 0, "manifest": 0}
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.is_symlink():
            n = p.stat().st_size
            out["total"] += n
            rel = p.relative_to(root).parts
            if rel[0] == ARRAY_DIR:
                out["arrays"] += n
            elif rel[0] == DEMO_DIR:
                out["demos"] += n
            elif rel[0] == MANIFEST:
                out["manifest"] += n
    return out

"""Factorised grasp sampling: posture, then position, then rotation, each conditioned on the last.

After Dimou et al. (2022), successful grasps ``G = (G_c, G_pos, G_rot)`` of an
object are modelled as

    P(G | C) = P(G_c | C) P(G_pos | G_c, C) P(G_rot | G_c, G_pos, C)

with ``C`` the grasp type and the object's properties (:class:`ObjectProperties`:
its extents and mass, and with ``condition="shape"`` a coarse shape descriptor
of its view, :func:`shape_descriptor`; never its identity), ``G_c`` the finger
posture (the preshape the grasp closed from, where the training grasps record it),
``G_pos`` the grasp centre (the grasp type's preshape opposition-pad
midpoint, where the heuristic puts the part it grasps) in the object frame,
and ``G_rot`` the wrist rotation as a unit quaternion ``quat_wxyz``. Each
factor is its own model, and sampling runs the chain:

* **posture** ``P(G_c | C)`` and **position** ``P(G_pos | G_c, C)``: Gaussian
  mixtures fitted on the joint (condition, output) space, conditioned
  analytically (the conditional of a Gaussian mixture is a Gaussian mixture);
  the number of components is chosen by BIC.
* **rotation** ``P(G_rot | G_c, G_pos, C)``: a von Mises-Fisher distribution
  on S^3 whose mean direction and concentration are predicted from the
  condition by kernel regression (Nadaraya-Watson) over the training grasps:
  a training grasp is drawn with probability proportional to its kernel
  weight, the neighbours whose rotation lies within ``mode_angle`` of its
  rotation are averaged (sign-aligned, kernel-weighted) into the mean
  direction, and their spread gives kappa (:func:`graspmatch.learn.vmf.fit_vmf`).
  Drawing the anchor first keeps distinct rotation modes (a parallel-jaw
  gripper turned by 180 degrees, two spins of one approach) from being
  averaged into a rotation between them that holds nothing.

Baselines in the same code (:data:`VARIANTS`): ``"joint"`` (one Gaussian
mixture over posture, position and the quaternion as a 4-vector, conditioned
on ``C``), ``"two_model"`` (posture; then position and quaternion given
posture) and ``"factorised_no_vmf"`` (the factorised chain with the rotation
drawn from a Gaussian mixture over the quaternion instead of the vMF).
Quaternions leaving a Gaussian mixture are renormalised.

Frames: ``obj`` is the object frame (z up, origin at the centre of the bottom
face for catalogue objects); ``wrist`` is the hand's wrist frame. Metres,
radians, kilograms. Models are saved as ``.npz`` files without pickle
(:meth:`GraspSampler.save`); see ``docs/sampler.md``.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp

from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.files import MAX_JSON_DEPTH, check_output_file, json_depth, read_only
from graspmatch.learn.vmf import (align_signs, corrected_resultant, kappa_from_resultant,
                                  sample_vmf, vmf_log_pdf)
from graspmatch.pointio import read_npz, write_npz
from graspmatch.poses import as_transform, matrix_to_quat_wxyz, quat_wxyz_to_matrix
from graspmatch.robots.hands import load_hand

__all__ = [
    "DATASET_FORMAT",
    "DATASET_VERSION",
    "MODEL_FORMAT",
    "VARIANTS",
    "GaussianMixture",
    "GraspDataset",
    "GraspSampler",
    "ObjectProperties",
    "SampledGrasp",
    "SamplerConfig",
    "fit_gaussian_mixture",
    "npz_format",
    "sample_wrist_poses",
    "shape_descriptor",
    "sorted_frame",
    "AXES",
    "SHAPE_FEATURES",
]

VARIANTS = ("factorised", "joint", "two_model", "factorised_no_vmf")
DATASET_VERSION = 3  # 3: the shape descriptor per grasp
DATASET_FORMAT = "graspmatch-grasp-dataset"
MODEL_FORMAT = "graspmatch-grasp-sampler"
MODEL_VERSION = 1
SHAPE_FEATURES = ("pca_ratio_2", "pca_ratio_3", "d2_mean", "d2_spread")
CONDITIONS = ("size", "shape")
N_CONDITION = {"size": 4, "shape": 4 + len(SHAPE_FEATURES)}


def shape_descriptor(points, seed=0, pairs=4000) -> np.ndarray:
    """A coarse, continuous shape descriptor (4,) of an object's points (:data:`SHAPE_FEATURES`).

    From the points an object shows (a depth view or a surface sample), in
    any frame, with no identity in it:

    - ``pca_ratio_2``, ``pca_ratio_3``: square roots of the second and third
      principal variances over the first (1, 1 for a ball; near 0 for a rod's
      third); the object's proportions whatever its orientation;
    - ``d2_mean``, ``d2_spread``: the mean and the standard deviation of the
      distances between ``pairs`` random point pairs (Osada et al.'s D2 shape
      distribution), over the largest principal extent: how the material is
      spread (a hollow rim and a solid block of one size differ).

    Parameters
    ----------
    points : array_like, shape (n, 3)
        At least 10 finite points, metres.
    seed : int
        Seeds the pair draw, so the same points give the same descriptor.
    pairs : int

    Returns
    -------
    ndarray, shape (4,)
    """
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 10 or not np.all(np.isfinite(x)):
        raise InputError(f"Expected at least 10 finite points (n, 3) for a shape descriptor, "
                         f"got shape {x.shape}")
    c = x - x.mean(axis=0)
    w, v = np.linalg.eigh(c.T @ c / len(c))
    w = np.maximum(w[::-1], 0.0)
    if w[0] <= 0:
        raise InputError("Expected points that span a shape, got one point repeated")
    along = c @ v[:, ::-1][:, 0]
    length = float(along.max() - along.min())
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(x), pairs)
    j = rng.integers(0, len(x), pairs)
    d = np.linalg.norm(x[i] - x[j], axis=1) / length
    return np.array([math.sqrt(w[1] / w[0]), math.sqrt(w[2] / w[0]), d.mean(), d.std()])


# --------------------------------------------------------------------------- condition


@dataclass(frozen=True)
class ObjectProperties:
    """What the samplers know of an object: its size and its mass.

    Attributes
    ----------
    extents : ndarray, shape (3,)
        Axis-aligned size in the object frame, sorted largest first, metres.
    mass : float
        Kilograms.
    name : str
        For messages and reports only.
    bounds : ndarray, shape (2, 3), or None
        Axis-aligned box in the object frame (min row, max row), metres;
        needed by samplers whose positions are box-relative
        (``SamplerConfig.position_frame="box"``) and by the ``"shape"``
        condition.
    shape : ndarray, shape (4,), or None
        :func:`shape_descriptor` of the object's view; needed by the
        ``"shape"`` condition (:func:`graspmatch.sim.grasp_data.object_properties`
        gives a simulated object's).
    """

    extents: np.ndarray
    mass: float
    name: str = ""
    bounds: np.ndarray | None = None
    shape: np.ndarray | None = None

    def __post_init__(self):
        e = np.asarray(self.extents, dtype=np.float64)
        if e.shape != (3,) or not np.all(np.isfinite(e)) or np.any(e <= 0):
            raise InputError(f"Expected three positive extents in metres, got {self.extents!r}")
        m = float(self.mass)
        if not math.isfinite(m) or m <= 0:
            raise InputError(f"Expected a positive mass in kg, got {self.mass!r}")
        e = np.sort(e)[::-1].copy()
        e.setflags(write=False)
        object.__setattr__(self, "extents", e)
        object.__setattr__(self, "mass", m)
        if self.bounds is not None:
            b = np.asarray(self.bounds, dtype=np.float64)
            if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
                raise InputError(f"Expected bounds (2, 3) as min and max corners in metres, "
                                 f"max > min, got {self.bounds!r}")
            object.__setattr__(self, "bounds", read_only(b))
        if self.shape is not None:
            d = np.asarray(self.shape, dtype=np.float64)
            if d.shape != (len(SHAPE_FEATURES),) or not np.all(np.isfinite(d)):
                raise InputError(f"Expected a shape descriptor of {len(SHAPE_FEATURES)} finite "
                                 f"numbers {SHAPE_FEATURES}, got {self.shape!r}")
            object.__setattr__(self, "shape", read_only(d))

    @classmethod
    def of(cls, obj) -> "ObjectProperties":
        """From an ObjectProperties, a ``SimObject``, or a mapping.

        A mapping needs ``"extents"`` (3,) and ``"mass"``; ``"name"`` and
        ``"bounds"`` (2, 3) are optional. A ``SimObject`` (any object with
        ``extents`` and ``mass``) gives its mesh's bounds. Catalogue names
        belong to the simulated world:
        :func:`graspmatch.sim.grasp_data.object_properties` takes them.
        """
        if isinstance(obj, ObjectProperties):
            return obj
        if isinstance(obj, str):
            raise InputError(f"Expected an object, got the catalogue name {obj!r}; pass "
                             f"graspmatch.sim.grasp_data.object_properties({obj!r}) or "
                             f"graspmatch.sim.objects.make_object({obj!r})")
        if isinstance(obj, dict):
            try:
                return cls(obj["extents"], obj["mass"], str(obj.get("name", "")),
                           obj.get("bounds"), obj.get("shape"))
            except KeyError as e:
                raise InputError(f"Expected object properties with 'extents' and 'mass', "
                                 f"missing {e.args[0]!r}") from None
        if hasattr(obj, "extents") and hasattr(obj, "mass"):
            mesh = getattr(obj, "mesh", None)
            bounds = None if mesh is None else np.asarray(mesh.bounds, dtype=np.float64)
            return cls(obj.extents, obj.mass, str(getattr(obj, "name", "")), bounds)
        raise InputError(f"Expected an object (SimObject, ObjectProperties or a mapping with "
                         f"extents and mass), got {type(obj).__name__}")

    @property
    def condition(self) -> np.ndarray:
        """The ``"size"`` condition vector ``C`` (4,): sorted extents (m) and mass (kg)."""
        return np.concatenate([self.extents, [self.mass]])

    def features(self, condition="size") -> np.ndarray:
        """The condition vector ``C`` of ``condition`` (see :class:`SamplerConfig`).

        ``"size"`` (4,): sorted extents and mass. ``"shape"`` (8,): the box's
        extents along the object frame's x, y, z (from ``bounds``), the mass,
        and the shape descriptor.
        """
        if condition == "size":
            return self.condition
        if condition != "shape":
            raise InputError(f"Expected a condition among {CONDITIONS}, got {condition!r}")
        if self.bounds is None or self.shape is None:
            raise InputError(f"The 'shape' condition needs the bounds and the shape descriptor "
                             f"of {self.name or 'the object'}; use "
                             "graspmatch.sim.grasp_data.object_properties or give "
                             "ObjectProperties(..., bounds=, shape=shape_descriptor(view))")
        return np.concatenate([self.bounds[1] - self.bounds[0], [self.mass], self.shape])


# --------------------------------------------------------------------------- dataset


@dataclass(frozen=True, eq=False)
class GraspDataset:
    """Successful grasps of one hand, one row per grasp.

    Attributes
    ----------
    hand : str
    joint_names : tuple of str
    lower, upper : ndarray, shape (j,)
        Joint limits of the hand (radians or metres).
    centres_wrist : dict of str to ndarray (3,)
        Per grasp type, the grasp centre in the wrist frame (the preshape's
        opposition-pad midpoint), metres.
    grasp_type : ndarray of str, shape (N,)
    object_name : ndarray of str, shape (N,)
    extents : ndarray, shape (N, 3)
        The grasped object's extents, sorted largest first on construction, metres.
    mass : ndarray, shape (N,)
        The grasped object's mass, kg.
    q : ndarray, shape (N, j)
        The grasp posture: the preshape the hand closed from where the
        demonstration records it (the heuristic's do, ``meta["q_preshape"]``;
        the hand executes it with :meth:`graspmatch.robots.hands.Hand.executed_postures`),
        else the finger joints at the grasp.
    T_obj_wrist : ndarray, shape (N, 4, 4)
        Wrist poses in the object frame.
    bounds : ndarray, shape (N, 2, 3), optional
        The grasped object's axis-aligned box in its frame (min, max),
        metres; NaN where unknown (default).
    shape : ndarray, shape (N, 4), optional
        The grasped object's :func:`shape_descriptor`; NaN where unknown (default).
    """

    hand: str
    joint_names: tuple
    lower: np.ndarray
    upper: np.ndarray
    centres_wrist: dict
    grasp_type: np.ndarray
    object_name: np.ndarray
    extents: np.ndarray
    mass: np.ndarray
    q: np.ndarray
    T_obj_wrist: np.ndarray
    bounds: np.ndarray | None = None
    shape: np.ndarray | None = None

    def __post_init__(self):
        j = len(self.joint_names)
        object.__setattr__(self, "joint_names", tuple(str(n) for n in self.joint_names))
        object.__setattr__(self, "lower", read_only(self.lower))
        object.__setattr__(self, "upper", read_only(self.upper))
        if self.lower.shape != (j,) or self.upper.shape != (j,):
            raise InputError(f"Expected joint limits of shape ({j},), got {self.lower.shape} "
                             f"and {self.upper.shape}")
        object.__setattr__(self, "centres_wrist",
                           {str(k): read_only(v) for k, v in dict(self.centres_wrist).items()})
        gt = np.asarray(self.grasp_type, dtype=str)
        n = len(gt)
        object.__setattr__(self, "grasp_type", read_only(gt, str))
        object.__setattr__(self, "object_name", read_only(np.asarray(self.object_name, str), str))
        ext = -np.sort(-np.asarray(self.extents, float).reshape(-1, 3), axis=1)  # largest first
        object.__setattr__(self, "extents", read_only(ext))
        object.__setattr__(self, "mass", read_only(np.asarray(self.mass, float).reshape(-1)))
        object.__setattr__(self, "q", read_only(np.asarray(self.q, float).reshape(-1, j)))
        T = np.asarray(self.T_obj_wrist, dtype=np.float64).reshape(-1, 4, 4)
        object.__setattr__(self, "T_obj_wrist", read_only(as_transform(T, "T_obj_wrist", batch=True)
                                                        if len(T) else T))
        b = (np.full((n, 2, 3), np.nan) if self.bounds is None
             else np.asarray(self.bounds, dtype=np.float64).reshape(-1, 2, 3))
        object.__setattr__(self, "bounds", read_only(b))
        nf = len(SHAPE_FEATURES)
        d = (np.full((n, nf), np.nan) if self.shape is None
             else np.asarray(self.shape, dtype=np.float64).reshape(-1, nf))
        object.__setattr__(self, "shape", read_only(d))
        for name in ("object_name", "extents", "mass", "q", "T_obj_wrist", "bounds", "shape"):
            if len(getattr(self, name)) != n:
                raise InputError(f"Expected {n} rows in {name} (one per grasp), "
                                 f"got {len(getattr(self, name))}")
        missing = sorted(set(gt.tolist()) - set(self.centres_wrist))
        if missing:
            raise InputError(f"Expected a grasp centre for every grasp type, missing {missing}")

    def __len__(self):
        return len(self.grasp_type)

    def __repr__(self):
        return (f"GraspDataset({self.hand!r}, {len(self)} grasps, types={self.grasp_types}, "
                f"objects={self.objects})")

    @property
    def grasp_types(self) -> tuple:
        """Grasp types present, in first-appearance order."""
        return tuple(dict.fromkeys(self.grasp_type.tolist()))

    @property
    def objects(self) -> tuple:
        """Object names present, in first-appearance order."""
        return tuple(dict.fromkeys(self.object_name.tolist()))

    @property
    def condition(self) -> np.ndarray:
        """``"size"`` condition vectors ``C`` (N, 4): sorted extents (m) and mass (kg)."""
        return np.column_stack([self.extents, self.mass])

    def has_shape(self) -> bool:
        """Whether every row has bounds and a shape descriptor (the ``"shape"`` condition)."""
        return bool(np.all(np.isfinite(self.bounds)) and np.all(np.isfinite(self.shape)))

    def features(self, condition="size") -> np.ndarray:
        """Condition vectors (N, 4) or (N, 8) of ``condition``, as :meth:`ObjectProperties.features`."""
        if condition == "size":
            return self.condition
        if condition != "shape":
            raise InputError(f"Expected a condition among {CONDITIONS}, got {condition!r}")
        if not self.has_shape():
            raise InputError("The 'shape' condition needs every grasp's object bounds and shape "
                             "descriptor; build the dataset with "
                             "graspmatch.sim.grasp_data.heuristic_dataset or pass objects= "
                             "properties with bounds and shape")
        return np.column_stack([self.bounds[:, 1] - self.bounds[:, 0], self.mass, self.shape])

    def positions(self) -> np.ndarray:
        """Grasp centres (N, 3) in the object frame, metres."""
        c = np.stack([self.centres_wrist[g] for g in self.grasp_type]) if len(self) else \
            np.zeros((0, 3))
        return np.einsum("nij,nj->ni", self.T_obj_wrist[:, :3, :3], c) + self.T_obj_wrist[:, :3, 3]

    def quaternions(self) -> np.ndarray:
        """Wrist rotations (N, 4) as ``quat_wxyz`` with w >= 0."""
        if not len(self):
            return np.zeros((0, 4))
        return matrix_to_quat_wxyz(self.T_obj_wrist[:, :3, :3])

    def subset(self, mask) -> "GraspDataset":
        """The rows selected by a boolean mask (N,) or an index array."""
        m = np.asarray(mask)
        if m.dtype == bool and m.shape != (len(self),):
            raise InputError(f"Expected a mask of shape ({len(self)},), got {m.shape}")
        return GraspDataset(self.hand, self.joint_names, self.lower, self.upper,
                            self.centres_wrist, self.grasp_type[m], self.object_name[m],
                            self.extents[m], self.mass[m], self.q[m], self.T_obj_wrist[m],
                            self.bounds[m], self.shape[m])

    def without_objects(self, names) -> "GraspDataset":
        """The dataset less every grasp of the named objects."""
        return self.subset(~np.isin(self.object_name, list(names)))

    @classmethod
    def concatenate(cls, datasets) -> "GraspDataset":
        """Rows of several datasets of one hand, in order."""
        datasets = list(datasets)
        if not datasets:
            raise InputError("Expected at least one dataset to concatenate")
        first = datasets[0]
        for d in datasets[1:]:
            if d.hand != first.hand or d.joint_names != first.joint_names:
                raise InputError(f"Expected datasets of one hand, got {first.hand!r} and "
                                 f"{d.hand!r}")
        centres = {}
        for d in datasets:
            centres.update(d.centres_wrist)
        return cls(first.hand, first.joint_names, first.lower, first.upper, centres,
                   np.concatenate([d.grasp_type for d in datasets]),
                   np.concatenate([d.object_name for d in datasets]),
                   np.concatenate([d.extents for d in datasets]),
                   np.concatenate([d.mass for d in datasets]),
                   np.concatenate([d.q for d in datasets]),
                   np.concatenate([d.T_obj_wrist for d in datasets]),
                   np.concatenate([d.bounds for d in datasets]),
                   np.concatenate([d.shape for d in datasets]))

    @classmethod
    def from_demonstrations(cls, demonstrations, hand=None, objects=None) -> "GraspDataset":
        """Rows from :class:`graspmatch.library.demos.Demonstration` objects.

        Parameters
        ----------
        demonstrations : sequence of Demonstration
            Successful grasps of one hand; ``T_obj_wrist`` in the object frame.
        hand : str or Hand, optional
            Default: the demonstrations' hand.
        objects : mapping of str to object, optional
            Properties by object name (anything :meth:`ObjectProperties.of`
            takes), for every object an observation names
            (:func:`graspmatch.sim.grasp_data.object_properties` gives a
            catalogue object's).
        """
        demos = list(demonstrations)
        if not demos and hand is None:
            raise InputError("Expected demonstrations or a hand, got neither")
        hand = load_hand(hand if hand is not None else demos[0].hand)
        props = {}
        rows = []
        for d in demos:
            if d.hand != hand.name:
                raise InputError(f"Expected demonstrations of {hand.name!r}, got one of "
                                 f"{d.hand!r} ({d.id})")
            name = d.observation.object_name
            if name not in props:
                src = (objects or {}).get(name, name)
                if not src:
                    raise InputError(f"Demonstration {d.id} names no object; pass objects=")
                props[name] = ObjectProperties.of(src)
            rows.append((d.grasp_type, name, props[name], _posture(d), d.T_obj_wrist))
        types = sorted({r[0] for r in rows}) or list(hand.grasp_types)
        centres = {gt: _grasp_centre(hand, gt) for gt in types}
        j = len(hand.joint_names)
        return cls(hand.name, hand.joint_names, hand.lower, hand.upper, centres,
                   [r[0] for r in rows], [r[1] for r in rows],
                   np.array([r[2].extents for r in rows]).reshape(-1, 3),
                   np.array([r[2].mass for r in rows]),
                   np.array([r[3] for r in rows]).reshape(-1, j),
                   np.array([r[4] for r in rows]).reshape(-1, 4, 4),
                   np.array([np.full((2, 3), np.nan) if r[2].bounds is None else r[2].bounds
                             for r in rows]).reshape(-1, 2, 3),
                   np.array([np.full(len(SHAPE_FEATURES), np.nan) if r[2].shape is None
                             else r[2].shape for r in rows]).reshape(-1, len(SHAPE_FEATURES)))

    # ------------------------------------------------------------------ files
    def save(self, path, force=False) -> Path:
        """Write the dataset as an ``.npz`` (numbers and strings only, no pickle), atomically.

        ``path`` may be a new file or a grasp dataset graspmatch wrote; any
        other file is replaced only with ``force`` (InputError otherwise).
        """
        path = check_output_file(path, lambda p: npz_format(p) == DATASET_FORMAT, force,
                                 what="a graspmatch grasp dataset (.npz)", fix="pass force=True")
        meta = dict(format=DATASET_FORMAT, version=DATASET_VERSION, hand=self.hand,
                    joint_names=list(self.joint_names),
                    centres_wrist={k: v.tolist() for k, v in self.centres_wrist.items()})
        return write_npz(path, dict(
            meta=np.array(json.dumps(meta)), lower=self.lower, upper=self.upper,
            grasp_type=self.grasp_type.astype(str), object_name=self.object_name.astype(str),
            extents=self.extents, mass=self.mass, q=self.q, T_obj_wrist=self.T_obj_wrist,
            bounds=self.bounds, shape=self.shape))

    @classmethod
    def load(cls, path) -> "GraspDataset":
        """Read a dataset written by :meth:`save`."""
        path = Path(path)
        z = read_npz(path)
        meta = _header(z, path, DATASET_FORMAT, DATASET_VERSION)
        try:
            return cls(meta["hand"], tuple(meta["joint_names"]), z["lower"], z["upper"],
                       {k: np.asarray(v) for k, v in meta["centres_wrist"].items()},
                       z["grasp_type"], z["object_name"], z["extents"], z["mass"], z["q"],
                       z["T_obj_wrist"], z["bounds"], z["shape"])
        except KeyError as e:
            raise FileFormatError(f"{path}: missing entry {brief(e.args[0])}; rebuild it") from None
        except InputError as e:
            raise FileFormatError(f"{path}: {e}") from None
        except (TypeError, ValueError, AttributeError) as e:
            raise FileFormatError(f"{path}: {brief(str(e), 200)}; rebuild it") from None


def _posture(demo) -> np.ndarray:
    """A demonstration's posture row: the preshape it closed from where it records one
    (``meta["q_preshape"]``, as the heuristic's do), else its joints at the grasp."""
    q = demo.meta.get("q_preshape") if demo.meta else None
    if q is None:
        return np.asarray(demo.q_grasp, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if q.shape != demo.q_grasp.shape or not np.all(np.isfinite(q)):
        raise InputError(f"Expected meta q_preshape of demonstration {demo.id} as a finite "
                         f"vector of {len(demo.q_grasp)} joints, got shape {q.shape}")
    return q


def _parse_header(z) -> object:
    """The parsed JSON header 'meta' of an .npz's arrays; ValueError when it is not readable."""
    if "meta" not in z:
        raise ValueError("no entry 'meta'")
    try:
        meta = json.loads(str(z["meta"]))
    except RecursionError:
        meta, deep = None, True
    else:
        deep = json_depth(meta) > MAX_JSON_DEPTH
    if deep:
        raise ValueError(f"it nests more than {MAX_JSON_DEPTH} levels deep")
    return meta


def _header(z, path: Path, fmt: str, version: int) -> dict:
    """The JSON header 'meta' of a saved dataset or model, checked for format and version."""
    try:
        meta = _parse_header(z)
    except ValueError as e:
        raise FileFormatError(f"{path}: no readable JSON header 'meta' ({brief(str(e), 100)}); "
                              "rebuild it") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt or meta.get("version") != version:
        got = meta if not isinstance(meta, dict) else (meta.get("format"), meta.get("version"))
        raise FileFormatError(f"{path}: expected {fmt} version {version}, got {brief(got)}; "
                              "rebuild it")
    return meta


def npz_format(path) -> str | None:
    """The ``format`` named by the JSON header of a graspmatch ``.npz``, else None.

    Reads only the header entry; never raises.
    """
    import zipfile

    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _parse_header({"meta": z["meta"]} if "meta" in z.files else {})
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, AttributeError):
        return None
    return meta.get("format") if isinstance(meta, dict) and isinstance(meta.get("format"), str) \
        else None


def _to_box(points, bounds) -> np.ndarray:
    """Points (N, 3) relative to boxes (N, 2, 3) or (2, 3): centre 0, size 1 per axis."""
    lo, hi = bounds[..., 0, :], bounds[..., 1, :]
    return (points - 0.5 * (lo + hi)) / (hi - lo)


def _from_box(u, bounds) -> np.ndarray:
    """The inverse of :func:`_to_box`."""
    lo, hi = bounds[..., 0, :], bounds[..., 1, :]
    return 0.5 * (lo + hi) + u * (hi - lo)


AXES = ("object", "sorted")


def sorted_frame(bounds) -> np.ndarray:
    """The frame of an object's box with its axes sorted, largest along x: ``T_sorted_obj``.

    ``p_sorted = T_sorted_obj @ p_object`` (homogeneous): the origin moves to
    the centre of ``bounds`` (2, 3), and row ``i`` of the rotation is the
    object axis with the ``i``-th largest extent, ties kept in axis order;
    the third row changes sign where the relabelling alone would mirror the
    object (the rotation is proper). Batched over leading dimensions of
    ``bounds``: (..., 4, 4).
    """
    b = np.asarray(bounds, dtype=np.float64)
    ext = b[..., 1, :] - b[..., 0, :]
    order = np.argsort(-ext, axis=-1, kind="stable")
    P = np.zeros(ext.shape[:-1] + (3, 3))
    np.put_along_axis(P, order[..., None], 1.0, axis=-1)
    P[..., 2, :] *= np.linalg.det(P)[..., None]
    T = np.zeros(ext.shape[:-1] + (4, 4))
    T[..., :3, :3] = P
    T[..., :3, 3] = -np.einsum("...ij,...j->...i", P, 0.5 * (b[..., 0, :] + b[..., 1, :]))
    T[..., 3, 3] = 1.0
    return T


def _moved_bounds(T, bounds) -> np.ndarray:
    """Boxes (..., 2, 3) in the frames ``T`` (..., 4, 4) of :func:`sorted_frame`."""
    c = np.einsum("...ij,...kj->...ki", T[..., :3, :3], bounds) + T[..., None, :3, 3]
    return np.stack([c.min(axis=-2), c.max(axis=-2)], axis=-2)


def _sorted_dataset(dataset) -> "GraspDataset":
    """``dataset`` with every row in its object's :func:`sorted_frame`."""
    if not np.all(np.isfinite(dataset.bounds)):
        raise InputError("axes='sorted' needs every object's bounds; build the dataset from "
                         "SimObjects or give bounds in the properties")
    S = sorted_frame(dataset.bounds)
    return replace(dataset, T_obj_wrist=S @ dataset.T_obj_wrist,
                   bounds=_moved_bounds(S, dataset.bounds))


def _grasp_centre(hand, grasp_type) -> np.ndarray:
    """Midpoint of the preshape's opposition pads, wrist frame (3,), metres."""
    pads, _ = hand.contact_pads(hand.preshape(grasp_type), grasp_type,
                                links=hand.opposition_links(grasp_type))
    return 0.5 * (pads[0] + pads[1])


# --------------------------------------------------------------------------- Gaussian mixtures


@dataclass(frozen=True, eq=False)
class GaussianMixture:
    """A Gaussian mixture with full covariances, and its analytic conditionals.

    Attributes
    ----------
    weights : ndarray, shape (K,)
    means : ndarray, shape (K, d)
    covariances : ndarray, shape (K, d, d)
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def __post_init__(self):
        w = np.asarray(self.weights, dtype=np.float64)
        m = np.asarray(self.means, dtype=np.float64)
        c = np.asarray(self.covariances, dtype=np.float64)
        if (w.ndim != 1 or m.shape[0] != len(w) or m.ndim != 2
                or c.shape != (len(w), m.shape[1], m.shape[1])):
            raise InputError(f"Expected weights (K,), means (K, d), covariances (K, d, d), got "
                             f"{w.shape}, {m.shape}, {c.shape}")
        object.__setattr__(self, "weights", read_only(w / w.sum()))
        object.__setattr__(self, "means", read_only(m))
        object.__setattr__(self, "covariances", read_only(c))

    def __len__(self):
        return len(self.weights)

    @property
    def dim(self) -> int:
        return self.means.shape[1]

    def marginal(self, dims) -> "GaussianMixture":
        """The mixture of the listed dimensions."""
        d = np.asarray(dims, dtype=np.int64)
        return GaussianMixture(self.weights, self.means[:, d], self.covariances[:, d][:, :, d])

    def log_pdf(self, x) -> np.ndarray:
        """Log-density of rows ``x`` (n, d)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return logsumexp(np.log(self.weights) + _log_normal(x, self.means, self.covariances),
                         axis=1)

    def _conditional_parts(self, given):
        given = np.asarray(given, dtype=np.int64)
        rest = np.setdiff1d(np.arange(self.dim), given)
        S = self.covariances
        S_cc = S[:, given][:, :, given]
        S_oc = S[:, rest][:, :, given]
        S_oo = S[:, rest][:, :, rest]
        A = np.linalg.solve(S_cc, np.swapaxes(S_oc, 1, 2)).swapaxes(1, 2)  # S_oc S_cc^-1
        S_cond = S_oo - A @ np.swapaxes(S_oc, 1, 2)
        S_cond = 0.5 * (S_cond + np.swapaxes(S_cond, 1, 2))
        return given, rest, S_cc, A, S_cond

    def condition(self, given, values):
        """The conditional mixture of the other dimensions given ``x[given] = values``.

        Parameters
        ----------
        given : sequence of int
            Conditioned dimensions, in the order of the columns of ``values``.
        values : array-like, shape (n, len(given))

        Returns
        -------
        log_weights : ndarray, shape (n, K)
            Normalised log responsibilities of the components at each condition.
        means : ndarray, shape (n, K, d - len(given))
            Conditional means ``mu_o + S_oc S_cc^-1 (c - mu_c)``.
        covariances : ndarray, shape (K, d - len(given), d - len(given))
            Conditional covariances ``S_oo - S_oc S_cc^-1 S_co`` (independent of c).
        rest : ndarray of int64
            The output dimensions, ascending.
        """
        given, rest, S_cc, A, S_cond = self._conditional_parts(given)
        v = np.atleast_2d(np.asarray(values, dtype=np.float64))
        if v.shape[1] != len(given):
            raise InputError(f"Expected conditioning values with {len(given)} columns, "
                             f"got {v.shape}")
        mu_c = self.means[:, given]
        lw = np.log(self.weights) + _log_normal(v, mu_c, S_cc)
        lw -= logsumexp(lw, axis=1, keepdims=True)
        diff = v[:, None, :] - mu_c[None]  # (n, K, dc)
        means = self.means[None, :, rest] + np.einsum("koc,nkc->nko", A, diff)
        return lw, means, S_cond, rest

    def conditional_log_pdf(self, given, values, outputs) -> np.ndarray:
        """``log p(x_rest = outputs | x_given = values)`` per row, shape (n,)."""
        lw, means, S_cond, _ = self.condition(given, values)
        out = np.atleast_2d(np.asarray(outputs, dtype=np.float64))
        comp = np.stack([_log_normal(out[i:i + 1], means[i], S_cond)[0] for i in range(len(out))])
        return logsumexp(lw + comp, axis=1)

    def sample_conditional(self, given, values, rng) -> np.ndarray:
        """One draw of the other dimensions per row of ``values``; shape (n, d - len(given))."""
        lw, means, S_cond, rest = self.condition(given, values)
        n = len(lw)
        k = _draw_categorical(np.exp(lw), rng)
        L = np.linalg.cholesky(S_cond + 1e-12 * np.eye(len(rest)))
        z = rng.standard_normal((n, len(rest)))
        return means[np.arange(n), k] + np.einsum("nij,nj->ni", L[k], z)

    def sample(self, n, rng) -> np.ndarray:
        """``n`` draws (n, d)."""
        k = _draw_categorical(np.broadcast_to(self.weights, (n, len(self))), rng)
        L = np.linalg.cholesky(self.covariances + 1e-12 * np.eye(self.dim))
        z = rng.standard_normal((n, self.dim))
        return self.means[k] + np.einsum("nij,nj->ni", L[k], z)


def _draw_categorical(p, rng) -> np.ndarray:
    """One index per row of probabilities ``p`` (n, K)."""
    c = np.cumsum(p, axis=1)
    u = rng.uniform(size=(len(p), 1)) * c[:, -1:]
    return np.minimum((u > c).sum(axis=1), p.shape[1] - 1)


def _log_normal(x, means, covariances) -> np.ndarray:
    """``log N(x_n; mu_k, S_k)`` for rows x (n, d), means (K, d), covariances (K, d, d): (n, K)."""
    d = means.shape[1]
    if d == 0:
        return np.zeros((len(x), len(means)))
    L = np.linalg.cholesky(covariances)
    diff = x[:, None, :] - means[None]  # (n, K, d)
    out = np.empty((len(x), len(means)))
    for k in range(len(means)):
        y = solve_triangular(L[k], diff[:, k].T, lower=True)
        out[:, k] = (-0.5 * np.sum(y * y, axis=0) - np.log(np.diag(L[k])).sum()
                     - 0.5 * d * math.log(2 * math.pi))
    return out


def fit_gaussian_mixture(x, max_components=12, reg_covar=1e-3, n_init=2, seed=0,
                         criterion="bic"):
    """Fit a full-covariance Gaussian mixture, the number of components chosen by BIC.

    scikit-learn's EM fits each candidate (1, 2, 3, 4, 6, 8, 12, 16, ... up
    to ``max_components``, and at most one component per 4 samples); the
    candidate with the lowest BIC wins; the search stops once BIC has risen
    for two candidates in a row.

    Parameters
    ----------
    x : array-like, shape (N, d)
        Standardised features.
    max_components : int
    reg_covar : float
        Added to every covariance diagonal (in the features' units).
    n_init : int
        EM restarts per candidate.
    seed : int

    Returns
    -------
    mixture : GaussianMixture
    bic : dict of int to float
        BIC per candidate number of components.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture as SkMixture
    from threadpoolctl import threadpool_limits

    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise InputError(f"Expected at least 2 feature rows (N, d), got {x.shape}")
    cap = max(1, min(int(max_components), len(x) // 4))
    candidates = [k for k in (1, 2, 3, 4, 6, 8, 12, 16, 24, 32) if k <= cap]
    if criterion == "fixed":
        candidates = [cap]
    elif criterion not in ("bic", "aic"):
        raise InputError(f"Expected criterion 'bic', 'aic' or 'fixed', got {criterion!r}")
    best, bics, worse = None, {}, 0
    with warnings.catch_warnings(), threadpool_limits(1):
        # Conditions take one value per object and postures few values: EM on
        # duplicated rows warns that it finds fewer clusters; the criterion
        # handles it. One BLAS thread: on these small matrices a thread pool
        # on shared cores made each fit twenty times slower.
        warnings.simplefilter("ignore", ConvergenceWarning)
        for k in candidates:
            m = SkMixture(n_components=k, covariance_type="full", reg_covar=reg_covar,
                          n_init=n_init, random_state=seed, max_iter=300)
            m.fit(x)
            bics[k] = float(m.aic(x) if criterion == "aic" else m.bic(x))
            if best is None or bics[k] < bics[best[0]]:
                best, worse = (k, m), 0
            else:
                worse += 1
                if worse == 2:  # BIC rose twice in a row: larger mixtures only overfit more
                    break
    m = best[1]
    return GaussianMixture(m.weights_, m.means_, m.covariances_), bics


# --------------------------------------------------------------------------- sampler


@dataclass(frozen=True)
class SamplerConfig:
    """Settings of :meth:`GraspSampler.fit`.

    Attributes
    ----------
    max_components : int
        Most Gaussian components per mixture (24).
    criterion : {"aic", "bic", "fixed"}
        How the number of components is chosen (:func:`fit_gaussian_mixture`).
        "aic" (default): on the six Franka objects of ``docs/sampler.md``
        BIC kept 2 to 4 components, whose grasp centres spread over the inside
        of a mug's rim, and the factorised sampler succeeded on 31 % of its
        draws; AIC keeps more and reached 72 % (all variants gained).
    condition : {"auto", "shape", "size"}
        What ``C`` holds besides the grasp type. ``"size"``: the sorted
        extents and the mass (4 numbers). ``"shape"``: the extents along the
        object frame's axes, the mass and :func:`shape_descriptor` of the
        object's view (8 numbers), features that vary continuously across
        shapes, so that a mixture's linear conditionals carry over to an
        object between the training ones. ``"auto"`` (default): ``"shape"``
        when every training grasp has them, else ``"size"``; the fitted
        sampler's config holds the choice made.
    position_frame : {"object", "box"}
        How the grasp centre is modelled: in metres in the object frame
        ("object"), or relative to the object's axis-aligned box, centre 0
        and size 1 along each axis ("box"; needs the objects' bounds), so a
        grasp on the rim of a tall mug lands on the rim of a squat one.
    axes : {"object", "sorted"}
        The frame the models work in. ``"object"`` (default): the object's
        own axes. ``"sorted"``: the object's axes relabelled by a proper
        rotation so that its box is largest along x and smallest along z
        and the origin at the box's centre (:func:`sorted_frame`); training
        grasps, the ``"shape"`` condition's extents and the draws are
        expressed in that frame and the draws moved back, so that a can
        standing and a can lying give the models one grasp, not two. Needs
        every object's bounds. On the Allegro's precision types it did worse
        than the object's axes, which are z up: which way gravity pulls
        matters to a grasp (``docs/sampler.md``).
    reg_covar : float
        Covariance regulariser, in standard deviations squared of the
        standardised features (1e-3: the conditions take one value per
        object, so without it a component sitting on one object is singular
        along them).
    n_init : int
        EM restarts per candidate mixture (2).
    rotation_bandwidth : float or None
        Gaussian kernel width of the rotation model over the standardised
        (condition, posture, position) features, in standard deviations.
        None (default): one width per block (condition, posture, position),
        chosen per grasp type on the leave-one-out log-density of the
        training rotations. A single width for all features misleads: the
        spread of the postures (a few tenths of a millimetre of finger
        travel) then weighs as much as centimetres along a rim.
    bandwidth_grid : tuple of float
        Candidate widths (0.05 to 3.2 standard deviations, doubling; 3.2
        all but ignores a block).
    mode_angle : float
        Training rotations within this angle (radians) of the drawn anchor's
        rotation form its vMF (30 degrees: under the heuristic's 45-degree
        spin steps, so neighbouring spins stay separate modes).
    kappa_min, kappa_max : float
        Bounds of the predicted concentration (1 and 1e4; 1e4 is a spread of
        about 1 degree).
    seed : int
        Seed of the mixtures' EM initialisation.
    """

    max_components: int = 24
    criterion: str = "aic"
    condition: str = "auto"
    position_frame: str = "object"
    axes: str = "object"
    reg_covar: float = 1e-3
    n_init: int = 2
    rotation_bandwidth: float | None = None
    bandwidth_grid: tuple = (0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2)
    mode_angle: float = math.radians(30.0)
    kappa_min: float = 1.0
    kappa_max: float = 1e4
    seed: int = 0


@dataclass(frozen=True)
class SampledGrasp:
    """Grasps drawn from a :class:`GraspSampler`, in the object frame.

    Attributes
    ----------
    T_obj_wrist : ndarray, shape (n, 4, 4)
        Wrist poses in the object frame.
    q : ndarray, shape (n, j)
        Finger postures, clipped to the hand's limits: preshapes to execute
        (:meth:`graspmatch.robots.hands.Hand.executed_postures`) where the
        training grasps recorded them (:attr:`GraspDataset.q`).
    quat_wxyz : ndarray, shape (n, 4)
        The wrist rotations, w >= 0.
    positions_obj : ndarray, shape (n, 3)
        Grasp centres in the object frame, metres.
    kappa : ndarray, shape (n,)
        Concentration of the vMF each rotation was drawn from (NaN where the
        variant draws rotations from a Gaussian mixture).
    grasp_type : str
    variant : str
    draw_index : ndarray, shape (n,), optional
        Each grasp's place in the sequence of draws it was kept from
        (:meth:`GraspSampler.sample_free`; ``0 .. n-1`` from
        :meth:`GraspSampler.sample`).
    draws : int, optional
        How many grasps were drawn to keep these (``n`` from ``sample``).
    """

    T_obj_wrist: np.ndarray
    q: np.ndarray
    quat_wxyz: np.ndarray
    positions_obj: np.ndarray
    kappa: np.ndarray
    grasp_type: str
    variant: str
    draw_index: np.ndarray | None = None
    draws: int | None = None

    def __post_init__(self):
        if self.draw_index is None:
            object.__setattr__(self, "draw_index", np.arange(len(self.T_obj_wrist)))
        if self.draws is None:
            object.__setattr__(self, "draws", len(self.T_obj_wrist))

    def __len__(self):
        return len(self.T_obj_wrist)

    def moved(self, T_obj_wrist) -> SampledGrasp:
        """The same grasps at new wrist poses (n, 4, 4) of the same rotations; the grasp
        centres move by the same translations."""
        T = np.asarray(T_obj_wrist, dtype=np.float64).reshape(-1, 4, 4)
        if T.shape != self.T_obj_wrist.shape:
            raise InputError(f"Expected {len(self)} wrist poses (n, 4, 4), got shape {T.shape}")
        if not np.allclose(T[:, :3, :3], self.T_obj_wrist[:, :3, :3], atol=1e-9):
            raise InputError("Expected the moved grasps to keep their rotations")
        shift = T[:, :3, 3] - self.T_obj_wrist[:, :3, 3]
        return SampledGrasp(T, self.q, self.quat_wxyz, self.positions_obj + shift, self.kappa,
                            self.grasp_type, self.variant, self.draw_index, self.draws)

    def subset(self, keep, draw_index=None, draws=None) -> SampledGrasp:
        """The grasps selected by ``keep`` (a boolean mask or indices), in that order."""
        return SampledGrasp(self.T_obj_wrist[keep], self.q[keep], self.quat_wxyz[keep],
                            self.positions_obj[keep], self.kappa[keep], self.grasp_type,
                            self.variant,
                            self.draw_index[keep] if draw_index is None else draw_index,
                            self.draws if draws is None else int(draws))


def _checked(collides, T_obj_wrist, q) -> np.ndarray:
    """``collides(T_obj_wrist, q)`` as one boolean per grasp, or InputError."""
    hit = np.asarray(collides(T_obj_wrist, q), dtype=bool).reshape(-1)
    if hit.shape != (len(T_obj_wrist),):
        raise InputError(f"Expected the collision check to return {len(T_obj_wrist)} "
                         f"booleans, got shape {hit.shape}")
    return hit


def _local_vmf(K, anchors, Q, cos_half, kappa_min, kappa_max, exclude=None):
    """Mean directions (m, 4) and concentrations (m,) of the anchors' rotation modes.

    Row r of the kernel weights ``K`` (m, N) is restricted to the training
    rotations within the mode of ``Q[anchors[r]]`` (``|q . q_a| >= cos_half``),
    sign-aligned with the anchor and averaged; kappa comes from the
    bias-corrected mean resultant length (:func:`graspmatch.learn.vmf.fit_vmf`).
    ``exclude`` (m,) drops one training row per row (leave-one-out).
    """
    dots = Q[anchors] @ Q.T  # (m, N)
    W = K * (np.abs(dots) >= cos_half)
    if exclude is not None:
        W[np.arange(len(W)), exclude] = 0.0
    W[np.arange(len(W)), anchors] = np.maximum(W[np.arange(len(W)), anchors], 1e-300)
    R = (W * np.where(dots < 0, -1.0, 1.0)) @ Q
    total = W.sum(axis=1)
    length = np.linalg.norm(R, axis=1)
    mu = R / length[:, None]
    rbar = np.minimum(length / total, 1.0)
    n_eff = total * total / np.sum(W * W, axis=1)
    rbar = corrected_resultant(rbar, n_eff)
    kappa = kappa_from_resultant(rbar, Q.shape[1])
    return mu, np.clip(kappa, kappa_min, kappa_max)


def _kernel(x, F, bandwidth, exclude=None):
    """Gaussian kernel weights (n, N) of rows x against F, the nearest scaled to 1.

    ``exclude`` (n,): one row of F per row of x to give weight 0 (leave-one-out).
    """
    d2 = np.maximum((x * x).sum(1)[:, None] + (F * F).sum(1)[None] - 2.0 * x @ F.T, 0.0)
    if exclude is not None:
        d2[np.arange(len(x)), exclude] = np.inf
    logk = -0.5 * d2 / (bandwidth * bandwidth)
    return np.exp(logk - logk.max(axis=1, keepdims=True))


@dataclass(frozen=True, eq=False)
class _RotationModel:
    """Nadaraya-Watson vMF over one grasp type's training grasps (standardised features).

    ``bandwidths`` (d,) holds the kernel width of every feature: one width
    per block (condition, posture, position).
    """

    features: np.ndarray  # (N, d): standardised [C, q, position]
    quats: np.ndarray  # (N, 4), w >= 0
    bandwidths: np.ndarray  # (d,)

    @classmethod
    def fit(cls, features, quats, blocks, config) -> "_RotationModel":
        """Keep the grasps; choose the block bandwidths unless the config fixes them.

        ``blocks`` (d,) gives each feature's block index. With
        ``config.rotation_bandwidth`` None, the widths are chosen by
        coordinate ascent over the blocks (two rounds, each block trying every
        value of ``config.bandwidth_grid`` with the others fixed) on the
        leave-one-out log-density of the training rotations.
        """
        F, Q = read_only(features), read_only(quats)
        blocks = np.asarray(blocks, dtype=np.int64)
        n_blocks = int(blocks.max()) + 1
        h = config.rotation_bandwidth
        if h is not None:
            return cls(F, Q, read_only(np.full(F.shape[1], float(h))))
        grid = tuple(float(b) for b in config.bandwidth_grid)
        per_block = np.full(n_blocks, grid[len(grid) // 2])
        cache = {}

        def score(widths):
            key = tuple(widths)
            if key not in cache:
                cache[key] = _loo_log_likelihood(F / widths[blocks], Q, config)
            return cache[key]

        for _ in range(2):
            for b in range(n_blocks):
                trials = []
                for g in grid:
                    w = per_block.copy()
                    w[b] = g
                    trials.append((score(w), g))
                per_block[b] = max(trials)[1]
        return cls(F, Q, read_only(per_block[blocks]))

    def predict(self, x, rng, config):
        """Mean directions (n, 4) and concentrations (n,) at standardised features x (n, d)."""
        K = _kernel(x / self.bandwidths, self.features / self.bandwidths, 1.0)
        anchors = _draw_categorical(K, rng)
        return _local_vmf(K, anchors, self.quats, math.cos(0.5 * config.mode_angle),
                          config.kappa_min, config.kappa_max)


def _loo_log_likelihood(F, Q, config, n_queries=120, n_anchors=8) -> float:
    """Mean leave-one-out log-density of training rotations under the rotation model.

    ``F`` (N, d) are the features divided by their bandwidths. For up to
    ``n_queries`` training grasps (seeded choice), the grasp is left
    out and its rotation scored under the model's mixture over anchors,
    estimated as :meth:`_RotationModel.predict` samples it: ``n_anchors``
    anchors drawn in proportion to their kernel weights, the density the mean
    of their (antipodal) vMF densities. The score is robust: each density is
    mixed with 5 % of the uniform density on S^3, so a rotation whose
    neighbours all lie in another mode (the same grasp with the hand turned
    by 180 degrees, say) costs a bounded amount instead of dominating the
    sum; otherwise a narrow kernel, which keeps too few neighbours to see
    every mode, is never chosen.
    """
    n = len(F)
    rng = np.random.default_rng(config.seed)
    queries = rng.choice(n, size=min(n, n_queries), replace=False)
    K = _kernel(F[queries], F, 1.0, exclude=queries)
    cos_half = math.cos(0.5 * config.mode_angle)
    floor = 0.05
    log_floor = math.log(floor) - math.log(2.0 * math.pi ** 2)  # uniform on S^3
    m = len(queries)
    Kr = np.repeat(K, n_anchors, axis=0)  # (m * n_anchors, N): every query's anchors
    left_out = np.repeat(queries, n_anchors)
    anchors = _draw_categorical(Kr, rng)
    mu, kappa = _local_vmf(Kr, anchors, Q, cos_half, config.kappa_min, config.kappa_max,
                           exclude=left_out)
    lp = vmf_log_pdf(Q[left_out], mu, kappa, antipodal=True).reshape(m, n_anchors)
    log_model = logsumexp(lp, axis=1) - math.log(n_anchors)
    total = float(np.logaddexp(math.log1p(-floor) + log_model, log_floor).sum())
    return total / len(queries)


class GraspSampler:
    """Grasp sampler of one hand for every grasp type of its training set.

    Build one with :meth:`fit` (or :meth:`load`); draw grasps with :meth:`sample`.

    Attributes
    ----------
    variant : str
        One of :data:`VARIANTS`.
    hand : str
    joint_names : tuple of str
    lower, upper : ndarray, shape (j,)
        Joint limits the postures are clipped to.
    grasp_types : tuple of str
    config : SamplerConfig
    n_train : dict of str to int
        Training grasps per grasp type.
    """

    def __init__(self, variant, hand, joint_names, lower, upper, centres_wrist, config,
                 models, n_train):
        self.variant = variant
        self.hand = hand
        self.joint_names = tuple(joint_names)
        self.lower = read_only(lower)
        self.upper = read_only(upper)
        self.centres_wrist = {k: read_only(v) for k, v in centres_wrist.items()}
        self.config = config
        self._models = models  # grasp type -> dict
        self.n_train = dict(n_train)

    def __repr__(self):
        return (f"GraspSampler({self.variant!r}, {self.hand!r}, grasp_types={self.grasp_types}, "
                f"n_train={self.n_train})")

    @property
    def grasp_types(self) -> tuple:
        return tuple(self._models)

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, dataset: GraspDataset, variant="factorised",
            config: SamplerConfig = SamplerConfig()) -> "GraspSampler":
        """Fit the models of ``variant`` on every grasp type of ``dataset``.

        Parameters
        ----------
        dataset : GraspDataset
            Successful grasps.
        variant : str
            One of :data:`VARIANTS`.
        config : SamplerConfig

        Returns
        -------
        GraspSampler

        Raises
        ------
        InputError
            On an unknown variant, or a grasp type with fewer than 2 grasps
            (fit on a subset without it).
        """
        if variant not in VARIANTS:
            raise InputError(f"Expected a variant among {VARIANTS}, got {variant!r}")
        if config.position_frame not in ("object", "box"):
            raise InputError(f"Expected position_frame 'object' or 'box', "
                             f"got {config.position_frame!r}")
        if not isinstance(dataset, GraspDataset):
            raise InputError(f"Expected a GraspDataset, got {type(dataset).__name__}")
        if not len(dataset):
            raise InputError("Expected a dataset with grasps, got an empty one; "
                             "build it from more objects or grasp types")
        if config.condition not in CONDITIONS + ("auto",):
            raise InputError(f"Expected condition among {CONDITIONS + ('auto',)}, "
                             f"got {config.condition!r}")
        if config.axes not in AXES:
            raise InputError(f"Expected axes among {AXES}, got {config.axes!r}")
        if config.condition == "auto":
            config = replace(config, condition="shape" if dataset.has_shape() else "size")
        if config.axes == "sorted":
            dataset = _sorted_dataset(dataset)
        j = len(dataset.joint_names)
        models, n_train = {}, {}
        for gt in dataset.grasp_types:
            sub = dataset.subset(dataset.grasp_type == gt)
            if len(sub) < 2:
                raise InputError(f"Expected at least 2 grasps of type {gt!r} to fit, got "
                                 f"{len(sub)}; drop that type with dataset.subset")
            quat = sub.quaternions()
            quat_aligned, _ = align_signs(quat)
            positions = sub.positions()
            if config.position_frame == "box":
                if not np.all(np.isfinite(sub.bounds)):
                    raise InputError("position_frame='box' needs every object's bounds; build the "
                                     "dataset from SimObjects or give bounds in the properties")
                positions = _to_box(positions, sub.bounds)
            feats = np.column_stack([sub.features(config.condition), sub.q, positions,
                                     quat_aligned])
            mean = feats.mean(axis=0)
            scale = feats.std(axis=0)
            scale = np.where(scale > 1e-6, scale, 1.0)
            z = (feats - mean) / scale
            m = dict(mean=mean, scale=scale)
            fitg = lambda cols: fit_gaussian_mixture(  # noqa: E731
                z[:, cols], config.max_components, config.reg_covar, config.n_init, config.seed,
                config.criterion)[0]
            nc, nq = N_CONDITION[config.condition], j
            cq = list(range(nc + nq))
            cqp = list(range(nc + nq + 3))
            full = list(range(nc + nq + 7))
            if variant in ("factorised", "factorised_no_vmf", "two_model"):
                m["posture"] = fitg(cq)
            if variant in ("factorised", "factorised_no_vmf"):
                m["position"] = fitg(cqp)
            if variant in ("joint", "two_model", "factorised_no_vmf"):
                m["full"] = fitg(full)
            if variant == "factorised":
                blocks = [0] * nc + [1] * nq + [2] * 3
                m["rotation"] = _RotationModel.fit(z[:, cqp], quat, blocks, config)
            models[gt] = m
            n_train[gt] = len(sub)
        return cls(variant, dataset.hand, dataset.joint_names, dataset.lower, dataset.upper,
                   {gt: dataset.centres_wrist[gt] for gt in models}, config, models, n_train)

    # ------------------------------------------------------------------ sampling
    def sample(self, obj, grasp_type, n, seed=None) -> SampledGrasp:
        """Draw ``n`` complete grasps of ``obj`` with ``grasp_type``, object frame.

        Runs the variant's chain: posture given the condition, position given
        both, rotation given all three (or the variant's joint draws).

        Parameters
        ----------
        obj : SimObject, ObjectProperties or mapping
            The object (see :meth:`ObjectProperties.of`).
        grasp_type : str
            One of :attr:`grasp_types`.
        n : int
        seed : int or numpy.random.Generator, optional

        Returns
        -------
        SampledGrasp
        """
        if grasp_type not in self._models:
            raise InputError(f"Expected a grasp type the sampler was trained on, one of "
                             f"{self.grasp_types}, got {grasp_type!r}")
        n = int(n)
        if n < 0:
            raise InputError(f"Expected n >= 0 grasps, got {n}")
        rng = np.random.default_rng(seed)
        props, S = self._in_model_frame(obj)
        m = self._models[grasp_type]
        mean, scale = m["mean"], m["scale"]
        j = len(self.joint_names)
        nc = N_CONDITION[self.config.condition]
        c = np.tile((props.features(self.config.condition) - mean[:nc]) / scale[:nc], (n, 1))
        kappa = np.full(n, np.nan)
        cq = list(range(nc + j))
        cqp = list(range(nc + j + 3))
        if self.variant == "joint":
            out = m["full"].sample_conditional(list(range(nc)), c, rng)
            z = np.column_stack([c, out])
        else:
            zq = m["posture"].sample_conditional(list(range(nc)), c, rng)
            zcq = np.column_stack([c, zq])
            if self.variant == "two_model":
                z = np.column_stack([zcq, m["full"].sample_conditional(cq, zcq, rng)])
            else:
                zp = m["position"].sample_conditional(cq, zcq, rng)
                zcqp = np.column_stack([zcq, zp])
                if self.variant == "factorised_no_vmf":
                    z = np.column_stack([zcqp, m["full"].sample_conditional(cqp, zcqp, rng)])
                else:
                    mus, kappa = m["rotation"].predict(zcqp, rng, self.config)
                    quat = sample_vmf(mus, kappa, rng=rng) if n else np.zeros((0, 4))
                    z = np.column_stack([zcqp, (quat - mean[nc + j + 3:]) / scale[nc + j + 3:]])
        x = z * scale + mean
        q = np.clip(x[:, nc:nc + j], self.lower, self.upper)
        pos = x[:, nc + j:nc + j + 3]
        if self.config.position_frame == "box":
            pos = _from_box(pos, props.bounds)
        quat = x[:, nc + j + 3:]
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        quat = np.where(norm > 1e-12, quat / np.where(norm > 1e-12, norm, 1.0), [1.0, 0, 0, 0])
        quat = quat * np.where(quat[:, :1] < 0, -1.0, 1.0)
        R = quat_wxyz_to_matrix(quat) if n else np.zeros((0, 3, 3))
        if S is not None:  # back from the sorted frame to the object's
            R = S[:3, :3].T @ R
            pos = (pos - S[:3, 3]) @ S[:3, :3]
            quat = matrix_to_quat_wxyz(R) if n else quat
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = pos - R @ self.centres_wrist[grasp_type]
        return SampledGrasp(T, q, quat, pos, kappa, grasp_type, self.variant)

    def _in_model_frame(self, obj):
        """``obj``'s properties in the frame the models work in, and that frame's turn.

        Returns ``(props, S)``: ``S`` (4, 4) the :func:`sorted_frame` of the
        object's box with ``axes="sorted"`` (props' bounds in it), else None.
        """
        props = ObjectProperties.of(obj)
        needs_box = self.config.position_frame == "box" or self.config.axes == "sorted"
        if needs_box and props.bounds is None:
            why = ("positions are relative to the object's box" if
                   self.config.position_frame == "box" else "frame is the object's sorted box")
            raise InputError(f"This sampler's {why}; give the bounds of "
                             f"{props.name or 'the object'} "
                             "(ObjectProperties(..., bounds=) or a SimObject)")
        if self.config.axes != "sorted":
            return props, None
        S = sorted_frame(props.bounds)
        return replace(props, bounds=_moved_bounds(S, props.bounds)), S

    def log_density(self, obj, grasps) -> np.ndarray:
        """``log p(posture, position | condition)`` of grasps under this sampler's models.

        The density of each grasp's finger posture and grasp centre (the
        rotation left out) given ``obj``'s condition, in the standardised
        features the models were fitted in (so up to a constant per grasp
        type): the posture and position mixtures of the factorised variants,
        the posture mixture and the full one's (condition, posture, position)
        marginal for ``"two_model"``, the full mixture's marginal for
        ``"joint"``. Each variant ranks its draws by its own model.

        Parameters
        ----------
        obj : SimObject, ObjectProperties or mapping
        grasps : SampledGrasp
            Grasps of one of :attr:`grasp_types` (from :meth:`sample`).

        Returns
        -------
        ndarray, shape (n,)
        """
        gt = grasps.grasp_type
        if gt not in self._models:
            raise InputError(f"Expected grasps of a type the sampler was trained on, one of "
                             f"{self.grasp_types}, got {gt!r}")
        props, S = self._in_model_frame(obj)
        m = self._models[gt]
        mean, scale = m["mean"], m["scale"]
        nc = N_CONDITION[self.config.condition]
        j = len(self.joint_names)
        n = len(grasps)
        if not n:
            return np.zeros(0)
        pos = grasps.positions_obj
        if S is not None:
            pos = pos @ S[:3, :3].T + S[:3, 3]
        if self.config.position_frame == "box":
            pos = _to_box(pos, props.bounds)
        x = np.column_stack([np.tile(props.features(self.config.condition), (n, 1)),
                             grasps.q, pos])
        z = (x - mean[:nc + j + 3]) / scale[:nc + j + 3]
        c, cq = list(range(nc)), list(range(nc + j))
        cqp = list(range(nc + j + 3))
        if self.variant == "joint":
            return m["full"].marginal(cqp).conditional_log_pdf(c, z[:, :nc], z[:, nc:])
        lp = m["posture"].conditional_log_pdf(c, z[:, :nc], z[:, nc:nc + j])
        model = m["full"].marginal(cqp) if self.variant == "two_model" else m["position"]
        return lp + model.conditional_log_pdf(cq, z[:, :nc + j], z[:, nc + j:])

    def sample_free(self, obj, grasp_type, n, collides, seed=None,
                    max_draws=None, adjust=None, rank=False) -> SampledGrasp:
        """Draw grasps until ``n`` of them pass a collision check (or ``max_draws`` are spent).

        The sampler models where grasps succeed, not where the hand fits: a
        draw whose preshape enters the object fails before it closes. A robot
        checks each proposal against what it sees of the object and draws
        again; this does that with the caller's check. Draws come in batches
        of ``n`` from one generator, so the first batch is exactly
        :meth:`sample` with the same seed.

        Parameters
        ----------
        obj : SimObject, ObjectProperties or mapping
            The object (see :meth:`ObjectProperties.of`).
        grasp_type : str
            One of :attr:`grasp_types`.
        n : int
            Grasps wanted.
        collides : callable
            ``collides(T_obj_wrist (k, 4, 4), q (k, J)) -> (k,) bool``: True
            where the hand, placed there in the posture it will execute,
            touches the object or its surroundings (for example
            :meth:`graspmatch.sim.judge.GraspJudge.collision_check`).
        seed : int or numpy.random.Generator, optional
        max_draws : int, optional
            Draws allowed (default ``10 * n``).
        adjust : callable, optional
            ``adjust(T_obj_wrist (k, 4, 4), q (k, J)) -> T_obj_wrist (k, 4, 4)``: a
            correction of each batch's wrist poses before the check (for
            example :meth:`graspmatch.sim.judge.GraspJudge.centring`); the grasp
            centres move with them.
        rank : bool
            Draw all ``max_draws`` at once and check them most probable first
            (:meth:`log_density`), in batches of ``n``, instead of in the order
            drawn: the draws kept are then the most probable that pass.
            ``draws`` is ``max_draws``.

        Returns
        -------
        SampledGrasp
            At most ``n`` collision-free grasps in the order drawn;
            ``draw_index`` is each one's place in the draws and ``draws`` how
            many were drawn. Fewer than ``n`` when ``max_draws`` ran out.
        """
        n = int(n)
        if n < 0:
            raise InputError(f"Expected n >= 0 grasps, got {n}")
        limit = 10 * n if max_draws is None else int(max_draws)
        if limit < n:
            raise InputError(f"Expected max_draws >= n = {n}, got {max_draws}")
        if not callable(collides):
            raise InputError(f"Expected a callable collision check, got {type(collides).__name__}")
        if adjust is not None and not callable(adjust):
            raise InputError(f"Expected a callable adjust or None, got {type(adjust).__name__}")
        rng = np.random.default_rng(seed)
        if rank:
            return self._sample_ranked(obj, grasp_type, n, collides, rng, limit, adjust)
        kept, drawn = [], 0
        found = 0
        while found < n and drawn < limit:
            g = self.sample(obj, grasp_type, min(n, limit - drawn), rng)
            if adjust is not None:
                g = g.moved(adjust(g.T_obj_wrist, g.q))
            hit = _checked(collides, g.T_obj_wrist, g.q)
            free = np.flatnonzero(~hit)[:n - found]
            kept.append((g.subset(free), drawn + free))
            found += len(free)
            drawn += len(g)
        if not kept:
            return self.sample(obj, grasp_type, 0, rng).subset(slice(None), draws=0)
        parts = [g for g, _ in kept]
        return SampledGrasp(
            np.concatenate([g.T_obj_wrist for g in parts]), np.concatenate([g.q for g in parts]),
            np.concatenate([g.quat_wxyz for g in parts]),
            np.concatenate([g.positions_obj for g in parts]),
            np.concatenate([g.kappa for g in parts]), grasp_type, self.variant,
            np.concatenate([i for _, i in kept]).astype(np.int64), drawn)

    def _sample_ranked(self, obj, grasp_type, n, collides, rng, limit, adjust):
        """:meth:`sample_free` with ``rank``: all ``limit`` draws, checked most probable first."""
        g = self.sample(obj, grasp_type, limit, rng)
        if adjust is not None:
            g = g.moved(adjust(g.T_obj_wrist, g.q))
        order = np.argsort(-self.log_density(obj, g), kind="stable")
        keep = []
        for start in range(0, len(order), max(n, 1)):
            if len(keep) >= n:
                break
            idx = order[start:start + n]
            hit = _checked(collides, g.T_obj_wrist[idx], g.q[idx])
            keep.extend(idx[~hit][:n - len(keep)].tolist())
        keep = np.asarray(keep, dtype=np.int64)
        return g.subset(keep, draw_index=keep, draws=limit)

    # ------------------------------------------------------------------ files
    def save(self, path, force=False) -> Path:
        """Write the sampler as one ``.npz``: arrays and a JSON header, no pickle; atomically.

        ``path`` may be a new file or a sampler graspmatch wrote; any other
        file is replaced only with ``force`` (InputError otherwise).
        """
        path = check_output_file(path, lambda p: npz_format(p) == MODEL_FORMAT, force,
                                 what="a graspmatch grasp sampler (.npz)", fix="pass force=True")
        arrays = {}
        types = {}
        for gt, m in self._models.items():
            entry = {}
            for name, v in m.items():
                key = f"{gt}/{name}"
                if isinstance(v, GaussianMixture):
                    arrays[key + "/weights"] = v.weights
                    arrays[key + "/means"] = v.means
                    arrays[key + "/covariances"] = v.covariances
                    entry[name] = "gmm"
                elif isinstance(v, _RotationModel):
                    arrays[key + "/features"] = v.features
                    arrays[key + "/quats"] = v.quats
                    arrays[key + "/bandwidths"] = v.bandwidths
                    entry[name] = "nw-vmf"
                else:
                    arrays[key] = np.asarray(v)
                    entry[name] = "array"
            types[gt] = entry
        meta = dict(format=MODEL_FORMAT, version=MODEL_VERSION, variant=self.variant,
                    hand=self.hand, joint_names=list(self.joint_names),
                    centres_wrist={k: v.tolist() for k, v in self.centres_wrist.items()},
                    config=asdict(self.config), models=types, n_train=self.n_train)
        arrays["meta"] = np.array(json.dumps(meta))
        arrays["lower"] = self.lower
        arrays["upper"] = self.upper
        return write_npz(path, arrays)

    @classmethod
    def load(cls, path) -> "GraspSampler":
        """Read a sampler written by :meth:`save`."""
        path = Path(path)
        z = read_npz(path)
        meta = _header(z, path, MODEL_FORMAT, MODEL_VERSION)
        try:
            models = {}
            for gt, entry in meta["models"].items():
                m = {}
                for name, kind in entry.items():
                    key = f"{gt}/{name}"
                    if kind == "gmm":
                        m[name] = GaussianMixture(z[key + "/weights"], z[key + "/means"],
                                                  z[key + "/covariances"])
                    elif kind == "nw-vmf":
                        m[name] = _RotationModel(read_only(z[key + "/features"]),
                                                 read_only(z[key + "/quats"]),
                                                 read_only(z[key + "/bandwidths"]))
                    elif kind == "array":
                        m[name] = np.asarray(z[key], dtype=np.float64)
                    else:
                        raise FileFormatError(f"{path}: models.{gt}.{name}: unknown kind {kind!r}")
                models[gt] = m
            cfg = dict(meta["config"])
            cfg["bandwidth_grid"] = tuple(cfg.get("bandwidth_grid", ()))
            cfg.setdefault("condition", "size")  # files written before the shape condition
            config = SamplerConfig(**cfg)
            if config.condition not in CONDITIONS:
                raise FileFormatError(f"{path}: unknown condition {config.condition!r}")
            if config.axes not in AXES:
                raise FileFormatError(f"{path}: unknown axes {config.axes!r}")
            if meta["variant"] not in VARIANTS:
                raise FileFormatError(f"{path}: unknown variant {meta['variant']!r}")
            return cls(meta["variant"], meta["hand"], meta["joint_names"], z["lower"], z["upper"],
                       {k: np.asarray(v) for k, v in meta["centres_wrist"].items()}, config,
                       models, meta["n_train"])
        except FileFormatError:
            raise
        except KeyError as e:
            raise FileFormatError(f"{path}: missing entry {brief(e.args[0])}") from None
        except (TypeError, ValueError, AttributeError, InputError) as e:
            raise FileFormatError(f"{path}: {brief(str(e), 200)}; rebuild it") from None


def sample_wrist_poses(sampler: GraspSampler, T_world_obj, obj, grasp_type, n, seed=None):
    """Wrist poses and finger joints for an object at ``T_world_obj``, from a sampler.

    A proposal for the engine's wrist poses, or its fallback where no
    template exists for a part: the sampled object-frame grasps moved into
    the world, ``T_world_wrist = T_world_obj @ T_obj_wrist``.

    Parameters
    ----------
    sampler : GraspSampler
    T_world_obj : array-like, shape (4, 4)
        The object's pose in the world (or scene) frame.
    obj : SimObject, ObjectProperties or mapping
        The object's properties (extents, mass).
    grasp_type : str
    n : int
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    T_world_wrist : ndarray, shape (n, 4, 4)
    q : ndarray, shape (n, j)
        Finger postures, within the hand's limits (:attr:`SampledGrasp.q`).
    """
    T_world_obj = as_transform(T_world_obj, "T_world_obj")
    g = sampler.sample(obj, grasp_type, n, seed)
    return np.einsum("ij,njk->nik", T_world_obj, g.T_obj_wrist), g.q

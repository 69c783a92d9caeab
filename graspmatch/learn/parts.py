"""Parts with clusters: a classifier from part descriptors to a library's part clusters.

:func:`graspmatch.core.segmentation.segment_geometry` cuts a view into objects
and parts by geometry; here each part gets the library cluster it most likely
belongs to, with a probability, and neighbouring parts of one object that fall
in the same cluster are merged (the merge step of the segmentation: a body the
convexity test over-cut is one body again; a handle stays apart from it).

The classifier is a random forest (scikit-learn) over
:data:`graspmatch.core.segmentation.DESCRIPTOR_NAMES`. It is saved as JSON
without pickle, like the success predictor: the training descriptors, the
labels and the forest's settings; loading refits the forest with the same
seed, which gives the same trees.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graspmatch.core.segmentation import (DESCRIPTOR_NAMES, SegmentConfig, part_descriptors,
                                          segment_geometry)
from graspmatch.data import default_library
from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.files import check_output_file, read_manifest, write_file_atomic
from graspmatch.library.templates import PART_CLASSIFIER
from graspmatch.obb import OrientedBox
from graspmatch.pointio import unit_scale

__all__ = ["CLASSIFIER_FILE", "CLASSIFIER_FORMAT", "CLASSIFIER_VERSION", "PartClassifier",
           "default_classifier",
           "SceneSegmentation", "SegmentedObject", "SegmentedPart", "UNKNOWN", "is_classifier_file",
           "label_parts", "segment"]

CLASSIFIER_FORMAT = "graspmatch-part-classifier"
CLASSIFIER_VERSION = 1
#: The classifier's file name inside a library folder.
CLASSIFIER_FILE = PART_CLASSIFIER
#: The cluster of a part below the probability threshold: no templates are tried on it.
UNKNOWN = "unknown"
_MAX_BYTES = 64 * 2**20


def _require_sklearn():
    try:
        import sklearn  # noqa: F401
    except ImportError:
        raise InputError("The part classifier needs scikit-learn: pip install scikit-learn") from None


@dataclass(frozen=True)
class ForestSettings:
    """The random forest's settings (scikit-learn's RandomForestClassifier)."""

    n_estimators: int = 100
    min_samples_leaf: int = 2
    seed: int = 0


class PartClassifier:
    """Part descriptors to part clusters, with a probability per cluster.

    Parameters
    ----------
    clusters : sequence of str
        The cluster names, in the order of :meth:`predict_proba`'s columns.
    settings : ForestSettings
    """

    def __init__(self, clusters, settings: ForestSettings | None = None):
        self.clusters = tuple(str(c) for c in clusters)
        if len(self.clusters) < 1 or len(set(self.clusters)) != len(self.clusters):
            raise InputError(f"Expected distinct cluster names, got {list(self.clusters)}")
        self.settings = settings or ForestSettings()
        self.X_train_ = None
        self.y_train_ = None
        self._forest = None

    def __repr__(self) -> str:
        n = 0 if self.X_train_ is None else len(self.X_train_)
        return f"PartClassifier(clusters={list(self.clusters)}, samples={n})"

    def _check_X(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != len(DESCRIPTOR_NAMES):
            raise InputError(f"Expected descriptors of shape (N, {len(DESCRIPTOR_NAMES)}), "
                             f"got {X.shape}")
        if not np.isfinite(X).all():
            raise InputError("Expected finite descriptors, got NaN or inf")
        return X

    def fit(self, X, y) -> PartClassifier:
        """Fit on descriptors X (N, d) and cluster indices y (N,) into :attr:`clusters`."""
        _require_sklearn()
        from sklearn.ensemble import RandomForestClassifier

        X = self._check_X(X)
        y = np.asarray(y)
        if y.shape != (len(X),) or y.dtype.kind not in "iu" or not len(y) \
                or y.min() < 0 or y.max() >= len(self.clusters):
            raise InputError(f"Expected one cluster index in [0, {len(self.clusters)}) per "
                             f"descriptor, got shape {y.shape}")
        s = self.settings
        self._forest = RandomForestClassifier(
            n_estimators=s.n_estimators, min_samples_leaf=s.min_samples_leaf,
            class_weight="balanced", random_state=s.seed, n_jobs=1).fit(X, y)
        self.X_train_, self.y_train_ = X.copy(), y.astype(np.int64)
        return self

    def predict_proba(self, X) -> np.ndarray:
        """Probability of each cluster for every row (N, len(clusters))."""
        if self._forest is None:
            raise InputError("This PartClassifier is not fitted; call fit() or load() first")
        X = self._check_X(X)
        out = np.zeros((len(X), len(self.clusters)))
        if len(X):
            out[:, self._forest.classes_] = self._forest.predict_proba(X)
        return out

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        if self._forest is None:
            raise InputError("This PartClassifier is not fitted; nothing to save")
        s = self.settings
        return {"format": CLASSIFIER_FORMAT, "version": CLASSIFIER_VERSION,
                "clusters": list(self.clusters), "descriptors": list(DESCRIPTOR_NAMES),
                "forest": {"n_estimators": s.n_estimators, "min_samples_leaf": s.min_samples_leaf,
                           "seed": s.seed},
                "X_train": self.X_train_.tolist(), "y_train": self.y_train_.tolist()}

    @classmethod
    def from_dict(cls, d) -> PartClassifier:
        """Rebuild from :meth:`to_dict`; FileFormatError names what does not fit."""
        if not isinstance(d, dict) or d.get("format") != CLASSIFIER_FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise FileFormatError(f"Expected a {CLASSIFIER_FORMAT} file, got {brief(got)}")
        if d.get("version") != CLASSIFIER_VERSION:
            raise FileFormatError(f"Expected part classifier version {CLASSIFIER_VERSION}, got "
                                  f"{brief(d.get('version'))}; rebuild it with `graspmatch "
                                  f"library generate` or update graspmatch")
        if d.get("descriptors") != list(DESCRIPTOR_NAMES):
            raise FileFormatError("The part classifier was trained on other descriptors than "
                                  "this graspmatch computes; rebuild it with `graspmatch library "
                                  "generate`")
        try:
            f = d["forest"]
            settings = ForestSettings(int(f["n_estimators"]), int(f["min_samples_leaf"]),
                                      int(f["seed"]))
            clf = cls(d["clusters"], settings)
            X = np.asarray(d["X_train"], dtype=np.float64)
            y = np.asarray(d["y_train"], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"Expected a complete part classifier, missing or malformed: "
                                  f"{brief(str(exc))}") from None
        except InputError as exc:
            raise FileFormatError(f"part classifier: {exc}") from None
        try:
            return clf.fit(X, y)
        except InputError as exc:
            raise FileFormatError(f"part classifier: {exc}") from None

    def save(self, path, force=False) -> Path:
        """Write as JSON (no pickle), atomically; only a classifier file is replaced unless ``force``."""
        path = check_output_file(path, is_classifier_file, force, what="a graspmatch part classifier",
                                 fix="pass force=True")
        return write_file_atomic(path, json.dumps(self.to_dict()).encode("utf-8"))

    @classmethod
    def load(cls, path, library=None) -> PartClassifier:
        """Read a classifier; with ``library``, refuse one whose clusters the library lacks."""
        d = read_manifest(path, FileFormatError, "part classifier", allow_symlink=True)
        clf = cls.from_dict(d)
        if library is not None:
            clf.check_library(library, path)
        return clf

    def check_library(self, library, where="the part classifier") -> None:
        """FileFormatError when a cluster of the classifier is not one of the library's."""
        names = {c.name for c in library.clusters}
        missing = [c for c in self.clusters if c not in names]
        if missing:
            raise FileFormatError(f"{where}: clusters {missing} are not in the library "
                                  f"(its clusters: {sorted(names)}); retrain it with "
                                  f"`graspmatch library build` or `generate`")


def is_classifier_file(path) -> bool:
    """Whether ``path`` is a part classifier graspmatch wrote."""
    path = Path(path)
    if path.is_symlink() or not path.is_file() or path.stat().st_size > _MAX_BYTES:
        return False
    try:
        d = read_manifest(path, FileFormatError, "part classifier")
    except FileFormatError:
        return False
    return isinstance(d, dict) and d.get("format") == CLASSIFIER_FORMAT


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SegmentedPart:
    """One part: rows of the input, its box and its cluster.

    ``cluster`` is a library cluster name, or :data:`UNKNOWN` below the
    probability threshold (or with no classifier); ``probability`` is the
    classifier's for the best cluster.
    """

    id: int
    cluster: str
    probability: float
    indices: np.ndarray
    obb: OrientedBox

    def to_dict(self, units="m", indices=True) -> dict:
        """The part's JSON; ``indices=False`` gives its point count (``points``) instead."""
        rows = {"indices": self.indices.tolist()} if indices else {"points": len(self.indices)}
        return {"id": self.id, "cluster": self.cluster, "probability": round(self.probability, 4),
                **rows, "obb": self.obb.to_dict(units)}


@dataclass(frozen=True)
class SegmentedObject:
    id: int
    indices: np.ndarray
    parts: tuple

    def to_dict(self, units="m", indices=True) -> dict:
        rows = {"indices": self.indices.tolist()} if indices else {"points": len(self.indices)}
        return {"id": self.id, **rows, "parts": [p.to_dict(units, indices) for p in self.parts]}


@dataclass(frozen=True)
class SceneSegmentation:
    """Objects and parts of a view (``graspmatch segment``'s JSON is :meth:`to_dict`).

    Attributes
    ----------
    support_plane : ndarray (4,) or None
        ``[a, b, c, d]``, unit normal towards the objects.
    objects : tuple of SegmentedObject
    reason : str
        Why there are no objects ("" when there are).
    seconds : dict
        ``geometry``, ``classify``, ``total``.
    """

    support_plane: np.ndarray | None
    objects: tuple
    reason: str = ""
    seconds: dict = field(default_factory=dict)

    def object(self, object_id) -> SegmentedObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise InputError(f"No object {object_id!r} in this scene; objects: "
                         f"{[o.id for o in self.objects]}")

    def parts(self):
        """(object, part) pairs, in order."""
        return [(o, p) for o in self.objects for p in o.parts]

    def labels(self, n_rows: int) -> np.ndarray:
        """Per input row, the index of its part in :meth:`parts` order (-1 for none)."""
        out = np.full(int(n_rows), -1, np.int64)
        for k, (_, p) in enumerate(self.parts()):
            out[p.indices] = k
        return out

    def to_dict(self, units="m", indices=True) -> dict:
        """The JSON of ``graspmatch segment``: the plane's offset and the boxes in ``units``;
        ``indices=False`` gives point counts instead of the row lists."""
        plane = None
        if self.support_plane is not None:
            plane = [float(v) for v in self.support_plane]
            plane[3] /= unit_scale(units)
        d = {"support_plane": plane, "objects": [o.to_dict(units, indices) for o in self.objects]}
        if self.reason:
            d["reason"] = self.reason
        return d


# --------------------------------------------------------------------------- segmenting


def _descriptors(points, geo, obj) -> np.ndarray:
    object_points = points[obj.indices]
    return np.array([part_descriptors(points[idx], geo.normals[idx], geo.curvature[idx],
                                      geo.fpfh[idx], object_points, geo.support_plane)
                     for idx in obj.parts])


def _touching(points, parts, distance) -> set:
    """Pairs (a, b), a < b, of parts whose points come within ``distance``."""
    from scipy.spatial import cKDTree

    trees = [cKDTree(points[idx]) for idx in parts]
    out = set()
    for a in range(len(parts)):
        for b in range(a + 1, len(parts)):
            if trees[a].count_neighbors(trees[b], distance) > 0:
                out.add((a, b))
    return out


def default_classifier() -> PartClassifier:
    """The part classifier of the bundled library (loaded once per process)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = PartClassifier.load(default_library() / CLASSIFIER_FILE)
    return _DEFAULT


_DEFAULT = None


def segment(points, viewpoint, classifier=None, min_probability=0.5,
            config: SegmentConfig | None = None, support_plane=None) -> SceneSegmentation:
    """Objects, parts and their clusters in a one-sided view.

    Parameters
    ----------
    points : array-like (N, 3)
        Metres; NaN rows belong to nothing, and ``indices`` count every row.
    viewpoint : array-like (3,)
        The sensor position.
    classifier : PartClassifier, None or False
        Names the parts; None: the bundled library's (:func:`default_classifier`);
        False: none, every part is :data:`UNKNOWN` and no parts are merged.
    min_probability : float
        A part whose best cluster is less likely than this is :data:`UNKNOWN`.
    config : SegmentConfig
    support_plane : array-like (4,), optional
        The table; fitted when not given.

    Returns
    -------
    SceneSegmentation
        Empty, with its reason, for an empty view, only a table, or objects too small.
    """
    if not (isinstance(min_probability, (int, float)) and 0 <= min_probability <= 1):
        raise InputError(f"Expected min_probability in [0, 1], got {min_probability!r}")
    t0 = time.perf_counter()
    if classifier is None:
        classifier = default_classifier()
    elif classifier is False:
        classifier = None
    cfg = config or SegmentConfig()
    pts = np.asarray(points, dtype=np.float64)
    geo = segment_geometry(pts, viewpoint, support_plane=support_plane, config=cfg)
    seconds = {"geometry": time.perf_counter() - t0}
    objects = []
    t = time.perf_counter()
    for oid, obj in enumerate(geo.objects):
        parts = list(obj.parts)
        if classifier is None:
            proba = np.zeros((len(parts), 0))
        else:
            proba = classifier.predict_proba(_descriptors(pts, geo, obj))
            parts, proba = _merge_same(pts, geo, obj, parts, proba, classifier, cfg.adjacency)
        seg_parts = []
        for pid, idx in enumerate(parts):
            if proba.shape[1]:
                best = int(np.argmax(proba[pid]))
                p_best = float(proba[pid, best])
                name = classifier.clusters[best] if p_best >= min_probability else UNKNOWN
            else:
                p_best, name = 0.0, UNKNOWN
            seg_parts.append(SegmentedPart(pid, name, p_best, idx, OrientedBox.from_points(pts[idx])))
        objects.append(SegmentedObject(oid, obj.indices, tuple(seg_parts)))
    seconds["classify"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t0
    return SceneSegmentation(geo.support_plane, tuple(objects), geo.reason, seconds)


def _merge_same(pts, geo, obj, parts, proba, classifier, distance):
    """Merge touching parts whose best cluster is the same, and classify the merged part again.

    Which parts touch is found once: a merged part touches what its two parts touched.
    """
    parts = dict(enumerate(parts))
    rows = {k: proba[k] for k in parts}
    touch = {k: set() for k in parts}
    for a, b in _touching(pts, list(parts.values()), distance):
        touch[a].add(b)
        touch[b].add(a)
    new = len(parts)
    while True:
        best = {k: int(np.argmax(r)) for k, r in rows.items()}
        pairs = sorted((a, b) for a in touch for b in touch[a] if a < b and best[a] == best[b])
        if not pairs:
            break
        a, b = pairs[0]
        merged = np.union1d(parts.pop(a), parts.pop(b))
        d = part_descriptors(pts[merged], geo.normals[merged], geo.curvature[merged],
                             geo.fpfh[merged], pts[obj.indices], geo.support_plane)
        del rows[a], rows[b]
        parts[new], rows[new] = merged, classifier.predict_proba(d[None])[0]
        touch[new] = (touch.pop(a) | touch.pop(b)) - {a, b}
        for k in touch[new]:
            touch[k] -= {a, b}
            touch[k].add(new)
        new += 1
    keys = sorted(parts, key=lambda k: -len(parts[k]))  # stable: ties keep their order
    return [parts[k] for k in keys], np.array([rows[k] for k in keys]).reshape(len(keys), -1)


# --------------------------------------------------------------------------- training


def label_parts(points, labels, label_names, viewpoint, clusters, config=None, min_share=0.6):
    """Training samples from a labelled view: descriptors of the predicted parts and their clusters.

    Each part found by :func:`segment_geometry` takes the cluster of the
    ground-truth parts that hold most of its points (``label_names`` are
    ``"object/part"``; a part name maps to the cluster whose ``parts`` hold it).
    Parts where no cluster holds ``min_share`` of the points, or mostly table,
    give no sample.

    Returns
    -------
    X : ndarray (M, d)
    y : ndarray of int (M,)
        Index into ``clusters``.
    """
    pts = np.asarray(points, np.float64)
    labels = np.asarray(labels)
    index = {}
    for k, c in enumerate(clusters):
        for part in c.parts:
            index[part] = k
    row_cluster = np.full(len(labels), -1, np.int64)
    for j, name in enumerate(label_names):
        part = str(name).split("/")[-1]
        if part in index:
            row_cluster[labels == j] = index[part]
    geo = segment_geometry(pts, viewpoint, config=config)
    X, y = [], []
    for obj in geo.objects:
        named = {}
        for k, idx in enumerate(obj.parts):
            votes = np.bincount(row_cluster[idx] + 1, minlength=len(clusters) + 1)
            best = int(np.argmax(votes[1:]))
            if votes[1 + best] >= min_share * len(idx):
                named.setdefault(best, []).append(idx)
        object_points = pts[obj.indices]
        for best, pieces in named.items():
            # each piece as cut, and (as the merge step sees it) the cluster's pieces together
            wholes = pieces + ([np.concatenate(pieces)] if len(pieces) > 1 else [])
            for idx in wholes:
                X.append(part_descriptors(pts[idx], geo.normals[idx], geo.curvature[idx],
                                          geo.fpfh[idx], object_points, geo.support_plane))
                y.append(best)
    d = len(DESCRIPTOR_NAMES)
    return np.asarray(X, np.float64).reshape(-1, d), np.asarray(y, np.int64)

"""Grasp-success prediction from tactile and kinesthetic readings.

After a grasp's fingers close, each sensing pad gives a pressure image and the
finger encoders give the joint positions where the fingers stopped. From these
the module computes the features of the grasp-template experiments, per pad:

- the centroid of the active taxels from raw image moments,
  ``(M10 / M00, M01 / M00)`` with ``M_ij = sum_x sum_y x^i y^j I(x, y)``;
- the average pressure per active taxel, ``M00 / N``;

and once per grasp the kinesthetic feature ``sum_i |q_measured[i] - q_demo[i]|``
(measured against the demonstrated joint positions). A taxel is *active* when
its value is above ``active_threshold``; the moments are taken over the active
taxels only (the others count as 0). Image coordinates: ``x`` is the column
index (0 .. cols - 1), ``y`` the row index (0 .. rows - 1), so a feature row of
a hand with P pads is ``(x_1, y_1, p_1, ..., x_P, y_P, p_P, dq)``: 3 P + 1 values.

**Empty pad rule.** A pad with no active taxel has its centroid at the pad's
centre, ``((cols - 1) / 2, (rows - 1) / 2)``, and an average pressure of 0, so
every feature is finite and a silent pad sits where a centred light touch would.

A Gaussian-process classifier with one length scale per feature
(:class:`SuccessPredictor`, scikit-learn's ``GaussianProcessClassifier`` with
``ConstantKernel * RBF(length_scale=ones(d))`` on standardised features) maps
the features, optionally with the alignment score S*, to a success
probability; :func:`predict_success` turns it into a regrasp decision.
:func:`leave_one_out` and :func:`evaluate` give the accuracy, precision,
recall, F1 and the confusion counts of the three feature sets
(:data:`FEATURE_SETS`).

Readings come from a real hand, from a dataset on disk (:func:`load_dataset`,
format in ``docs/haptics.md``), or from the simulated world's
:func:`graspmatch.sim.tactile.simulate_reading`, which turns the contacts of a
:class:`graspmatch.sim.judge.Verdict` into pressure images.

Pad shapes come from the hand's description: the ``"tactile"`` key of its
JSON file (:func:`tactile_layout`). Lengths are in metres, angles in radians,
taxel values in sensor units (0 to ``value_max``, 5000 for the source's hand).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graspmatch.exceptions import (FileFormatError, InputError, MissingDependencyError,
                                   RobotModelError, brief)
from graspmatch.files import (check_output_file, check_output_folder, read_manifest, regular_file,
                              replace_folder, resolve_inside, write_file_atomic)
from graspmatch.robots.hands import load_hand

__all__ = [
    "ACTIVE_THRESHOLD",
    "DATASET_FORMAT",
    "DATASET_VERSION",
    "FEATURE_SETS",
    "PREDICTOR_FORMAT",
    "PREDICTOR_VERSION",
    "ClassificationMetrics",
    "CrossValidation",
    "HapticsDataset",
    "PadGrid",
    "PredictorConfig",
    "SuccessPrediction",
    "SuccessPredictor",
    "TactileLayout",
    "TactileReading",
    "classification_metrics",
    "evaluate",
    "feature_matrix",
    "feature_names",
    "haptic_features",
    "is_dataset_folder",
    "is_model_file",
    "leave_one_out",
    "load_dataset",
    "pad_features",
    "predict_success",
    "reading_features",
    "save_dataset",
    "tactile_layout",
]

ACTIVE_THRESHOLD = 100.0
"""Default activity threshold (sensor units): 2 % of the 0-5000 range, about
seven standard deviations of the simulated sensor noise, so noise alone never
makes a taxel active."""

FEATURE_SETS = ("haptics+score", "haptics", "score")
"""The feature sets of the source's Table 2: haptics and alignment score,
haptics only, alignment score only."""

DATASET_FORMAT = "graspmatch-haptics"
DATASET_VERSION = 1
PREDICTOR_FORMAT = "graspmatch-success-predictor"
PREDICTOR_VERSION = 1

_DATASET_FILES = {"tactile": "tactile.npy", "q_measured": "q_measured.npy",
                  "q_demo": "q_demo.npy", "outcome": "outcome.npy", "score": "score.npy"}
_MODEL_MAX_BYTES = 1 << 28  # a model file larger than this is not one graspmatch wrote

_SKLEARN_HINT = ("scikit-learn is a dependency of graspmatch: pip install 'scikit-learn>=1.3' "
                 "or reinstall graspmatch")


# =========================================================================== layout


@dataclass(frozen=True)
class PadGrid:
    """One sensing pad: a grid of taxels on a hand link.

    The pad frame has its origin at the hand's pad point, +z along the pad's
    outward normal (towards the object), +x along ``row_axis`` (the direction
    in which the row index grows) and y = z x x (the direction in which the
    column index grows). Taxel (r, c) is centred at
    ``((r - (rows - 1) / 2) * pitch, (c - (cols - 1) / 2) * pitch, 0)`` in it.

    Attributes
    ----------
    name : str
        The link the pad sits on (a key of :meth:`graspmatch.robots.hands.Hand.pads`).
    rows, cols : int
        Taxels along the pad's x and y axes.
    pitch : float
        Distance between neighbouring taxel centres (metres).
    T_link_pad : ndarray, shape (4, 4)
        Pad frame in the link frame.
    """

    name: str
    rows: int
    cols: int
    pitch: float
    T_link_pad: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return (self.rows, self.cols)

    def taxel_points_pad(self) -> np.ndarray:
        """Taxel centres in the pad frame, shape (rows, cols, 3), metres."""
        r = (np.arange(self.rows) - (self.rows - 1) / 2.0) * self.pitch
        c = (np.arange(self.cols) - (self.cols - 1) / 2.0) * self.pitch
        rr, cc = np.meshgrid(r, c, indexing="ij")
        return np.stack([rr, cc, np.zeros_like(rr)], axis=-1)


@dataclass(frozen=True)
class TactileLayout:
    """The sensing pads of a hand, in reading order.

    Attributes
    ----------
    hand : str
        Name of the hand.
    pads : tuple of PadGrid
    value_max : float
        Saturation value of a taxel (sensor units).
    """

    hand: str
    pads: tuple
    value_max: float = 5000.0

    @property
    def pad_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.pads)

    @property
    def shapes(self) -> tuple[tuple[int, int], ...]:
        return tuple(p.shape for p in self.pads)

    def __len__(self) -> int:
        return len(self.pads)


def _pad_frame(point, normal, row_axis, what: str) -> np.ndarray:
    z = np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    a = np.asarray(row_axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise RobotModelError(f"Expected {what} row_axis as three numbers, got {row_axis!r}")
    x = a - (a @ z) * z
    if np.linalg.norm(x) < 1e-6:
        raise RobotModelError(
            f"Expected {what} row_axis across the pad normal {z.tolist()}, got {a.tolist()} "
            "(parallel to it); give a direction in the pad's plane"
        )
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.asarray(point, dtype=np.float64)
    return T


def tactile_layout(hand, spec: dict | None = None) -> TactileLayout:
    """The tactile pads of a hand, from the ``"tactile"`` key of its description.

    Parameters
    ----------
    hand : graspmatch.robots.hands.Hand or str
        The hand (or a name/path for :func:`graspmatch.robots.hands.load_hand`).
    spec : dict, optional
        A ``"tactile"`` block to use instead of the description file's::

            {"value_max": 5000,
             "pads": {"<link>": {"rows": 13, "cols": 6, "pitch": 0.0016,
                                 "row_axis": [0, 0, 1]}, ...}}

        Each pad link must have a pad in the description's ``"pads"`` (its
        point and normal place the grid); ``row_axis`` is in the link frame.

    Returns
    -------
    TactileLayout
        Pads in the order of the spec.

    Raises
    ------
    RobotModelError
        If the hand has no tactile block or the block is malformed.
    """
    hand = load_hand(hand)
    if spec is None:
        path = getattr(hand, "description_path", None)
        if path is not None:
            d = read_manifest(path, RobotModelError, "hand description", allow_symlink=True)
            if not isinstance(d, dict):
                raise RobotModelError(f"{path}: expected a JSON object as the hand description, "
                                      f"got a {type(d).__name__}; see docs/hands.md")
            spec = d.get("tactile")
    if not spec:
        raise RobotModelError(
            f"Expected a \"tactile\" block in the description of hand {hand.name!r}, found none; "
            "add one (see docs/haptics.md) or pass spec="
        )
    pads_spec = spec.get("pads")
    if not isinstance(pads_spec, dict) or not pads_spec:
        raise RobotModelError(
            f"Expected tactile \"pads\" as a non-empty mapping for {hand.name!r}, got {pads_spec!r}"
        )
    hand_pads = hand.pads()
    grids = []
    for link, p in pads_spec.items():
        if link not in hand_pads:
            raise RobotModelError(
                f"Expected tactile pad {link!r} of {hand.name!r} among the hand's pads "
                f"{sorted(hand_pads)}, it is not; add it to \"pads\" first"
            )
        try:
            rows, cols, pitch = int(p["rows"]), int(p["cols"]), float(p["pitch"])
            row_axis = p["row_axis"]
        except (KeyError, TypeError, ValueError) as e:
            raise RobotModelError(
                f"Expected rows, cols, pitch and row_axis for tactile pad {link!r} of "
                f"{hand.name!r}, got {p!r} ({e})"
            ) from None
        if rows < 1 or cols < 1 or not (math.isfinite(pitch) and pitch > 0):
            raise RobotModelError(
                f"Expected rows, cols >= 1 and a positive pitch (metres) for tactile pad {link!r}, "
                f"got rows={rows}, cols={cols}, pitch={pitch}"
            )
        pad = hand_pads[link]
        grids.append(PadGrid(link, rows, cols, pitch,
                             _pad_frame(pad.point_link, pad.normal_link, row_axis, f"tactile pad {link!r}")))
    value_max = float(spec.get("value_max", 5000.0))
    if not (math.isfinite(value_max) and value_max > 0):
        raise RobotModelError(f"Expected a positive tactile value_max, got {value_max}")
    return TactileLayout(hand.name, tuple(grids), value_max)


# =========================================================================== readings


@dataclass(frozen=True)
class TactileReading:
    """What the hand senses once its fingers have closed.

    Attributes
    ----------
    pad_names : tuple of str
        The pads, in the order of ``images``.
    images : tuple of ndarray, each shape (rows_p, cols_p)
        Pressure image of every pad (sensor units, 0 to the hand's value_max).
    q_measured : ndarray, shape (n,)
        Finger joint positions where closing stopped (radians or metres).
    q_demo : ndarray, shape (n,)
        The demonstrated (target) finger joint positions of the grasp.
    """

    pad_names: tuple
    images: tuple
    q_measured: np.ndarray
    q_demo: np.ndarray

    def __post_init__(self):
        names = tuple(str(n) for n in self.pad_names)
        imgs = tuple(np.asarray(im, dtype=np.float64) for im in self.images)
        if len(names) != len(imgs):
            raise InputError(f"Expected one image per pad ({len(names)} pads), got {len(imgs)} images")
        for n, im in zip(names, imgs):
            if im.ndim != 2 or im.size == 0 or not np.all(np.isfinite(im)):
                raise InputError(
                    f"Expected the image of pad {n!r} as a finite 2-D array (rows, cols), "
                    f"got shape {im.shape}"
                )
        qm = np.asarray(self.q_measured, dtype=np.float64).reshape(-1)
        qd = np.asarray(self.q_demo, dtype=np.float64).reshape(-1)
        if qm.shape != qd.shape or not (np.all(np.isfinite(qm)) and np.all(np.isfinite(qd))):
            raise InputError(
                f"Expected finite q_measured and q_demo of one shape, got {qm.shape} and {qd.shape}"
            )
        object.__setattr__(self, "pad_names", names)
        object.__setattr__(self, "images", imgs)
        object.__setattr__(self, "q_measured", qm)
        object.__setattr__(self, "q_demo", qd)

    def __len__(self) -> int:
        return len(self.pad_names)


# =========================================================================== features


def pad_features(image, active_threshold: float = ACTIVE_THRESHOLD) -> np.ndarray:
    """Centroid and average pressure of the active taxels of one pad.

    Parameters
    ----------
    image : array-like, shape (rows, cols)
        Pressure image (sensor units); ``image[y, x]`` with x the column index.
    active_threshold : float
        A taxel is active when its value is above this (sensor units).

    Returns
    -------
    ndarray, shape (3,)
        ``(M10 / M00, M01 / M00, M00 / N)``: centroid column, centroid row
        (taxel index units) and average pressure per active taxel, the moments
        over the active taxels. An empty pad gives ``((cols - 1) / 2,
        (rows - 1) / 2, 0)`` (the empty pad rule).
    """
    im = np.asarray(image, dtype=np.float64)
    if im.ndim != 2 or im.size == 0:
        raise InputError(f"Expected a pad image with shape (rows, cols), got {im.shape}")
    out = haptic_features(im[None, None], np.zeros((1, 0)), np.zeros((1, 0)), active_threshold)
    return out[0, :3]


def haptic_features(tactile, q_measured, q_demo, active_threshold: float = ACTIVE_THRESHOLD,
                    pad_shapes=None) -> np.ndarray:
    """Haptic features of a batch of grasps.

    Parameters
    ----------
    tactile : array-like, shape (G, P, R, C)
        Pressure images of P pads per grasp (sensor units). Pads smaller than
        (R, C) occupy the top-left ``[:rows, :cols]`` corner (see ``pad_shapes``).
    q_measured, q_demo : array-like, shape (G, n)
        Measured and demonstrated finger joint positions.
    active_threshold : float
        Activity threshold (sensor units).
    pad_shapes : sequence of (int, int), optional
        ``(rows, cols)`` of each pad; default (R, C) for every pad.

    Returns
    -------
    ndarray, shape (G, 3 P + 1)
        Per pad ``(x, y, p)`` (centroid column, centroid row, average
        pressure), then ``sum_i |q_measured - q_demo|``.
    """
    t = np.asarray(tactile, dtype=np.float64)
    if t.ndim != 4:
        raise InputError(f"Expected tactile images with shape (G, pads, rows, cols), got {t.shape}")
    G, P, R, C = t.shape
    qm = np.asarray(q_measured, dtype=np.float64)
    qd = np.asarray(q_demo, dtype=np.float64)
    if qm.ndim != 2 or qm.shape != qd.shape or qm.shape[0] != G:
        raise InputError(
            f"Expected q_measured and q_demo with shape ({G}, n), got {qm.shape} and {qd.shape}"
        )
    shapes = np.array([(R, C)] * P if pad_shapes is None else pad_shapes, dtype=np.int64).reshape(-1, 2)
    if len(shapes) != P or np.any(shapes < 1) or np.any(shapes[:, 0] > R) or np.any(shapes[:, 1] > C):
        raise InputError(f"Expected {P} pad shapes within ({R}, {C}), got {shapes.tolist()}")
    row_idx = np.arange(R, dtype=np.float64)[:, None]
    col_idx = np.arange(C, dtype=np.float64)[None, :]
    inside = (row_idx[None] < shapes[:, 0, None, None]) & (col_idx[None] < shapes[:, 1, None, None])
    active = (t > active_threshold) & inside[None]
    img = np.where(active, t, 0.0)
    m00 = img.sum(axis=(2, 3))
    m10 = (img * col_idx).sum(axis=(2, 3))
    m01 = (img * row_idx).sum(axis=(2, 3))
    n = active.sum(axis=(2, 3))
    empty = n == 0
    safe = np.where(empty, 1.0, m00)
    x = np.where(empty, (shapes[:, 1] - 1) / 2.0, m10 / safe)
    y = np.where(empty, (shapes[:, 0] - 1) / 2.0, m01 / safe)
    p = np.where(empty, 0.0, m00 / np.maximum(n, 1))
    per_pad = np.stack([x, y, p], axis=-1).reshape(G, 3 * P)
    dq = np.abs(qm - qd).sum(axis=1)
    return np.column_stack([per_pad, dq])


def _check_feature_set(feature_set: str) -> str:
    if feature_set not in FEATURE_SETS:
        raise InputError(f"Expected a feature set among {FEATURE_SETS}, got {feature_set!r}")
    return feature_set


def feature_names(pad_names, feature_set: str = "haptics") -> tuple[str, ...]:
    """Names of the feature columns of ``feature_set`` for pads ``pad_names``."""
    _check_feature_set(feature_set)
    names: list[str] = []
    if feature_set != "score":
        for p in pad_names:
            names += [f"{p}:centroid_x", f"{p}:centroid_y", f"{p}:pressure"]
        names.append("joint_abs_diff")
    if feature_set != "haptics":
        names.append("alignment_score")
    return tuple(names)


def feature_matrix(haptic, score, feature_set: str) -> np.ndarray:
    """The feature columns of one feature set.

    Parameters
    ----------
    haptic : array-like, shape (G, 3 P + 1)
        From :func:`haptic_features`.
    score : array-like, shape (G,) or None
        Alignment scores S*; required unless ``feature_set == "haptics"``.
    feature_set : str
        One of :data:`FEATURE_SETS`.

    Returns
    -------
    ndarray, shape (G, d)
    """
    _check_feature_set(feature_set)
    h = np.asarray(haptic, dtype=np.float64)
    if h.ndim != 2:
        raise InputError(f"Expected haptic features with shape (G, 3 pads + 1), got {h.shape}")
    if feature_set == "haptics":
        return h.copy()
    if score is None:
        raise InputError(f"Feature set {feature_set!r} needs alignment scores, got none; pass score=")
    s = np.asarray(score, dtype=np.float64).reshape(-1)
    if s.shape != (len(h),) or not np.all(np.isfinite(s)):
        raise InputError(f"Expected {len(h)} finite alignment scores, got shape {s.shape}")
    return s[:, None].copy() if feature_set == "score" else np.column_stack([h, s])


def reading_features(reading: TactileReading, active_threshold: float = ACTIVE_THRESHOLD,
                     score=None, feature_set: str = "haptics") -> np.ndarray:
    """Feature row of one reading, shape (d,) (see :func:`feature_matrix`)."""
    R = max(im.shape[0] for im in reading.images)
    C = max(im.shape[1] for im in reading.images)
    t = np.zeros((1, len(reading), R, C))
    for i, im in enumerate(reading.images):
        t[0, i, : im.shape[0], : im.shape[1]] = im
    h = haptic_features(t, reading.q_measured[None], reading.q_demo[None], active_threshold,
                        [im.shape for im in reading.images])
    s = None if score is None else np.array([float(score)])
    return feature_matrix(h, s, feature_set)[0]


# =========================================================================== classifier


@dataclass(frozen=True)
class PredictorConfig:
    """Settings of the Gaussian-process classifier.

    n_restarts_optimizer : extra kernel optimisations from random starts (0: on the
        simulated datasets restarts reached the same optimum at three times the cost;
        raise it when a length scale per feature meets local optima on your data).
    max_iter_predict : Newton iterations of the Laplace approximation (100, scikit-learn's).
    seed : seed of the restarts (0).
    """

    n_restarts_optimizer: int = 0
    max_iter_predict: int = 100
    seed: int = 0


def _require_sklearn():
    try:
        import sklearn  # noqa: F401
    except ImportError as e:
        raise MissingDependencyError(f"Success prediction needs scikit-learn; {_SKLEARN_HINT}") from e


def _one_blas_thread():
    """Run BLAS single-threaded: the classifier's matrices are small (training
    sets of tens to hundreds of grasps), where threads only contend; on a
    loaded two-core machine two threads made a fit ten times slower."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _check_labels(y, n: int) -> np.ndarray:
    y = np.asarray(y)
    if y.shape != (n,):
        raise InputError(f"Expected {n} outcomes (shape ({n},)), got shape {y.shape}")
    if not np.all(np.isin(y, (1, -1))):
        bad = np.unique(y[~np.isin(y, (1, -1))])[:5]
        raise InputError(f"Expected outcomes 1 (success) or -1 (failure), got values {bad.tolist()}")
    return y.astype(np.int64)


class SuccessPredictor:
    """Gaussian-process success classifier with one length scale per feature.

    scikit-learn's ``GaussianProcessClassifier`` (Laplace approximation) with
    the kernel ``ConstantKernel(1.0) * RBF(length_scale=np.ones(d))``, the
    diagonal squared-exponential covariance of the source, on features
    standardised by ``StandardScaler``. A training set with one class only
    predicts that class's probability (1.0 or 0.0) everywhere.

    Parameters
    ----------
    feature_set : str
        Which features the rows of X hold (one of :data:`FEATURE_SETS`); used by
        :func:`predict_success` to build them from a reading.
    active_threshold : float
        Activity threshold the features were computed with (sensor units).
    pad_names : sequence of str, optional
        The pads, in feature order (checked by :func:`predict_success`).
    config : PredictorConfig
    """

    def __init__(self, feature_set: str = "haptics", active_threshold: float = ACTIVE_THRESHOLD,
                 pad_names=None, config: PredictorConfig = PredictorConfig()):
        self.feature_set = _check_feature_set(feature_set)
        self.active_threshold = float(active_threshold)
        self.pad_names = None if pad_names is None else tuple(str(p) for p in pad_names)
        self.config = config
        self._gpc = None
        self._constant = None
        self.mean_ = self.scale_ = self.X_train_ = self.y_train_ = None
        self.constant_value_ = None
        self.length_scale_ = None

    # ------------------------------------------------------------------ fitting
    def _check_X(self, X, d=None) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and d is not None:
            X = X[None]
        if X.ndim != 2 or X.shape[0] == 0 or (d is not None and X.shape[1] != d):
            want = "(N, d)" if d is None else f"(N, {d})"
            raise InputError(f"Expected features with shape {want}, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InputError("Expected finite features, got NaN or inf")
        return X

    def _scaled(self, X) -> np.ndarray:
        return (X - self.mean_) / self.scale_

    def _build(self, constant_value, length_scale, optimize: bool):
        from sklearn.gaussian_process import GaussianProcessClassifier
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel

        kernel = ConstantKernel(constant_value) * RBF(length_scale=np.asarray(length_scale, dtype=np.float64))
        kw = {} if optimize else {"optimizer": None}
        return GaussianProcessClassifier(kernel=kernel, n_restarts_optimizer=self.config.n_restarts_optimizer,
                                         max_iter_predict=self.config.max_iter_predict,
                                         random_state=self.config.seed, **kw)

    def fit(self, X, y) -> SuccessPredictor:
        """Fit on features X (N, d) and outcomes y (N,) in {1, -1}; returns self."""
        _require_sklearn()
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.preprocessing import StandardScaler

        X = self._check_X(X)
        y = _check_labels(y, len(X))
        scaler = StandardScaler().fit(X)
        self.mean_, self.scale_ = scaler.mean_.copy(), scaler.scale_.copy()
        self.X_train_, self.y_train_ = X.copy(), y.copy()
        d = X.shape[1]
        self._gpc = None
        self._constant = None
        self.constant_value_, self.length_scale_ = 1.0, np.ones(d)
        if len(np.unique(y)) < 2:
            self._constant = 1.0 if y[0] == 1 else 0.0
            return self
        gpc = self._build(1.0, np.ones(d), optimize=True)
        with warnings.catch_warnings(), _one_blas_thread():
            # Length scales at their bounds mean "this feature does not matter": expected.
            warnings.simplefilter("ignore", ConvergenceWarning)
            gpc.fit(self._scaled(X), y)
        k = gpc.kernel_
        self.constant_value_ = float(k.k1.constant_value)
        self.length_scale_ = np.atleast_1d(np.asarray(k.k2.length_scale, dtype=np.float64)).copy()
        self._gpc = gpc
        return self

    def _check_fitted(self):
        if self.X_train_ is None:
            raise InputError("This SuccessPredictor is not fitted yet; call fit(X, y) or load() first")

    def predict_proba(self, X) -> np.ndarray:
        """Success probability of every row of X (N, d), shape (N,)."""
        self._check_fitted()
        X = self._check_X(X, self.X_train_.shape[1])
        if self._constant is not None:
            return np.full(len(X), self._constant)
        with _one_blas_thread():
            proba = self._gpc.predict_proba(self._scaled(X))
        return proba[:, list(self._gpc.classes_).index(1)]

    def predict(self, X, threshold: float = 0.5) -> np.ndarray:
        """Outcomes (N,) in {1, -1}: 1 where the success probability is at least ``threshold``."""
        return np.where(self.predict_proba(X) >= threshold, 1, -1)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        """JSON-ready description: scaler, kernel hyperparameters, training data."""
        self._check_fitted()
        return {
            "format": PREDICTOR_FORMAT,
            "version": PREDICTOR_VERSION,
            "feature_set": self.feature_set,
            "active_threshold": self.active_threshold,
            "pad_names": None if self.pad_names is None else list(self.pad_names),
            "config": {"n_restarts_optimizer": self.config.n_restarts_optimizer,
                       "max_iter_predict": self.config.max_iter_predict, "seed": self.config.seed},
            "scaler": {"mean": self.mean_.tolist(), "scale": self.scale_.tolist()},
            "kernel": {"constant_value": self.constant_value_, "length_scale": self.length_scale_.tolist()},
            "X_train": self.X_train_.tolist(),
            "y_train": self.y_train_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> SuccessPredictor:
        """Rebuild a fitted predictor from :meth:`to_dict` without optimising again.

        The classifier is rebuilt with the saved kernel and ``optimizer=None``
        and fitted on the saved training data, which reproduces the predictions.
        """
        _require_sklearn()
        if not isinstance(d, dict):
            raise FileFormatError(f"Expected a {PREDICTOR_FORMAT} model as a JSON object, got a "
                                  f"{type(d).__name__}")
        if d.get("format") != PREDICTOR_FORMAT:
            raise FileFormatError(
                f"Expected a {PREDICTOR_FORMAT} model, got format {brief(d.get('format'))}"
            )
        if d.get("version") != PREDICTOR_VERSION:
            raise FileFormatError(f"Expected model version 1, got {d.get('version')!r}; update graspmatch")
        try:
            cfg = PredictorConfig(**d["config"])
            p = cls(d["feature_set"], d["active_threshold"], d.get("pad_names"), cfg)
            X = np.asarray(d["X_train"], dtype=np.float64)
            y = _check_labels(np.asarray(d["y_train"]), len(X))
            mean = np.asarray(d["scaler"]["mean"], dtype=np.float64)
            scale = np.asarray(d["scaler"]["scale"], dtype=np.float64)
            c = float(d["kernel"]["constant_value"])
            ls = np.asarray(d["kernel"]["length_scale"], dtype=np.float64)
        except (KeyError, TypeError) as e:
            raise FileFormatError(
                f"Expected a complete model description, missing or malformed: {e}"
            ) from None
        dim = X.shape[1] if X.ndim == 2 else -1
        if dim < 1 or mean.shape != (dim,) or scale.shape != (dim,) or ls.shape != (dim,):
            raise FileFormatError(
                f"Expected X_train (N, d), scaler mean/scale and length_scale (d,), got {X.shape}, "
                f"{mean.shape}, {scale.shape}, {ls.shape}"
            )
        p.mean_, p.scale_, p.X_train_, p.y_train_ = mean, scale, X, y
        p.constant_value_, p.length_scale_ = c, ls
        if len(np.unique(y)) < 2:
            p._constant = 1.0 if y[0] == 1 else 0.0
        else:
            with _one_blas_thread():
                p._gpc = p._build(c, ls, optimize=False).fit(p._scaled(X), y)
        return p

    def save(self, path, force=False) -> Path:
        """Write the predictor as JSON (no pickle), atomically, and return the path.

        ``path`` may be a new file or a model graspmatch wrote
        (:func:`is_model_file`); any other file is replaced only with ``force``.

        Raises
        ------
        InputError
            When ``path`` is a folder, a symbolic link, or (without ``force``)
            a file that is not a graspmatch success-predictor model.
        """
        path = check_output_file(path, is_model_file, force,
                                 what="a graspmatch success-predictor model",
                                 fix="pass force=True")
        return write_file_atomic(path, json.dumps(self.to_dict()).encode("utf-8"))

    @classmethod
    def load(cls, path) -> SuccessPredictor:
        """Read a predictor written by :meth:`save`."""
        d = read_manifest(path, FileFormatError, "success-predictor model", allow_symlink=True)
        return cls.from_dict(d)


def is_model_file(path) -> bool:
    """Whether ``path`` is a success-predictor model file graspmatch wrote (format and version).

    Only such a file is replaced by :meth:`SuccessPredictor.save` without ``force``.
    """
    path = Path(path)
    if path.is_symlink() or not path.is_file() or path.stat().st_size > _MODEL_MAX_BYTES:
        return False
    try:
        d = read_manifest(path, FileFormatError, "success-predictor model")
    except FileFormatError:
        return False
    return (isinstance(d, dict) and d.get("format") == PREDICTOR_FORMAT
            and isinstance(d.get("version"), int) and not isinstance(d.get("version"), bool))


@dataclass(frozen=True)
class SuccessPrediction:
    """Predicted outcome of a grasp whose fingers have closed.

    Attributes
    ----------
    probability : float
        Success probability in [0, 1].
    regrasp : bool
        True when ``probability`` is below the caller's threshold: release and
        try the next-best grasp.
    threshold : float
        The threshold the decision was taken at.
    """

    probability: float
    regrasp: bool
    threshold: float = 0.5


def predict_success(predictor: SuccessPredictor, reading: TactileReading, score=None,
                    threshold: float = 0.5) -> SuccessPrediction:
    """Predict a closed grasp's success and whether to regrasp.

    Parameters
    ----------
    predictor : SuccessPredictor
        Fitted; its ``feature_set`` says whether ``score`` is needed.
    reading : TactileReading
        The reading after the fingers closed (pads in the predictor's order).
    score : float, optional
        Alignment score S* of the grasp; needed for feature sets with a score.
    threshold : float
        Success probability below which to regrasp (0.5).

    Returns
    -------
    SuccessPrediction
    """
    if not (0.0 <= float(threshold) <= 1.0):
        raise InputError(f"Expected a threshold in [0, 1], got {threshold}")
    if predictor.pad_names is not None and tuple(reading.pad_names) != predictor.pad_names:
        raise InputError(
            f"Expected a reading of the pads {predictor.pad_names} the predictor was trained on, "
            f"got {tuple(reading.pad_names)}"
        )
    x = reading_features(reading, predictor.active_threshold, score, predictor.feature_set)
    p = float(predictor.predict_proba(x[None])[0])
    return SuccessPrediction(p, p < float(threshold), float(threshold))


# =========================================================================== evaluation


@dataclass(frozen=True)
class ClassificationMetrics:
    """Classification figures with success (1) as the positive class.

    Precision (recall) is 0 when nothing is predicted (nothing is) positive;
    F1 is 0 when precision and recall are both 0.
    """

    accuracy: float
    precision: float
    recall: float
    f1: float
    tp: int
    tn: int
    fp: int
    fn: int

    def __len__(self) -> int:
        return self.tp + self.tn + self.fp + self.fn

    def to_dict(self) -> dict:
        keys = ("accuracy", "precision", "recall", "f1", "tp", "tn", "fp", "fn")
        return {k: getattr(self, k) for k in keys}


def classification_metrics(y_true, y_pred) -> ClassificationMetrics:
    """Accuracy, precision, recall, F1 and confusion counts of outcomes in {1, -1}."""
    y_true = _check_labels(y_true, len(np.asarray(y_true)))
    y_pred = _check_labels(y_pred, len(y_true))
    tp = int(np.sum((y_true == 1) & (y_pred == 1)))
    tn = int(np.sum((y_true == -1) & (y_pred == -1)))
    fp = int(np.sum((y_true == -1) & (y_pred == 1)))
    fn = int(np.sum((y_true == 1) & (y_pred == -1)))
    n = tp + tn + fp + fn
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return ClassificationMetrics((tp + tn) / n if n else 0.0, precision, recall, f1, tp, tn, fp, fn)


@dataclass(frozen=True)
class CrossValidation:
    """Leave-one-out cross-validation of one feature set.

    Attributes
    ----------
    feature_set : str
    feature_names : tuple of str
    metrics : ClassificationMetrics
    probability : ndarray, shape (G,)
        Success probability of each grasp from the model trained without it.
    predicted, outcome : ndarray of int, shape (G,)
        Predicted and true outcomes in {1, -1}.
    """

    feature_set: str
    feature_names: tuple
    metrics: ClassificationMetrics
    probability: np.ndarray
    predicted: np.ndarray
    outcome: np.ndarray

    def __len__(self) -> int:
        return len(self.outcome)


def leave_one_out(X, y, feature_set: str = "haptics", names=None, threshold: float = 0.5,
                  config: PredictorConfig = PredictorConfig()) -> CrossValidation:
    """Leave-one-out cross-validation of a :class:`SuccessPredictor`.

    Parameters
    ----------
    X : array-like, shape (G, d)
        Features of G grasps.
    y : array-like, shape (G,)
        Outcomes in {1, -1}.
    feature_set : str
        Label of the features (one of :data:`FEATURE_SETS`).
    names : sequence of str, optional
        Feature names, kept in the result.
    threshold : float
        Success probability at which a grasp is predicted to succeed.
    config : PredictorConfig

    Returns
    -------
    CrossValidation
        Its metrics' counts sum to G.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or len(X) < 2:
        raise InputError(f"Expected at least 2 grasps of features (G, d), got shape {X.shape}")
    y = _check_labels(y, len(X))
    prob = np.zeros(len(X))
    for i in range(len(X)):
        keep = np.arange(len(X)) != i
        model = SuccessPredictor(feature_set, config=config).fit(X[keep], y[keep])
        prob[i] = model.predict_proba(X[i: i + 1])[0]
    pred = np.where(prob >= threshold, 1, -1)
    return CrossValidation(feature_set, tuple(names or ()), classification_metrics(y, pred), prob, pred, y)


# =========================================================================== datasets


@dataclass(frozen=True)
class HapticsDataset:
    """Executed grasps with their readings and outcomes (format in docs/haptics.md).

    Attributes
    ----------
    tactile : ndarray, shape (G, P, R, C)
        Pressure images; pad p occupies ``[:rows_p, :cols_p]`` (zeros beyond).
    q_measured, q_demo : ndarray, shape (G, n)
        Measured and demonstrated finger joint positions.
    score : ndarray, shape (G,) or None
        Alignment score S* of each grasp (None when the dataset has none).
    outcome : ndarray of int, shape (G,)
        1 success, -1 failure.
    pad_names : tuple of str
    pad_shapes : tuple of (int, int)
    joint_names : tuple of str
    hand : str
    score_kind : str
        What ``score`` is (e.g. the engine's S*, or a stated proxy).
    value_max : float
        Saturation value of a taxel.
    metadata : dict
        Free-form provenance kept in the manifest.
    """

    tactile: np.ndarray
    q_measured: np.ndarray
    q_demo: np.ndarray
    score: np.ndarray | None
    outcome: np.ndarray
    pad_names: tuple
    pad_shapes: tuple
    joint_names: tuple
    hand: str = ""
    score_kind: str = ""
    value_max: float = 5000.0
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.outcome)

    @property
    def positives(self) -> int:
        return int(np.sum(self.outcome == 1))

    def reading(self, i: int) -> TactileReading:
        """The reading of grasp i."""
        ims = tuple(self.tactile[i, p, :r, :c] for p, (r, c) in enumerate(self.pad_shapes))
        return TactileReading(self.pad_names, ims, self.q_measured[i], self.q_demo[i])

    def haptic_features(self, active_threshold: float = ACTIVE_THRESHOLD) -> np.ndarray:
        """Haptic features of every grasp, shape (G, 3 P + 1)."""
        return haptic_features(self.tactile, self.q_measured, self.q_demo, active_threshold, self.pad_shapes)

    @classmethod
    def from_readings(cls, readings, outcome, score=None, *, hand: str = "", joint_names=(),
                      score_kind: str = "", value_max: float = 5000.0, metadata=None) -> HapticsDataset:
        """Stack readings of one hand (same pads) into a dataset."""
        readings = list(readings)
        if not readings:
            raise InputError("Expected at least one reading, got none")
        names = readings[0].pad_names
        shapes = tuple(im.shape for im in readings[0].images)
        for k, r in enumerate(readings):
            if r.pad_names != names or tuple(im.shape for im in r.images) != shapes:
                raise InputError(f"Expected every reading to have the pads {names} with shapes {shapes}; "
                                 f"reading {k} has {r.pad_names} with {tuple(im.shape for im in r.images)}")
        R = max(s[0] for s in shapes)
        C = max(s[1] for s in shapes)
        t = np.zeros((len(readings), len(names), R, C))
        for k, r in enumerate(readings):
            for p, im in enumerate(r.images):
                t[k, p, : im.shape[0], : im.shape[1]] = im
        qm = np.stack([r.q_measured for r in readings])
        qd = np.stack([r.q_demo for r in readings])
        y = _check_labels(np.asarray(outcome), len(readings))
        s = None if score is None else np.asarray(score, dtype=np.float64).reshape(-1)
        if s is not None and s.shape != (len(readings),):
            raise InputError(f"Expected {len(readings)} scores, got shape {s.shape}")
        joint_names = tuple(joint_names) or tuple(f"q{i}" for i in range(qm.shape[1]))
        return cls(t, qm, qd, s, y, names, shapes, joint_names, hand, score_kind, float(value_max),
                   dict(metadata or {}))




def is_dataset_folder(path) -> bool:
    """Whether ``path`` is a haptics dataset folder graspmatch wrote.

    True when its ``manifest.json`` is a regular file naming the dataset
    format and an integer version, and the folder holds only that manifest
    and the arrays :func:`save_dataset` writes. Only such a folder is
    replaced by :func:`save_dataset` without ``force``.
    """
    folder = Path(path)
    allowed = {"manifest.json", *_DATASET_FILES.values()}
    if not folder.is_dir() or any(p.name not in allowed or p.is_symlink() or not p.is_file()
                                  for p in folder.iterdir()):
        return False
    try:
        m = read_manifest(folder / "manifest.json", FileFormatError, "haptics dataset manifest")
    except FileFormatError:
        return False
    return (isinstance(m, dict) and m.get("format") == DATASET_FORMAT
            and isinstance(m.get("version"), int) and not isinstance(m.get("version"), bool))


def save_dataset(path, dataset: HapticsDataset, force=False) -> Path:
    """Write a dataset folder: ``manifest.json`` and one ``.npy`` file per array.

    The folder is written beside ``path`` and swapped in once complete.
    ``path`` may be a new or empty folder or a dataset graspmatch wrote
    (:func:`is_dataset_folder`); any other folder is replaced only with
    ``force``.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    InputError
        When ``path`` is a file, a symbolic link, or (without ``force``) a
        non-empty folder that is not a haptics dataset.
    """
    folder = check_output_folder(path, is_dataset_folder, force,
                                 what="a graspmatch haptics dataset", fix="pass force=True")

    def write(tmp: Path):
        files = {k: _DATASET_FILES[k] for k in ("tactile", "q_measured", "q_demo", "outcome")}
        np.save(tmp / files["tactile"], np.asarray(dataset.tactile, dtype=np.float32),
                allow_pickle=False)
        np.save(tmp / files["q_measured"], np.asarray(dataset.q_measured, dtype=np.float64),
                allow_pickle=False)
        np.save(tmp / files["q_demo"], np.asarray(dataset.q_demo, dtype=np.float64),
                allow_pickle=False)
        np.save(tmp / files["outcome"], np.asarray(dataset.outcome, dtype=np.int8),
                allow_pickle=False)
        if dataset.score is not None:
            files["score"] = _DATASET_FILES["score"]
            np.save(tmp / files["score"], np.asarray(dataset.score, dtype=np.float64),
                    allow_pickle=False)
        manifest = {
            "format": DATASET_FORMAT,
            "version": DATASET_VERSION,
            "count": len(dataset),
            "hand": dataset.hand,
            "pads": [{"name": n, "rows": int(r), "cols": int(c)}
                     for n, (r, c) in zip(dataset.pad_names, dataset.pad_shapes)],
            "joint_names": list(dataset.joint_names),
            "value_max": float(dataset.value_max),
            "score_kind": dataset.score_kind,
            "outcome": {"success": 1, "failure": -1},
            "files": files,
            "metadata": dataset.metadata,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, default=float) + "\n")

    return replace_folder(folder, write)


def _load_array(folder: Path, mf: Path, key: str, name, shape: tuple, what: str) -> np.ndarray:
    where = f"{mf}: files.{key}"
    f = resolve_inside(folder, name, where)
    if not f.exists() and not f.is_symlink():
        raise FileFormatError(f"Expected {what} in {f}, found no file; see docs/haptics.md")
    regular_file(f, where)
    try:
        a = np.load(f, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise FileFormatError(f"Expected a plain numeric .npy array in {f}, got: {e}") from None
    if not isinstance(a, np.ndarray):
        raise FileFormatError(f"Expected a plain numeric .npy array in {f}, got an .npz archive")
    if a.dtype.kind not in "fiub":
        raise FileFormatError(f"Expected numbers in {f}, got dtype {a.dtype}")
    want = tuple("?" if s is None else s for s in shape)
    if a.ndim != len(shape) or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        raise FileFormatError(f"Expected {f.name} with shape {want} ({what}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise FileFormatError(f"Expected finite values in {f}, got NaN or inf")
    return a


def load_dataset(path) -> HapticsDataset:
    """Read a dataset folder written by :func:`save_dataset` (or by a lab, same format).

    The file names in the manifest's ``"files"`` are relative to the folder
    and must stay inside it (no absolute path, no ``..``, no symbolic link).

    Raises
    ------
    FileFormatError
        Naming the file and the shape expected when something does not fit.
    """
    folder = Path(path)
    mf = folder / "manifest.json"
    if not folder.is_dir():
        raise FileFormatError(f"Expected a haptics dataset folder with manifest.json at {folder}, "
                              "found no such folder")
    if not mf.exists() and not mf.is_symlink():
        raise FileFormatError(f"Expected a haptics dataset folder with manifest.json at {folder}, "
                              "found no manifest.json")
    m = read_manifest(mf, FileFormatError, "haptics dataset manifest")
    if not isinstance(m, dict):
        raise FileFormatError(f"{mf}: expected a JSON object, got a {type(m).__name__}")
    if m.get("format") != DATASET_FORMAT:
        raise FileFormatError(f"Expected \"format\": {DATASET_FORMAT!r} in {mf}, "
                              f"got {brief(m.get('format'))}")
    if m.get("version") != DATASET_VERSION:
        raise FileFormatError(
            f"Expected dataset version {DATASET_VERSION} in {mf}, got {brief(m.get('version'))}; "
            "update graspmatch"
        )
    try:
        pads = m["pads"]
        names = tuple(str(p["name"]) for p in pads)
        shapes = tuple((int(p["rows"]), int(p["cols"])) for p in pads)
        joint_names = tuple(str(j) for j in m["joint_names"])
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        raise FileFormatError(
            f"Expected \"pads\" as [{{\"name\", \"rows\", \"cols\"}}, ...] and \"joint_names\" "
            f"in {mf}, got: {brief(e, 120)}"
        ) from None
    if not names or any(r < 1 or c < 1 for r, c in shapes):
        raise FileFormatError(f"Expected at least one pad with rows, cols >= 1 in {mf}, "
                              f"got {brief(shapes)}")
    files = m.get("files", {})
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise FileFormatError(f"{mf}: files: expected an object of file names relative to "
                              f"{folder}, got {brief(files)}")
    unknown = sorted(set(files) - set(_DATASET_FILES))
    if unknown:
        raise FileFormatError(f"{mf}: files: expected keys among {sorted(_DATASET_FILES)}, "
                              f"got {brief(unknown)}")
    P, n = len(names), len(joint_names)
    R, C = max(s[0] for s in shapes), max(s[1] for s in shapes)

    def array(key, shape, what):
        return _load_array(folder, mf, key, files.get(key, _DATASET_FILES[key]), shape, what)

    outcome = array("outcome", (None,), "outcomes (G,)")
    G = len(outcome)
    count = m.get("count", G)
    if isinstance(count, bool) or not isinstance(count, int) or count != G:
        raise FileFormatError(
            f"Expected {brief(count)} grasps (manifest count), got {G} outcomes in outcome.npy"
        )
    if not np.all(np.isin(outcome, (1, -1))):
        raise FileFormatError(f"Expected outcomes 1 or -1 in outcome.npy, "
                              f"got {brief(np.unique(outcome).tolist())}")
    tactile = array("tactile", (G, P, R, C), "pressure images (G, pads, rows, cols)")
    qm = array("q_measured", (G, n), "measured joints (G, joints)")
    qd = array("q_demo", (G, n), "demonstrated joints (G, joints)")
    score = None
    if "score" in files or (folder / _DATASET_FILES["score"]).exists():
        score = array("score", (G,), "alignment scores (G,)").astype(np.float64)
    metadata = m.get("metadata", {})
    if not isinstance(metadata, dict):
        raise FileFormatError(f"{mf}: metadata: expected an object, got {brief(metadata)}")
    try:
        value_max = float(m.get("value_max", 5000.0))
    except (TypeError, ValueError):
        value_max = math.nan
    if not (math.isfinite(value_max) and value_max > 0):
        raise FileFormatError(f"{mf}: value_max: expected a positive number, "
                              f"got {brief(m.get('value_max'))}")
    return HapticsDataset(tactile.astype(np.float64), qm.astype(np.float64), qd.astype(np.float64), score,
                          outcome.astype(np.int64), names, shapes, joint_names, str(m.get("hand", "")),
                          str(m.get("score_kind", "")), value_max, dict(metadata))


def evaluate(dataset: HapticsDataset, feature_sets=FEATURE_SETS,
             active_threshold: float = ACTIVE_THRESHOLD, threshold: float = 0.5,
             config: PredictorConfig = PredictorConfig()) -> tuple[CrossValidation, ...]:
    """Leave-one-out cross-validation of each feature set on a dataset.

    Feature sets that need a score are skipped when the dataset has none.

    Returns
    -------
    tuple of CrossValidation
        In the order of ``feature_sets``.
    """
    h = dataset.haptic_features(active_threshold)
    out = []
    for fs in feature_sets:
        _check_feature_set(fs)
        if fs != "haptics" and dataset.score is None:
            continue
        X = feature_matrix(h, dataset.score, fs)
        names = feature_names(dataset.pad_names, fs)
        out.append(leave_one_out(X, dataset.outcome, fs, names, threshold, config))
    return tuple(out)

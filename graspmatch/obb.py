"""Oriented bounding boxes: the part constraint C of template alignment.

A selected part of the scene is given as an :class:`OrientedBox` in the scene
frame; a template pose satisfies the constraint when the template's own box,
moved by the pose, meets the part's box (an exact separating-axis test,
:func:`obb_intersects`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.native import obb as _obb
from graspmatch.pointio import read_json, unit_scale
from graspmatch.poses import as_transform

OBB_METHODS = ("pca", "tight")

#: The 12 edges of a box as pairs of indices into :meth:`OrientedBox.corners`.
BOX_EDGES = ((0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6),
             (5, 7), (6, 7))


_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=np.float64)


def _vector3(x, name):
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (3,):
        raise InputError(f"Expected {name} with shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} holds NaN or inf")
    return a


def _rotation(R, name="rotation"):
    a = np.asarray(R, dtype=np.float64)
    if a.shape != (3, 3):
        raise InputError(f"Expected {name} with shape (3, 3), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} holds NaN or inf")
    err = np.abs(a.T @ a - np.eye(3)).max()
    if err > 1e-5:
        raise InputError(f"{name} is not orthonormal (off by {err:.2g}); its columns must be "
                         "the box axes as unit vectors (see poses.orthonormalize)")
    return _right_handed(a)  # a reflection spans the same box; keep a proper rotation


def _is_number_list(value) -> bool:
    """Whether ``value`` is a number, or a list (of lists) of numbers; booleans are not."""
    if isinstance(value, np.ndarray):
        return value.dtype != bool and (np.issubdtype(value.dtype, np.integer)
                                        or np.issubdtype(value.dtype, np.floating))
    if isinstance(value, (list, tuple)):
        return all(_is_number_list(v) for v in value)
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def _field(d, key, shape, form) -> np.ndarray:
    """Entry ``key`` of a box dict as a finite float64 array of ``shape``, or FileFormatError."""
    value = d[key]
    if not _is_number_list(value):
        raise FileFormatError(f"Oriented box field {key!r} must be {form} of numbers, got "
                              f"{brief(value)}")
    try:
        a = np.array(value, dtype=np.float64)
    except (ValueError, OverflowError):  # ragged lists; an integer beyond float range
        raise FileFormatError(f"Oriented box field {key!r} must be {form} of numbers, got "
                              f"{brief(value)}") from None
    if a.shape != shape:
        raise FileFormatError(f"Oriented box field {key!r} must be {form}, shape {shape}, got "
                              f"shape {a.shape}")
    if not np.isfinite(a).all():
        raise FileFormatError(f"Oriented box field {key!r} holds NaN or inf, expected finite "
                              f"numbers: {brief(value)}")
    return a


def _right_handed(R):
    """R, or R with its third column negated where it is a reflection."""
    if np.linalg.det(R) < 0:
        R = R.copy()
        R[:, 2] *= -1
    return R


@dataclass(frozen=True, eq=False)
class OrientedBox:
    """A box with its own axes.

    Parameters
    ----------
    centre : array-like, shape (3,)
        Box centre, metres, in the frame the box is expressed in.
    rotation : array-like, shape (3, 3)
        Columns are the box axes (unit vectors) in that frame: ``T_frame_box``'s rotation.
    extents : array-like, shape (3,)
        Full side lengths along the three axes, metres, non-negative.
    """

    centre: np.ndarray
    rotation: np.ndarray
    extents: np.ndarray

    def __post_init__(self):
        c = _vector3(self.centre, "centre")
        R = _rotation(self.rotation)
        e = _vector3(self.extents, "extents")
        if np.any(e < 0):
            raise InputError(f"Box extents must be non-negative side lengths, got {e}")
        for name, v in (("centre", c), ("rotation", R), ("extents", e)):
            v = np.array(v, dtype=np.float64, order="C")  # own copy, read-only
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    # ---------------------------------------------------------- constructors
    @classmethod
    def from_points(cls, points, method="pca") -> "OrientedBox":
        """The box around points.

        Parameters
        ----------
        points : array-like, shape (N, 3)
            Metres (or any unit: the box comes back in it).
        method : {"pca", "tight"}
            ``"pca"``: axes from the principal directions of the points (fast,
            near-minimal for elongated objects); ``"tight"``: the minimum-volume
            box (trimesh's ``oriented_bounds``, slower).
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"Expected points with shape (N, 3), got {p.shape}")
        p = p[np.isfinite(p).all(1)]
        if len(p) == 0:
            raise InputError("Cannot bound an empty set of points")
        if method == "pca":
            mean = p.mean(0)
            if len(p) >= 2:
                _, vecs = np.linalg.eigh(np.cov((p - mean).T))
                R = _right_handed(vecs[:, ::-1].copy())  # longest axis first
            else:
                R = np.eye(3)
        elif method == "tight":
            if len(p) < 5:
                return cls.from_points(p, "pca")
            import trimesh

            try:
                to_origin, _ = trimesh.bounds.oriented_bounds(p)
            except Exception:  # degenerate hull (coplanar/collinear): the PCA box bounds it too
                return cls.from_points(p, "pca")
            R = _right_handed(np.asarray(to_origin)[:3, :3].T.copy())
        else:
            raise InputError(f"Unknown OBB method {method!r}; use one of {OBB_METHODS}")
        local = p @ R
        lo, hi = local.min(0), local.max(0)
        return cls(R @ ((lo + hi) / 2.0), R, hi - lo)

    @classmethod
    def from_transform(cls, T_frame_box, extents) -> "OrientedBox":
        """From the box pose (4, 4) and its full side lengths (3,), metres."""
        T = as_transform(T_frame_box, "T_frame_box")
        return cls(T[:3, 3], T[:3, :3], extents)

    # ------------------------------------------------------------- geometry
    @property
    def T_frame_box(self) -> np.ndarray:
        """The box pose (4, 4): box axes and centre in the box's frame."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.centre
        return T

    @property
    def volume(self) -> float:
        """Cubic metres."""
        return float(np.prod(self.extents))

    def transform(self, T_new_old) -> "OrientedBox":
        """The box moved by a rigid transform (4, 4): from frame old to frame new."""
        T = as_transform(T_new_old, "T_new_old")
        return OrientedBox(T[:3, :3] @ self.centre + T[:3, 3], T[:3, :3] @ self.rotation,
                           self.extents)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3), metres, in the frame the box is given in.

        Corner ``4 i + 2 j + k`` lies on the negative (0) or positive (1) side
        of the box's x, y and z axes by ``i``, ``j`` and ``k``; :data:`BOX_EDGES`
        joins those that differ in one of them.
        """
        return self.centre + (_CORNER_SIGNS * (self.extents / 2.0)) @ self.rotation.T

    def edges(self) -> np.ndarray:
        """The 12 edges (12, 2, 3) as pairs of corners, metres, in the frame the box is given in."""
        return self.corners()[np.array(BOX_EDGES)]

    def contains(self, points, tol=0.0) -> np.ndarray:
        """Which points (N, 3), metres, lie inside the box grown by ``tol`` metres: bool (N,)."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 1 and p.shape == (3,):
            p = p[None]
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"Expected points with shape (N, 3), got {p.shape}")
        local = (p - self.centre) @ self.rotation
        return np.all(np.abs(local) <= self.extents / 2.0 + tol, axis=1)

    def intersects(self, other: "OrientedBox") -> bool:
        """Whether this box and ``other`` (same frame) overlap or touch."""
        return bool(obb_intersects(self, np.eye(4), other)[0])

    # ------------------------------------------------------------------ I/O
    def to_dict(self, units="m") -> dict:
        """A JSON-ready dict; lengths in ``units``."""
        s = unit_scale(units)
        return {"centre": (self.centre / s).tolist(), "rotation": self.rotation.tolist(),
                "extents": (self.extents / s).tolist(), "units": units}

    @classmethod
    def from_dict(cls, d, units="m") -> "OrientedBox":
        """From ``{"centre": [3], "rotation": 3x3, "extents": [3]}``.

        Lengths are in the dict's ``"units"`` entry when it has one, else in ``units``.
        """
        if not isinstance(d, dict):
            raise FileFormatError(f"Expected an object with centre, rotation and extents, "
                                  f"got {type(d).__name__}")
        missing = [k for k in ("centre", "rotation", "extents") if k not in d]
        if missing:
            raise FileFormatError(f"Oriented box is missing {missing}; expected "
                                  '{"centre": [x, y, z], "rotation": 3x3, "extents": [3]}')
        unit = d.get("units", units)
        if not isinstance(unit, str):
            raise FileFormatError(f"Oriented box field 'units' must be a name such as \"m\", "
                                  f"\"cm\" or \"mm\", got {brief(unit)}")
        s = unit_scale(unit)
        centre = _field(d, "centre", (3,), "[x, y, z]") * s
        rotation = _field(d, "rotation", (3, 3), "a 3x3 list (the box axes as columns)")
        extents = _field(d, "extents", (3,), "[a, b, c] (full side lengths)") * s
        return cls(centre, rotation, extents)

    def save(self, path, units="m") -> None:
        """Write the box as JSON, lengths in ``units``."""
        Path(path).write_text(json.dumps(self.to_dict(units), indent=1) + "\n")

    @classmethod
    def load(cls, path, units="m") -> "OrientedBox":
        """Read a JSON box (see :meth:`from_dict`); ``units`` applies when the file names none."""
        path = Path(path)
        d = read_json(path)
        try:
            return cls.from_dict(d, units)
        except (FileFormatError, InputError) as exc:
            raise type(exc)(f"{path}: {exc}") from None


def obb_intersects(box_template: OrientedBox, T_scene_template,
                   box_scene: OrientedBox) -> np.ndarray:
    """For each pose, whether the template's box moved into the scene meets the scene box.

    Parameters
    ----------
    box_template : OrientedBox
        In the template frame, metres.
    T_scene_template : array-like, shape (P, 4, 4) or (4, 4)
        Template poses in the scene frame.
    box_scene : OrientedBox
        In the scene frame, metres.

    Returns
    -------
    hits : ndarray of bool, shape (P,)
        True where the boxes overlap or touch (exact separating-axis test).
    """
    T = as_transform(T_scene_template, "T_scene_template", batch=True)
    return _obb.obb_intersects(box_template.centre, box_template.rotation, box_template.extents,
                               T, box_scene.centre, box_scene.rotation, box_scene.extents)

"""Labelled point clouds on disk: what a sensor saw, with ground-truth part labels.

Format (``.npz``, read with ``allow_pickle=False``):

- ``points`` (N, 3) float32, world frame, metres (finite rows only);
- ``labels`` (N,) int16, index into ``label_names``, -1 for no part (table, background);
- ``label_names`` (L,) unicode strings ``"object/part"``, e.g. ``"box/body"``;
- ``viewpoint`` (3,) the sensor position in the world (normals face it);
- ``T_world_base`` (4, 4) the robot arm's base pose (optional);
- ``target`` () unicode, the object the scene is about.

``graspmatch query SCENE.npz --part-label body`` selects the target's part
named ``body``; ``--part-label mug-tall/handle`` names object and part.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graspmatch.core.surface import check_viewpoint
from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.pointio import read_npz, write_npz
from graspmatch.poses import as_transform
from graspmatch.sim.scene import make_scene
from graspmatch.sim.sensor import DepthCamera, default_view

__all__ = ["DISTRACTOR_GAP", "LabelledCloud", "arm_base_for", "from_view", "is_labelled_cloud", "place_beside",
           "simulated_view"]

#: Clearance between the target and a distractor placed beside it in the benchmarks'
#: views, metres (5 mm: thinner than a Franka finger, so no finger passes between them).
DISTRACTOR_GAP = 0.005


@dataclass(frozen=True)
class LabelledCloud:
    """A point cloud with a part label per point (the file format above).

    Attributes
    ----------
    points : ndarray, shape (N, 3)
        World frame, metres.
    labels : ndarray of int, shape (N,)
        Index into ``label_names``, -1 for no part.
    label_names : tuple of str
        ``"object/part"`` names.
    viewpoint : ndarray, shape (3,)
        Sensor position in the world, metres.
    T_world_base : ndarray, shape (4, 4), or None
        The robot arm's base pose.
    target : str
        The object the scene is about.
    """

    points: np.ndarray
    labels: np.ndarray
    label_names: tuple
    viewpoint: np.ndarray
    T_world_base: np.ndarray | None = None
    target: str = ""

    def part_mask(self, name: str) -> np.ndarray:
        """Mask of the points of a part: ``"object/part"``, or a part name of the target."""
        full = name if "/" in name else f"{self.target}/{name}"
        if full not in self.label_names:
            raise InputError(f"No part {name!r} in this scene; labels: {list(self.label_names)}")
        mask = self.labels == self.label_names.index(full)
        if not mask.any():
            raise InputError(f"The part {full!r} has no points in this view")
        return mask

    def save(self, path) -> Path:
        """Write the cloud as a compressed ``.npz`` and return its path."""
        path = Path(path)
        arrays = dict(points=self.points.astype(np.float32), labels=self.labels.astype(np.int16),
                      label_names=np.array(self.label_names, dtype=str),
                      viewpoint=np.asarray(self.viewpoint, np.float64), target=np.array(self.target))
        if self.T_world_base is not None:
            arrays["T_world_base"] = np.asarray(self.T_world_base, np.float64)
        return write_npz(path, arrays, compressed=True)

    @classmethod
    def load(cls, path) -> "LabelledCloud":
        """Read a cloud written by :meth:`save`; FileFormatError names what does not fit."""
        path = Path(path)
        try:
            data = read_npz(path)
        except FileFormatError as exc:
            raise FileFormatError(f"not a labelled cloud: {exc}") from None
        for key in ("points", "labels", "label_names", "viewpoint"):
            if key not in data:
                raise FileFormatError(f"{path}: missing array {key!r}")
        for key in ("points", "viewpoint", "T_world_base"):
            if key in data and data[key].dtype.kind not in "iuf":
                raise FileFormatError(f"{path}: {key} expects real numbers, got dtype "
                                      f"{brief(str(data[key].dtype))}")
        if data["labels"].dtype.kind not in "iu":
            raise FileFormatError(f"{path}: labels expects integers, got dtype "
                                  f"{brief(str(data['labels'].dtype))}")
        if data["label_names"].dtype.kind != "U" or data["label_names"].ndim != 1:
            raise FileFormatError(f"{path}: label_names expects a 1-D array of strings, got dtype "
                                  f"{brief(str(data['label_names'].dtype))} and shape "
                                  f"{data['label_names'].shape}")
        pts = np.asarray(data["points"], np.float64)
        labels = np.asarray(data["labels"], np.int64)
        if pts.ndim != 2 or pts.shape[1] != 3 or labels.shape != (len(pts),):
            raise FileFormatError(f"{path}: expected points (N, 3) and labels (N,), got "
                                  f"{pts.shape} and {labels.shape}")
        names = tuple(str(s) for s in data["label_names"])
        if len(labels) and (labels.max() >= len(names) or labels.min() < -1):
            raise FileFormatError(f"{path}: labels must lie in [-1, {len(names)})")
        viewpoint = np.asarray(data["viewpoint"], np.float64)
        if viewpoint.shape != (3,):
            raise FileFormatError(f"{path}: viewpoint expects 3 numbers, "
                                  f"got shape {viewpoint.shape}")
        try:
            viewpoint = check_viewpoint(viewpoint)
        except InputError as exc:
            raise FileFormatError(f"{path}: {exc}") from None
        T = data.get("T_world_base")
        if T is not None:
            T = np.asarray(T, np.float64)
            if T.shape != (4, 4):
                raise FileFormatError(f"{path}: T_world_base expects a (4, 4) rigid transform, "
                                      f"got shape {T.shape}")
            try:
                T = as_transform(T, "T_world_base")
            except InputError as exc:
                raise FileFormatError(f"{path}: {exc}") from None
        target = data.get("target", np.array(""))
        if target.dtype.kind != "U" or target.shape != ():
            raise FileFormatError(f"{path}: target expects one string, got dtype "
                                  f"{brief(str(target.dtype))} and shape {target.shape}")
        return cls(pts, labels, names, viewpoint, T, str(target))


def from_view(view, scene, T_world_base=None) -> LabelledCloud:
    """A labelled cloud of a simulated depth view's valid returns."""
    pts, oid, pid = view.cloud()
    names, labels = [], np.full(len(pts), -1, dtype=np.int64)
    for i, obj in enumerate(scene.objects):
        for j, part in enumerate(obj.part_names):
            sel = (oid == i) & (pid == j)
            if sel.any():
                labels[sel] = len(names)
                names.append(f"{obj.name}/{part}")
    return LabelledCloud(pts, labels, tuple(names), view.T_world_camera[:3, 3].copy(),
                         None if T_world_base is None else np.asarray(T_world_base, np.float64),
                         scene.target.name)


def is_labelled_cloud(path) -> bool:
    """Whether ``path`` names a labelled cloud (an ``.npz`` file)."""
    return Path(path).suffix.lower() == ".npz"


def arm_base_for(scene, distance=0.5):
    """T_world_base of an arm standing ``distance`` metres in front (-x) of the target, facing it.

    Benchmarks put the robot where it can reach the object it is asked to grasp,
    as a mobile manipulator would; a fixed base would make reach, not grasping,
    the subject of the experiment.
    """
    T = np.eye(4)
    T[:2, 3] = scene.T_world_target[:2, 3] - np.array([distance, 0.0])
    T[2, 3] = scene.table_height
    return T


def place_beside(scene, gap=0.005, margin=0.02, tolerance=0.001):
    """The scene with each distractor slid toward the target until it stands ``gap`` from it.

    :func:`graspmatch.sim.scene.make_scene` keeps objects at least its ``gap``
    apart but draws them anywhere on the table, mostly far beyond a hand's
    reach of the target. Here each other object moves in a straight line from
    where it was drawn toward the target (its yaw kept, its outline kept
    ``margin`` inside the table's edge) until its surface is between ``gap``
    and ``gap + tolerance`` from the nearest other object's surface, which is
    the target's unless another object stands in the way. An object already
    that close, or one that reaches the end of its line first, stays there.

    Parameters
    ----------
    scene : graspmatch.sim.scene.Scene
    gap : float
        Clearance to reach, metres (5 mm: less than a Franka finger's
        thickness, so a finger cannot pass between the two objects).
    margin : float
        Smallest distance from an object's outline to the table edge, metres.
    tolerance : float
        The clearance is reached to within this, metres.

    Returns
    -------
    graspmatch.sim.scene.Scene
        A new scene with the same objects; only the distractors' positions differ.
    """
    from trimesh.collision import CollisionManager

    if not (np.isfinite(gap) and gap > 0 and np.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"Expected gap > 0 and tolerance > 0 in metres, got gap={gap}, "
                         f"tolerance={tolerance}")
    T_world_obj = np.array(scene.T_world_obj, dtype=np.float64)
    ti = scene.target_index
    half = np.asarray(scene.table_size, dtype=np.float64) / 2.0 - margin
    for i, obj in enumerate(scene.objects):
        if i == ti:
            continue
        others = CollisionManager()
        for j, other in enumerate(scene.objects):
            if j != i:
                others.add_object(str(j), other.mesh, T_world_obj[j])
        start = T_world_obj[i, :2, 3].copy()
        offsets = obj.mesh.vertices[:, :2] @ T_world_obj[i, :2, :2].T
        end = np.clip(T_world_obj[ti, :2, 3], -half - offsets.min(axis=0),
                      half - offsets.max(axis=0))

        def clearance(t, i=i, start=start, end=end, others=others, obj=obj):
            T = T_world_obj[i].copy()
            T[:2, 3] = start + t * (end - start)
            return others.min_distance_single(obj.mesh, transform=T)

        if clearance(0.0) <= gap + tolerance:
            continue
        lo, hi = 0.0, 1.0
        if clearance(1.0) >= gap:
            lo = 1.0
        else:
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                d = clearance(mid)
                if d < gap:
                    hi = mid
                else:
                    lo = mid
                    if d <= gap + tolerance:
                        break
        T_world_obj[i, :2, 3] = start + lo * (end - start)
    T_world_obj.setflags(write=False)
    return replace(scene, T_world_obj=T_world_obj)


def simulated_view(object_name, seed=0, distractors=0, gap=0.02, beside=False):
    """(scene, view, LabelledCloud) of one object on a table seen by the default camera.

    Parameters
    ----------
    object_name : str
        The target, a catalogue name.
    seed : int
        Seeds the scene, the camera pose and the sensor noise.
    distractors : int
        Other catalogue objects on the table (see :func:`graspmatch.sim.scene.make_scene`).
    gap : float
        Smallest distance between two objects' outlines, metres (``make_scene``'s ``gap``).
    beside : bool
        Slide every distractor toward the target until it stands ``gap`` from
        it (:func:`place_beside`), within a hand's reach of the target's
        outline, so that the hand must find a side the distractor leaves free.
    """
    scene = make_scene(object_name, seed=seed, distractors=distractors, gap=gap)
    if beside and distractors:
        scene = place_beside(scene, gap=gap)
    T_world_camera = default_view(scene, seed=seed)
    view = DepthCamera(seed=seed).capture(scene, T_world_camera, seed=seed)
    return scene, view, from_view(view, scene, arm_base_for(scene))

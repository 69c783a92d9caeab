"""Training grasps for the grasp sampler, from the simulated world.

:func:`heuristic_dataset` runs the geometric heuristic and the judge on
catalogue objects (:func:`graspmatch.sim.heuristic.heuristic_demonstrations`)
and keeps the accepted grasps as a :class:`graspmatch.learn.sampler.GraspDataset`,
cached on disk per object; :func:`object_properties` gives the sampler's
condition (sorted extents, mass, bounds) of a catalogue object by name.
Lengths in metres, masses in kilograms.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from graspmatch.exceptions import FileFormatError
from graspmatch.files import write_file_atomic
from graspmatch.learn.sampler import (DATASET_VERSION, GraspDataset, ObjectProperties,
                                      shape_descriptor)
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import HeuristicConfig, heuristic_demonstrations, sensor_observation
from graspmatch.sim.objects import SimObject, make_object, object_parameters
from graspmatch.sim.scene import make_scene

__all__ = ["heuristic_dataset", "object_properties", "view_shape"]


def view_shape(obj, seed=0) -> np.ndarray:
    """:func:`graspmatch.learn.sampler.shape_descriptor` of what a depth camera sees of ``obj``.

    The object stands alone on a table (:func:`graspmatch.sim.scene.make_scene`
    with ``seed``) and is seen from the heuristic's view pose
    (:func:`graspmatch.sim.heuristic.object_view_pose`: 45 degrees about its z
    axis, 40 degrees down, 0.7 m), 640 x 480 with the sensor's noise seeded by
    ``seed``. Computed once per object name, shape parameters and seed.
    """
    if isinstance(obj, str):
        obj = make_object(obj)
    key = (obj.name, json.dumps(dict(obj.params), sort_keys=True, default=str), int(seed))
    if key not in _SHAPES:
        scene = make_scene(obj, seed=seed)
        view = sensor_observation(scene, 0, seed=seed)
        _SHAPES[key] = shape_descriptor(view.points, seed=seed)
    return _SHAPES[key].copy()


_SHAPES: dict = {}


def object_properties(obj, shape=True) -> ObjectProperties:
    """What the samplers know of an object, also from a catalogue name.

    Parameters
    ----------
    obj : str, SimObject, ObjectProperties or mapping
        A catalogue name or ``"shape-<n>"`` (built with
        :func:`graspmatch.sim.objects.make_object`), or anything
        :meth:`graspmatch.learn.sampler.ObjectProperties.of` takes.
    shape : bool
        For a simulated object, also the shape descriptor of its view
        (:func:`view_shape`; about 0.3 s the first time), which the sampler's
        ``"shape"`` condition needs.

    Returns
    -------
    ObjectProperties
        Sorted extents (metres), mass (kg), name and, for simulated objects,
        the mesh's bounds and the view's shape descriptor.
    """
    if isinstance(obj, str):
        obj = make_object(obj)
    props = ObjectProperties.of(obj)
    if shape and isinstance(obj, SimObject):
        props = ObjectProperties(props.extents, props.mass, props.name, props.bounds,
                                 view_shape(obj))
    return props


#: what a cached row's posture is (the key changes with it): the preshape the grasp closed from
_ROWS = "preshape"


def _cache_key(obj, hand, seed, grasp_types, config) -> str:
    desc = hand.description_path.read_bytes() if hand.description_path else b""
    text = json.dumps(dict(v=DATASET_VERSION, rows=_ROWS, obj=obj, params=object_parameters(obj),
                           hand=hand.name, desc=hashlib.sha256(desc).hexdigest(), seed=int(seed),
                           types=list(grasp_types), config=repr(config)),
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def heuristic_dataset(objects, hand, seed=0, grasp_types=None, cache_dir="out/sampler_data",
                      config=None, progress=False, counts=None) -> GraspDataset:
    """Successful grasps of catalogue objects from the heuristic and the judge, cached.

    Runs :func:`graspmatch.sim.heuristic.heuristic_demonstrations` per object (10 to
    40 s each on two cores) and keeps the accepted grasps. Each object's rows
    are cached as ``<cache_dir>/<hand>-<object>-s<seed>-<key>.npz``, the key
    a hash of the object's shape parameters, the hand description, the seed,
    the grasp types and the heuristic's settings, so changing any of them
    rebuilds.

    Parameters
    ----------
    objects : sequence of str
        Catalogue names.
    hand : str or Hand
    seed : int
        The heuristic's seed (scene placement and spin phase).
    grasp_types : sequence of str, optional
        Default: all of the hand's.
    cache_dir : str or Path or None
        None: no cache.
    config : HeuristicConfig, optional
    progress : bool
        Progress bars on stderr.
    counts : dict, optional
        Filled with ``{object: {grasp type: {"candidates", "judged", "accepted"}}}``
        (:attr:`HeuristicResult.by_type`), kept beside each cache file as
        ``<name>.counts.json``; an object cached without it is left out.

    Returns
    -------
    GraspDataset
    """
    hand = load_hand(hand)
    grasp_types = tuple(hand.grasp_types if grasp_types is None else grasp_types)
    config = HeuristicConfig() if config is None else config
    parts = []
    for name in objects:
        name = str(name)
        path = None
        if cache_dir is not None:
            key = _cache_key(name, hand, seed, grasp_types, config)
            path = Path(cache_dir) / f"{hand.name}-{name}-s{int(seed)}-{key}.npz"
            if path.is_file():
                try:
                    parts.append(GraspDataset.load(path))
                except FileFormatError:
                    pass  # a stale or broken cache file: rebuild it
                else:
                    side = path.with_suffix(".counts.json")
                    if counts is not None and side.is_file():
                        try:
                            counts[name] = json.loads(side.read_text())
                        except (OSError, ValueError):
                            pass
                    continue
        obj = make_object(name)
        res = heuristic_demonstrations(obj, hand, grasp_types=grasp_types, seed=seed,
                                       config=config, progress=progress)
        ds = GraspDataset.from_demonstrations(res.demonstrations, hand=hand,
                                              objects={name: object_properties(obj)})
        if counts is not None:
            counts[name] = res.by_type
        if path is not None:
            ds.save(path, force=True)  # a file of the cache's own naming: rebuild it
            write_file_atomic(path.with_suffix(".counts.json"),
                              json.dumps(res.by_type, sort_keys=True).encode())
        parts.append(ds)
    return GraspDataset.concatenate(parts)

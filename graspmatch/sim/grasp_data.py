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

from graspmatch.exceptions import FileFormatError
from graspmatch.learn.sampler import DATASET_VERSION, GraspDataset, ObjectProperties
from graspmatch.robots.hands import load_hand
from graspmatch.sim.heuristic import HeuristicConfig, heuristic_demonstrations
from graspmatch.sim.objects import make_object, object_parameters

__all__ = ["heuristic_dataset", "object_properties"]


def object_properties(obj) -> ObjectProperties:
    """What the samplers know of an object, also from a catalogue name.

    Parameters
    ----------
    obj : str, SimObject, ObjectProperties or mapping
        A catalogue name (built with :func:`graspmatch.sim.objects.make_object`),
        or anything :meth:`graspmatch.learn.sampler.ObjectProperties.of` takes.

    Returns
    -------
    ObjectProperties
        Sorted extents (metres), mass (kg), name and, for simulated objects,
        the mesh's bounds.
    """
    if isinstance(obj, str):
        obj = make_object(obj)
    return ObjectProperties.of(obj)


def _cache_key(obj, hand, seed, grasp_types, config) -> str:
    desc = hand.description_path.read_bytes() if hand.description_path else b""
    text = json.dumps(dict(v=DATASET_VERSION, obj=obj, params=object_parameters(obj),
                           hand=hand.name, desc=hashlib.sha256(desc).hexdigest(), seed=int(seed),
                           types=list(grasp_types), config=repr(config)),
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def heuristic_dataset(objects, hand, seed=0, grasp_types=None, cache_dir="out/sampler_data",
                      config=None, progress=False) -> GraspDataset:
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
                    continue
                except FileFormatError:
                    pass  # a stale or broken cache file: rebuild it
        obj = make_object(name)
        res = heuristic_demonstrations(obj, hand, grasp_types=grasp_types, seed=seed,
                                       config=config, progress=progress)
        ds = GraspDataset.from_demonstrations(res.demonstrations, hand=hand, objects={name: obj})
        if path is not None:
            ds.save(path, force=True)  # a file of the cache's own naming: rebuild it
        parts.append(ds)
    return GraspDataset.concatenate(parts)

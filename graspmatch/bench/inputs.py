"""What the experiments run on: the library, hand, cluster and objects, checked; the scenes.

Each experiment names its inputs the way a user does (a library folder, a hand
name, a cluster name or id, catalogue objects); the functions here turn them
into objects, or raise :class:`graspmatch.exceptions.InputError` naming what
there is. A scene of a run is a :class:`SceneTask`, and everything random in it
is seeded from (run seed, object, scene index) only (:func:`derive_seed`), so
the figures are the same whichever executor ran them, with however many
workers, in whatever order scenes finish. Objects come by name or by set
(:data:`graspmatch.sim.objects.OBJECT_SETS`: ``"training"``, ``"novel"``, ``"novel-wide"``,
:func:`select_objects`); every third scene has a distractor beside the target
(:func:`scene_distractors`).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.data import default_library
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.robots.hands import load_hand
from graspmatch.sim.labelled import DISTRACTOR_GAP
from graspmatch.sim.objects import OBJECT_SETS, is_object_name, list_objects

__all__ = [
    "DISTRACTOR_GAP",
    "LibrarySource",
    "SceneTask",
    "check_cluster",
    "check_count",
    "check_hand",
    "check_objects",
    "derive_seed",
    "hand_name",
    "library_facts",
    "load_library",
    "object_set",
    "part_mask",
    "scene_distractors",
    "scene_tasks",
    "select_objects",
]


def derive_seed(seed, object_name, index, stream) -> int:
    """A seed in [0, 2**31) from (run seed, object, scene index, stream) only.

    Parameters
    ----------
    seed : int
        The run's seed, >= 0.
    object_name : str
    index : int
        The scene's index among the object's scenes.
    stream : str
        What the seed is for (``"scene"``, ``"query"``, ...), so that one
        scene's streams are independent.

    Returns
    -------
    int
        The same for the same inputs in any process (no salted ``hash``).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"Expected a seed as an integer >= 0, got {seed!r}")
    words = [int(seed), zlib.crc32(str(object_name).encode()), int(index),
             zlib.crc32(str(stream).encode())]
    state = np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)[0]
    return int(state & 0x7FFFFFFF)


@dataclass(frozen=True)
class LibrarySource:
    """A template library in a form workers can receive: a folder, or templates."""

    path: str | None = None
    templates: tuple = ()
    clusters: tuple = ()
    meta: tuple = ()

    @classmethod
    def of(cls, library, path=None):
        """The source of ``library``: its folder when it has one, else its templates."""
        if path is not None:
            return cls(path=str(path))
        return cls(templates=tuple(library.templates), clusters=tuple(library.clusters),
                   meta=tuple(sorted(dict(library.meta).items())))

    def load(self) -> TemplateLibrary:
        """The library, loaded from the folder or rebuilt from the templates."""
        if self.path is not None:
            return TemplateLibrary.load(self.path)
        return TemplateLibrary(self.templates, clusters=self.clusters, meta=dict(self.meta))


def load_library(library):
    """(TemplateLibrary, folder or None) from a library, a folder or None (the bundled one)."""
    if isinstance(library, TemplateLibrary):
        return library, None
    if library is None:
        library = default_library()
    return TemplateLibrary.load(library), Path(library)


def hand_name(hand) -> str:
    """The name of a hand given by name or description path."""
    return load_hand(hand).name


def check_hand(library, hand):
    """InputError listing the library's hands unless it has templates for ``hand``."""
    hands = sorted({t.hand for t in library})
    if hand not in hands:
        raise InputError(f"The library has no templates for hand {hand!r}; it has templates for "
                         f"{hands}; pass one of them as the hand")


def check_cluster(library, hand, cluster):
    """(cluster, its templates for the hand); InputError listing what there is otherwise."""
    check_hand(library, hand)
    names = [c.name for c in library.clusters]
    try:
        c = library.cluster(int(cluster) if str(cluster).isdigit() else cluster)
    except KeyError:
        raise InputError(f"No cluster {cluster!r} in the library; clusters are {names}") from None
    templates = library.select(cluster=c.id, hand=hand)
    if not templates:
        counts = {x.name: len(library.select(cluster=x.id, hand=hand)) for x in library.clusters}
        raise InputError(f"The library has no {hand} templates in cluster {c.name!r}; {hand} "
                         f"templates per cluster: {counts}")
    return c, templates


def check_objects(objects, default) -> tuple:
    """Catalogue names from ``objects`` (names, or comma-separated lists), ``default`` if None.

    Returns
    -------
    tuple of str
        In the order given, each once; InputError for an unknown name or none.
    """
    objects = list(default if objects is None else objects)
    names = []
    for o in objects:
        names.extend(s for s in str(o).split(",") if s)
    known = list_objects()
    bad = [o for o in names if not is_object_name(o)]
    if bad:
        raise InputError(f"Unknown object(s) {bad}; objects are {list(known)} and the "
                         f"procedural shapes shape-0, shape-1, ...")
    if not names:
        raise InputError(f"No object given; objects are {list(known)}")
    return tuple(dict.fromkeys(names))


def check_count(value, what) -> int:
    """``value`` as an int, or InputError when it is not an integer >= 1 (``what`` names it)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"Expected {what} as an integer >= 1, got {value!r}")
    return int(value)


def part_mask(cloud, parts) -> np.ndarray:
    """Mask (N,) of the target's points labelled with any of ``parts`` (possibly all False).

    Parameters
    ----------
    cloud : graspmatch.sim.labelled.LabelledCloud
    parts : sequence of str
        Part names of the target (``"body"``, ``"rim"``).
    """
    mask = np.zeros(len(cloud.points), dtype=bool)
    for p in parts:
        full = f"{cloud.target}/{p}"
        if full in cloud.label_names:
            mask |= cloud.labels == cloud.label_names.index(full)
    return mask


def object_set(name) -> str:
    """The name of the first set of ``OBJECT_SETS`` that holds the object.

    ``"training"``, ``"novel"`` or ``"novel-wide"``; a catalogue object of no
    set counts as ``"novel"`` (not demonstrated).
    """
    for which, names in OBJECT_SETS.items():
        if name in names:
            return which
    return "novel"


def select_objects(objects=None, sets=None) -> tuple:
    """The objects of a run: those named, and those of the named sets.

    Parameters
    ----------
    objects : sequence of str, optional
        Catalogue names (or comma-separated lists of them).
    sets : sequence of str, optional
        Names of ``OBJECT_SETS`` (``"training"``, ``"novel"``, ``"novel-wide"``).

    Returns
    -------
    tuple of str
        The union, each once. With ``sets``, in set order (the order of
        ``OBJECT_SETS``; within a set the set's objects in its order, then
        those named); with ``objects`` alone, in the order given; the
        training and the novel objects when neither is given.

    Raises
    ------
    InputError
        For an unknown set or object.
    """
    if objects is None and sets is None:
        sets = ("training", "novel")
    names = []
    for which in sets or ():
        if which not in OBJECT_SETS:
            raise InputError(f"Unknown object set {which!r}; sets are {list(OBJECT_SETS)}")
        names.extend(OBJECT_SETS[which])
    names.extend(objects or ())
    names = check_objects(names, ())
    if not sets:
        return names
    rank = {which: k for k, which in enumerate(OBJECT_SETS)}
    return tuple(sorted(names, key=lambda o: rank.get(object_set(o), len(rank))))


def scene_distractors(index) -> int:
    """Distractors in the ``index``-th scene of an object: 1 in every third (index 2, 5, ...).

    The distractor stands :data:`DISTRACTOR_GAP` from the target
    (:func:`graspmatch.sim.labelled.place_beside`), so that a third of the
    scenes test grasping beside another object; the other scenes hold the
    target alone, as before.
    """
    return 1 if int(index) % 3 == 2 else 0


@dataclass(frozen=True)
class SceneTask:
    """One scene: the ``index``-th random scene of ``object`` in a run seeded ``seed``."""

    object: str
    index: int
    seed: int


def scene_tasks(objects, scenes, seed) -> list:
    """The tasks of a run: ``scenes`` scenes of each object, in (object, scene) order."""
    return [SceneTask(o, i, int(seed)) for o in objects for i in range(scenes)]


def library_facts(library, folder) -> dict:
    """What a result records of its library: folder, size, generator and objects."""
    return {"path": None if folder is None else str(folder), "templates": len(library),
            "generator": dict(library.meta).get("generator"),
            "objects": dict(library.meta).get("objects")}

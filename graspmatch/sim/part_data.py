"""Training views for the part classifier: labelled simulated views of catalogue objects.

:func:`part_training_set` renders each object alone and beside a distractor
(:func:`graspmatch.sim.labelled.simulated_view`), cuts every view with
:func:`graspmatch.core.segmentation.segment_geometry` and names each cut part
by the ground-truth labels (:func:`graspmatch.learn.parts.label_parts`).
"""

from __future__ import annotations

import numpy as np

from graspmatch.core.segmentation import DESCRIPTOR_NAMES
from graspmatch.learn.parts import PartClassifier, label_parts
from graspmatch.library.templates import DEFAULT_CLUSTERS
from graspmatch.sim.labelled import DISTRACTOR_GAP, simulated_view

__all__ = ["part_training_set", "train_part_classifier", "view_plan"]


def view_plan(views: int):
    """(seed offset, distractors) of each view of an object: every other view has a distractor."""
    return [(k, k % 2) for k in range(int(views))]


def part_training_set(objects, views=4, seed=0, clusters=DEFAULT_CLUSTERS, progress=None):
    """Descriptors and cluster indices of the parts in ``views`` labelled views of each object.

    Parameters
    ----------
    objects : sequence of str
        Catalogue names (the training objects: never the novel ones).
    views : int
        Views per object; every other one has a distractor beside the target
        (its parts count too).
    seed : int
    clusters : sequence of Cluster
        The library's clusters, in order: ``y`` indexes them.
    progress : callable(done, total), optional

    Returns
    -------
    X : ndarray (M, d), y : ndarray of int (M,)
    """
    X, y = [], []
    objects = list(objects)
    total = len(objects) * int(views)
    done = 0
    for o in objects:
        for k, distractors in view_plan(views):
            _, _, cloud = simulated_view(o, seed=int(seed) + 101 * k, distractors=distractors,
                                         gap=DISTRACTOR_GAP, beside=bool(distractors))
            Xi, yi = label_parts(cloud.points, cloud.labels, cloud.label_names, cloud.viewpoint,
                                 clusters)
            X.append(Xi)
            y.append(yi)
            done += 1
            if progress is not None:
                progress(done, total)
    d = len(DESCRIPTOR_NAMES)
    return (np.concatenate(X) if X else np.zeros((0, d)),
            np.concatenate(y) if y else np.zeros(0, np.int64))


def train_part_classifier(objects, clusters=DEFAULT_CLUSTERS, views=4, seed=0, progress=None):
    """A :class:`PartClassifier` for ``clusters`` trained on views of ``objects``.

    Clusters with no sample in the views are left out of the classifier (it
    cannot tell them), so its clusters are those the objects show.
    """
    X, y = part_training_set(objects, views=views, seed=seed, clusters=clusters, progress=progress)
    present = np.unique(y)
    if not len(present):
        raise ValueError("The training views hold no part of any cluster")
    names = [clusters[k].name for k in present]
    remap = np.full(len(clusters), -1, np.int64)
    remap[present] = np.arange(len(present))
    return PartClassifier(names).fit(X, remap[y])

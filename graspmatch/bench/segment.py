"""How well a view is cut into objects and parts, and the parts named: ``graspmatch bench segment``.

Simulated views of catalogue objects, each alone and beside a distractor
(5 mm away), are segmented with :func:`graspmatch.learn.parts.segment` and the
library's part classifier, and compared with the sensor's ground-truth labels:

- **object IoU**: for every object of the view with at least ``MIN_POINTS``
  points, the best IoU of its points with a predicted object;
- **part IoU**: for every part of the target that has ``MIN_POINTS`` points,
  the best IoU with a predicted part of the predicted object that holds most of
  the target. Two truths are scored: the catalogue's parts as labelled (a rim
  is its own part) and the parts as the library's clusters see them (a rim
  belongs to its body: ``body+rim`` is one part);
- **cluster accuracy**: a cluster-level part counts as right when the
  predicted part matching it (IoU at least 0.5) is named its cluster; the
  confusion table counts every such part by its true and its predicted
  cluster (``missed`` when no predicted part matches);
- **time** per view of the whole segmentation (geometry and classifier).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from graspmatch.bench.executors import SerialExecutor
from graspmatch.bench.inputs import (check_count, derive_seed, library_facts, load_library,
                                     object_set, select_objects)
from graspmatch.bench.report import BenchResult, machine_info, progress_bar
from graspmatch.exceptions import InputError
from graspmatch.learn.parts import CLASSIFIER_FILE, PartClassifier, segment
from graspmatch.sim.labelled import DISTRACTOR_GAP, simulated_view

__all__ = ["MIN_POINTS", "SegmentTrial", "format_segment_table", "run_segment"]

#: Objects and parts with fewer points in the view are not scored.
MIN_POINTS = 50
#: A predicted part matches a true one at this IoU or more (cluster accuracy).
MATCH_IOU = 0.5
MISSED = "missed"


def _iou(a, b) -> float:
    inter = np.intersect1d(a, b, assume_unique=True).size
    union = a.size + b.size - inter
    return inter / union if union else 0.0


@dataclass(frozen=True)
class SegmentTrial:
    """One view: its scores and what was found."""

    object: str
    set: str
    index: int
    seed: int
    distractors: int
    points: int
    objects_found: int
    object_iou: dict
    part_iou: dict
    cluster_part_iou: dict
    clusters: dict  # true cluster-level part -> [true cluster, predicted cluster]
    seconds: dict
    reason: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def _score(cloud, seg, clusters) -> dict:
    names = cloud.label_names
    rows = {n: np.flatnonzero(cloud.labels == k) for k, n in enumerate(names)}
    by_object = {}
    for n, r in rows.items():
        by_object.setdefault(n.split("/")[0], []).append(r)
    obj_rows = {o: np.sort(np.concatenate(r)) for o, r in by_object.items()}
    object_iou = {}
    for o, r in obj_rows.items():
        if r.size >= MIN_POINTS:
            object_iou[o] = max((_iou(r, p.indices) for p in seg.objects), default=0.0)
    target = cloud.target
    part_iou, cluster_part_iou, named = {}, {}, {}
    t_rows = obj_rows.get(target, np.zeros(0, np.int64))
    best_obj = None
    if seg.objects and t_rows.size:
        best_obj = max(seg.objects, key=lambda p: np.intersect1d(t_rows, p.indices).size)
    pred_parts = best_obj.parts if best_obj is not None else ()
    for n, r in rows.items():
        if n.split("/")[0] == target and r.size >= MIN_POINTS:
            part_iou[n.split("/")[1]] = max((_iou(r, p.indices) for p in pred_parts), default=0.0)
    cluster_of = {part: c.name for c in clusters for part in c.parts}
    groups = {}
    for n, r in rows.items():
        o, part = n.split("/")
        groups.setdefault((o, cluster_of.get(part, part)), []).append(r)
    for (o, cname), rr in groups.items():
        r = np.sort(np.concatenate(rr))
        if o != target or r.size < MIN_POINTS:
            continue
        scores = [(_iou(r, p.indices), p) for p in pred_parts]
        best = max(scores, key=lambda s: s[0], default=(0.0, None))
        cluster_part_iou[cname] = best[0]
        if cname in {c.name for c in clusters}:
            named[cname] = [cname, best[1].cluster if best[1] is not None and best[0] >= MATCH_IOU
                            else MISSED]
    return {"object_iou": object_iou, "part_iou": part_iou,
            "cluster_part_iou": cluster_part_iou, "clusters": named}


@dataclass
class _SegmentJob:
    classifier: object
    clusters: tuple
    min_probability: float

    def setup(self):
        return None

    def run(self, state, task) -> SegmentTrial:
        obj, index, seed, distractors = task
        s_seed = derive_seed(seed, obj, index, "segment")
        _, _, cloud = simulated_view(obj, seed=s_seed, distractors=distractors,
                                     gap=DISTRACTOR_GAP, beside=bool(distractors))
        seg = segment(cloud.points, cloud.viewpoint, self.classifier,
                      min_probability=self.min_probability)
        return SegmentTrial(obj, object_set(obj), index, s_seed, distractors, len(cloud.points),
                            len(seg.objects), seconds=dict(seg.seconds), reason=seg.reason,
                            **_score(cloud, seg, self.clusters))


def _median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def summarise_segment(trials, cluster_names) -> dict:
    out = {}
    for which in sorted({t.set for t in trials}):
        for d in (0, 1):
            ts = [t for t in trials if t.set == which and (t.distractors > 0) == bool(d)]
            if not ts:
                continue
            obj = [v for t in ts for v in t.object_iou.values()]
            part = [v for t in ts for v in t.part_iou.values()]
            cpart = [v for t in ts for v in t.cluster_part_iou.values()]
            named = [v for t in ts for v in t.clusters.values()]
            right = sum(a == b for a, b in named)
            out[f"{which}/{'distractor' if d else 'single'}"] = {
                "views": len(ts), "object_iou_median": _median(obj),
                "object_iou_mean": float(np.mean(obj)) if obj else None,
                "part_iou_median": _median(part), "cluster_part_iou_median": _median(cpart),
                "cluster_part_iou_mean": float(np.mean(cpart)) if cpart else None,
                "cluster_accuracy": right / len(named) if named else None,
                "cluster_parts": len(named),
                "seconds_median": _median([t.seconds.get("total") for t in ts]),
            }
    labels = list(cluster_names) + ["unknown", MISSED]
    confusion = {a: {b: 0 for b in labels} for a in cluster_names}
    for t in trials:
        for truth, pred in t.clusters.values():
            if truth in confusion:
                confusion[truth][pred if pred in labels else "unknown"] += 1
    seconds = [t.seconds.get("total") for t in trials]
    return {"groups": out, "confusion": confusion,
            "seconds_median": _median(seconds),
            "seconds_p90": float(np.percentile(seconds, 90)) if seconds else None}


def format_segment_table(summary) -> str:
    def f(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    out = ("| views | n | object IoU (median) | part IoU, catalogue parts (median) | "
           "part IoU, cluster parts (median) | cluster accuracy | s per view (median) |\n"
           "|---|---:|---:|---:|---:|---:|---:|\n")
    for name, g in summary["groups"].items():
        acc = (f"{g['cluster_accuracy']:.0%} of {g['cluster_parts']}"
               if g["cluster_accuracy"] is not None else "-")
        out += (f"| {name} | {g['views']} | {f(g['object_iou_median'])} | "
                f"{f(g['part_iou_median'])} | {f(g['cluster_part_iou_median'])} | {acc} | "
                f"{f(g['seconds_median'], '{:.2f}')} |\n")
    conf = summary["confusion"]
    if conf:
        cols = list(next(iter(conf.values())))
        out += "\n| true \\ predicted | " + " | ".join(cols) + " |\n"
        out += "|---|" + "---:|" * len(cols) + "\n"
        for truth, row in conf.items():
            out += f"| {truth} | " + " | ".join(str(row[c]) for c in cols) + " |\n"
    return out


def run_segment(library=None, objects=None, sets=None, views=2, seed=0, distractors=True,
                min_probability=0.5, classifier=None, executor=None, progress=False
                ) -> BenchResult:
    """The segmentation benchmark.

    Parameters
    ----------
    library : TemplateLibrary or path, optional
        Default the bundled library; its ``part_classifier.json`` names the parts.
    objects, sets : optional
        As for ``bench transfer`` (default the training and the novel objects).
    views : int
        Views per object alone; as many again beside a distractor when
        ``distractors``.
    seed : int
    min_probability : float
        Below it a part is "unknown".
    classifier : PartClassifier, optional
        Instead of the library's.
    executor : optional
        Default serial (segmentation is fast; the views are the cost).

    Returns
    -------
    BenchResult
    """
    t0 = time.perf_counter()
    lib, folder = load_library(library)
    if classifier is None:
        if folder is None or not (folder / CLASSIFIER_FILE).is_file():
            raise InputError("The library has no part classifier (part_classifier.json); "
                             "build it with `graspmatch library generate`")
        classifier = PartClassifier.load(folder / CLASSIFIER_FILE, library=lib)
    objects = select_objects(objects, sets)
    views = check_count(views, "views")
    derive_seed(seed, "", 0, "")
    tasks = [(o, k, int(seed), 0) for o in objects for k in range(views)]
    if distractors:
        tasks += [(o, views + k, int(seed), 1) for o in objects for k in range(views)]
    executor = SerialExecutor() if executor is None else executor
    job = _SegmentJob(classifier, tuple(lib.clusters), float(min_probability))
    with progress_bar(len(tasks), "segment views", progress) as bar:
        trials = tuple(executor.map(job, tasks, bar))
    summary = summarise_segment(trials, classifier.clusters)
    settings = {"objects": list(objects), "sets": None if sets is None else list(sets),
                "views": views, "distractors": bool(distractors), "seed": int(seed),
                "min_probability": float(min_probability), "match_iou": MATCH_IOU,
                "min_points": MIN_POINTS, "distractor_gap_m": DISTRACTOR_GAP,
                "classifier_clusters": list(classifier.clusters),
                "library": library_facts(lib, folder), "executor": executor.describe()}
    return BenchResult("segment", settings, summary, trials, format_segment_table(summary),
                       machine_info(), time.perf_counter() - t0)


"""Plots of the grasp-template experiments (``graspmatch bench``), one PNG each.

- :func:`plot_transfer`: planned, executed and successful grasps per object,
  and the success rate of the engine's best grasp;
- :func:`plot_alignment_errors`: histograms of the top pose's rotation and
  translation errors;
- :func:`plot_speed`: seconds per query by stage against scene size and
  library size (log-log).

Each takes plain data (lists of numbers, the summary rows of the experiment as
dicts) and writes the PNG with matplotlib's Agg backend, so no display is needed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["plot_alignment_errors", "plot_segment", "plot_speed", "plot_transfer"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_transfer(rows, title, path) -> Path:
    """Bars of planned, executed and successful grasps per object, and best-grasp success.

    Parameters
    ----------
    rows : sequence of dict
        One per object, with ``object``, ``set``, ``planned``, ``executed``,
        ``successful`` (counts) and ``best_success_rate`` (in [0, 1] or None).
    title : str
    path : str or Path
        The PNG to write; its folder is created.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows) + 2), 4))
    w = 0.27
    ax.bar(x - w, [r["planned"] for r in rows], w, label="planned", color="#bbbbbb")
    ax.bar(x, [r["executed"] for r in rows], w, label="executed", color="#6f9fd8")
    ax.bar(x + w, [r["successful"] for r in rows], w, label="successful", color="#3a9a5b")
    ax2 = ax.twinx()
    ax2.plot(x, [r["best_success_rate"] or 0 for r in rows], "kD", label="best grasp success")
    ax2.set_ylabel("best grasp success rate")
    ax.set_xticks(x, [f"{r['object']}\n({r['set']})" for r in rows], fontsize=8)
    ax.set_ylabel("grasps")
    ax.set_title(title)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.set_ylim(0, 1.3 * max([r["planned"] for r in rows] + [1]))
    ax2.set_ylim(0, 1.3)
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper center", ncol=4)
    return _save(plt, fig, path)


def plot_segment(groups, confusion, path) -> Path:
    """Median object and part IoU and cluster accuracy per group of views, and the confusion table.

    Parameters
    ----------
    groups : dict
        Name (``"training/single"``, ...) to a dict with ``object_iou_median``,
        ``cluster_part_iou_median`` and ``cluster_accuracy`` (each in [0, 1] or None).
    confusion : dict
        True cluster to {predicted cluster: count}.
    path : str or Path

    Returns
    -------
    Path
    """
    plt = _pyplot()
    names = list(groups)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    x = np.arange(len(names))
    w = 0.27
    for k, (key, label, colour) in enumerate((
            ("object_iou_median", "object IoU (median)", "#6f9fd8"),
            ("cluster_part_iou_median", "part IoU, cluster parts (median)", "#3a9a5b"),
            ("cluster_accuracy", "cluster accuracy", "#d8a06f"))):
        ax.bar(x + (k - 1) * w, [groups[n][key] or 0 for n in names], w, label=label, color=colour)
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(0, 1.15)
    ax.legend(fontsize=8, loc="upper center", ncol=3)
    ax.set_title("segmentation against the sensor's labels")
    rows = list(confusion)
    cols = list(next(iter(confusion.values()))) if rows else []
    table = np.array([[confusion[r][c] for c in cols] for r in rows]) if rows else np.zeros((0, 0))
    ax2.imshow(table if table.size else np.zeros((1, 1)), cmap="Blues")
    for (i, j), v in np.ndenumerate(table):
        ax2.text(j, i, str(v), ha="center", va="center", fontsize=9)
    ax2.set_xticks(range(len(cols)), cols, fontsize=8)
    ax2.set_yticks(range(len(rows)), rows, fontsize=8)
    ax2.set_xlabel("predicted")
    ax2.set_ylabel("true")
    ax2.set_title("cluster confusion (parts)")
    return _save(plt, fig, path)


def plot_alignment_errors(rotation_error, translation_error, contact_error, path,
                          translation_limit=0.01, rotation_limit=math.radians(10.0)) -> Path:
    """Histograms of alignment errors: rotation (degrees), translation (centimetres).

    Parameters
    ----------
    rotation_error : sequence of float
        Radians, one per alignment.
    translation_error : sequence of float
        Metres, at the wrist origin.
    contact_error : sequence of float
        Metres, at the contacts' centre.
    path : str or Path
        The PNG to write; its folder is created.
    translation_limit : float
        Metres: drawn as a dashed line.
    rotation_limit : float
        Radians: drawn as a dashed line.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    axes[0].hist(np.degrees(list(rotation_error)), bins=30, color="#6f9fd8")
    axes[0].axvline(math.degrees(rotation_limit), color="k", ls="--")
    axes[0].set_xlabel("rotation error (deg)")
    axes[1].hist([100 * e for e in translation_error], bins=30, color="#6f9fd8",
                 label="wrist origin")
    axes[1].hist([100 * e for e in contact_error], bins=30, color="#3a9a5b", alpha=0.6,
                 label="contacts' centre")
    axes[1].axvline(100 * translation_limit, color="k", ls="--")
    axes[1].set_xlabel("translation error (cm)")
    axes[1].legend(fontsize=8)
    for a in axes:
        a.set_ylabel("alignments")
    fig.suptitle(f"Alignment error of the top pose ({len(rotation_error)} alignments)")
    return _save(plt, fig, path)


def plot_speed(scene_rows, library_rows, object_name, path) -> Path:
    """Seconds per query by stage against scene points and against templates (log-log).

    Parameters
    ----------
    scene_rows, library_rows : sequence of dict
        The speed sweeps' rows, each with ``points``, ``templates`` and
        ``seconds`` (``total``, ``prepare``, ``align``, ``collision``, ``ik``).
    object_name : str
        Named in the title.
    path : str or Path
        The PNG to write; its folder is created.

    Returns
    -------
    Path
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for a, rows, xkey, xlabel in ((axes[0], scene_rows, "points", "scene points"),
                                  (axes[1], library_rows, "templates", "templates")):
        xs = [r[xkey] for r in rows]
        for stage, style in (("total", "k-o"), ("prepare", "-s"), ("align", "-^"),
                             ("collision", "-v"), ("ik", "-x")):
            a.plot(xs, [max(r["seconds"][stage], 1e-4) for r in rows], style, label=stage)
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel(xlabel)
        a.set_ylabel("seconds per query")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"Query time, {object_name}")
    return _save(plt, fig, path)

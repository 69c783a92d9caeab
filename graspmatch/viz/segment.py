"""Pictures of a segmentation: the view as the sensor saw it, coloured by part.

Each part is labelled with its object and part ids, its cluster and the
classifier's probability; the table and the points of no object are grey.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspmatch.viz.figures import save_png

__all__ = ["draw_segmentation", "write_segmentation_png"]

_GREY = (0.78, 0.78, 0.78)


def _camera_axes(points, viewpoint):
    """Unit axes (right, down, forward) of a camera at ``viewpoint`` looking at the points."""
    forward = points.mean(axis=0) - viewpoint
    forward /= max(np.linalg.norm(forward), 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return right, down, forward


def draw_segmentation(ax, points, segmentation, viewpoint, max_points=40000, seed=0):
    """Draw the view on a matplotlib 2-D axis, projected from ``viewpoint``, coloured by part."""
    import matplotlib

    pts = np.asarray(points, dtype=np.float64)
    finite = np.isfinite(pts).all(axis=1)
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, np.float64)
    labels = segmentation.labels(len(pts))
    rows = np.flatnonzero(finite)
    if len(rows) > max_points:
        rows = np.sort(np.random.default_rng(seed).choice(rows, max_points, replace=False))
    obj_rows = np.flatnonzero(labels >= 0)
    focus = pts[obj_rows] if len(obj_rows) else pts[rows]
    right, down, forward = _camera_axes(focus, vp)

    def project(p):
        rel = p - vp
        z = np.maximum(rel @ forward, 1e-6)
        return np.stack([rel @ right / z, -(rel @ down) / z], axis=1)

    uv = project(pts[rows])
    cmap = matplotlib.colormaps["tab10"]
    parts = segmentation.parts()
    rest = labels[rows] < 0
    ax.scatter(uv[rest, 0], uv[rest, 1], s=0.4, c=[_GREY], linewidths=0)
    for k, _ in enumerate(parts):
        mine = labels[rows] == k
        ax.scatter(uv[mine, 0], uv[mine, 1], s=2.0, c=[cmap(k % 10)[:3]], linewidths=0)
    for k, (obj, part) in enumerate(parts):
        centre = project(pts[part.indices].mean(axis=0)[None])[0]
        ax.annotate(f"{obj.id}.{part.id} {part.cluster} {part.probability:.2f}", centre,
                    fontsize=8, ha="center", color="black",
                    bbox=dict(boxstyle="round,pad=0.2", fc=cmap(k % 10), alpha=0.6, lw=0))
    if len(obj_rows):
        span = project(focus)
        lo, hi = span.min(axis=0), span.max(axis=0)
        pad = 0.25 * max(hi - lo)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    n_obj = len(segmentation.objects)
    ax.set_title(f"segmentation: {n_obj} object(s), {len(parts)} part(s)"
                 + (f" ({segmentation.reason})" if segmentation.reason else ""), fontsize=9)


def write_segmentation_png(points, segmentation, path, viewpoint=None) -> Path:
    """Write the view coloured by part (object.part cluster probability) as a PNG; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6.5))
    draw_segmentation(ax, points, segmentation, viewpoint)
    return save_png(plt, fig, path)

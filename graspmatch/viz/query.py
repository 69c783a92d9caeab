"""Pictures of a grasp query: a self-contained HTML 3D view and a PNG snapshot.

Both show the scene cloud (grey), the selected part's points (green) and its
oriented box (orange edges), and for each of the top grasps the aligned
template points and the hand in its preshape at the wrist pose, coloured by
rank (best first: red, blue, purple, ...). The HTML page embeds three.js and
the scene (trimesh's viewer), so it opens without a network.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspmatch.viz.figures import cube_view, save_png
from graspmatch.viz.segment import draw_segmentation


__all__ = ["build_scene", "write_html", "write_png"]

RANK_COLOURS = np.array([
    [220, 40, 40], [40, 90, 220], [150, 60, 200], [240, 150, 20], [20, 170, 170],
    [120, 120, 40], [200, 60, 140], [90, 90, 90],
], dtype=np.uint8)
SCENE_GREY = np.array([150, 150, 150], dtype=np.uint8)
PART_GREEN = np.array([40, 180, 60], dtype=np.uint8)
BOX_ORANGE = np.array([255, 140, 0], dtype=np.uint8)

def _subsample(points, n, seed=0):
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def _grasp_geometry(result, engine):
    """Per grasp: (template points in the world (N, 3), hand meshes in the world)."""
    out = []
    for g in result.grasps:
        t = engine.library[g.template_id]
        pts = np.asarray(t.points_wrist, dtype=np.float64) @ g.T_world_wrist[:3, :3].T \
            + g.T_world_wrist[:3, 3]
        meshes = []
        for _, m in engine.hand.collision_meshes(g.q_preshape):
            m = m.copy()
            m.apply_transform(g.T_world_wrist)
            meshes.append(m)
        out.append((pts, meshes))
    return out


def build_scene(result, engine, points_world, part_points=None, max_points=60000):
    """A trimesh.Scene of a query result (world frame, metres)."""
    import trimesh

    scene = trimesh.Scene()
    pts = _subsample(np.asarray(points_world, float), max_points)
    scene.add_geometry(trimesh.PointCloud(pts, colors=np.tile(np.append(SCENE_GREY, 255), (len(pts), 1))),
                       geom_name="scene")
    if part_points is not None and len(part_points):
        pp = _subsample(np.asarray(part_points, float), max_points // 3, seed=1)
        scene.add_geometry(trimesh.PointCloud(pp, colors=np.tile(np.append(PART_GREEN, 255), (len(pp), 1))),
                           geom_name="part")
    if result.part_obb is not None:
        for k, edge in enumerate(result.part_obb.edges()):
            seg = trimesh.creation.cylinder(radius=0.0015, segment=edge, sections=6)
            seg.visual.face_colors = np.append(BOX_ORANGE, 255)
            scene.add_geometry(seg, geom_name=f"part_obb_{k}")
    for rank, (tpts, meshes) in enumerate(_grasp_geometry(result, engine)):
        colour = RANK_COLOURS[rank % len(RANK_COLOURS)]
        scene.add_geometry(trimesh.PointCloud(tpts, colors=np.tile(np.append(colour, 255), (len(tpts), 1))),
                           geom_name=f"grasp{rank}_template")
        for j, m in enumerate(meshes):
            m.visual.face_colors = np.append(colour, 110 if rank else 170)
            scene.add_geometry(m, geom_name=f"grasp{rank}_hand{j}")
    return scene


def write_html(result, engine, points_world, path, part_points=None) -> Path:
    """Write the self-contained HTML view; returns the path."""
    from trimesh.viewer.notebook import scene_to_html

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    html = scene_to_html(build_scene(result, engine, points_world, part_points))
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(html)
    tmp.replace(path)
    return path


def write_png(result, engine, points_world, path, part_points=None, max_points=15000,
              title=None, viewpoint=None) -> Path:
    """Write a PNG snapshot (matplotlib, two viewpoints); returns the path.

    When the query segmented the scene (``result.segmentation``), a third
    panel shows the view from ``viewpoint`` coloured by part, each part
    labelled with its cluster and probability (:mod:`graspmatch.viz.segment`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    focus = part_points if part_points is not None and len(part_points) else points_world
    centre = np.asarray(focus, float).mean(axis=0)
    radius = 0.18
    pts = np.asarray(points_world, float)
    near = pts[np.all(np.abs(pts - centre) < 2.2 * radius, axis=1)]
    near = _subsample(near, max_points)
    geometry = _grasp_geometry(result, engine)
    seg = getattr(result, "segmentation", None)
    panels = 3 if seg is not None else 2
    fig = plt.figure(figsize=(6.5 * panels, 6.5))
    if seg is not None:
        draw_segmentation(fig.add_subplot(1, 3, 3), points_world, seg, viewpoint)
    for col, (elev, azim) in enumerate(((28, -60), (65, 30))):
        ax = fig.add_subplot(1, panels, col + 1, projection="3d")
        ax.scatter(*near.T, s=0.6, c=[SCENE_GREY / 255], depthshade=False)
        if part_points is not None and len(part_points):
            pp = _subsample(np.asarray(part_points, float), max_points // 3, 1)
            ax.scatter(*pp.T, s=1.2, c=[PART_GREEN / 255], depthshade=False, label="part")
        if result.part_obb is not None:
            for edge in result.part_obb.edges():
                ax.plot(*edge.T, color=BOX_ORANGE / 255, lw=1.2)
        for rank, (tpts, meshes) in reversed(list(enumerate(geometry))):
            colour = RANK_COLOURS[rank % len(RANK_COLOURS)] / 255
            ax.scatter(*_subsample(tpts, 800, 2).T, s=1.5, c=[colour], depthshade=False)
            for m in meshes:
                poly = Poly3DCollection(m.vertices[m.faces], alpha=0.35 if rank == 0 else 0.15,
                                        facecolor=colour, edgecolor="none")
                ax.add_collection3d(poly)
            g = result.grasps[rank]
            ax.text(*(g.T_world_wrist[:3, 3]), f"#{rank + 1} {g.score:.2f}", color=colour, fontsize=8)
        cube_view(ax, centre, radius, elev, azim)
    n = len(result.grasps)
    fig.suptitle(title or f"{n} grasp(s): hand in preshape at each wrist pose, best in red; "
                 "green: part, orange: part box"
                 + ("; right: the parts found, with cluster and probability" if seg is not None
                    else ""), fontsize=10)
    return save_png(plt, fig, path)

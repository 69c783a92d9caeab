"""Pictures of what the simulated sensor saw, for a person to check.

:func:`save_view_png` writes one PNG with three panels: the depth image, the
image coloured by ground-truth part, and the point cloud in 3-D coloured the
same way, with the camera drawn as a small frustum. The target's parts get
strong colours, each distractor one muted colour, the table grey.
Matplotlib is used through its Agg canvas, so no display is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspmatch.sim.scene import TABLE_ID, Scene
from graspmatch.sim.sensor import DepthView

__all__ = ["save_view_png"]

_PART_COLOURS = {
    "body": (0.12, 0.47, 0.71),
    "handle": (1.00, 0.50, 0.05),
    "rim": (0.17, 0.63, 0.17),
    "spout": (0.84, 0.15, 0.16),
}
_EXTRA_COLOURS = [(0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.74, 0.74, 0.13)]
_DISTRACTOR_COLOURS = [
    (0.62, 0.85, 0.90), (0.98, 0.75, 0.60), (0.80, 0.92, 0.77), (0.85, 0.80, 0.92),
    (0.94, 0.85, 0.70), (0.99, 0.85, 0.90),
]
_TABLE_COLOUR = (0.62, 0.62, 0.62)
_NONE_COLOUR = (1.0, 1.0, 1.0)


def _palette(view: DepthView, target_index: int) -> list:
    """(label, colour, object_id, part_id or None) for every class drawn."""
    entries = []
    target_name = view.object_names[target_index]
    extra = iter(_EXTRA_COLOURS * 4)
    for k, part in enumerate(view.part_names[target_index]):
        colour = _PART_COLOURS.get(part) or next(extra)
        entries.append((f"{target_name}: {part}", colour, target_index, k))
    others = [i for i in range(len(view.object_names)) if i != target_index]
    for j, i in enumerate(others):
        colour = _DISTRACTOR_COLOURS[j % len(_DISTRACTOR_COLOURS)]
        entries.append((f"distractor {view.object_names[i]}", colour, i, None))
    entries.append(("table", _TABLE_COLOUR, TABLE_ID, None))
    return entries


def _label_colours(view: DepthView, entries: list) -> np.ndarray:
    rgb = np.empty(view.depth.shape + (3,))
    rgb[:] = _NONE_COLOUR
    for _, colour, obj, part in entries:
        mask = view.object_ids == obj
        if part is not None:
            mask &= view.part_ids == part
        rgb[mask] = colour
    # shade by the angle between the line of sight and the surface, so shapes read
    valid = view.valid
    rays = view.points_world[valid] - view.T_world_camera[:3, 3]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", rays, view.normals_world[valid]))
    rgb[valid] *= (0.35 + 0.65 * cos)[:, None]
    return rgb


def _frustum_lines(view: DepthView, scale: float) -> list:
    """Segments (2, 3) of a frustum of depth ``scale`` metres, world frame."""
    H, W = view.depth.shape
    K_inv = np.linalg.inv(view.K)
    corners_px = np.array([[-0.5, -0.5, 1], [W - 0.5, -0.5, 1], [W - 0.5, H - 0.5, 1],
                           [-0.5, H - 0.5, 1]])
    corners_camera = (corners_px @ K_inv.T) * scale
    T = view.T_world_camera
    corners = corners_camera @ T[:3, :3].T + T[:3, 3]
    eye = T[:3, 3]
    lines = [np.stack([eye, c]) for c in corners]
    lines += [np.stack([corners[i], corners[(i + 1) % 4]]) for i in range(4)]
    # a tick on the image's top edge shows which way is up
    top_mid = 0.5 * (corners[0] + corners[1])
    up = -T[:3, 1] * 0.25 * scale
    lines.append(np.stack([top_mid, top_mid + up]))
    return lines


def save_view_png(
    view: DepthView,
    scene: Scene,
    path,
    *,
    max_points: int = 30000,
    seed: int = 0,
    title: str | None = None,
    dpi: int = 110,
) -> Path:
    """Write a PNG of what the sensor saw: depth, part labels, and the 3-D cloud.

    Parameters
    ----------
    view : DepthView
        A capture of ``scene``.
    scene : Scene
        The scene the view was taken of (for its target and table size).
    path : str or Path
        Where to write the PNG (parent folders are created).
    max_points : int
        At most this many points are drawn in the 3-D panel (the target's
        points first), to keep the file quick to draw.
    seed : int
        Seed of the subsampling of the 3-D panel.
    title : str, optional
        Figure title; default names the target and the number of returns.
    dpi : int
        Resolution of the PNG.

    Returns
    -------
    Path
        The written file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    target = scene.target_index
    entries = _palette(view, target)
    label_rgb = _label_colours(view, entries)

    fig = Figure(figsize=(17, 5.6), dpi=dpi)
    FigureCanvasAgg(fig)
    if title is None:
        n_target = int(np.count_nonzero(view.object_ids == target))
        title = (f"target {view.object_names[target]}: {n_target} of {len(view)} returns; "
                 f"{len(scene.objects) - 1} distractor(s)")
    fig.suptitle(title)

    ax_depth = fig.add_subplot(1, 3, 1)
    image = ax_depth.imshow(view.depth, cmap="viridis")
    ax_depth.set_title("depth (m), white = no return")
    ax_depth.set_xticks([])
    ax_depth.set_yticks([])
    fig.colorbar(image, ax=ax_depth, fraction=0.035, pad=0.02)

    ax_labels = fig.add_subplot(1, 3, 2)
    ax_labels.imshow(label_rgb, interpolation="nearest")
    ax_labels.set_title("ground-truth labels")
    ax_labels.set_xticks([])
    ax_labels.set_yticks([])

    ax3d = fig.add_subplot(1, 3, 3, projection="3d")
    points, object_ids, part_ids = view.cloud()
    rng = np.random.default_rng(seed)
    is_target = object_ids == target
    order = np.concatenate([rng.permutation(np.flatnonzero(is_target)),
                            rng.permutation(np.flatnonzero(~is_target))])[:max_points]
    points, object_ids, part_ids = points[order], object_ids[order], part_ids[order]
    colours = np.empty((len(points), 3))
    for _, colour, obj, part in entries:
        mask = object_ids == obj
        if part is not None:
            mask &= part_ids == part
        colours[mask] = colour
    draw_order = np.argsort(object_ids == target, kind="stable")  # target drawn last, on top
    ax3d.scatter(*points[draw_order].T, c=colours[draw_order], s=0.6, depthshade=False,
                 linewidths=0)
    eye = view.T_world_camera[:3, 3]
    target_centre = scene.object_mesh_world(target).bounds.mean(axis=0)
    scale = 0.15 * max(np.linalg.norm(eye - target_centre), 0.1)
    for segment in _frustum_lines(view, scale):
        ax3d.plot(*segment.T, color="black", linewidth=1.0)
    ax3d.scatter(*eye, color="black", s=12)
    everything = np.vstack([points, eye[None]]) if len(points) else eye[None]
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max() + 1e-3
    ax3d.set_xlim(centre[0] - half, centre[0] + half)
    ax3d.set_ylim(centre[1] - half, centre[1] + half)
    ax3d.set_zlim(centre[2] - half, centre[2] + half)
    ax3d.set_box_aspect((1, 1, 1))
    # look from behind and above the camera, towards the target
    back = eye - target_centre
    azimuth = np.degrees(np.arctan2(back[1], back[0]))
    ax3d.view_init(elev=35.0, azim=azimuth + 35.0)
    ax3d.set_xlabel("x (m)")
    ax3d.set_ylabel("y (m)")
    ax3d.set_zlabel("z (m)")
    ax3d.set_title("cloud (world frame) and camera")

    handles = [Patch(facecolor=c, edgecolor="none", label=label) for label, c, _, _ in entries]
    handles.append(Patch(facecolor=_NONE_COLOUR, edgecolor="black", label="no return"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), frameon=False)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.14, top=0.88, wspace=0.12)
    fig.savefig(path, dpi=dpi)
    return path
